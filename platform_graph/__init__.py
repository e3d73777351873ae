"""The ROS 2 graph as processes: the bringup, its monitor node and the summary of a run."""
