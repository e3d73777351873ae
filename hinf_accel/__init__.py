"""H-infinity acceleration feedback for the motion platform (ROS-free).

Implements section 4 of Yamane, Okada, Komine, Nakamura, "Parallel dynamics
computation and H-infinity acceleration control of parallel manipulators for
acceleration display": M-sequence identification of each axis of the
dynamically controlled platform, weights from the measured model error,
mixed-sensitivity synthesis (eq. 8), the 2-DOF structure of Figure 9, its
discrete run-time form, and the iterative joint design loop.

Modules
-------
mseq
    Maximum-length sequences.
identification
    Third-order model fit, H1 spectral estimate, cross-coupling figures.
weights
    ``W_T`` and ``W_S`` derived from data.
synthesis
    Generalised plant, rank checks, time-bounded ``hinfsyn``, verification.
two_dof
    ``K_hat`` with inputs (reference, measured) and output (command).
compensator
    Tustin discretisation and the per-sample run-time filter.
measurement
    The run-time IMU measurement (tare, base frame, gravity, angular acceleration).
design
    End-to-end design per axis, design files, iterative design.
synthetic
    A synthetic flexible plant for tests and studies.
platform_plant
    The simulated platform of `parallel_platform` as the plant (with
    `step_test`, the only modules here that import it), single-axis
    experiments, cross-coupling.
workflow
    Identify -> design -> verify rounds on the platform; logs; design file
    with provenance; summary.
report
    PNG plots: Figure 8 analogues, weights, closed-loop check.
step_test
    The seed's Figure 10 (step test with and without feedback).
cli
    The ``hinf_design`` command.
nodes
    The ROS 2 acceleration-feedback node (the only module here that imports rclpy).
"""

__all__ = ['cli', 'compensator', 'design', 'identification', 'measurement', 'mseq',
           'platform_plant', 'report', 'step_test', 'synthesis', 'synthetic', 'two_dof',
           'weights', 'workflow']
