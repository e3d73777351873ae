"""The platform core (ROS-free): model, kinematics, dynamics, control, simulator, drive."""
