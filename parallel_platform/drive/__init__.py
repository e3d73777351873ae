"""The motor drive: limits, watchdogs and a controlled stop for the six actuators (ROS-free)."""

from parallel_platform.drive.limits import (drive_limits_from_dict, DriveLimits,
                                            load_default_drive_limits, load_drive_limits)
from parallel_platform.drive.state import DriveOutput, DriveState
from parallel_platform.drive.supervisor import MotorDrive

__all__ = ['drive_limits_from_dict', 'DriveLimits', 'DriveOutput', 'DriveState',
           'load_default_drive_limits', 'load_drive_limits', 'MotorDrive']
