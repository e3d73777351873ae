"""Controller-side guards: workspace clipping, singularity refusal, FK hold, stamps, hygiene."""

from dataclasses import dataclass, replace
import itertools
import math

import numpy as np
import pinocchio as pin

from parallel_platform.config import (ConfigError, default_config_dir, FieldReader,
                                      load_config_file)
from parallel_platform.kinematics import KinematicsError, PlatformKinematics

NUMBER_OF_ACTUATORS = 6


# -- configuration ---------------------------------------------------------------------------


@dataclass(frozen=True)
class GuardConfig:
    """Guard settings (``config/guards.yaml``), SI units.

    Attributes
    ----------
    joint_limit_margin : float
        Reachable references keep every crank this far inside the platform's
        angle limits [rad].
    clip_tolerance : float
        Resolution of the clip along the line to home, as a fraction of it [-].
    max_condition_number : float
        Largest accepted condition number of S [-].
    forward_kinematics_hold_cycles : int
        Cycles the last good state is held while forward kinematics fails,
        before a stop is asked for.
    joint_state_max_age, imu_max_age, reference_max_age : float
        Oldest accepted stamp of each stream [s].
    future_tolerance : float
        Largest accepted lead of a stamp over the receiver's clock [s].
    joint_names : tuple of str
        Expected joint names, in joint order.
    """

    joint_limit_margin: float = math.radians(6.0)
    clip_tolerance: float = 1e-3
    max_condition_number: float = 20.0
    forward_kinematics_hold_cycles: int = 5
    joint_state_max_age: float = 0.005
    imu_max_age: float = 0.005
    reference_max_age: float = 0.05
    future_tolerance: float = 0.001
    joint_names: tuple = tuple(f'actuator_{index}' for index in range(NUMBER_OF_ACTUATORS))


def guard_config_from_dict(document, source='guards'):
    """Build a :class:`GuardConfig` from a parsed YAML document with a top-level ``guards``.

    Raises
    ------
    parallel_platform.config.ConfigError
        Naming the field and its allowed range, e.g. ``guards.max_condition_number:
        must be >= 1.0, got 0.5``.
    """
    if not isinstance(document, dict) or not isinstance(document.get('guards'), dict):
        raise ConfigError(f'{source}: expected a top-level mapping "guards"')
    root = FieldReader(document['guards'], 'guards')
    root.reject_unknown({'workspace', 'max_condition_number', 'forward_kinematics_hold_cycles',
                         'stamps', 'joint_names'})
    workspace = root.section('workspace')
    workspace.reject_unknown({'joint_limit_margin_deg', 'clip_tolerance'})
    margin = workspace.number('joint_limit_margin_deg', minimum=0.0, maximum=45.0)
    tolerance = workspace.number('clip_tolerance', strictly_positive=True, maximum=0.1)
    stamps = root.section('stamps')
    stamps.reject_unknown({'joint_state_max_age', 'imu_max_age', 'reference_max_age',
                           'future_tolerance'})
    names = root.mapping.get('joint_names')
    if (not isinstance(names, list) or len(names) != NUMBER_OF_ACTUATORS
            or not all(isinstance(name, str) and name for name in names)):
        raise ConfigError(f'guards.joint_names: expected a list of {NUMBER_OF_ACTUATORS} '
                          f'non-empty names, got {names!r:.80}')
    if len(set(names)) != len(names):
        raise ConfigError(f'guards.joint_names: names must be distinct, got {names!r}')
    return GuardConfig(
        joint_limit_margin=math.radians(margin),
        clip_tolerance=tolerance,
        max_condition_number=root.number('max_condition_number', minimum=1.0),
        forward_kinematics_hold_cycles=root.integer('forward_kinematics_hold_cycles',
                                                    minimum=0),
        joint_state_max_age=stamps.number('joint_state_max_age', strictly_positive=True),
        imu_max_age=stamps.number('imu_max_age', strictly_positive=True),
        reference_max_age=stamps.number('reference_max_age', strictly_positive=True),
        future_tolerance=stamps.number('future_tolerance', minimum=0.0),
        joint_names=tuple(names))


def load_guard_config(path):
    """Load a :class:`GuardConfig` from a YAML file such as ``config/guards.yaml``."""
    return load_config_file(path, 'guards', guard_config_from_dict)


def load_default_guard_config():
    """Load ``guards.yaml`` from :func:`parallel_platform.config.default_config_dir`."""
    return load_guard_config(default_config_dir() / 'guards.yaml')


# -- message hygiene and stamps --------------------------------------------------------------


def _finite_float(value):
    if isinstance(value, (bool, np.bool_)):
        return None
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def is_stale(stamp, now, max_age):
    """True if ``stamp`` is more than ``max_age`` before ``now`` [s], or not a finite time.

    Examples
    --------
    >>> is_stale(0.990, 1.0, 0.005), is_stale(0.998, 1.0, 0.005), is_stale(float('nan'), 1.0, 1)
    (True, False, True)
    """
    stamp, now = _finite_float(stamp), _finite_float(now)
    if stamp is None or now is None:
        return True
    return now - stamp > max_age


def is_from_future(stamp, now, tolerance):
    """True if ``stamp`` is more than ``tolerance`` after ``now`` [s], or not a finite time."""
    stamp, now = _finite_float(stamp), _finite_float(now)
    if stamp is None or now is None:
        return True
    return stamp - now > tolerance


def check_vector(values, length, name):
    """Check a message array: ``length`` finite real numbers.

    Returns
    -------
    ok : bool
    reason : str
        Empty when ok, else what is wrong, starting with ``name``.

    Examples
    --------
    >>> check_vector([0.0, float('nan')], 2, 'effort')
    (False, 'effort[1] is not finite (nan)')
    """
    try:
        array = np.asarray(values)
    except (TypeError, ValueError) as error:
        return False, f'{name} is not an array of numbers ({error})'
    if array.ndim != 1:
        return False, f'{name} must be a flat array of {length} numbers, got shape {array.shape}'
    if array.shape[0] != length:
        return False, f'{name} has {array.shape[0]} values, expected {length}'
    if array.dtype.kind not in 'fiu':
        return False, f'{name} holds {array.dtype} values, expected real numbers'
    finite = np.isfinite(array.astype(float))
    if not finite.all():
        index = int(np.argmin(finite))
        return False, f'{name}[{index}] is not finite ({array[index]})'
    return True, ''


def check_joint_names(names, expected):
    """Check that a joint-state message names exactly the expected joints, in joint order.

    Returns
    -------
    ok : bool
    reason : str
        Empty when ok, else the first unknown, missing, repeated or misplaced name.
    """
    try:
        names = list(names)
    except TypeError:
        return False, 'joint names are not a list'
    expected = list(expected)
    for name in names:
        if not isinstance(name, str):
            return False, f'joint name {name!r} is not a string'
    unknown = [name for name in names if name not in expected]
    if unknown:
        return False, f'unknown joint name {unknown[0]!r}'
    repeated = [name for index, name in enumerate(names) if name in names[:index]]
    if repeated:
        return False, f'joint name {repeated[0]!r} repeated'
    missing = [name for name in expected if name not in names]
    if missing:
        return False, f'joint name {missing[0]!r} missing'
    for index, (name, wanted) in enumerate(zip(names, expected)):
        if name != wanted:
            return False, f'joint {index} is {name!r}, expected {wanted!r} (wrong order)'
    return True, ''


# -- workspace and singularity ---------------------------------------------------------------


@dataclass(frozen=True)
class ClipResult:
    """A reference pose after :meth:`WorkspaceGuard.clip`.

    Attributes
    ----------
    position : numpy.ndarray, shape (3,) or None
        Endplate origin, base frame [m]; None when the input was not a pose.
    rotation : numpy.ndarray, shape (3, 3) or None
    clipped : bool
        True if the pose was moved (or refused).
    fraction : float
        How far along the line from home to the requested pose the result
        lies (1: unchanged, 0: home) [-].
    reason : str
        Why it was clipped (empty when not).
    """

    position: object
    rotation: object
    clipped: bool
    fraction: float
    reason: str


class WorkspaceGuard:
    """Which poses the platform may be sent to, and the nearest such pose to one outside.

    A pose is accepted when it lies in the design workspace of the platform
    (translation within ``workspace_translation`` of home on each axis, roll,
    pitch and yaw within ``workspace_rotation``), every leg reaches it, every
    crank stays ``joint_limit_margin`` inside the actuator angle limits, and
    cond(S) is at most ``max_condition_number``.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    config : GuardConfig, optional
    """

    def __init__(self, platform, config=None):
        self.platform = platform
        self.config = config or GuardConfig()
        self.kinematics = PlatformKinematics(platform)
        lower, upper = platform.actuator.angle_limits
        margin = self.config.joint_limit_margin
        self.angle_limits = (lower + margin, upper - margin)
        self._fast_box_accepted = None      # decided on the first `well_inside`

    def condition_number(self, position, rotation, angles=None):
        """cond(S) at a pose (rad per m and rad per rad mixed, as S is) [-]."""
        return float(np.linalg.cond(self.kinematics.actuator_jacobian(position, rotation,
                                                                      angles)))

    def check_singularity(self, position, rotation, jacobian=None):
        """Refuse a configuration near singularity.

        Parameters
        ----------
        position, rotation
            Endplate pose (base frame).
        jacobian : numpy.ndarray, shape (6, 6), optional
            S at the pose (e.g. from forward kinematics); computed when omitted.

        Returns
        -------
        ok : bool
        condition : float
        reason : str
        """
        try:
            if jacobian is None:
                jacobian = self.kinematics.actuator_jacobian(position, rotation)
            condition = float(np.linalg.cond(jacobian))
        except (KinematicsError, np.linalg.LinAlgError, ValueError) as error:
            return False, math.inf, f'no actuator Jacobian at the pose ({error})'
        bound = self.config.max_condition_number
        if not condition <= bound:
            return False, condition, (f'near singularity: cond(S) {condition:.1f} above '
                                      f'{bound:g}')
        return True, condition, ''

    def check(self, position, rotation):
        """Whether a pose is accepted; ``(ok, reason)``."""
        platform = self.platform
        offset = position - platform.home_position
        if np.max(np.abs(offset)) > platform.workspace_translation + 1e-12:
            return False, (f'position {np.round(offset, 3).tolist()} m from home outside '
                           f'+-{platform.workspace_translation:g} m')
        angles_rpy = pin.rpy.matrixToRpy(rotation)
        if np.max(np.abs(angles_rpy)) > platform.workspace_rotation + 1e-12:
            return False, (f'roll/pitch/yaw {np.round(np.degrees(angles_rpy), 1).tolist()} '
                           f'deg outside +-{math.degrees(platform.workspace_rotation):g} deg')
        try:
            angles = self.kinematics.crank_angles(position, rotation)
        except KinematicsError as error:
            return False, str(error)
        lower, upper = self.angle_limits
        if np.any(angles < lower) or np.any(angles > upper):
            return False, (f'crank angles {np.round(np.degrees(angles), 1).tolist()} deg '
                           f'beyond +-{math.degrees(upper):g} deg')
        ok, _, reason = self.check_singularity(
            position, rotation, self.kinematics.actuator_jacobian(position, rotation, angles))
        return ok, reason

    def clip(self, position, rotation):
        """The requested pose if accepted, else the accepted pose nearest it towards home.

        The line from home to the pose is ``(home + s (p - home), exp(s log R))``
        for ``s`` in [0, 1]; the result is the largest accepted ``s`` found by
        bisection to ``clip_tolerance`` (about ten inverse kinematics, a few
        hundred microseconds, only when the pose is outside).

        Parameters
        ----------
        position : array_like, shape (3,)
        rotation : array_like, shape (3, 3)
            A rotation matrix (endplate to base).

        Returns
        -------
        ClipResult
            ``clipped`` and ``reason`` say what happened; a non-finite input or
            a matrix that is not a rotation gives ``position = rotation = None``.
        """
        ok, reason = check_vector(np.ravel(position), 3, 'position')
        if ok:
            ok, reason = check_vector(np.ravel(rotation), 9, 'rotation')
        if not ok:
            return ClipResult(None, None, True, 0.0, f'refused: {reason}')
        position = np.asarray(position, dtype=float).reshape(3)
        rotation = np.asarray(rotation, dtype=float).reshape(3, 3)
        if (np.max(np.abs(rotation @ rotation.T - np.eye(3))) > 1e-6
                or np.linalg.det(rotation) < 0.0):
            return ClipResult(None, None, True, 0.0, 'refused: orientation is not a rotation')
        ok, reason = self.check(position, rotation)
        if ok:
            return ClipResult(position, rotation, False, 1.0, '')
        home = self.platform.home_position
        offset, rotation_vector = position - home, pin.log3(rotation)

        def along(fraction):
            return home + fraction * offset, pin.exp3(fraction * rotation_vector)

        inside, outside = 0.0, 1.0
        while outside - inside > self.config.clip_tolerance:
            middle = 0.5 * (inside + outside)
            if self.check(*along(middle))[0]:
                inside = middle
            else:
                outside = middle
        clipped_position, clipped_rotation = along(inside)
        return ClipResult(clipped_position, clipped_rotation, True, inside,
                          f'clipped to {100.0 * inside:.1f} % of the way from home: {reason}')

    #: Fraction of the design workspace box inside which `well_inside` spares the full check.
    FAST_BOX_FRACTION = 0.8

    def well_inside(self, reference):
        """True if a reference is inside the fast box, where this guard is known to accept it.

        A cheap test that spares the full check (inverse kinematics, cond(S)) on most
        cycles: finite, within ``FAST_BOX_FRACTION`` of the design workspace box on every
        axis. Whether this guard accepts that whole box is checked once, on first use, at
        the box's 3^6 corners, edge and face centres with this guard's own settings: a
        joint-limit margin or a condition bound stricter than the box meets (cranks up to
        55 deg there, cond(S) up to 6.3) turns the shortcut off, so a reference always
        goes through :meth:`clip_reference`.

        Parameters
        ----------
        reference : parallel_platform.control.DesiredState
        """
        if self._fast_box_accepted is None:
            self._fast_box_accepted = self._accepts_fast_box()
        if not self._fast_box_accepted:
            return False
        offset = np.asarray(reference.position, dtype=float) - self.platform.home_position
        rotation = np.asarray(reference.rotation, dtype=float)
        if not (np.all(np.isfinite(offset)) and np.all(np.isfinite(rotation))
                and np.all(np.isfinite(reference.twist))
                and np.all(np.isfinite(reference.acceleration))):
            return False
        if np.max(np.abs(offset)) > self.FAST_BOX_FRACTION * self.platform.workspace_translation:
            return False
        if np.max(np.abs(rotation @ rotation.T - np.eye(3))) > 1e-6:
            return False
        return bool(np.max(np.abs(pin.rpy.matrixToRpy(rotation)))
                    <= self.FAST_BOX_FRACTION * self.platform.workspace_rotation)

    def _accepts_fast_box(self):
        platform, fraction = self.platform, self.FAST_BOX_FRACTION
        for signs in itertools.product((-1.0, 0.0, 1.0), repeat=6):
            offset = fraction * np.array(signs)
            position = platform.home_position + offset[:3] * platform.workspace_translation
            rotation = pin.rpy.rpyToMatrix(*(offset[3:] * platform.workspace_rotation))
            if not self.check(position, rotation)[0]:
                return False
        return True

    def clip_reference(self, reference):
        """:meth:`clip` for a :class:`parallel_platform.control.DesiredState`.

        Returns
        -------
        reference : DesiredState or None
            Unchanged when inside; clipped, with zero twist and acceleration
            (the clipped pose is held, never followed outward); None when the
            reference is not finite or not a rotation (hold the last good one).
        clipped : bool
        reason : str
        """
        for name in ('twist', 'acceleration'):
            ok, reason = check_vector(getattr(reference, name), 6, name)
            if not ok:
                return None, True, f'refused: {reason}'
        result = self.clip(reference.position, reference.rotation)
        if result.position is None:
            return None, True, result.reason
        if not result.clipped:
            return reference, False, ''
        return (replace(reference, position=result.position, rotation=result.rotation,
                        twist=np.zeros(6), acceleration=np.zeros(6)), True, result.reason)


# -- forward kinematics hold -----------------------------------------------------------------


@dataclass(frozen=True)
class HoldDecision:
    """What to do this cycle after a forward-kinematics attempt (:class:`ForwardKinematicsHold`).

    Attributes
    ----------
    value : object
        The state (or command) to use: the fresh one, or the last good one
        while holding; None if none was ever good.
    holding : bool
        True while the last good value stands in for a failed cycle.
    request_stop : bool
        True once failures outlast the hold: ask the drive for a stop.
    failures : int
        Consecutive failed cycles.
    reason : str
    """

    value: object
    holding: bool
    request_stop: bool
    failures: int
    reason: str


class ForwardKinematicsHold:
    """Hold the last good state for a few cycles of failed forward kinematics, then stop.

    Parameters
    ----------
    hold_cycles : int
        Failed cycles bridged by the last good value; the next failure asks
        for a stop (0: ask at the first failure).

    Examples
    --------
    >>> hold = ForwardKinematicsHold(1)
    >>> hold.update(True, 'a').value, hold.update(False).value, hold.update(False).request_stop
    ('a', 'a', True)
    """

    def __init__(self, hold_cycles):
        if isinstance(hold_cycles, bool) or int(hold_cycles) != hold_cycles or hold_cycles < 0:
            raise ValueError(f'hold_cycles must be an integer >= 0, got {hold_cycles!r}')
        self.hold_cycles = int(hold_cycles)
        self.last_good = None
        self.failures = 0
        self.total_failures = 0

    def update(self, succeeded, value=None, error=''):
        """Record one cycle: ``succeeded`` with its ``value``, or a failure (``error``)."""
        if succeeded:
            self.last_good = value
            self.failures = 0
            return HoldDecision(value, False, False, 0, '')
        self.failures += 1
        self.total_failures += 1
        detail = f': {error}' if error else ''
        if self.last_good is None:
            return HoldDecision(None, False, True, self.failures,
                                f'forward kinematics failed with no good state yet{detail}')
        if self.failures > self.hold_cycles:
            return HoldDecision(self.last_good, True, True, self.failures,
                                f'forward kinematics failed {self.failures} cycles in a row '
                                f'(hold {self.hold_cycles}){detail}')
        return HoldDecision(self.last_good, True, False, self.failures,
                            f'holding the last good state, failure {self.failures} of '
                            f'{self.hold_cycles}{detail}')

    def reset(self):
        """Forget the last good value and the failure count."""
        self.last_good = None
        self.failures = 0
