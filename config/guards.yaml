# Controller-side guards (parallel_platform/guards.py): what the controller
# refuses or clips before it reaches the drive. SI units; _deg keys are degrees.
# Every field is checked at start-up and a bad one is named with its range.
guards:
  workspace:
    # References are clipped to the design workspace of config/platform.yaml
    # (translation and roll/pitch/yaw box about home), to crank angles this far
    # inside the platform's angle limits, and to cond(S) at most
    # max_condition_number; outside, they move along the line to home.
    joint_limit_margin_deg: 6.0      # +-74 deg: the drive's soft zone starts there
    clip_tolerance: 1.0e-3           # of the way to home: bisection resolution
  max_condition_number: 20.0         # cond(S) (worst in the workspace 9.0, home 4.1)
  forward_kinematics_hold_cycles: 5  # hold the last good state this many cycles, then stop
  stamps:
    joint_state_max_age: 0.005       # s: older joint states are stale
    imu_max_age: 0.005               # s
    reference_max_age: 0.05          # s
    future_tolerance: 0.001          # s: a stamp further ahead than this is refused
  joint_names: [actuator_0, actuator_1, actuator_2, actuator_3, actuator_4, actuator_5]
