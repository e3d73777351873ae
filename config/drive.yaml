# Motor drive supervisor (parallel_platform/drive/): limits, watchdogs and the
# controlled stop. SI units; keys ending in _deg are degrees (give either the
# _deg key or the radian key, not both). Every field is checked at start-up and
# a bad one is named with its allowed range.
drive:
  # -- torque ------------------------------------------------------------------------------
  torque_limit: null            # N m; null: platform.yaml actuator.torque_limit (never above it)
  torque_rate_limit: 1.0e+6     # N m/s: 1000 N m per 1 ms period. 2 g of heave needs up to
                                # 480 N m per period; 100 N m per period bound inside the loop.
  # -- joint limits ------------------------------------------------------------------------
  position_limits_deg: [-78.0, 78.0]   # hard limits (inside platform.yaml's +-80 deg): brake
  soft_zone_deg: 4.0            # soft zone inside each hard limit (the workspace reaches +-72 deg):
                                # moving outward in it -> controlled stop
  velocity_limit: 3.0           # rad/s (platform.yaml: 6); above it -> controlled stop
  # -- controlled stop ---------------------------------------------------------------------
  # Park pose as crank angles: the platform lowered 0.12 m below home, level
  # (inverse kinematics of config/platform.yaml; checked by forward kinematics at start-up).
  park_angles_deg: [22.3798, -22.3798, 22.3798, -22.3798, 22.3798, -22.3798]
  park_speed: 0.25              # rad/s: no crank faster once the deceleration phase is over
                                # (the drive brakes above it)
  lowering_speed: 0.2           # rad/s: the stop reference's crank speed while lowering
                                # (below park_speed by the servo's tracking overshoot)
  park_acceleration: 2.0        # rad/s^2: speeding up to and slowing down from lowering_speed
  park_tolerance_deg: 0.5       # parked when every crank is this close to its park angle
  rest_velocity: 0.02           # rad/s: at rest below this (every crank)
  stop_deceleration: 20.0       # rad/s^2: the first phase of a controlled stop, from the
                                # speed at the fault down to park_speed
  emergency_deceleration: 40.0  # rad/s^2: emergency stop, down to rest in place
  stop_natural_frequency: 15.0  # rad/s: joint-space servo of the stop (computed torque)
  stop_damping_ratio: 1.0
  stop_tracking_limit_deg: 6.0  # a crank further than this from the stop reference -> brake
  stop_timeout: 15.0            # s: a stop not finished by then -> brake where it is
  # -- watchdogs ---------------------------------------------------------------------------
  command_timeout: 0.005        # s: five control periods at 1 kHz without a valid command
  joint_state_timeout: 0.005    # s: no valid joint state -> brake (nothing to servo on)
  holding_update_period: 0.01   # s: how often the holding (gravity) torque is refreshed
  # -- brake and re-arm --------------------------------------------------------------------
  brake_engage_time: 0.02       # s: torque held after the brake is commanded, then ramped off
  brake_release_time: 0.02      # s: torque applied before the brake is released
  rearm:
    require_command: true       # enable only while valid commands arrive
    rest_time: 0.1              # s: the platform must have been at rest this long
