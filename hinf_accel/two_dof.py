"""Two-degree-of-freedom acceleration controller of Figure 9 (Yamane et al.).

Per axis ``u = Q r + K F (G_D r - y)``: the feed-forward ``Q`` gives the desired response ``G_D``
and the feedback ``K`` corrects only the deviation from it (`build_two_dof`).
"""

import dataclasses

import control
import numpy as np

from hinf_accel.frequency import log_grid, response

#: Bandwidth of the desired response G_D of eq. (9), rad/s.
DESIRED_BANDWIDTH = 100.0
#: Pole of the sensor filter F, rad/s.
SENSOR_FILTER_POLE = 300.0


def desired_response(bandwidth=DESIRED_BANDWIDTH):
    """``G_D(s) = wd^2 / (s + wd)^2``, unit DC gain (eq. 9 with wd = 100 rad/s)."""
    return control.tf([bandwidth ** 2], [1.0, 2.0 * bandwidth, bandwidth ** 2])


def sensor_filter(pole=SENSOR_FILTER_POLE):
    """Unit-DC-gain sensor low-pass ``F(s) = p / (s + p)`` (p = 300 rad/s).

    Notes
    -----
    Eq. (9) prints ``F = 1 / (s + 300)``, whose DC gain of 1/300 would scale
    the fed-back acceleration by 1/300 and make the loop gain, and the
    H-infinity design made for it, wrong by that factor; the unit-DC-gain
    low-pass has the same pole and does what the text says (remove sensor
    noise).
    """
    return control.tf([pole], [1.0, pole])


def _relative_degree(system):
    tf = control.tf(system)
    numerator = np.trim_zeros(np.asarray(tf.num[0][0], dtype=float), 'f')
    denominator = np.trim_zeros(np.asarray(tf.den[0][0], dtype=float), 'f')
    return denominator.size - numerator.size


@dataclasses.dataclass(frozen=True)
class FeedforwardFilter:
    """``Q`` and how it was obtained.

    Attributes
    ----------
    q : control.TransferFunction
        Proper, stable feed-forward filter.
    filter_frequency : float
        ``w_f`` of the added poles, rad/s.
    added_poles : int
        Number of poles ``w_f / (s + w_f)`` added for relative degree.
    reflected_zeros : tuple of complex
        Right-half-plane zeros of ``G_m`` that were reflected.
    """

    q: control.TransferFunction
    filter_frequency: float
    added_poles: int
    reflected_zeros: tuple


def feedforward_filter(model, desired=None, filter_frequency=None):
    """Stable proper approximation of ``G_D / G_m``.

    Parameters
    ----------
    model : control.LTI
        ``G_m`` (SISO).
    desired : control.LTI, optional
        ``G_D``; `desired_response` by default.
    filter_frequency : float, optional
        ``w_f`` in rad/s for the poles that make ``Q`` proper; default 10
        times the bandwidth of ``G_D`` (1000 rad/s, a third of the Nyquist
        frequency at 1 kHz).

    Returns
    -------
    FeedforwardFilter
        ``Q = G_D L^k / G_mp`` (see Notes).

    Raises
    ------
    ValueError
        If ``G_m`` has a zero on the imaginary axis (no stable inverse).

    Notes
    -----
    ``Q = G_D G_m^-1`` is proper and stable only if ``G_m`` is minimum phase
    with relative degree at most 2.  The identified model of
    `hinf_accel.identification` has relative degree 3 and no zeros, so:

    * each excess order of relative degree gets one fast pole,
      ``L(s) = w_f / (s + w_f)``, and ``Q = G_D L / G_m``; then
      ``T_ry - G_D = -G_D s / (s + w_f) * S_F`` with
      ``S_F = 1 / (1 + G_m K F)``: the error is the small high-pass part of
      ``G_D``, further reduced by the feedback in its band;
    * a right-half-plane zero ``z`` of a model (not produced by this
      package's model class, handled for models from elsewhere) is reflected
      to ``-conj(z)`` in the inverted part, i.e. ``Q = G_D L / G_mp`` with
      ``G_m = G_mp B``, ``B = prod (1 - s/z) / (1 + s/conj(z))`` all-pass with
      ``B(0) = 1``; ``T_ry`` then matches ``|G_D L|`` in magnitude, with the
      all-pass phase of ``B``.
    """
    desired = desired_response() if desired is None else desired
    if filter_frequency is None:
        filter_frequency = 10.0 * DESIRED_BANDWIDTH
    tf = control.tf(model)
    numerator = np.trim_zeros(np.asarray(tf.num[0][0], dtype=float), 'f')
    denominator = np.asarray(tf.den[0][0], dtype=float)
    zeros = np.roots(numerator) if numerator.size > 1 else np.array([])
    scale = max(1.0, float(np.max(np.abs(zeros)))) if zeros.size else 1.0
    if np.any(np.abs(zeros.real) <= 1e-9 * scale):
        raise ValueError('model has a zero on the imaginary axis; G_D / G_m is not stable')
    reflected = tuple(complex(z) for z in zeros if z.real > 0.0)
    minimum_phase = numerator.copy()
    for zero in reflected:
        # Replace the factor (1 - s/z) by (1 + s/conj(z)); both are 1 at s = 0.
        factor_old = np.array([-1.0 / zero, 1.0])
        factor_new = np.array([1.0 / np.conj(zero), 1.0])
        quotient, remainder = np.polydiv(minimum_phase.astype(complex), factor_old)
        minimum_phase = np.polymul(quotient, factor_new)
    minimum_phase = np.real_if_close(minimum_phase, tol=1e6).real
    inverse = control.tf(denominator, minimum_phase)
    excess = _relative_degree(tf) - _relative_degree(desired)
    added = max(excess, 0)
    lowpass = control.tf([1.0], [1.0])
    for _ in range(added):
        lowpass = lowpass * control.tf([filter_frequency], [1.0, filter_frequency])
    q = control.minreal(control.tf(desired) * lowpass * inverse, verbose=False)
    return FeedforwardFilter(q=q, filter_frequency=float(filter_frequency),
                             added_poles=int(added), reflected_zeros=reflected)


@dataclasses.dataclass(frozen=True)
class TwoDofController:
    """The controller ``K_hat`` of Figure 9 and its parts.

    Attributes
    ----------
    k_hat : control.StateSpace
        Inputs ``['reference', 'measured']`` (r, y), output ``['command']``
        (u), continuous time.
    feedforward : FeedforwardFilter
        ``Q`` and how it was made.
    feedback : control.StateSpace
        ``K`` (input: filtered error ``F (G_D r - y)``).
    desired : control.TransferFunction
        ``G_D``.
    sensor_filter : control.TransferFunction
        ``F``.
    """

    k_hat: control.StateSpace
    feedforward: FeedforwardFilter
    feedback: control.StateSpace
    desired: control.TransferFunction
    sensor_filter: control.TransferFunction

    def reference_response(self, plant):
        """Closed-loop transfer ``r -> y`` with this controller around `plant`.

        Parameters
        ----------
        plant : control.LTI
            Plant from ``u`` to ``y`` (e.g. ``G_m`` for ``Delta = 0``).

        Returns
        -------
        control.StateSpace
            ``r -> y``.
        """
        plant_ss = control.ss(plant, inputs=['command'], outputs=['measured'])
        return control.interconnect([self.k_hat, plant_ss], inplist=['reference'],
                                    outlist=['measured'])


def build_two_dof(feedback, model, desired=None, filter_pole=SENSOR_FILTER_POLE,
                  filter_frequency=None, sensor=None):
    """Assemble ``K_hat`` with two inputs ``(r, y)`` and one output ``u``.

    Parameters
    ----------
    feedback : control.LTI
        ``K`` from `hinf_accel.synthesis.synthesize` (designed with ``F`` in
        the loop).
    model : control.LTI
        ``G_m``.
    desired : control.LTI, optional
        ``G_D``; eq. (9) by default.
    filter_pole : float, optional
        Pole of ``F``, rad/s (used when `sensor` is not given).
    filter_frequency : float, optional
        ``w_f`` of `feedforward_filter`.
    sensor : control.LTI, optional
        ``F`` itself, overriding `filter_pole`.

    Returns
    -------
    TwoDofController
        With ``k_hat`` realising ``u = Q r + K F (G_D r - y)``.

    Notes
    -----
    SISO per axis; ``r``: user reference acceleration, ``y``: sensed endplate
    acceleration, ``u``: reference acceleration given to the dynamic
    controller, all in m/s^2 or rad/s^2.  With ``G = G_m`` (``Delta = 0``)
    the transfer from ``r`` to ``y`` is

        T_ry = G_m (Q + K F G_D) / (1 + G_m K F),

    which equals ``G_D`` exactly when ``G_m Q = G_D``.  The feedback ``K``
    only acts on the deviation from the desired response, so it corrects
    model error and disturbances without changing the nominal response.

    Examples
    --------
    >>> import control
    >>> g = control.tf([1e4], [1, 10, 1e4]) * control.tf([1], [0.004, 1])
    >>> controller = build_two_dof(control.tf([0.5], [1]), g)
    >>> controller.k_hat.ninputs, controller.k_hat.noutputs
    (2, 1)
    """
    desired = desired_response() if desired is None else control.tf(desired)
    sensor = sensor_filter(filter_pole) if sensor is None else control.tf(sensor)
    feedforward = feedforward_filter(model, desired, filter_frequency)
    q_ss = control.ss(feedforward.q, inputs=['reference'], outputs=['feedforward'])
    gd_ss = control.ss(desired, inputs=['reference'], outputs=['desired'])
    error = control.summing_junction(['desired', '-measured'], 'error')
    f_ss = control.ss(sensor, inputs=['error'], outputs=['filtered_error'])
    k_ss = control.ss(feedback, inputs=['filtered_error'], outputs=['correction'])
    total = control.summing_junction(['feedforward', 'correction'], 'command')
    k_hat = control.interconnect([q_ss, gd_ss, error, f_ss, k_ss, total],
                                 inplist=['reference', 'measured'], outlist=['command'],
                                 name='k_hat')
    k_hat = control.ss(k_hat.A, k_hat.B, k_hat.C, k_hat.D,
                       inputs=['reference', 'measured'], outputs=['command'], name='k_hat')
    return TwoDofController(k_hat=k_hat, feedforward=feedforward,
                            feedback=control.ss(feedback), desired=desired,
                            sensor_filter=sensor)


def reference_tracking_error(controller, plant, omega=None, duration=0.3, dt=1e-4):
    """How far ``r -> y`` is from ``G_D`` around a given plant.

    Parameters
    ----------
    controller : TwoDofController
        The 2-DOF controller.
    plant : control.LTI
        Plant from ``u`` to ``y``.
    omega : array_like, optional
        Frequencies, rad/s; default 100 points per decade, 0.1 to 1e4 rad/s.
    duration : float, optional
        Length of the step responses compared, s.
    dt : float, optional
        Time step of the step responses, s.

    Returns
    -------
    frequency_error : float
        ``max |T_ry(jw) - G_D(jw)|`` over `omega` (dimensionless).
    step_error : float
        ``max |y_step(t) - y_D,step(t)|`` for a unit step of ``r``
        (per unit of step).
    """
    if omega is None:
        omega = log_grid(0.1, 1e4, 100)
    closed = controller.reference_response(plant)
    frequency_error = float(np.max(np.abs(response(closed, omega)
                                          - response(controller.desired, omega))))
    time = np.arange(0.0, duration, dt)
    achieved = control.step_response(closed, time).outputs
    wanted = control.step_response(controller.desired, time).outputs
    step_error = float(np.max(np.abs(np.ravel(achieved) - np.ravel(wanted))))
    return frequency_error, step_error


def desired_acceleration(reference, dt, bandwidths):
    """Reference filtered by ``G_D`` per axis (zero-order-hold equivalent, from rest).

    Parameters
    ----------
    reference : ndarray, shape (n, 6)
        Reference acceleration.
    dt : float
        Sampling period, s.
    bandwidths : sequence of float
        ``G_D`` bandwidth per axis, rad/s.

    Returns
    -------
    ndarray, shape (n, 6)
    """
    out = np.empty_like(reference, dtype=float)
    for axis, bandwidth in enumerate(bandwidths):
        system = control.c2d(control.ss(desired_response(bandwidth)), dt)
        out[:, axis] = np.ravel(control.forced_response(system, U=reference[:, axis]).outputs)
    return out
