"""Motor drive supervisor: limits, watchdogs and a controlled stop for the six actuators."""

from dataclasses import dataclass
import enum
import math
from pathlib import Path

import numpy as np

from parallel_platform.config import FieldReader
from parallel_platform.dynamics import make_leg_executor, VirtualCutInverseDynamics
from parallel_platform.kinematics import KinematicsError, PlatformKinematics, solve
from parallel_platform.model import load_default_platform
from parallel_platform.config import ConfigError, default_config_dir, read_config_document

NUMBER_OF_ACTUATORS = 6
#: Round-off allowance on time comparisons [s]: a message exactly one timeout old is fresh.
TIME_EPSILON = 1e-9

#: Keys of :attr:`MotorDrive.counters`.
COUNTER_NAMES = (
    'commands_accepted', 'commands_rejected', 'joint_states_accepted', 'joint_states_rejected',
    'watchdog_trips', 'joint_state_timeouts', 'soft_limit_hits', 'hard_limit_hits',
    'velocity_limit_hits', 'tracking_faults', 'stop_timeouts', 'kinematics_failures',
    'stop_requests', 'emergency_stops', 'enables', 'enables_refused', 'disables', 'resets',
    'torque_limit_clips', 'torque_rate_clips', 'controlled_stops', 'brake_stops')


class DriveState(enum.Enum):
    """States of the motor drive (see :class:`MotorDrive`)."""

    DISABLED = 'disabled'
    ENABLED = 'enabled'
    STOPPING = 'stopping'
    PARKED = 'parked'
    BRAKED = 'braked'
    FAULT = 'fault'


@dataclass(frozen=True)
class DriveLimits:
    """Limits and timings of the drive supervisor (``config/drive.yaml``), SI units.

    Attributes
    ----------
    torque_limit : float
        Largest output torque of any actuator [N m]; at most the platform's
        ``actuator.torque_limit``.
    torque_rate_limit : float
        Largest change of any output torque [N m/s], applied per control period.
    position_limits : tuple of float
        Hard crank-angle limits (lower, upper) [rad].
    soft_zone : float
        Width of the soft zone inside each hard limit [rad].
    velocity_limit : float
        Largest crank speed [rad/s].
    park_angles : numpy.ndarray, shape (6,)
        Crank angles of the park pose [rad].
    park_speed : float
        Largest crank speed once a stop's deceleration phase is over [rad/s];
        the drive brakes above it.
    lowering_speed : float
        Crank speed of the stop reference while lowering, below ``park_speed``
        by the servo's tracking margin [rad/s].
    park_acceleration : float
        Crank acceleration of the stop reference below ``park_speed`` [rad/s^2].
    park_tolerance : float
        Parked when every crank is within this of its park angle [rad].
    rest_velocity : float
        At rest when every crank is slower than this [rad/s].
    stop_deceleration : float
        Deceleration of the stop reference from the speed at the fault down
        to ``park_speed`` [rad/s^2].
    emergency_deceleration : float
        Deceleration of the emergency-stop reference down to rest [rad/s^2].
    stop_natural_frequency : float
        Bandwidth of the joint-space servo that runs the stop [rad/s].
    stop_damping_ratio : float
        Its damping ratio [-].
    stop_tracking_limit : float
        Crank error from the stop reference above which the drive brakes [rad].
    stop_timeout : float
        Longest controlled stop before the drive brakes where it is [s].
    command_timeout : float
        Command watchdog: longest time without a valid torque command [s].
    joint_state_timeout : float
        Longest time without a valid joint state [s].
    holding_update_period : float
        Refresh period of the holding (gravity) torque of the last good state [s].
    brake_engage_time : float
        Holding torque kept after the brake is commanded, before it is ramped off [s].
    brake_release_time : float
        Time after enabling during which the brake stays engaged [s].
    rearm_require_command : bool
        Enable only while valid torque commands are arriving.
    rearm_rest_time : float
        Enable only after the platform has been at rest this long [s].
    """

    torque_limit: float
    torque_rate_limit: float
    position_limits: tuple
    soft_zone: float
    velocity_limit: float
    park_angles: np.ndarray
    park_speed: float
    lowering_speed: float
    park_acceleration: float
    park_tolerance: float
    rest_velocity: float
    stop_deceleration: float
    emergency_deceleration: float
    stop_natural_frequency: float
    stop_damping_ratio: float
    stop_tracking_limit: float
    stop_timeout: float
    command_timeout: float
    joint_state_timeout: float
    holding_update_period: float
    brake_engage_time: float
    brake_release_time: float
    rearm_require_command: bool
    rearm_rest_time: float

    @property
    def soft_limits(self):
        """Inner edges of the soft zones (lower, upper) [rad]."""
        lower, upper = self.position_limits
        return lower + self.soft_zone, upper - self.soft_zone


_KEYS = {'torque_limit', 'torque_rate_limit', 'position_limits', 'position_limits_deg',
         'soft_zone', 'soft_zone_deg', 'velocity_limit', 'park_angles', 'park_angles_deg',
         'park_speed', 'lowering_speed', 'park_acceleration', 'park_tolerance',
         'park_tolerance_deg',
         'rest_velocity', 'stop_deceleration', 'emergency_deceleration',
         'stop_natural_frequency', 'stop_damping_ratio', 'stop_tracking_limit',
         'stop_tracking_limit_deg', 'stop_timeout', 'command_timeout', 'joint_state_timeout',
         'holding_update_period', 'brake_engage_time', 'brake_release_time', 'rearm'}


def _angle_key(reader, key):
    """The key present for an angle (``key`` in rad or ``key_deg``) and its scale to rad."""
    in_degrees = f'{key}_deg' in reader.mapping
    if in_degrees and key in reader.mapping:
        raise ConfigError(f'{reader.name(key)}: give either {key} [rad] or {key}_deg, not both')
    if in_degrees:
        return f'{key}_deg', math.pi / 180.0
    if key in reader.mapping:
        return key, 1.0
    raise ConfigError(f'{reader.name(key)}: missing (give {key} [rad] or {key}_deg)')


def _angle(reader, key, strictly_positive=True):
    name, scale = _angle_key(reader, key)
    return reader.number(name, strictly_positive=strictly_positive) * scale


def _angle_vector(reader, key, length):
    name, scale = _angle_key(reader, key)
    return reader.vector(name, length) * scale, name


def drive_limits_from_dict(document, source='drive', platform=None):
    """Build :class:`DriveLimits` from a parsed YAML document with a top-level ``drive``.

    Parameters
    ----------
    document : dict
        Parsed ``config/drive.yaml``.
    source : str
        Name used in the error for a missing top-level mapping.
    platform : parallel_platform.model.PlatformModel, optional
        The platform whose actuator limits bound the drive's
        (``config/platform.yaml`` when omitted).

    Returns
    -------
    DriveLimits

    Raises
    ------
    parallel_platform.config.ConfigError
        Naming the field and its allowed range, e.g. ``drive.torque_limit: must
        be in (0, 1200.0] N m (platform actuator.torque_limit), got 1500.0``.
    """
    if not isinstance(document, dict) or not isinstance(document.get('drive'), dict):
        raise ConfigError(f'{source}: expected a top-level mapping "drive"')
    platform = platform or load_default_platform()
    actuator = platform.actuator
    root = FieldReader(document['drive'], 'drive')
    root.reject_unknown(_KEYS)

    torque_limit = root.number('torque_limit', None, optional=True)
    if torque_limit is None:
        torque_limit = float(actuator.torque_limit)
    elif not 0.0 < torque_limit <= actuator.torque_limit:
        raise ConfigError(f'drive.torque_limit: must be in (0, {actuator.torque_limit}] N m '
                          f'(platform actuator.torque_limit), got {torque_limit}')
    torque_rate_limit = root.number('torque_rate_limit', strictly_positive=True)

    limits, name = _angle_vector(root, 'position_limits', 2)
    lower, upper = (float(value) for value in limits)
    platform_lower, platform_upper = actuator.angle_limits
    if not platform_lower <= lower < upper <= platform_upper:
        raise ConfigError(
            f'drive.{name}: must be [lower, upper] with {math.degrees(platform_lower):g} deg <= '
            f'lower < upper <= {math.degrees(platform_upper):g} deg (platform '
            f'actuator.angle_limits_deg), got {root.mapping[name]!r}')
    soft_zone = _angle(root, 'soft_zone', strictly_positive=False)
    half_span = 0.5 * (upper - lower)
    if not 0.0 <= soft_zone < half_span:
        raise ConfigError(f'drive.soft_zone: must be in [0, {math.degrees(half_span):g}) deg '
                          f'(half the position range), got {math.degrees(soft_zone):g} deg')
    velocity_limit = root.number('velocity_limit', strictly_positive=True)
    if velocity_limit > actuator.velocity_limit:
        raise ConfigError(f'drive.velocity_limit: must be in (0, {actuator.velocity_limit}] '
                          f'rad/s (platform actuator.velocity_limit), got {velocity_limit}')

    park_angles, name = _angle_vector(root, 'park_angles', NUMBER_OF_ACTUATORS)
    soft_lower, soft_upper = lower + soft_zone, upper - soft_zone
    for index, angle in enumerate(park_angles):
        if not soft_lower < angle < soft_upper:
            raise ConfigError(
                f'drive.{name}[{index}]: must be inside the soft limits '
                f'({math.degrees(soft_lower):g}, {math.degrees(soft_upper):g}) deg, got '
                f'{math.degrees(angle):g} deg')
    park_speed = root.number('park_speed', strictly_positive=True)
    if park_speed > velocity_limit:
        raise ConfigError(f'drive.park_speed: must be in (0, {velocity_limit}] rad/s '
                          f'(drive.velocity_limit), got {park_speed}')
    lowering_speed = root.number('lowering_speed', strictly_positive=True)
    if lowering_speed >= park_speed:
        raise ConfigError(f'drive.lowering_speed: must be in (0, {park_speed}) rad/s '
                          f'(below drive.park_speed), got {lowering_speed}')
    rest_velocity = root.number('rest_velocity', strictly_positive=True)
    if rest_velocity >= lowering_speed:
        raise ConfigError(f'drive.rest_velocity: must be in (0, {lowering_speed}) rad/s '
                          f'(below drive.lowering_speed), got {rest_velocity}')
    command_timeout = root.number('command_timeout', strictly_positive=True)
    rearm = root.section('rearm')
    rearm.reject_unknown({'require_command', 'rest_time'})
    return DriveLimits(
        torque_limit=torque_limit,
        torque_rate_limit=torque_rate_limit,
        position_limits=(lower, upper),
        soft_zone=soft_zone,
        velocity_limit=velocity_limit,
        park_angles=park_angles,
        park_speed=park_speed,
        lowering_speed=lowering_speed,
        park_acceleration=root.number('park_acceleration', strictly_positive=True),
        park_tolerance=_angle(root, 'park_tolerance'),
        rest_velocity=rest_velocity,
        stop_deceleration=root.number('stop_deceleration', strictly_positive=True),
        emergency_deceleration=root.number('emergency_deceleration', strictly_positive=True),
        stop_natural_frequency=root.number('stop_natural_frequency', strictly_positive=True),
        stop_damping_ratio=root.number('stop_damping_ratio', strictly_positive=True),
        stop_tracking_limit=_angle(root, 'stop_tracking_limit'),
        stop_timeout=root.number('stop_timeout', strictly_positive=True),
        command_timeout=command_timeout,
        joint_state_timeout=root.number('joint_state_timeout', strictly_positive=True),
        holding_update_period=root.number('holding_update_period', strictly_positive=True),
        brake_engage_time=root.number('brake_engage_time', minimum=0.0),
        brake_release_time=root.number('brake_release_time', minimum=0.0),
        rearm_require_command=rearm.flag('require_command'),
        rearm_rest_time=rearm.number('rest_time', minimum=0.0))


def load_drive_limits(path, platform=None):
    """Load :class:`DriveLimits` from a YAML file such as ``config/drive.yaml``.

    Raises
    ------
    parallel_platform.config.ConfigError
        If the file cannot be read or a field is invalid (the message names it).
    """
    path = Path(path)
    document = read_config_document(path, 'drive')
    return drive_limits_from_dict(document, source=str(path), platform=platform)


def load_default_drive_limits(platform=None):
    """Load ``drive.yaml`` from :func:`parallel_platform.config.default_config_dir`."""
    return load_drive_limits(default_config_dir() / 'drive.yaml', platform)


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


def _finite_vector(values, length):
    """``values`` as a float array of ``length`` finite numbers, or None.

    Only real numbers count: strings, booleans and objects are refused even
    where numpy could convert them.
    """
    try:
        raw = np.asarray(values)
    except (TypeError, ValueError):
        return None
    if raw.dtype.kind not in 'fiu':
        return None
    array = raw.astype(float)
    if array.shape != (length,) or not np.all(np.isfinite(array)):
        return None
    return array.copy()


def _finite_time(now):
    try:
        now = float(now)
    except (TypeError, ValueError):
        return None
    return now if math.isfinite(now) else None


class MotorDrive:
    """The drive supervisor between the controller and the six motors (ROS-free).

    The caller feeds it joint states (:meth:`joint_state`) and torque commands
    (:meth:`command`) as they arrive, calls :meth:`update` once per control
    period and sends :attr:`DriveOutput.torques` and :attr:`DriveOutput.brake`
    to the motors. ``now`` is always the caller's clock in seconds (ROS time in
    the node); the drive never reads a clock itself.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    limits : DriveLimits, optional
        ``config/drive.yaml`` when omitted.
    period : float
        Control period [s]: the rate :meth:`update` is meant to be called at;
        no call changes a torque by more than ``torque_rate_limit * period``.

    Notes
    -----
    States: DISABLED (start, and after resetting a fault that ended at the
    park pose) -> ENABLED (:meth:`enable`) -> STOPPING -> PARKED or BRAKED;
    any fault latches FAULT, which only :meth:`reset` leaves, to DISABLED or
    BRAKED and never into motion. Enabling again needs a fresh joint state,
    every crank inside the hard limits, and (``rearm``) valid commands
    arriving and the platform at rest for ``rearm_rest_time``.

    Outputs. In ENABLED the latest valid command, clipped at the torque limit.
    In every state the output moves from the previous one by at most
    ``torque_rate_limit * period`` (also into and out of a stop: no jumps).
    Whenever the brake is engaged (DISABLED, PARKED, BRAKED, FAULT) the target
    is zero torque: the brake holds the platform and the motors are
    unpowered. The torque reaches zero only ``brake_engage_time`` after the
    brake was commanded: until then the holding torque is kept, so that the
    platform never drops while the brake closes.

    Controlled stop (``disable``, the command watchdog, a crank moving outward
    in its soft zone, a crank faster than ``velocity_limit``, a controller's
    :meth:`request_stop`). The drive servoes the cranks itself, by computed
    torque in joint space: forward kinematics of the measured angles, then
    the virtual-cut inverse dynamics at that state for the crank acceleration
    ``a_ref + K_D (v_ref - v) + K_P (theta_ref - theta)`` (the endplate
    acceleration ``S^-1`` of it, the drift ``dS/dt x_dot`` neglected: the stop
    is slow). So the torque is the gravity torque of the current state plus
    what damps the motion. The reference starts at the measured angles and
    speeds (no torque step), decelerates at ``stop_deceleration`` down to
    ``park_speed`` (the deceleration phase, at most ``velocity_limit /
    stop_deceleration``, 0.1 s by default, plus the servo's settling of a
    few ``1 / stop_natural_frequency``), then moves every crank along a
    straight line in joint space to ``park_angles``, none faster than
    ``park_speed``, speeding up and slowing down at ``park_acceleration``.
    At the park pose and at rest the brake is engaged, the holding torque
    kept for ``brake_engage_time`` and ramped off: PARKED (or FAULT when a
    fault caused the stop).

    Emergency stop: the same servo, but the reference decelerates at
    ``emergency_deceleration`` to rest where it is (it does not lower: a
    person pressing the button wants the motion to end, not to go on to the
    park pose), then brakes: FAULT.

    Braking at once, where lowering is impossible or unsafe, holding the
    gravity torque of the last good state while the brake closes:

    * no valid joint state within ``joint_state_timeout`` (nothing to servo
      on; the holding torque is that of the last valid angles);
    * forward kinematics fails on the measured angles (an inconsistent
      reading: no pose, so no gravity torque; the holding torque is the one
      last computed, at most ``holding_update_period`` old);
    * a crank beyond a hard limit (the soft zone should have caught it);
    * during a stop: a crank faster than ``velocity_limit`` (twice it within
      :meth:`deceleration_bound` of the start, while the stop is still
      slowing the platform down), faster than ``park_speed`` after the
      deceleration phase, further than ``stop_tracking_limit`` from the stop
      reference, or a stop longer than ``stop_timeout``.

    A crank faster than ``velocity_limit`` while ENABLED is first checked
    by forward kinematics: a reading no pose explains (a jump of an encoder)
    brakes at once as ``forward_kinematics``; a real overspeed gets a
    controlled stop.

    Examples
    --------
    >>> from parallel_platform.model import load_default_platform
    >>> drive = MotorDrive(load_default_platform(), period=0.001)
    >>> drive.update(0.0).state
    <DriveState.DISABLED: 'disabled'>
    """

    def __init__(self, platform, limits=None, period=0.001):
        period = _finite_time(period)
        if period is None or period <= 0.0:
            raise ValueError(f'period must be a finite number > 0 s, got {period!r}')
        self.platform = platform
        self.limits = limits = limits or load_default_drive_limits(platform)
        self.period = period
        self.kinematics = PlatformKinematics(platform)
        self.dynamics = VirtualCutInverseDynamics(platform, make_leg_executor('fused', platform))
        #: Leave the holding-torque refresh to `maintain` (called after the output is sent).
        self.deferred_maintenance = False
        self._guess = (platform.home_position.copy(), np.eye(3))
        try:
            self.park_position, self.park_rotation, _, _ = self.kinematics.forward_kinematics(
                limits.park_angles, platform.home_position, np.eye(3))
        except KinematicsError as error:
            raise ConfigError(f'drive.park_angles: not a pose of this platform ({error})') \
                from error
        self.counters = dict.fromkeys(COUNTER_NAMES, 0)
        self._lower, self._upper = limits.position_limits
        self._soft_lower, self._soft_upper = limits.soft_limits
        self._position_gain = limits.stop_natural_frequency ** 2
        self._velocity_gain = 2.0 * limits.stop_damping_ratio * limits.stop_natural_frequency
        self._state = DriveState.DISABLED
        self._fault = None
        self._fault_time = None
        self._reason = 'disabled: not enabled since start-up'
        self._torques = np.zeros(NUMBER_OF_ACTUATORS)
        self._target = np.zeros(NUMBER_OF_ACTUATORS)
        self._brake = True
        self._brake_since = -math.inf
        self._holding = np.zeros(NUMBER_OF_ACTUATORS)
        self._holding_time = None
        self._command = None
        self._command_time = None
        self._angles = None
        self._velocities = None
        self._joint_time = None
        self._rest_since = None
        self._enabled_at = None
        self._stop = None
        self._output_time = None

    # -- properties --------------------------------------------------------------------------

    @property
    def state(self):
        """The current :class:`DriveState`."""
        return self._state

    @property
    def fault(self):
        """Name of the latched fault, or None."""
        return self._fault

    @property
    def fault_time(self):
        """Caller's clock when the fault was latched [s], or None."""
        return self._fault_time

    @property
    def settling_time(self):
        """Settling allowance of the stop servo after its reference: ``4 / omega_n`` [s]."""
        return 4.0 / self.limits.stop_natural_frequency

    def deceleration_bound(self, lower=True):
        """Longest deceleration phase of a stop [s] (see :attr:`deceleration_phase_end`).

        ``velocity_limit`` over the stop's deceleration (``stop_deceleration``
        when lowering, ``emergency_deceleration`` otherwise) plus
        :attr:`settling_time`.
        """
        limits = self.limits
        rate = limits.stop_deceleration if lower else limits.emergency_deceleration
        return limits.velocity_limit / rate + self.settling_time

    @property
    def deceleration_phase_end(self):
        """End of the running stop's deceleration phase on the caller's clock [s], or None.

        The reference has come down to ``lowering_speed`` (to rest for an
        emergency stop) plus :attr:`settling_time`; from then on no crank may
        move faster than ``park_speed`` (else the drive brakes). The phase
        lasts at most :meth:`deceleration_bound`.
        """
        if self._state is not DriveState.STOPPING or self._stop is None:
            return None
        return self._stop['phase_end']

    @property
    def reason(self):
        """Why the drive is in its state (human-readable)."""
        return self._reason

    def status(self, now):
        """Everything an operator needs to know why the drive is where it is, as a dict.

        Keys: ``state`` (str), ``fault`` (str or None), ``fault_time`` [s] or
        None, ``reason``, ``brake`` (bool), ``command_age`` and
        ``joint_state_age`` [s] (None before the first), then every counter.
        Meant for one ``/diagnostics`` status (values as key-value strings).
        """
        now = _finite_time(now)

        def age(stamp):
            return None if stamp is None or now is None else now - stamp
        result = {'state': self._state.value, 'fault': self._fault,
                  'fault_time': self._fault_time, 'reason': self._reason,
                  'brake': self._brake, 'command_age': age(self._command_time),
                  'joint_state_age': age(self._joint_time)}
        result.update(self.counters)
        return result

    # -- inputs ------------------------------------------------------------------------------

    def command(self, torques, now):
        """Take a torque command [N m], shape (6,); False (and counted) if invalid.

        Invalid: not six finite numbers, or a non-finite ``now``. An invalid
        command is dropped: the previous valid one stays in force until the
        command watchdog expires.
        """
        now = _finite_time(now)
        torques = _finite_vector(torques, NUMBER_OF_ACTUATORS)
        if torques is None or now is None:
            self.counters['commands_rejected'] += 1
            return False
        self._command = torques
        self._command_time = now
        self.counters['commands_accepted'] += 1
        return True

    def joint_state(self, angles, velocities, now):
        """Take encoder feedback; False (and counted) if invalid.

        Parameters
        ----------
        angles : array_like, shape (6,)
            Crank angles theta_1 [rad].
        velocities : array_like, shape (6,) or None
            Crank rates [rad/s]; None: backward difference of the angles.
        now : float
            Instant of the reading on the caller's clock [s]; a reading older
            than the previous one is rejected.
        """
        now = _finite_time(now)
        angles = _finite_vector(angles, NUMBER_OF_ACTUATORS)
        valid = now is not None and angles is not None and (
            self._joint_time is None or now >= self._joint_time)
        if valid and velocities is None:
            if self._joint_time is not None and now > self._joint_time:
                velocities = (angles - self._angles) / (now - self._joint_time)
            elif self._velocities is not None:
                velocities = self._velocities
            else:
                velocities = np.zeros(NUMBER_OF_ACTUATORS)
        if valid:
            velocities = _finite_vector(velocities, NUMBER_OF_ACTUATORS)
            valid = velocities is not None
        if not valid:
            self.counters['joint_states_rejected'] += 1
            return False
        self._angles, self._velocities, self._joint_time = angles, velocities, now
        if np.max(np.abs(velocities)) <= self.limits.rest_velocity:
            if self._rest_since is None:
                self._rest_since = now
        else:
            self._rest_since = None
        self.counters['joint_states_accepted'] += 1
        return True

    # -- operator and controller requests ----------------------------------------------------

    def enable(self, now):
        """Enable torque following from DISABLED, PARKED or BRAKED.

        Returns
        -------
        ok : bool
        message : str
            Why it was refused, or what happened.
        """
        now = _finite_time(now)
        ok, message = self._may_enable(now)
        if not ok:
            self.counters['enables_refused'] += 1
            return False, message
        if self._state is DriveState.ENABLED:
            return True, message
        self._state = DriveState.ENABLED
        self._enabled_at = now
        self._reason = 'enabled: following torque commands'
        self.counters['enables'] += 1
        return True, 'enabled'

    def _may_enable(self, now):
        limits = self.limits
        if now is None:
            return False, 'enable refused: time is not a finite number'
        if self._state is DriveState.ENABLED:
            return True, 'already enabled'
        if self._state is DriveState.FAULT:
            return False, f'enable refused: fault {self._fault} latched, reset first'
        if self._state is DriveState.STOPPING:
            return False, 'enable refused: a stop is in progress'
        if not self._joint_state_fresh(now):
            return False, 'enable refused: no fresh joint state'
        if self._outside(self._angles, self._lower, self._upper).any():
            return False, 'enable refused: a crank is beyond its hard limit'
        if limits.rearm_require_command and not self._command_fresh(now):
            return False, 'enable refused: no valid torque command within the command timeout'
        if self._rest_since is None or now - self._rest_since < limits.rearm_rest_time:
            return False, (f'enable refused: the platform must be at rest for '
                           f'{limits.rearm_rest_time:g} s first')
        if self._refresh_holding(now, self._angles) is None:
            return False, 'enable refused: forward kinematics fails on the joint state'
        return True, 'enabled'

    def disable(self, now, reason='operator disable'):
        """Controlled stop to the park pose (no fault); see the class notes.

        Returns
        -------
        ok : bool
        message : str
        """
        now = _finite_time(now)
        if now is None:
            return False, 'disable refused: time is not a finite number'
        self.counters['disables'] += 1
        if self._state is DriveState.ENABLED:
            self._begin_stop(now, None, f'disabled ({reason})', lower=True)
            return True, self._reason
        if self._state is DriveState.STOPPING:
            return True, 'already stopping'
        return True, f'already {self._state.value}'

    def emergency_stop(self, now, reason='emergency stop'):
        """Stop at ``emergency_deceleration`` where the platform is, brake, latch a fault.

        Returns
        -------
        ok : bool
        message : str
        """
        now = _finite_time(now)
        if now is None:
            # Still stop: the request must not be lost on a bad clock.
            now = self._joint_time if self._joint_time is not None else 0.0
        self.counters['emergency_stops'] += 1
        if self._state is DriveState.ENABLED or (
                self._state is DriveState.STOPPING and not self._stop['engaging']):
            self._begin_stop(now, 'emergency_stop', f'emergency stop ({reason})', lower=False)
        else:
            self._latch(now, 'emergency_stop')
            if self._state is not DriveState.STOPPING:
                self._state = DriveState.FAULT
            self._reason = f'emergency stop ({reason}) while {self._state.value}: braked'
        return True, self._reason

    def request_stop(self, now, reason):
        """A controller's request for a controlled stop (e.g. forward kinematics lost).

        Latches the fault ``stop_requested``.

        Returns
        -------
        ok : bool
        message : str
        """
        now = _finite_time(now)
        if now is None:
            return False, 'stop request refused: time is not a finite number'
        self.counters['stop_requests'] += 1
        if self._state is DriveState.ENABLED:
            self._begin_stop(now, 'stop_requested', f'controller asked to stop: {reason}',
                             lower=True)
            return True, self._reason
        if self._state is DriveState.STOPPING:
            return True, 'already stopping'
        return False, f'not enabled ({self._state.value})'

    def reset(self, now):
        """Operator reset: FAULT -> DISABLED (at the park pose) or BRAKED; never into motion.

        Returns
        -------
        ok : bool
        message : str
        """
        now = _finite_time(now)
        if self._state is not DriveState.FAULT:
            return False, f'nothing to reset: {self._state.value}'
        if now is None or now - self._brake_since < self.limits.brake_engage_time:
            return False, 'reset refused: the brake is still engaging'
        self.counters['resets'] += 1
        at_park = (self._joint_state_fresh(now) and np.max(np.abs(
            self._angles - self.limits.park_angles)) <= self.limits.park_tolerance)
        self._state = DriveState.DISABLED if at_park else DriveState.BRAKED
        cleared = self._fault
        self._fault = None
        self._fault_time = None
        self._reason = (f'reset after {cleared}: ' + ('disabled at the park pose' if at_park
                                                      else 'braked away from the park pose'))
        return True, self._reason

    # -- the control period ------------------------------------------------------------------

    def update(self, now):
        """One control period: supervise, then give the motor torques and brake.

        Call it once per control period in every state (a timer, not only on
        commands): the watchdogs, the stop servo and the brake hand-over run
        here. The torque-rate limit acts over the caller's time since the
        previous call, at most one period's worth per call (so a burst of
        calls never adds up to a jump, and a late call never allows one); the
        stop reference advances by the elapsed time, at most ten periods per
        call.

        Parameters
        ----------
        now : float
            Caller's clock [s].

        Returns
        -------
        DriveOutput
        """
        now = _finite_time(now)
        if now is None:
            raise ValueError('MotorDrive.update: now must be a finite number of seconds')
        if self._state is DriveState.ENABLED:
            self._update_enabled(now)
        elif self._state is DriveState.STOPPING:
            self._update_stopping(now)
        else:
            self._target = self._braked_target(now)
        elapsed = self.period if self._output_time is None else now - self._output_time
        self._output_time = now
        self._torques = self._limit(self._target, min(max(elapsed, 0.0), self.period))
        if (self._state is DriveState.STOPPING and self._stop['engaging']
                and not np.any(self._torques)):
            self._finish_stop()
        return DriveOutput(self._torques.copy(), self._brake, self._state, self._fault,
                           self._reason, self._fault_time)

    def _limit(self, target, elapsed):
        """Torque clip, then the rate limit over ``elapsed`` [s] from the previous output."""
        limits = self.limits
        clipped = np.clip(target, -limits.torque_limit, limits.torque_limit)
        if np.any(clipped != target):
            self.counters['torque_limit_clips'] += 1
        step = limits.torque_rate_limit * elapsed
        change = np.clip(clipped - self._torques, -step, step)
        if np.any(change != clipped - self._torques):
            self.counters['torque_rate_clips'] += 1
        result = self._torques + change
        # Round-off must never take the output past the limit.
        return np.clip(result, -limits.torque_limit, limits.torque_limit)

    def _braked_target(self, now):
        self._brake = True
        if now - self._brake_since < self.limits.brake_engage_time:
            return self._holding
        return np.zeros(NUMBER_OF_ACTUATORS)

    def _update_enabled(self, now):
        limits = self.limits
        if not self._joint_state_fresh(now):
            self.counters['joint_state_timeouts'] += 1
            return self._brake_now(now, 'joint_state_stale', self._stale_message(now))
        angles, velocities = self._angles, self._velocities
        if self._outside(angles, self._lower, self._upper).any():
            self.counters['hard_limit_hits'] += 1
            return self._brake_now(now, 'hard_limit', self._limit_message(angles, 'hard'))
        speed = float(np.max(np.abs(velocities)))
        if speed > limits.velocity_limit:
            self.counters['velocity_limit_hits'] += 1
            if self._refresh_holding(now, angles) is None:
                # A jump no pose explains: the reading, not the platform, is at fault.
                return self._brake_now(now, 'forward_kinematics',
                                       f'crank speed {speed:.3f} rad/s and forward kinematics '
                                       'fails on the measured angles (inconsistent joint '
                                       'reading)')
            return self._begin_stop(now, 'velocity_limit',
                                    f'crank speed {speed:.3f} rad/s above the limit '
                                    f'{limits.velocity_limit:g} rad/s', lower=True)
        outward = (((angles < self._soft_lower) & (velocities < -limits.rest_velocity))
                   | ((angles > self._soft_upper) & (velocities > limits.rest_velocity)))
        if outward.any():
            self.counters['soft_limit_hits'] += 1
            return self._begin_stop(now, 'soft_limit', self._limit_message(angles, 'soft'),
                                    lower=True)
        if not self._command_fresh(now):
            self.counters['watchdog_trips'] += 1
            age = math.inf if self._command_time is None else now - self._command_time
            return self._begin_stop(
                now, 'command_timeout', f'no valid torque command for {1e3 * age:.1f} ms '
                f'(timeout {1e3 * limits.command_timeout:g} ms)', lower=True)
        if not self.deferred_maintenance and self.maintain(now):
            return
        self._brake = now - self._enabled_at < limits.brake_release_time
        self._target = self._command

    # -- stopping ----------------------------------------------------------------------------

    def _begin_stop(self, now, fault, reason, lower):
        """Start a controlled stop (``lower``: to the park pose; else an emergency stop)."""
        if fault is not None:
            self._latch(now, fault)
        if not self._joint_state_fresh(now):
            self.counters['joint_state_timeouts'] += 1
            return self._brake_now(now, fault or 'joint_state_stale',
                                   f'{reason}; {self._stale_message(now)}')
        if self._stop is None or self._state is not DriveState.STOPPING:
            self.counters['controlled_stops'] += 1
            self._stop = {
                'started': now, 'lower': lower, 'engaging': False,
                'angles': self._angles.copy(),
                'velocities': np.clip(self._velocities, -self.limits.velocity_limit,
                                      self.limits.velocity_limit),
                'acceleration': np.zeros(NUMBER_OF_ACTUATORS), 'phase_end': None,
                'time': now}
        else:
            self._stop['lower'] = self._stop['lower'] and lower
        self._state = DriveState.STOPPING
        goal = 'lowering to the park pose' if self._stop['lower'] else 'stopping in place'
        self._reason = f'{reason}: {goal}'
        self._update_stopping(now)

    def _update_stopping(self, now):
        stop, limits = self._stop, self.limits
        if stop['engaging']:
            self._target = self._braked_target(now)
            return
        if not self._joint_state_fresh(now):
            self.counters['joint_state_timeouts'] += 1
            return self._brake_now(now, 'joint_state_stale', self._stale_message(now))
        angles, velocities = self._angles, self._velocities
        if now - stop['started'] > limits.stop_timeout:
            self.counters['stop_timeouts'] += 1
            return self._brake_now(now, 'stop_timeout', f'stop not finished within '
                                   f'{limits.stop_timeout:g} s')
        if self._outside(angles, self._lower, self._upper).any():
            self.counters['hard_limit_hits'] += 1
            return self._brake_now(now, 'hard_limit', self._limit_message(angles, 'hard'))
        speed = float(np.max(np.abs(velocities)))
        decelerating = now - stop['started'] <= self.deceleration_bound(stop['lower'])
        if speed > limits.velocity_limit * (2.0 if decelerating else 1.0):
            self.counters['velocity_limit_hits'] += 1
            return self._brake_now(now, 'velocity_limit', f'crank speed {speed:.3f} rad/s '
                                   f'above the limit {limits.velocity_limit:g} rad/s while '
                                   'stopping')
        if (stop['phase_end'] is not None and now >= stop['phase_end']
                and speed > limits.park_speed):
            self.counters['velocity_limit_hits'] += 1
            return self._brake_now(now, 'park_speed', f'crank speed {speed:.3f} rad/s above the '
                                   f'park speed {limits.park_speed:g} rad/s after the '
                                   'deceleration phase')
        error = float(np.max(np.abs(angles - stop['angles'])))
        if error > limits.stop_tracking_limit:
            self.counters['tracking_faults'] += 1
            return self._brake_now(now, 'stop_tracking', f'crank {math.degrees(error):.2f} deg '
                                   f'from the stop reference (limit '
                                   f'{math.degrees(limits.stop_tracking_limit):g} deg)')
        self._advance_reference(now, stop)
        torques = self._servo(now, stop, angles, velocities)
        if torques is None:
            return self._brake_now(now, 'forward_kinematics',
                                   'forward kinematics fails on the measured angles while '
                                   'stopping (inconsistent joint reading)')
        self._target = torques
        goal = limits.park_angles if stop['lower'] else stop['angles']
        arrived = (not np.any(stop['velocities']) and np.array_equal(stop['angles'], goal)
                   and np.max(np.abs(angles - goal)) <= limits.park_tolerance
                   and speed <= limits.rest_velocity)
        if arrived:
            holding = self._refresh_holding(now, angles)
            self._holding = torques if holding is None else holding
            stop['engaging'] = True
            self._brake = True
            self._brake_since = now
            self._reason += '; at rest, engaging the brake'

    def _advance_reference(self, now, stop):
        """The stop reference from its last instant to ``now`` (at most 10 periods at once)."""
        limits = self.limits
        dt = min(now - stop['time'], 10.0 * self.period)
        if dt <= 0.0:
            return
        stop['time'] = now
        velocity = stop['velocities']
        if stop['lower']:
            error = limits.park_angles - stop['angles']
            span = float(np.max(np.abs(error)))
            speed = min(limits.lowering_speed,
                        math.sqrt(2.0 * limits.park_acceleration * span))
            desired = error * (speed / span) if span > 0.0 else np.zeros_like(error)
            cruise = limits.lowering_speed
            fast = float(np.max(np.abs(velocity))) > cruise
            rate = limits.stop_deceleration if fast else limits.park_acceleration
        else:
            desired = np.zeros_like(velocity)
            cruise = 0.0
            rate = limits.emergency_deceleration
        step = rate * dt
        new_velocity = velocity + np.clip(desired - velocity, -step, step)
        stop['acceleration'] = (new_velocity - velocity) / dt
        stop['angles'] = stop['angles'] + 0.5 * dt * (velocity + new_velocity)
        stop['velocities'] = new_velocity
        if stop['phase_end'] is None and np.max(np.abs(new_velocity)) <= cruise:
            stop['phase_end'] = now + self.settling_time
        if stop['lower']:
            remaining = float(np.max(np.abs(limits.park_angles - stop['angles'])))
            if remaining <= 1e-4 and np.max(np.abs(new_velocity)) <= 2.0 * step:
                stop['angles'] = limits.park_angles.copy()
                stop['velocities'] = np.zeros(NUMBER_OF_ACTUATORS)

    def _servo(self, now, stop, angles, velocities):
        """Computed torque in joint space at the measured state; None if FK fails."""
        pose = self._forward_kinematics(angles)
        if pose is None:
            return None
        position, rotation, jacobian = pose
        crank_acceleration = (stop['acceleration']
                              + self._velocity_gain * (stop['velocities'] - velocities)
                              + self._position_gain * (stop['angles'] - angles))
        try:
            twist = solve(jacobian, velocities)
            acceleration = solve(jacobian, crank_acceleration)
        except KinematicsError:
            self.counters['kinematics_failures'] += 1
            return None
        torques = self.dynamics.actuator_torques(position, rotation, twist,
                                                 acceleration).actuator_torques
        if (self._holding_time is None
                or now - self._holding_time >= self.limits.holding_update_period):
            self._refresh_holding(now, angles, pose)
        return torques

    def _finish_stop(self):
        lower = self._stop['lower']
        if self._fault is not None:
            self._state = DriveState.FAULT
            place = 'parked' if lower else 'braked in place'
            self._reason += f'; {place}, reset required'
        else:
            self._state = DriveState.PARKED if lower else DriveState.BRAKED
            self._reason += '; parked' if lower else '; braked'
        self._stop = None

    def _brake_now(self, now, fault, reason):
        """Brake where the platform is, holding the gravity torque of the last good state."""
        self._latch(now, fault)
        self.counters['brake_stops'] += 1
        if fault != 'forward_kinematics' and self._angles is not None:
            self._refresh_holding(now, self._angles)
        if self._holding_time is None:
            self._holding = self._torques.copy()  # nothing better known: keep the output
        self._state = DriveState.FAULT
        self._stop = None
        if not self._brake or now - self._brake_since >= self.limits.brake_engage_time:
            self._brake_since = now
        self._reason = f'{reason}; braked where it is'
        self._target = self._braked_target(now)

    # -- helpers -----------------------------------------------------------------------------

    def _latch(self, now, fault):
        if self._fault is None:
            self._fault = fault
            self._fault_time = now

    # A time from the caller's future means its clock stepped back: every later reading is
    # refused as older than the last, so the last one must not count as fresh (it would hold
    # the supervision on a frozen reading while the platform moves).

    def _joint_state_fresh(self, now):
        return (self._joint_time is not None
                and -TIME_EPSILON <= now - self._joint_time
                <= self.limits.joint_state_timeout + TIME_EPSILON)

    def _command_fresh(self, now):
        return (self._command_time is not None
                and -TIME_EPSILON <= now - self._command_time
                <= self.limits.command_timeout + TIME_EPSILON)

    def _stale_message(self, now):
        if self._joint_time is None:
            return 'no valid joint state received'
        if now < self._joint_time - TIME_EPSILON:
            return (f'the clock stepped back {1e3 * (self._joint_time - now):.1f} ms behind the '
                    'last joint state')
        return (f'no valid joint state for {1e3 * (now - self._joint_time):.1f} ms (timeout '
                f'{1e3 * self.limits.joint_state_timeout:g} ms)')

    def _limit_message(self, angles, kind):
        lower, upper = ((self._lower, self._upper) if kind == 'hard'
                        else (self._soft_lower, self._soft_upper))
        index = int(np.argmax(np.maximum(lower - angles, angles - upper)))
        return (f'crank {index} at {math.degrees(angles[index]):.2f} deg beyond its {kind} '
                f'limit [{math.degrees(lower):g}, {math.degrees(upper):g}] deg')

    @staticmethod
    def _outside(angles, lower, upper):
        return (angles < lower) | (angles > upper)

    def _forward_kinematics(self, angles):
        """(position, rotation, S) of measured angles, warm-started; None if it fails."""
        try:
            position, rotation, jacobian, _ = self.kinematics.forward_kinematics(
                angles, *self._guess)
        except KinematicsError:
            try:  # the warm start may be far off after a jump: retry from home once
                position, rotation, jacobian, _ = self.kinematics.forward_kinematics(
                    angles, self.platform.home_position, np.eye(3))
            except KinematicsError:
                self.counters['kinematics_failures'] += 1
                return None
        self._guess = (position, rotation)
        return position, rotation, jacobian

    def maintain(self, now):
        """While enabled: refresh the holding torque when due (forward kinematics on the reading).

        Part of `update` unless ``deferred_maintenance`` is set; a node sets it and calls
        this after it has sent the period's output, so that the refresh (about 0.3 ms every
        ``holding_update_period``) never delays a torque. A reading no pose explains brakes
        (the next `update` sends it).

        Returns
        -------
        bool
            True if it braked.
        """
        if self._state is not DriveState.ENABLED or self._angles is None:
            return False
        if (self._holding_time is None
                or now - self._holding_time >= self.limits.holding_update_period):
            if self._refresh_holding(now, self._angles) is None:
                self._brake_now(now, 'forward_kinematics',
                                'forward kinematics fails on the measured angles '
                                '(inconsistent joint reading)')
                return True
        return False

    def _refresh_holding(self, now, angles, pose=None):
        """Gravity torque at ``angles`` into the holding torque; None if FK fails."""
        pose = pose or self._forward_kinematics(angles)
        if pose is None:
            return None
        position, rotation, _ = pose
        zero = np.zeros(6)
        self._holding = self.dynamics.actuator_torques(position, rotation, zero,
                                                       zero).actuator_torques
        self._holding_time = now
        return self._holding
