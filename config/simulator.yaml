# Simulated platform (the default "hardware"): what config/platform.yaml's rigid
# model does not know. SI units; every imperfection has an `enabled` flag.
# See parallel_platform/simulator/ for the model.
simulator:
  rate: 2000.0                 # Hz, fixed integration step 1/rate
  seed: 7                      # IMU noise generator
  transmission:                # motor --(spring, damper)-- crank, encoder on the motor
    enabled: true
    motor_inertia: null        # kg m^2 at the crank shaft; null: platform actuator.rotor_inertia
    target_mode_frequency: 100.0  # rad/s, dominant (heave) mode at home with the payload
    stiffness: null            # N m/rad; set this and null the target to fix k directly
    damping_ratio: 0.05        # of the dominant mode, c = 2 zeta k / omega
  friction:                    # F tanh(w / smoothing_velocity) + b w
    enabled: true
    smoothing_velocity: 0.02   # rad/s
    actuator: {coulomb: 8.0, viscous: 4.0}     # per motor: N m, N m s/rad
    universal: {coulomb: 0.5, viscous: 0.2}    # per universal-joint axis
    spherical: {coulomb: 0.5, viscous: 0.2}    # per spherical joint, relative rod-endplate
  torque_limit:
    enabled: true              # clip at platform actuator.torque_limit
  actuation_delay:
    enabled: true
    duration: 0.001            # s: the drives' command-to-torque latency
  encoder:
    enabled: true              # quantisation
    counts_per_revolution: 4194304   # at the crank shaft (2^17 motor counts x 32:1)
  imu:
    rate: 1000.0               # Hz offline; the graph and hinf_design --rate-hz sample it once a control period
    mounting:                  # sensor frame in the endplate frame
      position: [0.0, 0.0, 0.0]
      rpy_deg: [0.0, 0.0, 0.0]
    noise:
      enabled: true
      accelerometer_std: 0.02  # m/s^2 per sample
      gyroscope_std: 0.002     # rad/s per sample
    bias:
      enabled: true
      accelerometer: [0.03, -0.02, 0.05]   # m/s^2, sensor frame
      gyroscope: [0.001, -0.0005, 0.0008]  # rad/s
  constraints:
    # Baumgarte: the constraint error obeys ddphi + 2 alpha dphi + beta^2 phi = 0.
    # Semi-implicit Euler leaves a steady error of about alpha dt^2 gamma / (beta dt)^2
    # per unit of the constraint's acceleration drift gamma (~ v^2 / rod length), and
    # the discrete error dynamics are stable for 2 alpha dt + (beta dt)^2 < 4:
    # a small alpha and a large beta (here 0.1 and 0.56 at 2 kHz) keep the error
    # near 1e-8 m at 1 m/s.
    baumgarte_alpha: 100.0     # 1/s
    baumgarte_beta: 1500.0     # 1/s
    projection_tolerance: 1.0e-7   # m: project the legs back above this violation
