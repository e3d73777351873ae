# Dynamic (resolved acceleration) control, seed eq. 3: K_P = omega_n^2, K_D = 2 zeta omega_n.
#
# Gains per task axis, for the compliant plant of config/simulator.yaml with one
# period of actuation delay (parallel_platform.sampled_loop.sampled_closed_loop
# gives the loop's eigenvalues; test/test_simulator.py checks them):
# - these gains were first chosen for an earlier layout whose structure swung
#   on the transmission springs at 12 rad/s (motors held) and went unstable at
#   25 rad/s on every axis. On the crossed layout of config/platform.yaml the
#   swing is at 36 rad/s and uniform gains up to 50 rad/s are stable; the
#   gains were kept, so the identified plants of config/acceleration_feedback.yaml
#   stay those of a moderate position loop that the H-infinity stage speeds up.
# - the PD baseline uses the heave entry on every joint; below ~5 rad/s it no
#   longer holds the platform against gravity's negative stiffness (home is an
#   unstable equilibrium under constant torques).
# Resulting slowest closed-loop pole: dynamic -8.1, PD -8.7 +- 10.4j [1/s].
dynamic_control:
  rate: 1000.0                   # Hz: the control rate, declared once (nodes and bringup default to it)
  natural_frequency: [10.0, 10.0, 20.0, 15.0, 15.0, 10.0]  # rad/s: surge, sway, heave, roll, pitch, yaw
  damping_ratio: 1.0             # one value or six
  velocity_cutoff_frequency: null  # Hz low-pass on the differentiated encoders; null: none
  evaluate_dynamics_at: measured   # or desired (the seed's eq. 7)
