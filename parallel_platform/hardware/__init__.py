"""The loop's hardware interface: what the real-time loop reads and writes each period.

:class:`HardwareInterface` is the seam (``read`` / ``write`` with a lifecycle, as
ros2_control's hardware components); :class:`SimulatedHardware` is its default
implementation on the simulated platform. A real drive back end implements the same
interface.
"""

from parallel_platform.hardware.interface import (HardwareError, HardwareInterface,
                                                  HardwareReading)
from parallel_platform.hardware.simulated import SimulatedHardware

__all__ = ['HardwareError', 'HardwareInterface', 'HardwareReading', 'SimulatedHardware']
