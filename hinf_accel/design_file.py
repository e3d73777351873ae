"""The versioned YAML design file: write the designs of every axis, read and validate them."""

import dataclasses
import datetime
from pathlib import Path

import numpy as np
import yaml

from hinf_accel.compensator import build_compensator, DiscreteFilter
from parallel_platform.config import default_config_dir
from parallel_platform.model import AXIS_NAMES

SCHEMA = 'hinf_accel/design'
SCHEMA_VERSION = 1


def default_design_path():
    """``config/acceleration_feedback.yaml`` (installed share folder, else the source tree)."""
    return Path(default_config_dir()) / 'acceleration_feedback.yaml'


def design_path_for_rate(rate, config_dir=None):
    """The design file for a control rate: ``acceleration_feedback_<rate>hz.yaml`` if there is one.

    Parameters
    ----------
    rate : float
        Control rate [Hz].
    config_dir : str or os.PathLike, optional
        Folder of the design files (the config folder by default).

    Returns
    -------
    pathlib.Path
        The per-rate file (e.g. ``acceleration_feedback_500hz.yaml``) when it
        exists, else ``acceleration_feedback.yaml``; whichever it is, its
        ``dt`` must still match the rate.
    """
    folder = Path(config_dir) if config_dir is not None else Path(default_config_dir())
    per_rate = folder / rate_design_name(rate)
    return per_rate if per_rate.is_file() else folder / 'acceleration_feedback.yaml'


def rate_design_name(rate):
    """File name of the design for ``rate`` [Hz]: ``acceleration_feedback_500hz.yaml``."""
    return f'acceleration_feedback_{float(rate):g}hz.yaml'


class DesignFileError(ValueError):
    """A design file is malformed; the message names the offending field."""


def _matrix(value):
    array = np.atleast_2d(np.asarray(value, dtype=float))
    return [[float(x) for x in row] for row in array]


def _stage_record(design):
    params = design.identification.parameters
    k_hat = design.controller.k_hat
    feedback = design.synthesis.controller
    return {
        'data_sha256': design.data_sha256,
        'samples': design.samples,
        'model': dict(params.as_dict(), fit_percent=float(design.identification.fit_percent),
                      estimation_fit_percent=float(
                          design.identification.estimation_fit_percent)),
        'weights': {'complementary': design.complementary_weight.as_dict(),
                    'sensitivity': design.sensitivity_weight.as_dict()},
        'epsilons': dict(design.synthesis.epsilons),
        'gamma': float(design.synthesis.gamma),
        'sweep_norm': float(design.synthesis.sweep_norm),
        'desired_bandwidth': float(np.sqrt(design.controller.desired.den[0][0][-1])),
        'sensor_filter_pole': float(design.controller.sensor_filter.den[0][0][-1]),
        'feedforward_frequency': float(design.controller.feedforward.filter_frequency),
        'controller': {
            'feedback': {'A': _matrix(feedback.A), 'B': _matrix(feedback.B),
                         'C': _matrix(feedback.C), 'D': _matrix(feedback.D)},
            'continuous': {'A': _matrix(k_hat.A), 'B': _matrix(k_hat.B),
                           'C': _matrix(k_hat.C), 'D': _matrix(k_hat.D)},
            'discrete': {'method': 'tustin',
                         'prewarp_frequency': (None if design.discrete.prewarp_frequency is None
                                               else float(design.discrete.prewarp_frequency)),
                         'A': _matrix(design.discrete.a), 'B': _matrix(design.discrete.b),
                         'C': _matrix(design.discrete.c), 'D': _matrix(design.discrete.d)},
        },
        'verification': {key: float(value) for key, value in design.verification.items()},
    }


def save_design(path, designs, dt=None, created=None):
    """Write designs to a versioned YAML design file.

    Parameters
    ----------
    path : str or os.PathLike
        Output file.
    designs : sequence
        One entry per axis (six, in `AXIS_NAMES` order): a
        `hinf_accel.design.AxisDesign`, a sequence of them (stages,
        innermost first), or None (no compensation for that axis).
    dt : float, optional
        Control period, s; taken from the designs if omitted.
    created : datetime.datetime, optional
        Time stamp (UTC now by default).

    Returns
    -------
    dict
        The document written.
    """
    stages = [[] if entry is None else (list(entry) if isinstance(entry, (list, tuple))
                                        else [entry]) for entry in designs]
    if len(stages) != len(AXIS_NAMES):
        raise ValueError(f'expected {len(AXIS_NAMES)} axes, got {len(stages)}')
    periods = {stage.dt for chain in stages for stage in chain}
    if dt is None:
        if len(periods) != 1:
            raise ValueError('designs disagree on dt (or there is none); pass dt')
        dt = periods.pop()
    elif any(abs(p - dt) > 1e-12 for p in periods):
        raise ValueError('a design was made for another dt')
    created = created or datetime.datetime.now(datetime.timezone.utc)
    document = {
        'schema': SCHEMA,
        'schema_version': SCHEMA_VERSION,
        'created': created.isoformat(),
        'dt': float(dt),
        'axes': [{'name': name, 'stages': [_stage_record(stage) for stage in chain]}
                 for name, chain in zip(AXIS_NAMES, stages)],
    }
    with open(path, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(document, stream, sort_keys=False, default_flow_style=None, width=99)
    return document


@dataclasses.dataclass(frozen=True)
class StageRecord:
    """One loaded compensator stage.

    Attributes
    ----------
    discrete : hinf_accel.compensator.DiscreteFilter
        Run-time filter.
    gamma, sweep_norm : float
        Design figures.
    model : dict
        Model parameters and fit figures.
    raw : dict
        The stage's YAML mapping as read.
    """

    discrete: DiscreteFilter
    gamma: float
    sweep_norm: float
    model: dict
    raw: dict


@dataclasses.dataclass(frozen=True)
class DesignFile:
    """A loaded, validated design file.

    Attributes
    ----------
    schema_version : int
        File schema version.
    created : str
        ISO 8601 time stamp.
    dt : float
        Control period, s.
    axes : tuple of tuple of StageRecord
        Per axis (in `AXIS_NAMES` order), stages innermost first.
    """

    schema_version: int
    created: str
    dt: float
    axes: tuple

    def compensator(self, lower=-np.inf, upper=np.inf, transition_time=0.05, enabled=True):
        """Run-time `AccelerationCompensator` built from the file."""
        return build_compensator([[stage.discrete for stage in chain] for chain in self.axes],
                                 lower, upper, transition_time, enabled)


def _require(mapping, key, where):
    if not isinstance(mapping, dict):
        raise DesignFileError(f'{where}: expected a mapping, got {type(mapping).__name__}')
    if key not in mapping:
        raise DesignFileError(f'{where}.{key}: missing')
    return mapping[key]


def _number(mapping, key, where, positive=False):
    value = _require(mapping, key, where)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not np.isfinite(value):
        raise DesignFileError(f'{where}.{key}: expected a finite number, got {value!r}')
    if positive and value <= 0:
        raise DesignFileError(f'{where}.{key}: must be positive, got {value!r}')
    return float(value)


def _array(mapping, key, where, shape):
    value = _require(mapping, key, where)
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise DesignFileError(f'{where}.{key}: expected a numeric matrix')
    if array.ndim != 2 or any(expected is not None and size != expected
                              for size, expected in zip(array.shape, shape)):
        wanted = 'x'.join('n' if s is None else str(s) for s in shape)
        raise DesignFileError(f'{where}.{key}: expected a {wanted} matrix, got shape '
                              f'{array.shape}')
    if not np.all(np.isfinite(array)):
        raise DesignFileError(f'{where}.{key}: contains a non-finite entry')
    return array


def _load_stage(raw, where, dt):
    for key in ('gamma', 'sweep_norm'):
        _number(raw, key, where, positive=True)
    sha = _require(raw, 'data_sha256', where)
    if not (isinstance(sha, str) and len(sha) == 64 and
            all(ch in '0123456789abcdef' for ch in sha)):
        raise DesignFileError(f'{where}.data_sha256: expected 64 hex digits')
    model = _require(raw, 'model', where)
    for key in ('gain', 'natural_frequency', 'damping_ratio', 'lag_time_constant'):
        _number(model, key, f'{where}.model', positive=True)
    controller = _require(raw, 'controller', where)
    discrete = _require(controller, 'discrete', f'{where}.controller')
    place = f'{where}.controller.discrete'
    if _require(discrete, 'method', place) != 'tustin':
        raise DesignFileError(f'{place}.method: only tustin is supported')
    a = np.array(_require(discrete, 'A', place), dtype=object)
    n = len(a) if a.ndim >= 1 else 0
    a = _array(discrete, 'A', place, (n, n)) if n else np.zeros((0, 0))
    b = _array(discrete, 'B', place, (n or None, 2)).reshape(n, 2)
    c = _array(discrete, 'C', place, (1, n or None)).reshape(n)
    d = _array(discrete, 'D', place, (1, 2)).reshape(2)
    prewarp = _require(discrete, 'prewarp_frequency', place)
    if prewarp is not None:
        prewarp = _number(discrete, 'prewarp_frequency', place, positive=True)
    if n and np.max(np.abs(np.linalg.eigvals(a))) >= 1.0:
        raise DesignFileError(f'{place}.A: filter is not stable (eigenvalue outside the '
                              'unit circle)')
    return StageRecord(discrete=DiscreteFilter(a, b, c, d, dt, prewarp),
                       gamma=float(raw['gamma']), sweep_norm=float(raw['sweep_norm']),
                       model=dict(model), raw=raw)


def load_design(path):
    """Read and validate a design file written by `save_design`.

    Parameters
    ----------
    path : str or os.PathLike
        The YAML file.

    Returns
    -------
    DesignFile
        Validated contents.

    Raises
    ------
    DesignFileError
        Naming the first missing or malformed field (e.g.
        ``axes[2].stages[0].controller.discrete.A``).
    """
    with open(path, encoding='utf-8') as stream:
        try:
            document = yaml.safe_load(stream)
        except yaml.YAMLError as error:
            raise DesignFileError(f'not valid YAML: {error}')
    if _require(document, 'schema', 'file') != SCHEMA:
        raise DesignFileError(f'file.schema: expected {SCHEMA!r}, got {document["schema"]!r}')
    version = _require(document, 'schema_version', 'file')
    if version != SCHEMA_VERSION:
        raise DesignFileError(f'file.schema_version: this loader reads version '
                              f'{SCHEMA_VERSION}, got {version!r}')
    created = _require(document, 'created', 'file')
    try:
        datetime.datetime.fromisoformat(str(created))
    except ValueError:
        raise DesignFileError(f'file.created: not an ISO 8601 time stamp: {created!r}')
    dt = _number(document, 'dt', 'file', positive=True)
    if 'control_rate_hz' in document:   # written by earlier versions: the same period, restated
        rate = _number(document, 'control_rate_hz', 'file', positive=True)
        if abs(rate * dt - 1.0) > 1e-9:
            raise DesignFileError(f'file.control_rate_hz: {rate} does not match dt = {dt}')
    axes = _require(document, 'axes', 'file')
    if not isinstance(axes, list) or len(axes) != len(AXIS_NAMES):
        raise DesignFileError(f'file.axes: expected a list of {len(AXIS_NAMES)} axes')
    loaded = []
    for index, (axis, name) in enumerate(zip(axes, AXIS_NAMES)):
        where = f'axes[{index}]'
        if _require(axis, 'name', where) != name:
            raise DesignFileError(f'{where}.name: expected {name!r}, got {axis["name"]!r}')
        stages = _require(axis, 'stages', where)
        if not isinstance(stages, list):
            raise DesignFileError(f'{where}.stages: expected a list')
        loaded.append(tuple(_load_stage(stage, f'{where}.stages[{number}]', dt)
                            for number, stage in enumerate(stages)))
    return DesignFile(schema_version=int(version), created=str(created), dt=dt,
                      axes=tuple(loaded))
