"""Applications on the ROS-free core: the seed's experiments, the design command, cueing studies.

Modules
-------
experiments
    Figures 6, 7 and 10 and their metrics table (``platform_experiments``, ``make figures``).
step_runs
    The heave acceleration-step runs those figures are made of.
step_test
    Figure 10: the step test with and without the H-infinity compensator.
hinf_design
    The ``hinf_design`` command: identify, design, verify, save.
design_report
    The design's report figures (Figure 8 analogues, weights, closed loop, cross-coupling).
cueing_quality
    Motion-cueing quality figures of the washout presets.
plotting
    matplotlib on the file-only Agg backend.
"""
