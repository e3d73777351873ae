"""End-to-end per-axis design, design files, and the iterative design loop.

`design_axis` turns one identification record (reference acceleration sent
to the dynamically controlled platform, and the measured endplate
acceleration) into a verified, discretised 2-DOF compensator: identify ->
weights -> H-infinity synthesis -> 2-DOF assembly -> checks.  It needs only
arrays; how the record was produced (simulator, real platform, ROS bag) is
the caller's business.

`iterate_design` is step 4 of section 4.2 of Yamane et al.: run the plant
with the compensators found so far, identify the resulting loop as a new
plant ``G'``, design a further stage for it, and repeat until a tracking
specification holds or a number of rounds is spent.  The plant is a callable

    plant_fn(reference, dt, compensator=None) -> measured

with ``reference`` and ``measured`` arrays of shape ``(N, 6)``.  Round 0 calls
it as ``plant_fn(reference, dt)``, so a plain ``run_closed_loop(reference,
dt)`` is enough for a single design; later rounds pass ``compensator=``, and
the callable must then call ``compensator.step(reference[k],
latest_measurement, fresh)`` once per sample and send its output to the
dynamic controller instead of ``reference[k]`` (see
`hinf_accel.synthetic.SyntheticPlatform.run`).
"""

import dataclasses
import datetime
import hashlib
from pathlib import Path

import numpy as np
import yaml

from hinf_accel import compensator as runtime
from hinf_accel import identification, mseq, synthesis, two_dof, weights
from hinf_accel.frequency import log_grid, response
from parallel_platform.config import default_config_dir
from parallel_platform.model import AXIS_NAMES

SCHEMA = 'hinf_accel/design'
SCHEMA_VERSION = 1


def default_design_path():
    """``config/acceleration_feedback.yaml`` (installed share folder, else the source tree)."""
    return Path(default_config_dir()) / 'acceleration_feedback.yaml'


class DesignFileError(ValueError):
    """A design file is malformed; the message names the offending field."""


@dataclasses.dataclass(frozen=True)
class DesignOptions:
    """Settings of `design_axis` (every one has a stated meaning).

    Attributes
    ----------
    validation_fraction : float
        Trailing part of the record kept for the validation fit.
    peak_sensitivity : float
        ``M`` of ``W_S``.
    low_frequency_sensitivity : float
        ``A`` of ``W_S``.
    gamma_target : float
        The bandwidth of ``W_S`` is the largest for which the solver gamma
        stays at or below this (< 1 leaves room for discretisation).
    margin, confidence : float
        ``W_T`` envelope margin and random-error multiplier.
    weight_order : int
        Highest ``W_T`` order tried (1 or 2).
    desired_bandwidth : float
        Bandwidth of ``G_D``, rad/s.
    desired_bandwidth_fraction : float or None
        If set, ``G_D``'s bandwidth is at most this fraction of the unit
        crossing ``w_T1`` of ``W_T``: above ``w_T1`` the measured model error
        exceeds 100 %, so the feed-forward ``Q = G_D / G_m`` would invert a
        model that says nothing there (on an axis whose plant is much slower
        than ``desired_bandwidth`` it asks for commands tens of times the
        reference).  With 0.35, ``|G_D(j w_T1)| <= 0.11``.  None: always
        `desired_bandwidth` (the seed's eq. 9).
    filter_pole : float
        Pole of the sensor filter ``F``, rad/s.
    feedforward_frequency : float or None
        Extra pole of ``Q``, rad/s (see `hinf_accel.two_dof`).
    timeout : float
        Bound on each solver call, s.
    reference_band : float or None
        Upper limit on the ``W_S`` bandwidth from the reference spectrum,
        rad/s (see `hinf_accel.weights.reference_band`).
    """

    validation_fraction: float = 0.3
    peak_sensitivity: float = 2.0
    low_frequency_sensitivity: float = 0.01
    gamma_target: float = 0.9
    margin: float = 1.25
    confidence: float = 2.0
    weight_order: int = 2
    desired_bandwidth: float = two_dof.DESIRED_BANDWIDTH
    desired_bandwidth_fraction: float = None
    filter_pole: float = two_dof.SENSOR_FILTER_POLE
    feedforward_frequency: float = None
    timeout: float = synthesis.DEFAULT_TIMEOUT
    reference_band: float = None


@dataclasses.dataclass(frozen=True)
class AxisDesign:
    """Everything `design_axis` produced for one axis.

    Attributes
    ----------
    identification : hinf_accel.identification.IdentificationResult
        Model, fit figures, spectral estimate.
    complementary_weight : hinf_accel.weights.ComplementaryWeight
        ``W_T``.
    sensitivity_weight : hinf_accel.weights.SensitivityWeight
        ``W_S`` (with the bandwidth found by the gamma search).
    synthesis : hinf_accel.synthesis.SynthesisResult
        ``K``, gamma and swept ``J``.
    controller : hinf_accel.two_dof.TwoDofController
        Continuous ``K_hat``.
    discrete : hinf_accel.compensator.DiscreteFilter
        Tustin ``K_hat`` at the control rate.
    verification : dict
        Figures of the checks (see `design_axis`).
    dt : float
        Control period, s.
    data_sha256 : str
        SHA-256 of the input/output record (little-endian float64, columns
        u, y).
    samples : int
        Record length.
    """

    identification: identification.IdentificationResult
    complementary_weight: weights.ComplementaryWeight
    sensitivity_weight: weights.SensitivityWeight
    synthesis: synthesis.SynthesisResult
    controller: two_dof.TwoDofController
    discrete: runtime.DiscreteFilter
    verification: dict
    dt: float
    data_sha256: str
    samples: int


def data_hash(u, y):
    """SHA-256 hex digest of an identification record (columns u, y)."""
    record = np.ascontiguousarray(np.column_stack([np.asarray(u, dtype='<f8'),
                                                   np.asarray(y, dtype='<f8')]))
    return hashlib.sha256(record.tobytes()).hexdigest()


def _synthesize_for_bandwidth(model, w_t, options, bandwidth, sensor):
    w_s = weights.sensitivity_weight(w_t, model, options.peak_sensitivity,
                                     options.low_frequency_sensitivity, bandwidth=bandwidth)
    result = synthesis.synthesize(model, w_t.transfer_function(), w_s.transfer_function(),
                                  sensor, timeout=options.timeout, require_below_one=False)
    return w_s, result


def _bandwidth_search(model, w_t, options, sensor, upper):
    """Largest ``W_S`` bandwidth in ``[upper / 100, upper]`` with gamma <= target.

    Gamma grows with the bandwidth asked for.  The decade holding the
    crossing is found first (``upper``, ``upper / 10``, ``upper / 100``),
    then regula falsi (Illinois variant) on ``log(wb)`` narrows it; it stops
    when gamma is within 0.05 below the target or the bracket is narrower
    than 10 %, keeping the best bandwidth that met the target.
    """
    target = options.gamma_target
    high = _synthesize_for_bandwidth(model, w_t, options, upper, sensor)
    if high[1].gamma <= target:
        return high
    low = None
    for divisor in (10.0, 100.0):
        candidate = _synthesize_for_bandwidth(model, w_t, options, upper / divisor, sensor)
        if candidate[1].gamma <= target:
            low = candidate
            break
        high = candidate
    if low is None:
        raise synthesis.SynthesisError(
            f'specification infeasible: gamma = {high[1].gamma:.4g} > {target:g} even '
            f'at W_S bandwidth {upper / 100.0:.3g} rad/s')
    x_low, f_low = np.log(low[0].bandwidth), low[1].gamma - target
    x_high, f_high = np.log(high[0].bandwidth), high[1].gamma - target
    side = 0
    for _ in range(6):
        if f_low > -0.05 or x_high - x_low < np.log(1.1):
            break
        x_new = x_high - f_high * (x_high - x_low) / (f_high - f_low)
        margin = 0.1 * (x_high - x_low)
        x_new = float(np.clip(x_new, x_low + margin, x_high - margin))
        point = _synthesize_for_bandwidth(model, w_t, options, np.exp(x_new), sensor)
        f_new = point[1].gamma - target
        if f_new <= 0.0:
            x_low, f_low, low = x_new, f_new, point
            if side == -1:
                f_high *= 0.5
            side = -1
        else:
            x_high, f_high = x_new, f_new
            if side == 1:
                f_low *= 0.5
            side = 1
    return low


def design_axis(u, y, dt, options=None, reference=None):
    """Identify, weight, synthesise, assemble and check one axis.

    Parameters
    ----------
    u : array_like, shape (n,)
        Reference acceleration sent to the (dynamically controlled) plant,
        m/s^2 or rad/s^2; an M-sequence is the intended excitation.
    y : array_like, shape (n,)
        Measured endplate acceleration, same unit.
    dt : float
        Sampling and control period, s.
    options : DesignOptions, optional
        Settings; defaults otherwise.
    reference : array_like, optional
        A typical user reference acceleration (sampled at `dt`); caps the
        ``W_S`` bandwidth at its 95 % power band.

    Returns
    -------
    AxisDesign
        With ``verification`` holding ``gamma`` (solver), ``sweep_norm``
        (``J`` by frequency sweep), ``robust_stability`` (max of
        ``|W_T T|``), ``tracking_frequency_error`` and
        ``tracking_step_error`` (``r -> y`` with ``Delta = 0`` against
        ``G_D``), ``discrete_mismatch`` (largest relative error of the
        Tustin filter below 0.3 Nyquist), ``noise_to_command_rms`` (RMS of
        the command per unit RMS of white sensor noise, sampled loop with
        the identified model and delay) and ``fit_percent``.

    Raises
    ------
    hinf_accel.synthesis.SynthesisError
        If no ``W_S`` bandwidth gives gamma <= target or verification fails.
    hinf_accel.weights.WeightError
        If the data do not allow an uncertainty weight.
    """
    options = DesignOptions() if options is None else options
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    ident = identification.identify_third_order(u, y, dt, options.validation_fraction)
    w_t = weights.complementary_weight(ident, dt, options.margin, options.confidence,
                                       order=options.weight_order)
    sensor = two_dof.sensor_filter(options.filter_pole)
    limit = weights.sensitivity_weight(w_t, ident.model, options.peak_sensitivity,
                                       options.low_frequency_sensitivity,
                                       reference=reference, dt=dt)
    band = limit.reference_band
    upper = limit.bandwidth
    if options.reference_band is not None:
        band = options.reference_band if band is None else min(band, options.reference_band)
        upper = min(upper, band)
    w_s, synthesis_result = _bandwidth_search(ident.model, w_t, options, sensor, upper)
    if synthesis_result.gamma >= 1.0 or synthesis_result.sweep_norm >= 1.0:
        raise synthesis.SynthesisError(
            f'design not below 1: gamma = {synthesis_result.gamma:.4g}, '
            f'J = {synthesis_result.sweep_norm:.4g}')
    w_s = dataclasses.replace(w_s, reference_band=band, feasibility_bandwidth=upper)
    desired_bandwidth = options.desired_bandwidth
    if options.desired_bandwidth_fraction is not None:
        desired_bandwidth = min(desired_bandwidth,
                                options.desired_bandwidth_fraction * w_t.crossover_frequency())
    controller = two_dof.build_two_dof(
        synthesis_result.controller, ident.model,
        desired=two_dof.desired_response(desired_bandwidth),
        sensor=sensor, filter_frequency=options.feedforward_frequency)
    prewarp = ident.parameters.natural_frequency
    if not prewarp < 0.9 * np.pi / dt:
        prewarp = None
    discrete = runtime.discretise(controller.k_hat, dt, prewarp)
    verification = _verify(ident, w_t, synthesis_result, controller, discrete, dt)
    return AxisDesign(identification=ident, complementary_weight=w_t, sensitivity_weight=w_s,
                      synthesis=synthesis_result, controller=controller, discrete=discrete,
                      verification=verification, dt=float(dt), data_sha256=data_hash(u, y),
                      samples=int(u.size))


def _verify(ident, w_t, synthesis_result, controller, discrete, dt):
    omega = log_grid(0.1, 0.3 * np.pi / dt, 100)
    model = ident.model
    loop = (response(synthesis_result.controller, omega)
            * response(controller.sensor_filter, omega) * response(model, omega))
    robust = np.abs(w_t.magnitude(omega) * loop / (1.0 + loop))
    frequency_error, step_error = two_dof.reference_tracking_error(controller, model)
    mismatch = runtime.frequency_mismatch(controller.k_hat, discrete, omega)
    # White sensor noise n: u = K_y (G_d u + n), so u / n = K_y / (1 - K_y G_d),
    # with K_y the measurement channel of the discrete K_hat and G_d the
    # zero-order-hold model with its delay.  RMS gain = mean of |.|^2 over
    # the unit circle.
    theta = np.linspace(0.0, np.pi, 2049)[1:]
    k_y = response(discrete.as_statespace(), theta / dt)[0, 1]
    numd, dend = identification.discretise(ident.parameters, dt)
    z_inverse = np.exp(-1j * theta)
    g_d = (np.polyval(numd[::-1], z_inverse) / np.polyval(dend[::-1], z_inverse))
    noise_gain = float(np.sqrt(np.mean(np.abs(k_y / (1.0 - k_y * g_d)) ** 2)))
    return {
        'noise_to_command_rms': noise_gain,
        'gamma': float(synthesis_result.gamma),
        'sweep_norm': float(synthesis_result.sweep_norm),
        'robust_stability': float(np.max(robust)),
        'tracking_frequency_error': frequency_error,
        'tracking_step_error': step_error,
        'discrete_mismatch': float(np.max(mismatch)),
        'fit_percent': float(ident.fit_percent),
    }


def build_compensator(stages_per_axis, lower=-np.inf, upper=np.inf, transition_time=0.05,
                      enabled=True):
    """Run-time compensator from discrete filters.

    Parameters
    ----------
    stages_per_axis : sequence of sequence of DiscreteFilter
        Per axis, the stages innermost first (an empty sequence makes that
        axis a pass-through).
    lower, upper : float or array_like, optional
        Output limits per axis (m/s^2 or rad/s^2).
    transition_time : float, optional
        Bumpless fade time, s.
    enabled : bool, optional
        Enable every stage.

    Returns
    -------
    hinf_accel.compensator.AccelerationCompensator
    """
    count = len(stages_per_axis)
    lower = np.broadcast_to(np.asarray(lower, dtype=float), (count,))
    upper = np.broadcast_to(np.asarray(upper, dtype=float), (count,))
    axes = []
    for index, stages in enumerate(stages_per_axis):
        chain = [runtime.AxisCompensator(stage, lower[index], upper[index], transition_time,
                                         enabled=enabled) for stage in stages]
        if not chain:
            chain = [_PassThrough()]
        axes.append(chain)
    return runtime.AccelerationCompensator(axes)


class _PassThrough:
    """Stage that returns its reference (axis without a design)."""

    def step(self, reference, measured, measurement_fresh=True):
        return float(reference)

    def enable(self):
        pass

    def disable(self):
        pass

    def reset(self):
        pass


# --------------------------------------------------------------------------
# Design files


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
        One entry per axis (six, in `AXIS_NAMES` order): an `AxisDesign`, a
        sequence of them (stages, innermost first), or None (no
        compensation for that axis).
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
        'control_rate_hz': float(1.0 / dt),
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

    discrete: runtime.DiscreteFilter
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
    return StageRecord(discrete=runtime.DiscreteFilter(a, b, c, d, dt, prewarp),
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


# --------------------------------------------------------------------------
# Iterative design (step 4 of section 4.2)


@dataclasses.dataclass(frozen=True)
class IterationSpec:
    """Tracking specification checked after every round.

    Attributes
    ----------
    max_tracking_error : float
        Largest allowed ``|H(jw) - G_D(jw)|`` over the band, where ``H`` is
        the measured (H1) response from user reference to measured
        acceleration of the axis (dimensionless).
    band : tuple of float
        Frequency band (rad/s) of the check.
    coherence_threshold : float
        Bins with lower coherence are ignored.
    """

    max_tracking_error: float = 0.25
    band: tuple = (1.0, 150.0)
    coherence_threshold: float = 0.8


@dataclasses.dataclass(frozen=True)
class RoundRecord:
    """One round of `iterate_design`.

    Attributes
    ----------
    tracking_error : ndarray, shape (axes,)
        Measured spec figure per axis with the compensator of this round.
    satisfied : ndarray of bool
        Per axis.
    designs : tuple
        The new stage designed per axis after the measurement (None where
        the axis already met the spec or in the last round).
    """

    tracking_error: np.ndarray
    satisfied: np.ndarray
    designs: tuple


@dataclasses.dataclass(frozen=True)
class IterationResult:
    """Outcome of `iterate_design`.

    Attributes
    ----------
    rounds : tuple of RoundRecord
        In order; round 0 is the plant without compensation.
    stages : tuple of tuple of AxisDesign
        Per axis, the stages designed (innermost first).
    satisfied : bool
        Whether the last measured round met the spec on every axis.
    compensator : hinf_accel.compensator.AccelerationCompensator
        Fresh compensator with all stages (enabled).
    """

    rounds: tuple
    stages: tuple
    satisfied: bool
    compensator: runtime.AccelerationCompensator


def excitation_matrix(n_samples, axes, amplitude=1.0, hold_samples=4, order=None):
    """Simultaneous M-sequence excitation of all axes.

    The axes get cyclic shifts of one M-sequence, ``period / axes`` chips
    apart.  Over whole periods shifted copies have cross-correlation -1/N,
    so each axis's H1 estimate sees the others as uncorrelated disturbance
    (the paper's treatment of the cross terms).

    Parameters
    ----------
    n_samples : int
        Record length.
    axes : int
        Number of axes.
    amplitude : float or array_like, optional
        Level per axis (m/s^2 or rad/s^2).
    hold_samples : int, optional
        Samples per chip.
    order : int, optional
        Register order; default as `hinf_accel.mseq.excitation`.

    Returns
    -------
    ndarray, shape (n_samples, axes)
    """
    if order is None:
        order = mseq.default_order(n_samples, hold_samples)
    one_period = mseq.maximum_length_sequence(order, 1.0, hold_samples)
    period = one_period.size
    shift = (period // axes // hold_samples) * hold_samples
    repeats = -(-n_samples // period)
    columns = [np.tile(np.roll(one_period, index * shift), repeats)[:n_samples]
               for index in range(axes)]
    levels = np.broadcast_to(np.asarray(amplitude, dtype=float), (axes,))
    return np.column_stack(columns) * levels


def tracking_error(reference, measured, dt, spec, desired):
    """Compute the spec figure of `IterationSpec` from one record per axis.

    Parameters
    ----------
    reference, measured : ndarray, shape (n, axes)
        User reference and measured acceleration.
    dt : float
        Sampling period, s.
    spec : IterationSpec
        Band and coherence threshold.
    desired : control.LTI
        ``G_D``.

    Returns
    -------
    ndarray, shape (axes,)
        ``max |H1(jw) - G_D(jw)|`` over the coherent bins in the band.
    """
    errors = []
    for axis in range(reference.shape[1]):
        estimate = identification.spectral_estimate(reference[:, axis], measured[:, axis], dt)
        mask = ((estimate.omega >= spec.band[0]) & (estimate.omega <= spec.band[1])
                & (estimate.coherence >= spec.coherence_threshold))
        if not np.any(mask):
            errors.append(np.inf)
            continue
        omega = estimate.omega[mask]
        errors.append(float(np.max(np.abs(estimate.response[mask]
                                          - response(desired, omega)))))
    return np.array(errors)


def iterate_design(plant_fn, rounds=3, spec=None, dt=1e-3, duration=40.0, amplitude=1.0,
                   hold_samples=4, options=None, settle_time=0.5, axes=6):
    """Joint identification and design, repeated (section 4.2, step 4).

    Parameters
    ----------
    plant_fn : callable
        ``plant_fn(reference, dt, compensator=None) -> measured``, arrays of
        shape ``(N, axes)`` (see the module docstring).
    rounds : int, optional
        Largest number of designs per axis.
    spec : IterationSpec, optional
        Tracking specification; default `IterationSpec()`.
    dt : float, optional
        Control period, s.
    duration : float, optional
        Length of each identification experiment, s.
    amplitude : float or array_like, optional
        M-sequence level per axis (m/s^2 or rad/s^2).
    hold_samples : int, optional
        Samples per M-sequence chip.
    options : DesignOptions, optional
        Settings for `design_axis`.
    settle_time : float, optional
        Initial part of each record discarded (compensator fade-in,
        transients), s.
    axes : int, optional
        Number of axes of the plant.

    Returns
    -------
    IterationResult
        Rounds, stages and the final compensator.

    Notes
    -----
    Round ``k`` measures the plant with the ``k`` stages found so far (round
    0: none), from the user reference to the measured acceleration.  Axes
    that meet the spec keep their stages; for the others a new stage is
    designed on that record, its input being the reference given to the
    compensated system, and is added outermost.
    """
    spec = IterationSpec() if spec is None else spec
    options = DesignOptions() if options is None else options
    n_samples = int(round(duration / dt))
    settle = int(round(settle_time / dt))
    excitation = excitation_matrix(n_samples + settle, axes, amplitude, hold_samples)
    desired = two_dof.desired_response(options.desired_bandwidth)
    stages = [[] for _ in range(axes)]
    records = []
    satisfied = np.zeros(axes, dtype=bool)
    for round_index in range(rounds + 1):
        if any(stages):
            compensator = build_compensator([[s.discrete for s in chain] for chain in stages],
                                            transition_time=0.0)
            measured = plant_fn(excitation, dt, compensator=compensator)
        else:
            # A plain run_closed_loop(reference, dt) suffices for round 0.
            measured = plant_fn(excitation, dt)
        measured = np.asarray(measured, dtype=float)
        reference = excitation[settle:]
        measured = measured[settle:]
        errors = tracking_error(reference, measured, dt, spec, desired)
        satisfied = errors <= spec.max_tracking_error
        new = [None] * axes
        if round_index < rounds and not np.all(satisfied):
            for axis in np.flatnonzero(~satisfied):
                new[axis] = design_axis(reference[:, axis], measured[:, axis], dt, options)
                stages[axis].append(new[axis])
        records.append(RoundRecord(tracking_error=errors, satisfied=satisfied.copy(),
                                   designs=tuple(new)))
        if np.all(satisfied) or round_index == rounds:
            break
    final = build_compensator([[s.discrete for s in chain] for chain in stages])
    return IterationResult(rounds=tuple(records), stages=tuple(tuple(c) for c in stages),
                           satisfied=bool(np.all(satisfied)), compensator=final)
