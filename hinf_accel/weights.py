"""Weighting functions W_T and W_S of the mixed-sensitivity design, from data.

``W_T`` bounds the model error that identification measured (`complementary_weight`); ``W_S``
asks for low sensitivity where that error leaves room for feedback (`sensitivity_weight`).
"""

import dataclasses

import control
import numpy as np
from scipy import signal

from hinf_accel.frequency import log_grid, response
from hinf_accel.identification import relative_error

#: Coherence from which an H1 bin is taken into the W_T bound.  Lower than
#: the identification default because the random error of each bin is added
#: to the bound explicitly.
WEIGHT_COHERENCE_THRESHOLD = 0.5


class WeightError(ValueError):
    """Raised when the data do not allow a weight meeting the rules."""


@dataclasses.dataclass(frozen=True)
class ComplementaryWeight:
    """Uncertainty weight ``W_T(s) = e0 prod_i (1 + s/wz_i) / (1 + s/wp)^n``.

    Attributes
    ----------
    low_frequency_gain : float
        ``e0 = |W_T(0)|``, relative model error bound at low frequency.
    zero_frequencies : tuple of float
        ``wz_i``, rad/s, ascending, where the weight starts to rise (one per
        order, ``n = 1`` or ``2``).
    pole_frequency : float
        ``wp``, rad/s, where it levels off (Nyquist of the control rate).
    margin : float
        Factor applied to the measured error envelope.
    confidence : float
        Number of standard deviations of the H1 random error added.
    band_edge : float
        Upper edge of the trusted band, rad/s; ``|W_T| >= 1`` from here on.

    Notes
    -----
    ``W_T`` bounds the multiplicative model error ``Delta = G / G_m - 1`` that
    identification measured (``G``: H1 spectral estimate, ``G_m``: identified
    model); ``|W_T T| < 1`` then guarantees robust stability for every plant
    in ``G_m (1 + Delta)``, ``|Delta| <= |W_T|``.
    """

    low_frequency_gain: float
    zero_frequencies: tuple
    pole_frequency: float
    margin: float
    confidence: float
    band_edge: float

    @property
    def order(self):
        """Number of zeros (and poles) of the weight."""
        return len(self.zero_frequencies)

    @property
    def high_frequency_gain(self):
        """``|W_T(j inf)| = e0 prod(wp / wz_i)``."""
        return self.low_frequency_gain * float(
            np.prod([self.pole_frequency / wz for wz in self.zero_frequencies]))

    def transfer_function(self):
        """Return the weight as a biproper, stable, minimum-phase transfer function."""
        numerator = np.array([self.low_frequency_gain])
        denominator = np.array([1.0])
        for wz in self.zero_frequencies:
            numerator = np.polymul(numerator, [1.0 / wz, 1.0])
            denominator = np.polymul(denominator, [1.0 / self.pole_frequency, 1.0])
        return control.tf(numerator, denominator)

    def crossover_frequency(self):
        """Frequency where ``|W_T(jw)| = 1``, rad/s (``inf`` if never)."""
        return float(_unit_crossing(self.low_frequency_gain,
                                    np.asarray(self.zero_frequencies), self.pole_frequency))

    def magnitude(self, omega):
        """``|W_T(jw)|`` at `omega` (rad/s)."""
        return np.abs(response(self.transfer_function(), omega))

    def as_dict(self):
        """Plain-type dictionary (for YAML)."""
        values = dataclasses.asdict(self)
        values['zero_frequencies'] = [float(w) for w in self.zero_frequencies]
        return {key: (value if key == 'zero_frequencies' else float(value))
                for key, value in values.items()}


@dataclasses.dataclass(frozen=True)
class SensitivityWeight:
    """Performance weight ``W_S(s) = (s / M + wb) / (s + wb A)``.

    Attributes
    ----------
    peak_sensitivity : float
        ``M``, the allowed ``|S|`` peak; ``|W_S(j inf)| = 1 / M``.
    low_frequency_sensitivity : float
        ``A``, the allowed ``|S(0)|``; ``|W_S(0)| = 1 / A``.
    bandwidth : float
        ``wb``, rad/s, where ``|W_S|`` falls through about 1.
    reference_band : float or None
        Frequency holding the requested fraction of the reference power,
        rad/s, if a reference was given.
    feasibility_bandwidth : float
        Upper limit for ``wb``: ``min(w_T1, reference_band)``, rad/s.
    """

    peak_sensitivity: float
    low_frequency_sensitivity: float
    bandwidth: float
    reference_band: float = None
    feasibility_bandwidth: float = None

    def transfer_function(self):
        """Return the weight as a `control.TransferFunction`."""
        return _sensitivity_tf(self.peak_sensitivity, self.low_frequency_sensitivity,
                               self.bandwidth)

    def magnitude(self, omega):
        """``|W_S(jw)|`` at `omega` (rad/s)."""
        return np.abs(response(self.transfer_function(), omega))

    def as_dict(self):
        """Plain-type dictionary (for YAML), ``None`` kept."""
        return {key: (None if value is None else float(value))
                for key, value in dataclasses.asdict(self).items()}


def _unit_crossing(e0, zeros, wp):
    """Frequency where ``|W_T| = 1``, elementwise over ``e0`` and ``zeros``.

    ``zeros`` has the zero frequencies along its last axis (one or two).
    With ``x = w^2``, ``e0^2 prod(1 + x / wz_i^2) = (1 + x / wp^2)^n`` is
    linear (n = 1) or quadratic (n = 2) in ``x``; the smallest positive root
    is returned (``inf`` if none, 0 if ``e0 >= 1``).
    """
    e0 = np.asarray(e0, dtype=float)
    zeros = np.asarray(zeros, dtype=float)
    inverse = 1.0 / zeros ** 2
    q = 1.0 / wp ** 2
    if zeros.shape[-1] == 1:
        slope = e0 ** 2 * inverse[..., 0] - q
        with np.errstate(divide='ignore', invalid='ignore'):
            x = np.where(slope > 0.0, (1.0 - e0 ** 2) / slope, np.inf)
    else:
        quadratic = e0 ** 2 * inverse[..., 0] * inverse[..., 1] - q ** 2
        linear = e0 ** 2 * (inverse[..., 0] + inverse[..., 1]) - 2.0 * q
        constant = e0 ** 2 - 1.0
        with np.errstate(divide='ignore', invalid='ignore'):
            discriminant = np.sqrt(np.maximum(linear ** 2 - 4.0 * quadratic * constant, 0.0))
            # constant < 0: the root with + is the positive one when
            # quadratic > 0; the stable form avoids cancellation.
            root = np.where(linear > 0.0, -2.0 * constant / (linear + discriminant),
                            (discriminant - linear) / (2.0 * quadratic))
            x = np.where(np.isfinite(root) & (root > 0.0), root, np.inf)
    return np.where(e0 >= 1.0, 0.0, np.sqrt(x))


def _sensitivity_tf(peak, low, bandwidth):
    return control.tf([1.0 / peak, bandwidth], [1.0, bandwidth * low])


def _largest_last_zero(omega, bound, e0, fixed_zeros, wp, order):
    """Largest last zero ``wz_n`` with ``|W_T(jw)| >= bound`` at every bin.

    ``e0`` has any shape; ``fixed_zeros`` (same shape, or None for a first
    order weight) holds the first zero.  Per bin, ``|W_T|^2 >= b^2`` is
    ``1 + w^2 / wz^2 >= b^2 (1 + w^2/wp^2)^n / (e0^2 prod_fixed(1 + w^2/wz_i^2))``.
    """
    e0 = np.asarray(e0, dtype=float)[..., np.newaxis]
    required = bound ** 2 * (1.0 + (omega / wp) ** 2) ** order / e0 ** 2
    if fixed_zeros is not None:
        required = required / (1.0 + (omega / np.asarray(fixed_zeros)[..., np.newaxis]) ** 2)
    need = np.max((required - 1.0) / omega ** 2, axis=-1)
    with np.errstate(divide='ignore'):
        return np.where(need > 0.0, 1.0 / np.sqrt(np.maximum(need, 1e-300)), np.inf)


def _trusted_band_edge(spectral, threshold):
    """Highest frequency of the trusted band, ignoring isolated bins."""
    smoothed = signal.medfilt(spectral.coherence, 5)
    trusted = np.flatnonzero(smoothed >= threshold)
    if trusted.size == 0:
        raise WeightError(f'no frequency bin reaches coherence {threshold}')
    return float(spectral.omega[trusted[-1]])


def error_bound(error, sigma, margin, confidence):
    """What ``|W_T|`` must cover at each trusted bin (see `complementary_weight`).

    Parameters
    ----------
    error : ndarray
        Measured relative model error ``|G / G_m - 1|``.
    sigma : ndarray
        Normalised random error of the H1 magnitude at the same bins.
    margin, confidence : float
        As `complementary_weight`.

    Returns
    -------
    ndarray
        ``margin * (|Delta| + confidence * sigma * (1 + |Delta|))``.
    """
    return margin * (error + confidence * sigma * (1.0 + error))


def complementary_weight(identification, dt=None, margin=1.25, confidence=2.0,
                         coherence_threshold=WEIGHT_COHERENCE_THRESHOLD, order=2):
    """Fit ``W_T`` to the measured relative model error.

    Parameters
    ----------
    identification : hinf_accel.identification.IdentificationResult
        Identified model and spectral estimate of the same axis.
    dt : float, optional
        Control sampling period, s; ``wp`` is its Nyquist frequency
        ``pi / dt``.  Defaults to the data's sampling period.
    margin : float, optional
        Multiplicative safety factor on the error envelope (>= 1).
    confidence : float, optional
        Standard deviations of the H1 random error added to the measured
        error (2 is about 95 % for a Gaussian estimate).
    coherence_threshold : float, optional
        Bins with lower coherence are not trusted.
    order : {1, 2}, optional
        Highest weight order tried.  The second order (slope +2) covers an
        unmodelled mode above the resonance with much less conservatism; it
        is used only if it raises the unit crossing by more than 5 %.

    Returns
    -------
    ComplementaryWeight
        The weight with the highest unit crossing that meets the rules in the
        Notes.

    Raises
    ------
    WeightError
        If no bin is trusted, or the error already exceeds 1 at low
        frequency (the model is useless there).

    Notes
    -----
    ``W_T(s) = e0 prod_i (1 + s / wz_i) / (1 + s / wp)^n``, n = 1 or 2, follows
    these rules, each computed here from the data:

    * every trusted bin (coherence at least `coherence_threshold`) must
      satisfy ``|W_T(jw)| >= margin * (|Delta(jw)| + confidence * sigma(jw)
      * (1 + |Delta(jw)|))`` where ``sigma`` is the normalised random error
      of the H1 magnitude, so the bound holds for the true ``G`` and not only
      for its noisy estimate (`error_bound`);
    * above the trusted band nothing is known, so ``|W_T| >= 1`` (100 %
      relative error) from the band edge on;
    * the weight keeps rising (slope +1, like the error of a transport
      delay, ``|exp(-jw tau) - 1| ~ w tau``) up to ``wp``, the Nyquist
      frequency of the control rate, beyond which the sampled loop has no
      meaning;
    * among all ``(e0, wz)`` meeting those constraints, those whose
      unit-gain crossing frequency ``w_T1`` is within 5 % of the highest are
      kept (they leave the most bandwidth to the controller), and of these
      the one with the smallest ``e0`` is taken (least pessimistic at low
      frequency, where ``|W_T T| ~ e0`` eats into the cost).  For fixed
      ``e0`` (and first zero) the largest admissible last zero has a closed
      form per bin; ``e0`` (and the first zero) are scanned;
    * a second-order weight (two zeros, slope +2 up to ``wp``) replaces the
      first-order one only if it raises ``w_T1`` by more than 5 %.

    Examples
    --------
    >>> import numpy as np
    >>> from hinf_accel import identification, mseq
    >>> truth = identification.ModelParameters(1.0, 100.0, 0.05, 0.004, 1)
    >>> u = mseq.excitation(40000, hold_samples=4)
    >>> y = identification.simulate(truth, u, 1e-3)
    >>> y = y + np.random.default_rng(0).normal(0.0, 0.05, y.size)
    >>> result = identification.identify_third_order(u, y, 1e-3)
    >>> w_t = complementary_weight(result)
    >>> 100.0 < w_t.crossover_frequency() < 1000.0
    True
    """
    if margin < 1.0 or confidence < 0.0:
        raise ValueError('margin must be >= 1 and confidence >= 0')
    if order not in (1, 2):
        raise ValueError(f'order must be 1 or 2, got {order!r}')
    dt = identification.dt if dt is None else float(dt)
    omega, error, sigma = relative_error(identification, coherence_threshold)
    if omega.size == 0:
        raise WeightError(f'no frequency bin reaches coherence {coherence_threshold}')
    band_edge = _trusted_band_edge(identification.spectral, coherence_threshold)
    keep = omega <= band_edge
    omega, error, sigma = omega[keep], error[keep], sigma[keep]
    bound = error_bound(error, sigma, margin, confidence)
    # No information above the band: 100 % error from the edge on.
    omega = np.append(omega, band_edge)
    bound = np.append(bound, 1.0)
    wp = np.pi / dt
    if band_edge >= wp:
        raise WeightError('trusted band reaches the Nyquist frequency; nothing is left '
                          'for the weight to rise over')
    floor = float(np.max(bound[omega <= omega[0] * 1.5]))
    if floor >= 1.0:
        raise WeightError(f'relative model error bound {floor:.3g} >= 1 already at '
                          f'{omega[0]:.3g} rad/s')
    gains = np.geomspace(max(floor * 0.5, 1e-4), 0.95, 120)
    # Candidates (crossing, e0, zeros): first order, wz closed form per e0.
    wz = np.minimum(_largest_last_zero(omega, bound, gains, None, wp, 1), wp)
    crossing = _unit_crossing(gains, wz[:, np.newaxis], wp)
    candidates = [(float(x), float(e), (float(z),)) for x, e, z in zip(crossing, gains, wz)]
    best_first = max(candidate[0] for candidate in candidates)
    if order == 2:
        first = np.geomspace(omega[0] * 0.1, wp, 120)
        grid_e0, grid_first = np.meshgrid(gains, first, indexing='ij')
        second = np.minimum(_largest_last_zero(omega, bound, grid_e0, grid_first, wp, 2), wp)
        valid = second >= grid_first
        zeros = np.stack([grid_first, second], axis=-1)
        crossing = np.where(valid, _unit_crossing(grid_e0, zeros, wp), -np.inf)
        # The second order must earn its extra state: 5 % more crossing.
        if np.max(crossing) > 1.05 * best_first:
            candidates = [(float(crossing[i, j]), float(grid_e0[i, j]),
                           (float(grid_first[i, j]), float(second[i, j])))
                          for i, j in zip(*np.nonzero(np.isfinite(crossing)))]
    # Highest crossing first; among those within 5 % of it, the smallest e0,
    # so that the weight is not needlessly pessimistic at low frequency.
    top = max(candidate[0] for candidate in candidates)
    crossing, e0, zeros = min((c for c in candidates if c[0] >= 0.95 * top),
                              key=lambda candidate: (candidate[1], -candidate[0]))
    return ComplementaryWeight(low_frequency_gain=e0, zero_frequencies=zeros,
                               pole_frequency=float(wp), margin=float(margin),
                               confidence=float(confidence), band_edge=band_edge)


def reference_band(reference, dt, fraction=0.95):
    """Frequency below which a fraction of a reference's power lies.

    Parameters
    ----------
    reference : array_like, shape (n,)
        Typical reference acceleration record (m/s^2 or rad/s^2).
    dt : float
        Its sampling period, s.
    fraction : float, optional
        Power fraction in (0, 1).

    Returns
    -------
    float
        Frequency in rad/s (Welch estimate, mean removed).
    """
    reference = np.asarray(reference, dtype=float)
    nperseg = int(min(reference.size, 16384))
    frequency, power = signal.welch(reference, fs=1.0 / dt, nperseg=nperseg)
    cumulative = np.cumsum(power)
    if cumulative[-1] <= 0.0:
        raise WeightError('reference has no power')
    index = int(np.searchsorted(cumulative / cumulative[-1], fraction))
    return float(2.0 * np.pi * frequency[min(index, frequency.size - 1)])


def pointwise_feasibility(w_t, w_s, model, omega):
    """Pointwise necessary condition of the mixed-sensitivity cost.

    Parameters
    ----------
    w_t, w_s, model : control.LTI
        ``W_T``, ``W_S`` and ``G_m``.
    omega : array_like
        Frequencies, rad/s.

    Returns
    -------
    ndarray
        ``1 / |W_S G_m| + 1 / |W_T|`` per frequency; a value below 1 at any
        frequency means no controller can give ``J < 1`` (because
        ``S + T = 1``).
    """
    with np.errstate(divide='ignore'):
        return (1.0 / np.abs(response(w_s, omega) * response(model, omega))
                + 1.0 / np.abs(response(w_t, omega)))


def sensitivity_weight(w_t, model, peak_sensitivity=2.0, low_frequency_sensitivity=0.01,
                       reference=None, dt=None, band_fraction=0.95, bandwidth=None,
                       omega=None):
    """Choose ``W_S`` compatible with ``W_T`` and the reference band.

    Parameters
    ----------
    w_t : ComplementaryWeight
        Uncertainty weight of the axis.
    model : control.LTI
        Identified model ``G_m``.
    peak_sensitivity : float, optional
        ``M`` (> 1).
    low_frequency_sensitivity : float, optional
        ``A`` (0 < A < 1).
    reference : array_like, optional
        Typical reference acceleration; caps ``wb`` at its `reference_band`.
    dt : float, optional
        Sampling period of `reference`, s.
    band_fraction : float, optional
        Power fraction for `reference_band`.
    bandwidth : float, optional
        Explicit ``wb`` (rad/s), e.g. from the gamma search of
        `hinf_accel.design`; by default the upper limit below.
    omega : array_like, optional
        Frequency grid (rad/s) for the pointwise check; default 200 points
        per decade from ``1e-3 wz`` to ``wp``.

    Returns
    -------
    SensitivityWeight
        With ``wb`` = `bandwidth` or, by default, the upper limit
        ``min(w_T1, reference band)``: feedback cannot reduce the sensitivity
        beyond the frequency ``w_T1`` where the measured model error reaches
        100 %, nor does it need to above the band of the references.  The
        H-infinity problem then decides how much of that is attainable.

    Raises
    ------
    WeightError
        If the pair violates the pointwise necessary condition
        (`pointwise_feasibility` < 1 somewhere).

    Notes
    -----
    ``W_S(s) = (s / M + wb) / (s + wb A)``:

    * ``M``: allowed sensitivity peak; 2 guarantees a gain margin of at least
      ``M / (M - 1) = 2`` and a phase margin of at least
      ``2 asin(1 / (2 M)) = 29`` degrees;
    * ``A``: allowed low-frequency sensitivity, i.e. the relative error left
      in the response to slow disturbances and slow model error
      (``Delta S``); a specification;
    * ``wb``: at most ``min(w_T1, reference band)`` (the unit crossing of
      ``W_T``, and the frequency holding `band_fraction` of the reference
      power when a reference is given); within that, the largest value for
      which the solver's gamma stays below a target is found by
      `hinf_accel.design` (gamma is monotone in ``wb``).  The pair must also
      meet the pointwise necessary condition of the cost,
      ``1 / |W_S G_m| + 1 / |W_T| >= 1`` at every frequency (from
      ``S + T = 1``); it is checked.
    """
    if peak_sensitivity <= 1.0 or not 0.0 < low_frequency_sensitivity < 1.0:
        raise ValueError('need M > 1 and 0 < A < 1')
    upper = w_t.crossover_frequency()
    band = None
    if reference is not None:
        if dt is None:
            raise ValueError('dt is needed with a reference record')
        band = reference_band(reference, dt, band_fraction)
        upper = min(upper, band)
    chosen = upper if bandwidth is None else float(bandwidth)
    if not np.isfinite(chosen) or chosen <= 0.0:
        raise WeightError(f'no usable W_S bandwidth (got {chosen!r} rad/s)')
    result = SensitivityWeight(peak_sensitivity=float(peak_sensitivity),
                               low_frequency_sensitivity=float(low_frequency_sensitivity),
                               bandwidth=float(chosen), reference_band=band,
                               feasibility_bandwidth=float(upper))
    if omega is None:
        omega = log_grid(1e-3 * w_t.zero_frequencies[0], w_t.pole_frequency)
    condition = pointwise_feasibility(w_t.transfer_function(), result.transfer_function(),
                                      model, omega)
    if np.min(condition) < 1.0:
        worst = float(omega[np.argmin(condition)])
        raise WeightError(f'W_S (M={peak_sensitivity}, A={low_frequency_sensitivity}, '
                          f'wb={chosen:.4g}) and W_T violate 1/|W_S G_m| + 1/|W_T| >= 1 at '
                          f'{worst:.4g} rad/s: no controller can reach J < 1')
    return result
