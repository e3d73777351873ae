# Classical washout motion cueing (parallel_platform/driving/cueing.py): vehicle
# specific force and angular velocity (vehicle frame: x forward, y left, z up;
# the driver faces the base frame's +x) to platform pose, twist and acceleration
# references. SI units; keys ending in _deg are degrees (rates in deg/s).
#
# Per preset:
# - translation: scale, clip (input_limit, m/s^2 after scaling) and high-pass the
#   vehicle acceleration (specific force minus 1 g of heave). order 3 adds a
#   first-order high-pass at return_frequency to the second-order one at
#   washout_frequency (damping_ratio): the platform returns to centre under a
#   sustained acceleration. order 2 leaves scale * a / washout_frequency^2.
# - rotation: scale, clip (input_limit_deg, deg/s) and high-pass (second order)
#   the angular velocity; smoothing_frequency is a first-order low-pass (rad/s)
#   on the rate that also smooths telemetry arriving as 60 Hz steps.
# - tilt: pitch (surge) and roll (sway) show sustained specific force as a
#   component of gravity: target asin(scale * f / g), at most max_tilt_deg,
#   followed by a critically damped low-pass at frequency (rad/s) whose rate is
#   held within rate_limit_deg (deg/s, below the ~3 deg/s rotation threshold).
# - workspace: the box of excursions the preset can produce for ANY input (the
#   clip times the L1 norm of each channel's impulse response, plus the tilt) is
#   checked at start-up with the platform's inverse kinematics at all 3^6 corners:
#   crank angles crank_angle_margin_deg inside their limits, cond(S) below
#   max_condition, and the box inside the design workspace (+-0.15 m, +-15 deg).
#   A preset that does not fit is refused with the field to change.
#
# The two presets trade differently (figures: python -m platform_apps.cueing_quality):
# the box guarantee leaves a +-0.15 m platform little translation, so a high
# translational corner gives sharp onset cues but leads the vehicle: at 5 rad/s it
# leads a lane change (2.5 rad/s) by 149 deg, against the vehicle, and the tilt, held
# to 3 deg/s, lags it and cannot make up for that (race_car's sway correlated -0.43).
# A sway corner has to lead a lane change by less than 90 deg (test_cueing_presets):
# race_car keeps the high corner in surge and heave (braking and kerb onsets) and
# takes a low one with a small clip in sway; road_car is low-corner throughout.
#
# Allowed ranges (a value outside is refused, naming the field): scale 0-2,
# input_limit 0-30 m/s^2, washout_frequency 0.1-50 rad/s, damping_ratio 0.3-3,
# return_frequency 0.01-20 rad/s, input_limit_deg 0-360 deg/s,
# smoothing_frequency 5-2000 rad/s, tilt.frequency 0.1-20 rad/s,
# max_tilt_deg 0-30, rate_limit_deg 0.1-10 deg/s, crank_angle_margin_deg 0-45,
# max_condition 1-1000.
cueing:
  default_preset: road_car
  presets:
    road_car:              # smooth: tilt-dominated, low-corner translation (best correlation)
      translation:
        scale: [0.5, 0.5, 0.5]
        input_limit: [0.23, 0.23, 2.5]
        order: 3
        washout_frequency: [1.5, 1.5, 5.0]
        damping_ratio: 1.0
        return_frequency: [0.3, 0.3, 1.0]
      rotation:
        scale: [0.5, 0.5, 0.3]
        input_limit_deg: [10.0, 10.0, 15.0]
        washout_frequency: [1.5, 1.5, 1.5]
        damping_ratio: 1.0
        smoothing_frequency: 50.0
      tilt:
        enabled: true
        scale: [0.6, 0.6]
        frequency: 4.0
        max_tilt_deg: 6.0
        rate_limit_deg: 3.0
      workspace:
        crank_angle_margin_deg: 3.0
        max_condition: 20.0
    race_car:              # onset-oriented: strong surge and heave jolts from a high
                           # corner, sway low-corner (in phase with lane changes), more tilt
      translation:
        scale: [0.6, 0.6, 0.6]
        input_limit: [2.8, 0.13, 3.5]
        order: 3
        washout_frequency: [5.0, 1.0, 6.0]
        damping_ratio: 1.0
        return_frequency: [1.0, 0.3, 1.0]
      rotation:
        scale: [0.6, 0.6, 0.3]
        input_limit_deg: [15.0, 15.0, 20.0]
        washout_frequency: [2.0, 2.0, 2.0]
        damping_ratio: 1.0
        smoothing_frequency: 80.0
      tilt:
        enabled: true
        scale: [0.8, 0.8]
        frequency: 6.0
        max_tilt_deg: 8.0
        rate_limit_deg: 3.0
      workspace:
        crank_angle_margin_deg: 3.0
        max_condition: 20.0
  # Model-predictive cueing (parallel_platform/driving/mpc_cueing.py): a cueing_preset
  # beside the washout presets. Each solve plans the accelerations of surge+pitch tilt,
  # sway+roll tilt, heave and yaw over horizon_s at rate_hz so that the driver's
  # perceived specific force and rotation (otolith and canal models, Telban and Cardullo
  # 2005) match the vehicle's, inside the box (checked by inverse kinematics at its 3^6
  # corners at start-up), at most translation.max_velocity / max_acceleration, the tilt
  # at most tilt.rate_limit_deg, and a braking constraint |q + (v_max/a_max) q'| <= box
  # that keeps a stop inside the box always possible. Roll and pitch rotation parts come
  # from the washout of fallback_preset, which also takes over, faded over fade_time_s,
  # after misses_before_fade solves in a row missed deadline_ms or failed (each miss
  # plays the shifted previous plan); recover_after good solves fade back.
  # Ranges: rate_hz 10-1000, horizon_s 0.1-5, box.translation 0.001-0.15 m,
  # box.rotation_deg 0.1-15, max_velocity 0.01-2 m/s, max_acceleration 0.1-20 m/s^2,
  # tilt.rate_limit_deg 0.1-10, tilt/yaw max_acceleration_deg 1-500 / 1-2000 deg/s^2,
  # yaw.max_velocity_deg 0.1-200 deg/s, weights 0-1e6, deadline_ms 0.1-1000,
  # misses_before_fade and recover_after 1-1000, fade_time_s 0.01-60,
  # tracking_frequency 0.1-50 rad/s.
  mpc_presets:
    road_car_mpc:
      fallback_preset: road_car
      rate_hz: 100.0
      horizon_s: 1.5
      box:
        translation: [0.14, 0.14, 0.14]
        rotation_deg: [10.0, 10.0, 14.0]   # 5.1 deg of tilt beside the washout rotation part
      translation:
        max_velocity: [0.8, 0.8, 0.8]
        max_acceleration: [6.0, 6.0, 10.0]
      tilt:
        rate_limit_deg: 3.0
        max_acceleration_deg: 60.0
      yaw:
        max_velocity_deg: 30.0
        max_acceleration_deg: 300.0
      weights:
        specific_force: 1.0
        rotation: 10.0
        # surge, sway, heave, roll tilt, pitch tilt, yaw
        position: [20.0, 20.0, 20.0, 0.0, 0.0, 2.0]
        velocity: [10.0, 10.0, 10.0, 0.0, 0.0, 1.0]
        acceleration: [0.01, 0.01, 0.01, 0.001, 0.001, 0.001]
        # live, per channel (surge-pitch, sway-roll, heave, yaw): perceived-error
        # weights fall as exp(-t / trust_time_s) over the held reference's horizon
        trust_time_s: [1.0e+6, 1.0e+6, 0.1, 0.1]
      fallback:
        deadline_ms: 8.0
        misses_before_fade: 10
        fade_time_s: 1.0
        recover_after: 20
        tracking_frequency: 3.0
      workspace:
        crank_angle_margin_deg: 3.0
        max_condition: 20.0
