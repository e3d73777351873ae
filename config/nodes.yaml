# Parameters of the graph's nodes, keyed by node name (ros2 run ... --ros-args --params-file).
# platform_bringup passes this file to every node and overrides rate_hz, mode and the
# lockstep settings from its command line. Empty file names mean the files of config/.
# rate_hz is not set here: every node defaults to the control rate of
# config/dynamic_control.yaml, where it is declared once.
platform_simulator:
  ros__parameters:
    mode: realtime              # realtime | lockstep
    lockstep_timeout_s: 2.0     # lockstep: wall time to wait for a period's torque
    true_state_decimation: 10
motor_driver:
  ros__parameters:
    drive_file: ''              # config/drive.yaml: limits, watchdog, stop and park
    enable_on_start: false      # an operator enables through ~/enable
dynamics_control:
  ros__parameters:
    control_file: ''            # config/dynamic_control.yaml: gains
    executor: auto              # fastest of serial, fused, pool by a trial at start-up
    acceleration_source: feedback
    anchor_frequency: 0.0       # the feedback node anchors, outside its loop
acceleration_feedback:
  ros__parameters:
    design_file: ''             # config/acceleration_feedback.yaml, made for 1 kHz
    enabled: true
    tare_time_s: 1.0
    tare_skip_s: 0.2
    anchor_frequency: 0.5       # rad/s, hinf_accel.acceleration_loop
    complement_frequency: 5.0   # rad/s: the IMU above, the command below (issue #18)
    angular_filter_frequency: 300.0
    transition_time_s: 0.05
driving_simulator:
  ros__parameters:
    profile: seed_steps
    start_time_s: 1.0
    source: profile             # profile | scenario | udp | vehicle_imu (the last 3: washout)
    scenario: brake             # source scenario: a name in config/scenarios/ or a .yaml/.csv file
    telemetry: beamng           # source udp: f1 | outsim | beamng
    telemetry_address: 127.0.0.1  # loopback only unless telemetry_allow_non_loopback
    telemetry_port: -1          # -1: the decoder's port (f1 20777, beamng 4444, outsim 4123)
    telemetry_fade_time_s: 0.5  # a stream that starts or stops fades over this time
    telemetry_replay_file: ''   # a pcap of the game's stream, played in the node's time
    vehicle_imu_topic: /vehicle/imu
    cueing_preset: road_car     # config/cueing.yaml (cueing_file: another file)
