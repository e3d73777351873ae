# The Rerun logger (rerun_logger_node), keyed by node name for --ros-args --params-file.
# At least one sink: rrd_path, spawn or connect. Connections are loopback only.
rerun_logger:
  ros__parameters:
    rrd_path: out/run.rrd       # relative to the working directory; '' for none
    spawn: false                # start a viewer bound to 127.0.0.1:viewer_port and stream to it
    connect: ''                 # e.g. rerun+http://127.0.0.1:9876/proxy (a running viewer)
    viewer_port: 9876
    blueprint_path: ''          # also write the layout as an .rbl file
    decimation: 10              # every 10th sample of each stream: 100 Hz plots at 1 kHz
    flush_period_s: 0.25        # plot samples are sent as columns this often [s]
    scene_rate_hz: 20.0         # 3D scene (FK endplate, cranks, rods) updates [Hz]
    design_file: ''             # config/acceleration_feedback.yaml: G_D bandwidth per axis
    platform_file: ''           # config/platform.yaml
    application_id: parallel_platform
