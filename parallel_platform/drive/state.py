"""What the drive reports: its states, its output of one period and its counter names."""

from dataclasses import dataclass
import enum

import numpy as np

#: Keys of :attr:`MotorDrive.counters`.
COUNTER_NAMES = (
    'commands_accepted', 'commands_rejected', 'joint_states_accepted', 'joint_states_rejected',
    'watchdog_trips', 'joint_state_timeouts', 'soft_limit_hits', 'hard_limit_hits',
    'velocity_limit_hits', 'tracking_faults', 'stop_timeouts', 'kinematics_failures',
    'stop_requests', 'emergency_stops', 'enables', 'enables_refused', 'disables', 'resets',
    'torque_limit_clips', 'torque_rate_clips', 'controlled_stops', 'brake_stops',
    'hardware_faults')


class DriveState(enum.Enum):
    """States of the motor drive (see :class:`MotorDrive`)."""

    DISABLED = 'disabled'
    ENABLED = 'enabled'
    STOPPING = 'stopping'
    PARKED = 'parked'
    BRAKED = 'braked'
    FAULT = 'fault'


@dataclass(frozen=True)
class DriveOutput:
    """What the drive sends to the motors in one control period.

    Attributes
    ----------
    torques : numpy.ndarray, shape (6,)
        Motor torques, crank side [N m]; within the torque limit and, from the
        previous output, within the torque-rate limit.
    brake : bool
        True: the holding brakes are (to be) engaged.
    state : DriveState
    fault : str or None
        Name of the latched fault (the first one since the last reset).
    reason : str
        Why the drive is in this state, for an operator (``/diagnostics``).
    fault_time : float or None
        Caller's clock when the fault was latched [s].
    """

    torques: np.ndarray
    brake: bool
    state: DriveState
    fault: object
    reason: str
    fault_time: object
