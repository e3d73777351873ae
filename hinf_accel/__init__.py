"""H-infinity acceleration feedback (ROS-free): identification, weights, synthesis, compensator.

Section 4 of Yamane, Okada, Komine, Nakamura: M-sequence identification of
each axis of the dynamically controlled platform, weights from the measured
model error, mixed-sensitivity synthesis (eq. 8), the 2-DOF structure of
Figure 9 and its discrete run-time form, and the design iteration on the
simulated platform or a log.  The README's layout table lists the modules.
"""
