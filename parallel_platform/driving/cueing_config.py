"""Cueing presets of ``config/cueing.yaml``: washout channels, MPC settings, their loaders."""

from dataclasses import dataclass
import math
from pathlib import Path

import numpy as np
import yaml

from parallel_platform.config import (ConfigError, default_config_dir, FieldReader,
                                      load_config_file)


@dataclass(frozen=True)
class TranslationChannel:
    """High-pass channel of translational specific force (surge, sway, heave).

    Attributes
    ----------
    scale : numpy.ndarray, shape (3,)
        Gain on the vehicle's acceleration per axis [-].
    input_limit : numpy.ndarray, shape (3,)
        Scaled acceleration is clipped to +- this before filtering [m/s^2].
    order : int
        2 or 3. Third order returns to centre under a sustained acceleration;
        second order leaves ``scale * a / washout_frequency^2`` until the
        acceleration ends.
    washout_frequency : numpy.ndarray, shape (3,)
        Natural frequency of the second-order high-pass [rad/s].
    damping_ratio : numpy.ndarray, shape (3,)
        Its damping ratio [-].
    return_frequency : numpy.ndarray, shape (3,)
        Corner of the extra first-order high-pass of the third order [rad/s].
    """

    scale: np.ndarray
    input_limit: np.ndarray
    order: int
    washout_frequency: np.ndarray
    damping_ratio: np.ndarray
    return_frequency: np.ndarray


@dataclass(frozen=True)
class RotationChannel:
    """High-pass channel of angular velocity (roll, pitch, yaw).

    Attributes
    ----------
    scale : numpy.ndarray, shape (3,)
        Gain on the vehicle's angular velocity [-].
    input_limit : numpy.ndarray, shape (3,)
        Scaled rate is clipped to +- this before filtering [rad/s].
    washout_frequency, damping_ratio : numpy.ndarray, shape (3,)
        Second-order high-pass on the rate [rad/s, -]: the angle returns to
        centre under a sustained rate.
    smoothing_frequency : float
        First-order low-pass on the rate [rad/s]; it makes the angular
        acceleration a proper filter of the rate and smooths a telemetry
        stream that arrives as steps at 50-100 Hz.
    """

    scale: np.ndarray
    input_limit: np.ndarray
    washout_frequency: np.ndarray
    damping_ratio: np.ndarray
    smoothing_frequency: float


@dataclass(frozen=True)
class TiltChannel:
    """Tilt coordination: sustained surge and sway specific force shown as pitch and roll.

    Attributes
    ----------
    enabled : bool
    scale : numpy.ndarray, shape (2,)
        Gain on the vehicle's surge and sway specific force [-].
    frequency : float
        Natural frequency of the critically damped low-pass on the tilt
        angle [rad/s].
    max_tilt : float
        Largest tilt angle [rad]; ``g sin(max_tilt)`` is the largest
        sustained specific force shown.
    rate_limit : float
        Largest tilt rate [rad/s], kept below the rotation perception
        threshold (about 3 deg/s).
    """

    enabled: bool
    scale: np.ndarray
    frequency: float
    max_tilt: float
    rate_limit: float


@dataclass(frozen=True)
class WorkspaceCheck:
    """Margins the guaranteed excursion box must keep inside the platform's workspace.

    Attributes
    ----------
    crank_angle_margin : float
        Distance of every crank angle from its limits at every box corner [rad].
    max_condition : float
        Largest condition number of the actuator Jacobian S at the corners [-].
    """

    crank_angle_margin: float
    max_condition: float


@dataclass(frozen=True)
class CueingConfig:
    """One washout preset (see ``config/cueing.yaml``).

    Attributes
    ----------
    name : str
        Preset name, e.g. ``road_car``.
    translation : TranslationChannel
    rotation : RotationChannel
    tilt : TiltChannel
    workspace : WorkspaceCheck
    """

    name: str
    translation: TranslationChannel
    rotation: RotationChannel
    tilt: TiltChannel
    workspace: WorkspaceCheck


_TRANSLATION_KEYS = ('scale', 'input_limit', 'order', 'washout_frequency', 'damping_ratio',
                     'return_frequency')
_ROTATION_KEYS = ('scale', 'input_limit_deg', 'washout_frequency', 'damping_ratio',
                  'smoothing_frequency')
_TILT_KEYS = ('enabled', 'scale', 'frequency', 'max_tilt_deg', 'rate_limit_deg')
_WORKSPACE_KEYS = ('crank_angle_margin_deg', 'max_condition')


def _bounded_vector(reader, key, length, low, high, default=None):
    """A number or ``length`` numbers, each in ``[low, high]``; the error names the range."""
    if default is None:
        values = reader.number_or_vector(key, length)
    else:
        values = reader.number_or_vector(key, length, default)
    if np.any(values < low) or np.any(values > high):
        raise ConfigError(f'{reader.name(key)}: every entry must be in [{low}, {high}], '
                          f'got {values.tolist()}')
    return values


def _bounded_number(reader, key, low, high, default=None):
    value = reader.number(key) if default is None else reader.number(key, default)
    if not low <= value <= high:
        raise ConfigError(f'{reader.name(key)}: must be in [{low}, {high}], got {value!r}')
    return value


def cueing_config_from_dict(document, preset=None, source='cueing'):
    """Build a :class:`CueingConfig` from a parsed ``cueing.yaml`` document.

    Parameters
    ----------
    document : dict
        Parsed YAML with a top-level ``cueing`` mapping holding ``presets``
        (name to settings) and optionally ``default_preset``.
    preset : str, optional
        Preset to build; ``default_preset`` when omitted.
    source : str
        Name for error messages about the document as a whole.

    Returns
    -------
    CueingConfig

    Raises
    ------
    parallel_platform.config.ConfigError
        Naming the field and its allowed range, e.g.
        ``cueing.presets.race_car.tilt.rate_limit_deg: must be in [0.1, 10.0]``.
    """
    if not isinstance(document, dict) or 'cueing' not in document:
        raise ConfigError(f'{source}: expected a top-level mapping "cueing"')
    root = FieldReader(document['cueing'], 'cueing')
    root.reject_unknown(('default_preset', 'presets', 'mpc_presets'))
    presets = root.section('presets')
    if preset is None:
        preset = root.choice('default_preset', tuple(presets.mapping))
    elif preset not in presets.mapping:
        raise ConfigError(f'cueing.presets: no preset {preset!r} (have '
                          f'{", ".join(sorted(presets.mapping))})')
    reader = presets.section(preset)
    reader.reject_unknown(('translation', 'rotation', 'tilt', 'workspace'))

    node = reader.section('translation')
    node.reject_unknown(_TRANSLATION_KEYS)
    order = node.integer('order', 3)
    if order not in (2, 3):
        raise ConfigError(f'{node.name("order")}: must be 2 or 3, got {order}')
    translation = TranslationChannel(
        scale=_bounded_vector(node, 'scale', 3, 0.0, 2.0),
        input_limit=_bounded_vector(node, 'input_limit', 3, 0.0, 30.0),
        order=order,
        washout_frequency=_bounded_vector(node, 'washout_frequency', 3, 0.1, 50.0),
        damping_ratio=_bounded_vector(node, 'damping_ratio', 3, 0.3, 3.0, 1.0),
        return_frequency=_bounded_vector(node, 'return_frequency', 3, 0.01, 20.0, 0.5))

    node = reader.section('rotation')
    node.reject_unknown(_ROTATION_KEYS)
    rotation = RotationChannel(
        scale=_bounded_vector(node, 'scale', 3, 0.0, 2.0),
        input_limit=np.deg2rad(_bounded_vector(node, 'input_limit_deg', 3, 0.0, 360.0)),
        washout_frequency=_bounded_vector(node, 'washout_frequency', 3, 0.1, 50.0),
        damping_ratio=_bounded_vector(node, 'damping_ratio', 3, 0.3, 3.0, 1.0),
        smoothing_frequency=_bounded_number(node, 'smoothing_frequency', 5.0, 2000.0, 50.0))

    node = reader.section('tilt')
    node.reject_unknown(_TILT_KEYS)
    tilt = TiltChannel(
        enabled=node.flag('enabled', True),
        scale=_bounded_vector(node, 'scale', 2, 0.0, 2.0),
        frequency=_bounded_number(node, 'frequency', 0.1, 20.0),
        max_tilt=math.radians(_bounded_number(node, 'max_tilt_deg', 0.0, 30.0)),
        rate_limit=math.radians(_bounded_number(node, 'rate_limit_deg', 0.1, 10.0, 3.0)))

    node = FieldReader(reader.mapping.get('workspace', {}), reader.name('workspace'))
    node.reject_unknown(_WORKSPACE_KEYS)
    workspace = WorkspaceCheck(
        crank_angle_margin=math.radians(
            _bounded_number(node, 'crank_angle_margin_deg', 0.0, 45.0, 3.0)),
        max_condition=_bounded_number(node, 'max_condition', 1.0, 1000.0, 20.0))
    return CueingConfig(name=preset, translation=translation, rotation=rotation, tilt=tilt,
                        workspace=workspace)


def load_cueing_config(path=None, preset=None):
    """Load one preset of a cueing YAML file (``config/cueing.yaml`` by default).

    Raises
    ------
    parallel_platform.config.ConfigError
        If the file cannot be read or a field is invalid (named, with its range).
    """
    path = default_config_dir() / 'cueing.yaml' if path is None else path
    return load_config_file(path, 'cueing', cueing_config_from_dict, preset)


def preset_names(path=None):
    """Names of the presets in a cueing YAML file."""
    path = Path(default_config_dir() / 'cueing.yaml' if path is None else path)
    try:
        document = yaml.safe_load(path.read_text())
        return tuple(document['cueing']['presets'])
    except (OSError, yaml.YAMLError, KeyError, TypeError) as error:
        raise ConfigError(f'{path}: cannot read the cueing presets: {error}') from error


# -- model-predictive cueing ------------------------------------------------------------------


@dataclass(frozen=True)
class MpcWeights:
    """Cost weights of the MPC, per squared value and cueing sample.

    Attributes
    ----------
    specific_force : float
        On perceived specific-force error [1/(m/s^2)^2].
    rotation : float
        On perceived rotation error [1/(rad/s)^2].
    position, velocity, acceleration : numpy.ndarray, shape (6,)
        Pull to neutral of the coordinates surge, sway, heave, roll tilt,
        pitch tilt, yaw [1/unit^2].
    trust_time : numpy.ndarray, shape (4,)
        Live (reference held), per channel (surge-pitch, sway-roll, heave,
        yaw): the perceived-error weights fall as ``exp(-t / trust_time)``
        over the horizon [s]; a preview keeps them.
    """

    specific_force: float
    rotation: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    trust_time: np.ndarray


@dataclass(frozen=True)
class MpcFallback:
    """What the MPC does when a solve is late or fails.

    Attributes
    ----------
    deadline : float
        A solve taking longer is discarded as late [s].
    misses_before_fade : int
        Misses in a row (each playing the shifted plan) before the fade to the washout.
    fade_time : float
        Duration of the fade to the washout tracker, and back [s].
    recover_after : int
        Successful solves in a row before fading back.
    tracking_frequency : float
        Natural frequency of the critically damped tracker of the washout [rad/s].
    """

    deadline: float
    misses_before_fade: int
    fade_time: float
    recover_after: int
    tracking_frequency: float


@dataclass(frozen=True)
class MpcConfig:
    """One model-predictive cueing preset (``cueing.mpc_presets``).

    Attributes
    ----------
    name : str
    fallback_preset : str
        The washout preset run beside it (roll and pitch rotation parts, fallback).
    rate_hz : float
        Cueing (solve) rate [Hz].
    horizon_s : float
        Prediction horizon [s].
    translation_box, rotation_box : numpy.ndarray, shape (3,)
        Pose box about home [m], [rad] (roll, pitch, yaw), checked by inverse
        kinematics at its corners.
    max_velocity, max_acceleration : numpy.ndarray, shape (3,)
        Translation limits [m/s], [m/s^2]; the acceleration also brakes.
    tilt_rate_limit : float
        Largest tilt rate [rad/s].
    tilt_max_acceleration : float
        [rad/s^2].
    yaw_max_velocity, yaw_max_acceleration : float
        [rad/s], [rad/s^2].
    weights : MpcWeights
    fallback : MpcFallback
    workspace : WorkspaceCheck
    """

    name: str
    fallback_preset: str
    rate_hz: float
    horizon_s: float
    translation_box: np.ndarray
    rotation_box: np.ndarray
    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    tilt_rate_limit: float
    tilt_max_acceleration: float
    yaw_max_velocity: float
    yaw_max_acceleration: float
    weights: MpcWeights
    fallback: MpcFallback
    workspace: WorkspaceCheck

    @property
    def deadline(self):
        """Solve deadline [s]."""
        return self.fallback.deadline


_MPC_KEYS = ('fallback_preset', 'rate_hz', 'horizon_s', 'box', 'translation', 'tilt', 'yaw',
             'weights', 'fallback', 'workspace')


def mpc_config_from_dict(document, preset, source='cueing'):
    """Build a :class:`MpcConfig` from a parsed ``cueing.yaml`` document.

    Raises
    ------
    parallel_platform.config.ConfigError
        Naming the field and its allowed range.
    """
    if not isinstance(document, dict) or 'cueing' not in document:
        raise ConfigError(f'{source}: expected a top-level mapping "cueing"')
    root = FieldReader(document['cueing'], 'cueing')
    presets = root.section('mpc_presets')
    if preset not in presets.mapping:
        raise ConfigError(f'cueing.mpc_presets: no preset {preset!r} (have '
                          f'{", ".join(sorted(presets.mapping))})')
    reader = presets.section(preset)
    reader.reject_unknown(_MPC_KEYS)
    washouts = tuple(root.section('presets').mapping)
    fallback_preset = reader.choice('fallback_preset', washouts)
    node = reader.section('box')
    node.reject_unknown(('translation', 'rotation_deg'))
    translation_box = _bounded_vector(node, 'translation', 3, 0.001, 0.15)
    rotation_box = np.deg2rad(_bounded_vector(node, 'rotation_deg', 3, 0.1, 15.0))
    node = reader.section('translation')
    node.reject_unknown(('max_velocity', 'max_acceleration'))
    max_velocity = _bounded_vector(node, 'max_velocity', 3, 0.01, 2.0)
    max_acceleration = _bounded_vector(node, 'max_acceleration', 3, 0.1, 20.0)
    node = reader.section('tilt')
    node.reject_unknown(('rate_limit_deg', 'max_acceleration_deg'))
    tilt_rate = math.radians(_bounded_number(node, 'rate_limit_deg', 0.1, 10.0, 3.0))
    tilt_acceleration = math.radians(_bounded_number(node, 'max_acceleration_deg', 1.0, 500.0))
    node = reader.section('yaw')
    node.reject_unknown(('max_velocity_deg', 'max_acceleration_deg'))
    yaw_velocity = math.radians(_bounded_number(node, 'max_velocity_deg', 0.1, 200.0))
    yaw_acceleration = math.radians(_bounded_number(node, 'max_acceleration_deg', 1.0, 2000.0))
    node = reader.section('weights')
    node.reject_unknown(('specific_force', 'rotation', 'position', 'velocity', 'acceleration',
                         'trust_time_s'))
    weights = MpcWeights(
        specific_force=_bounded_number(node, 'specific_force', 0.0, 1e6),
        rotation=_bounded_number(node, 'rotation', 0.0, 1e6),
        position=_bounded_vector(node, 'position', 6, 0.0, 1e6),
        velocity=_bounded_vector(node, 'velocity', 6, 0.0, 1e6),
        acceleration=_bounded_vector(node, 'acceleration', 6, 0.0, 1e6),
        trust_time=_bounded_vector(node, 'trust_time_s', 4, 0.01, 1e6))
    node = reader.section('fallback')
    node.reject_unknown(('deadline_ms', 'misses_before_fade', 'fade_time_s', 'recover_after',
                         'tracking_frequency'))
    fallback = MpcFallback(
        deadline=1e-3 * _bounded_number(node, 'deadline_ms', 0.1, 1000.0),
        misses_before_fade=int(_bounded_number(node, 'misses_before_fade', 1, 1000)),
        fade_time=_bounded_number(node, 'fade_time_s', 0.01, 60.0),
        recover_after=int(_bounded_number(node, 'recover_after', 1, 1000)),
        tracking_frequency=_bounded_number(node, 'tracking_frequency', 0.1, 50.0))
    node = FieldReader(reader.mapping.get('workspace', {}), reader.name('workspace'))
    node.reject_unknown(_WORKSPACE_KEYS)
    workspace = WorkspaceCheck(
        crank_angle_margin=math.radians(
            _bounded_number(node, 'crank_angle_margin_deg', 0.0, 45.0, 3.0)),
        max_condition=_bounded_number(node, 'max_condition', 1.0, 1000.0, 20.0))
    rate = _bounded_number(reader, 'rate_hz', 10.0, 1000.0)
    horizon = _bounded_number(reader, 'horizon_s', 0.1, 5.0)
    return MpcConfig(name=preset, fallback_preset=fallback_preset, rate_hz=rate,
                     horizon_s=horizon, translation_box=translation_box,
                     rotation_box=rotation_box, max_velocity=max_velocity,
                     max_acceleration=max_acceleration, tilt_rate_limit=tilt_rate,
                     tilt_max_acceleration=tilt_acceleration, yaw_max_velocity=yaw_velocity,
                     yaw_max_acceleration=yaw_acceleration, weights=weights,
                     fallback=fallback, workspace=workspace)


def _mpc_document(path):
    return default_config_dir() / 'cueing.yaml' if path is None else path


def mpc_preset_names(path=None):
    """Names of the MPC presets in a cueing YAML file (none: an empty tuple)."""
    path = Path(_mpc_document(path))
    try:
        document = yaml.safe_load(path.read_text())
        return tuple(document['cueing'].get('mpc_presets') or ())
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as error:
        raise ConfigError(f'{path}: cannot read the cueing presets: {error}') from error


def load_mpc_config(path=None, preset=None):
    """Load one MPC preset and the washout preset it falls back to.

    Returns
    -------
    (MpcConfig, CueingConfig)

    Raises
    ------
    parallel_platform.config.ConfigError
        If the file cannot be read or a field is invalid (named, with its range).
    """
    path = _mpc_document(path)
    config = load_config_file(path, 'cueing', mpc_config_from_dict, preset)
    return config, load_cueing_config(path, config.fallback_preset)
