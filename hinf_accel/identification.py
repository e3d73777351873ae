"""Identification of the per-axis acceleration plant from sampled data.

The plant of one axis is fitted as the third-order model of `ModelParameters` by output error
(`identify_third_order`); the H1 estimate, the cross-coupling and the relative model error it
measures feed `hinf_accel.weights`.
"""

import dataclasses

import control
import numpy as np
from scipy import linalg, optimize, signal

from hinf_accel.frequency import response

#: Default lowest coherence at which a spectral bin is trusted.
DEFAULT_COHERENCE_THRESHOLD = 0.8


@dataclasses.dataclass(frozen=True)
class ModelParameters:
    """Parameters of the third-order acceleration model.

    Attributes
    ----------
    gain : float
        DC gain ``K`` (dimensionless: (m/s^2)/(m/s^2) or (rad/s^2)/(rad/s^2));
        about 1 for a working dynamic controller.
    natural_frequency : float
        Resonance ``wn`` of the dominant structural mode, rad/s.
    damping_ratio : float
        Damping ratio ``zeta`` of the mode (dimensionless).
    lag_time_constant : float
        Time constant ``T`` of the first-order lag, s; it stands for friction
        and actuation lag.
    delay_samples : int
        Input delay ``d`` in samples (not part of `transfer_function`): the
        transport delay of actuation and computation, typically one sample at
        1 kHz.

    Notes
    -----
    The plant ``G`` of one axis is the dynamically controlled platform seen
    from the reference acceleration given to the dynamic controller (m/s^2 or
    rad/s^2) to the acceleration measured on the endplate (same unit).
    Following section 4.2 of Yamane et al., it is modelled as third order: a
    second-order structural vibration times a first-order lag,

        G_m(s) = K * wn**2 / (s**2 + 2 * zeta * wn * s + wn**2) / (T * s + 1),

    applied after an input delay of ``d`` whole samples.  Why this
    parametrisation:

    * It is the model class of the paper (vibration of the second order and
      the first-order "delay", i.e. lag), with four physically meaningful
      parameters.
    * It has no finite zeros, so it is minimum phase by construction and its
      inverse is a polynomial: the 2-DOF feed-forward ``Q = G_D / G_m`` of
      `hinf_accel.two_dof` is stable for every parameter value.  A free zero
      ``(1 + b s)`` was rejected: fitted to data with a transport delay it
      tends to come out non-minimum phase (it imitates a Pade approximant),
      which would make ``Q`` unstable.  The price is relative degree 3, one
      more than ``G_D``; `hinf_accel.two_dof` adds one fast pole to ``Q`` for
      that.
    * The transport delay is estimated as an integer ``d`` because the data
      are sampled; it is used for the output-error fit but kept out of the
      rational model used for synthesis, so the H-infinity design sees it as
      model error and `hinf_accel.weights` covers it in ``W_T``.
    """

    gain: float
    natural_frequency: float
    damping_ratio: float
    lag_time_constant: float
    delay_samples: int = 0

    def transfer_function(self):
        """Delay-free continuous-time model ``G_m(s)``.

        Returns
        -------
        control.TransferFunction
            ``K wn^2 / ((s^2 + 2 zeta wn s + wn^2)(T s + 1))``, input and
            output in the same acceleration unit.
        """
        wn = self.natural_frequency
        numerator = [self.gain * wn ** 2]
        denominator = np.polymul([1.0, 2.0 * self.damping_ratio * wn, wn ** 2],
                                 [self.lag_time_constant, 1.0])
        return control.tf(numerator, denominator)

    def as_dict(self):
        """Plain-type dictionary of the parameters (for YAML)."""
        return {key: (int(value) if key == 'delay_samples' else float(value))
                for key, value in dataclasses.asdict(self).items()}


@dataclasses.dataclass(frozen=True)
class SpectralEstimate:
    """Non-parametric (Welch H1) frequency-response estimate.

    Attributes
    ----------
    omega : ndarray
        Frequencies in rad/s (DC bin excluded), ascending.
    response : ndarray of complex
        ``H1 = S_uy / S_uu`` at `omega`, output unit per input unit.
    coherence : ndarray
        Magnitude-squared coherence in [0, 1].
    averages : int
        Number of Welch segments averaged.
    dt : float
        Sampling period of the data, s.
    """

    omega: np.ndarray
    response: np.ndarray
    coherence: np.ndarray
    averages: int
    dt: float

    def relative_std(self):
        """Normalised random error of ``|H1|`` per bin.

        Returns
        -------
        ndarray
            ``sqrt(1 - coh) / (sqrt(coh) * sqrt(2 * averages))``, the standard
            deviation of ``|H1|`` relative to ``|H1|`` (Bendat & Piersol,
            Random Data, eq. 9.90); infinite where the coherence is zero.
        """
        coherence = np.clip(self.coherence, 1e-12, 1.0)
        return np.sqrt(1.0 - coherence) / np.sqrt(coherence * 2.0 * self.averages)

    def trusted(self, threshold=DEFAULT_COHERENCE_THRESHOLD):
        """Mask of the bins whose coherence reaches `threshold`."""
        return self.coherence >= threshold


@dataclasses.dataclass(frozen=True)
class IdentificationResult:
    """Outcome of `identify_third_order`.

    Attributes
    ----------
    model : control.TransferFunction
        Delay-free continuous-time model ``G_m`` used for synthesis.
    parameters : ModelParameters
        The fitted parameters, with the selected input delay.
    fit_percent : float
        NRMSE fit (percent) of the model, with its delay, on the validation
        segment, whose outputs were not used in the fit.
    estimation_fit_percent : float
        The same figure on the estimation segment.
    spectral : SpectralEstimate
        H1 estimate from the whole record.
    dt : float
        Sampling period, s.
    n_estimation : int
        Number of leading samples used for the fit.
    input_offset, output_offset : float
        Means removed from input and output (estimation segment), signal
        units.
    """

    model: control.TransferFunction
    parameters: ModelParameters
    fit_percent: float
    estimation_fit_percent: float
    spectral: SpectralEstimate
    dt: float
    n_estimation: int
    input_offset: float
    output_offset: float


def fit_percent(measured, simulated):
    """Normalised root-mean-square fit, in percent.

    Parameters
    ----------
    measured, simulated : array_like, shape (n,)
        Measured and model output, same unit.

    Returns
    -------
    float
        ``100 * (1 - ||y - yhat|| / ||y - mean(y)||)``; 100 is a perfect fit,
        0 is no better than the mean, negative is worse.
    """
    measured = np.asarray(measured, dtype=float)
    simulated = np.asarray(simulated, dtype=float)
    spread = np.linalg.norm(measured - measured.mean())
    if spread == 0.0:
        raise ValueError('measured output is constant; fit is undefined')
    return float(100.0 * (1.0 - np.linalg.norm(measured - simulated) / spread))


def spectral_estimate(u, y, dt, nperseg=None, window='hann'):
    """Welch H1 frequency-response estimate with coherence.

    Parameters
    ----------
    u, y : array_like, shape (n,)
        Input and output records, sampled every `dt` seconds.
    dt : float
        Sampling period, s.
    nperseg : int, optional
        Welch segment length in samples.  Default: the largest power of two
        not above ``n / 8`` (at least 8 averages with 50 % overlap), at most
        8192 and at least 64.
    window : str, optional
        Window passed to `scipy.signal.csd`.  Use ``'boxcar'`` with `nperseg`
        equal to the period of a periodic excitation for a leakage-free
        estimate.

    Returns
    -------
    SpectralEstimate
        ``H1 = S_uy / S_uu`` and ``coh = |S_uy|^2 / (S_uu S_yy)``, DC bin
        dropped.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.shape != y.shape or u.ndim != 1:
        raise ValueError('u and y must be 1-D arrays of equal length')
    if nperseg is None:
        nperseg = int(2 ** np.floor(np.log2(max(u.size / 8, 64))))
        nperseg = int(min(max(nperseg, 64), 8192))
    nperseg = int(min(nperseg, u.size))
    fs = 1.0 / dt
    kwargs = dict(fs=fs, window=window, nperseg=nperseg, detrend='constant')
    frequency, s_uy = signal.csd(u, y, **kwargs)
    _, s_uu = signal.welch(u, **kwargs)
    _, s_yy = signal.welch(y, **kwargs)
    keep = frequency > 0.0
    s_uu = s_uu[keep]
    with np.errstate(divide='ignore', invalid='ignore'):
        h1 = s_uy[keep] / s_uu
        coherence = np.abs(s_uy[keep]) ** 2 / (s_uu * s_yy[keep])
    coherence = np.nan_to_num(np.clip(coherence, 0.0, 1.0))
    h1 = np.nan_to_num(h1)
    noverlap = nperseg // 2
    averages = max(1, (u.size - noverlap) // (nperseg - noverlap))
    return SpectralEstimate(omega=2.0 * np.pi * frequency[keep], response=h1,
                            coherence=coherence, averages=int(averages), dt=float(dt))


def discretise(parameters, dt):
    """Zero-order-hold discretisation of the model with its input delay.

    Parameters
    ----------
    parameters : ModelParameters
        Model parameters.
    dt : float
        Sampling period, s.

    Returns
    -------
    numerator, denominator : ndarray
        Coefficients in powers of ``z**-1`` for `scipy.signal.lfilter`; the
        delay is included as leading zeros of the numerator.
    """
    a, b, c = _balanced_realisation(parameters)
    augmented = np.zeros((4, 4))
    augmented[:3, :3] = a * dt
    augmented[:3, 3] = b * dt
    transition = linalg.expm(augmented)
    ad, bd = transition[:3, :3], transition[:3, 3]
    # SISO ss2tf without feedthrough: num(z) = det(zI - A + B C) - det(zI - A).
    dend = np.real(np.poly(ad))
    numd = np.real(np.poly(ad - np.outer(bd, c))) - dend
    numd[0] = 0.0
    delay = np.zeros(int(parameters.delay_samples))
    return np.concatenate([delay, numd]), np.concatenate([dend, delay])


def _balanced_realisation(parameters):
    """Well-scaled state-space form of ``G_m`` (lag state, position, rate / wn)."""
    wn = parameters.natural_frequency
    lag = parameters.lag_time_constant
    a = np.array([[-1.0 / lag, 0.0, 0.0],
                  [0.0, 0.0, wn],
                  [wn, -wn, -2.0 * parameters.damping_ratio * wn]])
    b = np.array([parameters.gain / lag, 0.0, 0.0])
    c = np.array([0.0, 1.0, 0.0])
    return a, b, c


def simulate(parameters, u, dt):
    """Simulate the sampled model from rest.

    Parameters
    ----------
    parameters : ModelParameters
        Model parameters.
    u : array_like, shape (n,)
        Input sequence (held between samples), signal unit.
    dt : float
        Sampling period, s.

    Returns
    -------
    ndarray, shape (n,)
        Model output, same unit as the input times the gain.
    """
    numd, dend = discretise(parameters, dt)
    return signal.lfilter(numd, dend, np.asarray(u, dtype=float))


def _initial_guess(spectral, dt, delay_samples, threshold):
    """Parameters read off the H1 estimate (peak, height and phase)."""
    omega = spectral.omega
    h = spectral.response
    usable = spectral.trusted(threshold) & (omega < 0.5 * np.pi / dt)
    if np.count_nonzero(usable) < 4:
        usable = omega < 0.5 * np.pi / dt
    index = np.flatnonzero(usable)
    gain = float(np.median(np.abs(h[index[:5]])))
    gain = gain if gain > 0.0 else 1.0
    peak = index[np.argmax(np.abs(h[index]))]
    wn = float(omega[peak])
    damping = float(np.clip(gain / (2.0 * abs(h[peak])), 0.01, 1.0))
    if abs(h[peak]) < 1.2 * gain:
        # No visible resonance: put the mode at the -90 degree crossing.
        phase = np.unwrap(np.angle(h[index]))
        crossing = np.flatnonzero(phase < -np.pi / 2)
        wn = float(omega[index[crossing[0]]]) if crossing.size else wn
        damping = 0.7
        peak = int(np.argmin(np.abs(omega - wn)))
    phase = np.unwrap(np.angle(h[: peak + 1]))[-1]
    lag_phase = -(phase + np.pi / 2) - wn * (delay_samples + 0.5) * dt
    lag = float(np.tan(np.clip(lag_phase, 0.05, 1.4)) / wn)
    return ModelParameters(gain, wn, damping, max(lag, dt), delay_samples)


def _pack(parameters):
    return np.log([parameters.gain, parameters.natural_frequency,
                   parameters.damping_ratio, parameters.lag_time_constant])


def _unpack(theta, delay_samples):
    gain, wn, damping, lag = np.exp(theta)
    return ModelParameters(float(gain), float(wn), float(damping), float(lag),
                           int(delay_samples))


def _output_error_fit(u, y, dt, start, bounds):
    """Least-squares output-error fit from one starting point."""
    delay = start.delay_samples

    def residual(theta):
        return simulate(_unpack(theta, delay), u, dt) - y

    theta0 = np.clip(_pack(start), bounds[0] + 1e-9, bounds[1] - 1e-9)
    # The log parametrisation keeps every parameter positive, so the
    # unconstrained Levenberg-Marquardt solver can be used; the bounds only
    # clip the start and reject a run-away result.
    # A run-away step (a time constant of 1e30 s, or one that underflows to
    # 0) breaks `discretise`; that start is then a failure, not an error.
    try:
        with np.errstate(over='ignore', invalid='ignore'):
            solution = optimize.least_squares(residual, theta0, method='lm', x_scale='jac',
                                              xtol=1e-10, ftol=1e-12, max_nfev=300)
    except (np.linalg.LinAlgError, ValueError, ZeroDivisionError, FloatingPointError):
        return start, np.inf
    if np.any(solution.x < bounds[0]) or np.any(solution.x > bounds[1]):
        return start, np.inf
    return _unpack(solution.x, delay), float(np.sum(solution.fun ** 2))


def identify_third_order(u, y, dt, validation_fraction=0.3, max_delay_samples=3,
                         nperseg=None, window='hann',
                         coherence_threshold=DEFAULT_COHERENCE_THRESHOLD):
    """Identify the third-order acceleration model by output-error fitting.

    Parameters
    ----------
    u : array_like, shape (n,)
        Reference acceleration sent to the dynamic controller (m/s^2 or
        rad/s^2), e.g. an M-sequence from `hinf_accel.mseq`.
    y : array_like, shape (n,)
        Measured endplate acceleration of the same axis, same unit.
    dt : float
        Sampling period, s.
    validation_fraction : float, optional
        Trailing fraction of the record kept out of the fit and used for
        `IdentificationResult.fit_percent`, in (0, 1).
    max_delay_samples : int, optional
        Candidate input delays are 0 ... `max_delay_samples` samples.
    nperseg, window : optional
        Welch parameters, see `spectral_estimate`.
    coherence_threshold : float, optional
        Coherence from which an H1 bin is used for the initial guess.

    Returns
    -------
    IdentificationResult
        Model, parameters, fit figures and the spectral estimate.

    Notes
    -----
    The estimator is an output-error fit: `scipy.optimize.least_squares` on
    the simulated output of the zero-order-hold discretisation of ``G_m``
    (with the delay, see `discretise`), initialised from the peak of the
    non-parametric H1 estimate, for each candidate delay; the delay with the
    smallest residual wins.

    Means of the estimation segment are removed from input and output.  The
    validation fit is computed by running the model over the whole input
    record (so that the validation segment starts from the right state) and
    comparing only the validation outputs.  Output-error fitting is
    consistent for white or coloured output noise, unlike ARX, which would
    bias the lightly damped mode.

    Examples
    --------
    >>> import numpy as np
    >>> from hinf_accel import mseq
    >>> true = ModelParameters(1.0, 100.0, 0.05, 0.004, 1)
    >>> u = mseq.excitation(40000, hold_samples=4)
    >>> y = simulate(true, u, 1e-3)
    >>> result = identify_third_order(u, y, 1e-3)
    >>> round(result.parameters.natural_frequency, 1)
    100.0
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.shape != y.shape or u.ndim != 1:
        raise ValueError('u and y must be 1-D arrays of equal length')
    if not 0.0 < validation_fraction < 1.0:
        raise ValueError('validation_fraction must be in (0, 1)')
    n_estimation = int(round(u.size * (1.0 - validation_fraction)))
    if n_estimation < 256 or u.size - n_estimation < 64:
        raise ValueError('record too short for estimation and validation')
    input_offset = float(u[:n_estimation].mean())
    output_offset = float(y[:n_estimation].mean())
    u0 = u - input_offset
    y0 = y - output_offset
    spectral = spectral_estimate(u0, y0, dt, nperseg=nperseg, window=window)

    nyquist = np.pi / dt
    bounds = (np.log([1e-3, 1e-3 * nyquist, 1e-3, dt / 100.0]),
              np.log([1e3, 0.9 * nyquist, 5.0, 10.0]))
    u_est, y_est = u0[:n_estimation], y0[:n_estimation]
    best = None
    for delay in range(int(max_delay_samples) + 1):
        start = _initial_guess(spectral, dt, delay, coherence_threshold)
        candidate = _output_error_fit(u_est, y_est, dt, start, bounds)
        if best is None or candidate[1] < best[1]:
            best = candidate
    # A few restarts around the winner guard against a local minimum in the
    # damping / lag trade-off.
    winner = best[0]
    for scale in (0.5, 2.0):
        start = dataclasses.replace(winner, damping_ratio=winner.damping_ratio * scale,
                                    lag_time_constant=winner.lag_time_constant / scale)
        candidate = _output_error_fit(u_est, y_est, dt, start, bounds)
        if candidate[1] < best[1] * (1.0 - 1e-9):
            best = candidate
    parameters = best[0]
    simulated = simulate(parameters, u0, dt)
    return IdentificationResult(
        model=parameters.transfer_function(),
        parameters=parameters,
        fit_percent=fit_percent(y0[n_estimation:], simulated[n_estimation:]),
        estimation_fit_percent=fit_percent(y_est, simulated[:n_estimation]),
        spectral=spectral,
        dt=float(dt),
        n_estimation=n_estimation,
        input_offset=input_offset,
        output_offset=output_offset,
    )


@dataclasses.dataclass(frozen=True)
class CrossCoupling:
    """Cross-coupling figures from one experiment per excited axis.

    Attributes
    ----------
    rms_ratio : ndarray, shape (axes, axes)
        ``rms_ratio[k, j] = RMS(y_k) / RMS(y_j)`` in the experiment exciting
        axis ``j``; the diagonal is 1.
    gain_matrix : ndarray, shape (axes, axes)
        ``max |H1_kj(jw)|`` over the bins where the direct response of axis
        ``j`` is coherent (output unit per input unit).
    omega : ndarray
        Frequencies of `h1`, rad/s.
    h1 : ndarray of complex, shape (axes, axes, n)
        H1 estimate from the reference of axis ``j`` to the output of ``k``.
    coherence : ndarray, shape (axes, axes, n)
        Matching coherences.
    """

    rms_ratio: np.ndarray
    gain_matrix: np.ndarray
    omega: np.ndarray
    h1: np.ndarray
    coherence: np.ndarray


def cross_coupling(references, responses, dt, nperseg=None,
                   coherence_threshold=DEFAULT_COHERENCE_THRESHOLD):
    """Coupling between axes from single-axis excitation experiments.

    Parameters
    ----------
    references : array_like, shape (axes, n)
        ``references[j]`` is the reference acceleration applied to axis ``j``
        in experiment ``j`` (the other axes held at zero reference).
    responses : array_like, shape (axes, n, axes)
        ``responses[j, :, k]`` is the measured acceleration of axis ``k`` in
        experiment ``j``.
    dt : float
        Sampling period, s.
    nperseg : int, optional
        Welch segment length, see `spectral_estimate`.
    coherence_threshold : float, optional
        Coherence that makes a bin of the direct response count for
        `CrossCoupling.gain_matrix`.

    Returns
    -------
    CrossCoupling
        RMS ratios, peak H1 gains, and the H1 matrix.
    """
    references = np.asarray(references, dtype=float)
    responses = np.asarray(responses, dtype=float)
    axes = references.shape[0]
    if responses.shape != (axes, references.shape[1], axes):
        raise ValueError(f'responses must have shape {(axes, references.shape[1], axes)}, '
                         f'got {responses.shape}')
    rms = np.sqrt(np.mean((responses - responses.mean(axis=1, keepdims=True)) ** 2, axis=1))
    rms_ratio = rms.T / np.diag(rms)[np.newaxis, :]
    estimates = [[spectral_estimate(references[j], responses[j, :, k], dt, nperseg)
                  for j in range(axes)] for k in range(axes)]
    omega = estimates[0][0].omega
    h1 = np.array([[e.response for e in row] for row in estimates])
    coherence = np.array([[e.coherence for e in row] for row in estimates])
    gain_matrix = np.empty((axes, axes))
    for j in range(axes):
        band = coherence[j, j] >= coherence_threshold
        if not np.any(band):
            band = np.ones_like(band)
        gain_matrix[:, j] = np.max(np.abs(h1[:, j, band]), axis=1)
    return CrossCoupling(rms_ratio=rms_ratio, gain_matrix=gain_matrix, omega=omega,
                         h1=h1, coherence=coherence)


def relative_error(identification, threshold=DEFAULT_COHERENCE_THRESHOLD):
    """Measured relative model error ``|G / G_m - 1|`` on the trusted bins.

    Parameters
    ----------
    identification : IdentificationResult
        Identification result holding the spectral estimate ``G`` and model.
    threshold : float, optional
        Minimum coherence of a bin.

    Returns
    -------
    omega : ndarray
        Trusted frequencies, rad/s.
    error : ndarray
        ``|G(jw) / G_m(jw) - 1|`` there (dimensionless).
    relative_std : ndarray
        Normalised random error of ``|G|`` there, see
        `SpectralEstimate.relative_std`.
    """
    spectral = identification.spectral
    mask = spectral.trusted(threshold)
    omega = spectral.omega[mask]
    model = response(identification.model, omega)
    error = np.abs(spectral.response[mask] / model - 1.0)
    return omega, error, spectral.relative_std()[mask]
