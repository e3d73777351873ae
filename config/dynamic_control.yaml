# Dynamic (resolved acceleration) control, seed eq. 3: K_P = omega_n^2, K_D = 2 zeta omega_n.
#
# Gains per task axis, chosen for the compliant plant of config/simulator.yaml
# with one period of actuation delay (parallel_platform.closed_loop.sampled_closed_loop
# gives the loop's eigenvalues; test/test_simulator.py checks them):
# - above the transmission modes (57-100 rad/s) the motors decouple from the
#   structure and the feedback acts on the motor inertia (20 kg m^2) with the
#   gain of the rigid model's actuator-space inertia in that direction: 29 kg m^2
#   in heave, 33 in roll/pitch, 130 in yaw, 381 in the surge-pitch and sway-roll
#   swings. At 25 rad/s on every axis the loop is unstable.
# - with the motors held, the structure swings on the transmission springs at
#   12 rad/s; surge and sway gains near 10 rad/s damp that swing best.
# - the PD baseline uses the heave entry on every joint; below ~17 rad/s it no
#   longer holds the swing against gravity's negative stiffness (home is an
#   unstable equilibrium under constant torques).
# Resulting slowest closed-loop pole: dynamic -3.5 +- 9.3j, PD -1.1 +- 2.3j [1/s].
dynamic_control:
  rate: 1000.0                   # Hz
  natural_frequency: [10.0, 10.0, 20.0, 15.0, 15.0, 10.0]  # rad/s: surge, sway, heave, roll, pitch, yaw
  damping_ratio: 1.0             # one value or six
  velocity_cutoff_frequency: null  # Hz low-pass on the differentiated encoders; null: none
  evaluate_dynamics_at: measured   # or desired (the seed's eq. 7)
