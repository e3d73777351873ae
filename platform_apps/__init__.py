"""Applications on the ROS-free core: the seed's experiments, the design command, cueing studies.

Each module's own docstring (and the README's layout table) says what it runs.
"""
