"""One axis, end to end: identify -> weights -> H-infinity synthesis -> 2-DOF assembly -> checks.

`design_axis` needs only arrays (the reference sent to the dynamically
controlled platform and the measured acceleration); how the record was
produced is the caller's business.
"""

import dataclasses
import hashlib

import numpy as np

from hinf_accel import compensator as runtime
from hinf_accel import identification, synthesis, two_dof, weights
from hinf_accel.frequency import log_grid, response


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


#: Design settings for the platform: a longer solver bound (a loaded machine
#: must not turn a design into a time-out) and ``G_D`` no faster than 0.35
#: times the ``W_T`` crossing (see `DesignOptions`): then ``|G_D| <= 0.11``
#: where the measured model error reaches 100 %, and the tracking error that
#: model error leaves above the feedback band, about ``|G_D Delta|``, stays
#: within `hinf_accel.iteration.DEFAULT_SPEC`.  Heave, surge and sway keep
#: the seed's 100 rad/s (their crossings are above 300 rad/s).
PLATFORM_DESIGN_OPTIONS = DesignOptions(timeout=90.0, desired_bandwidth_fraction=0.35)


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


def desired_bandwidth(axis_design):
    """Bandwidth of the ``G_D`` of a stage, rad/s."""
    return float(np.sqrt(axis_design.controller.desired.den[0][0][-1]))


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
