"""The real-time loop host's core (ROS-free): one thread runs read -> acceleration feedback
-> dynamic control -> drive supervisor -> write each period, on absolute deadlines.

``stages`` holds the loop's stages, ``loop`` one period of them and the real-time and
lockstep runners, ``exchange`` the shared-memory hand-offs with the ROS side (latest-value
slots in, a ring of period records out), ``timing`` the clock and scheduling, ``process``
the loop as its own process.
"""
