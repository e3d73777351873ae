"""The hardware interface of the real-time loop: a lifecycle, ``read`` and ``write``."""

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Optional

import numpy as np


class HardwareError(RuntimeError):
    """The hardware cannot be configured or activated (the loop refuses to start)."""


@dataclass(frozen=True)
class HardwareReading:
    """What the hardware measured for one control period.

    Attributes
    ----------
    time : float
        Hardware time of the reading [s]: the period's instant ``t_k``.
    angles : numpy.ndarray, shape (6,)
        Encoder (crank) angles, leg order [rad].
    velocities : numpy.ndarray, shape (6,)
        Motor velocities [rad/s].
    imu : parallel_platform.simulator.ImuSample or None
        The newest IMU sample (sensor frame), or None if none arrived since the last read.
    applied_torques : numpy.ndarray, shape (6,)
        The torques the amplifiers apply now [N m] (the drives' own reading).
    brake : bool
        Holding brakes engaged.
    fault : str
        The hardware's own fault, latched until :meth:`HardwareInterface.reset_fault`
        (e.g. ``'command_timeout'``: its command watchdog fired and it braked); empty when
        there is none.
    """

    time: float
    angles: np.ndarray
    velocities: np.ndarray
    imu: Optional[object]
    applied_torques: np.ndarray
    brake: bool
    fault: str = ''


class HardwareInterface(ABC):
    """The six actuators and the endplate IMU as the real-time loop sees them.

    Lifecycle (ros2_control's hardware components): :meth:`configure` once, then
    :meth:`activate`; every period :meth:`read` then :meth:`write`; :meth:`deactivate`
    and :meth:`close` at the end. ``read`` and ``write`` run in the real-time thread: no
    allocation-heavy work, no blocking I/O beyond the bus, never a ROS call.

    A back end keeps its own command watchdog, as a servo drive does: while its torque is
    on, when no :meth:`write` arrives within ``command_timeout`` it holds the last torque no
    longer than that, then does its fault reaction (brake) and reports ``fault`` in its
    readings until :meth:`reset_fault`. That is what catches a stall of the real-time
    thread itself, which no code in that thread can.
    """

    #: Seconds without a write (torque on) before the hardware's own fault reaction.
    command_timeout: float = 0.01

    def configure(self):
        """Open the connection and check it can run at the loop's rate (raise HardwareError)."""

    def activate(self):
        """Start cyclic exchange (the first :meth:`read` follows)."""

    @abstractmethod
    def read(self, time):
        """The reading of the period at ``time`` [s] (`HardwareReading`)."""

    @abstractmethod
    def write(self, torques, brake, time):
        """Command motor ``torques`` [N m] and the ``brake`` for the period at ``time`` [s]."""

    def reset_fault(self):
        """Clear the hardware's latched fault (only through the drive's reset)."""

    def deactivate(self):
        """Stop cyclic exchange; the drives hold their brakes."""

    def close(self):
        """Release the connection."""
