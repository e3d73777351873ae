"""Drive limits and timings (``config/drive.yaml``) and their loader."""

from dataclasses import dataclass
import math

import numpy as np

from parallel_platform.config import (ConfigError, default_config_dir, FieldReader,
                                      load_config_file)
from parallel_platform.model import load_default_platform

#: Actuators (one crank each) of the platform.
NUMBER_OF_ACTUATORS = 6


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
    return load_config_file(path, 'drive', drive_limits_from_dict, platform=platform)


def load_default_drive_limits(platform=None):
    """Load ``drive.yaml`` from :func:`parallel_platform.config.default_config_dir`."""
    return load_drive_limits(default_config_dir() / 'drive.yaml', platform)
