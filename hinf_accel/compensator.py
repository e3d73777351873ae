"""Run-time acceleration compensator: the discretised 2-DOF controller per axis."""

import dataclasses

import control
import numpy as np
from scipy import linalg

from hinf_accel.frequency import response


@dataclasses.dataclass(frozen=True)
class DiscreteFilter:
    """Discrete state-space matrices of one axis compensator.

    Attributes
    ----------
    a, b, c, d : ndarray
        ``x[k+1] = a x + b [r, y]``, ``u = c x + d [r, y]``; shapes
        ``(n, n)``, ``(n, 2)``, ``(n,)``, ``(2,)``.
    dt : float
        Sampling period, s.
    prewarp_frequency : float or None
        Tustin prewarp frequency, rad/s.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    dt: float
    prewarp_frequency: float = None

    def as_statespace(self):
        """Return the filter as a discrete `control.StateSpace` (inputs r, y)."""
        return control.ss(self.a, self.b, self.c[np.newaxis, :], self.d[np.newaxis, :],
                          self.dt, inputs=['reference', 'measured'], outputs=['command'])


def discretise(k_hat, dt, prewarp_frequency=None):
    """Tustin discretisation of a continuous 2-input, 1-output ``K_hat``.

    Parameters
    ----------
    k_hat : control.StateSpace
        Continuous-time controller, inputs ``(r, y)``, output ``u``.
    dt : float
        Control period, s (1e-3 for 1 kHz).
    prewarp_frequency : float, optional
        Frequency (rad/s) at which the discrete response equals the
        continuous one exactly; must be below the Nyquist frequency.

    Returns
    -------
    DiscreteFilter
        Plain numpy matrices.

    Notes
    -----
    Tustin (bilinear), prewarped at the identified resonance.  Tustin maps the
    open left half-plane onto the open unit disc, so a stable ``K_hat`` stays
    stable, it keeps the DC gain (the steady state ``u = r / K`` of the
    feed-forward is exact), and it adds no half-sample delay, unlike a
    zero-order-hold equivalent, which matters inside a feedback loop whose phase
    margin is already eaten by a one-sample actuation delay.  Its frequency
    warping ``w_d = (2 / dt) atan(w dt / 2)`` is cancelled exactly at the prewarp
    frequency; the structural mode, which the feedback has to damp, is the
    frequency where that accuracy is needed.
    """
    if k_hat.ninputs != 2 or k_hat.noutputs != 1:
        raise ValueError('k_hat must have two inputs (r, y) and one output')
    if prewarp_frequency is not None and not 0.0 < prewarp_frequency < np.pi / dt:
        raise ValueError('prewarp frequency must lie in (0, pi / dt)')
    discrete = control.c2d(control.ss(k_hat), dt, method='tustin',
                           prewarp_frequency=prewarp_frequency)
    return DiscreteFilter(a=np.array(discrete.A, dtype=float),
                          b=np.array(discrete.B, dtype=float),
                          c=np.array(discrete.C, dtype=float)[0],
                          d=np.array(discrete.D, dtype=float)[0], dt=float(dt),
                          prewarp_frequency=prewarp_frequency)


def anti_windup_gain(filter_):
    """Observer gain ``L`` with ``A - L C`` stable, from the dual DARE.

    Parameters
    ----------
    filter_ : DiscreteFilter
        The discrete controller.

    Returns
    -------
    ndarray, shape (n,)
        ``L = A P C^T / (C P C^T + 1)`` with ``P`` solving the discrete
        Riccati equation for ``(A^T, C^T)`` with unit weights.
    """
    a, c = filter_.a, filter_.c[np.newaxis, :]
    n = a.shape[0]
    if n == 0:
        return np.zeros(0)
    p = linalg.solve_discrete_are(a.T, c.T, np.eye(n), np.eye(1))
    gain = a @ p @ c.T / (c @ p @ c.T + 1.0)
    return gain[:, 0]


class AxisCompensator:
    """One discrete compensator stage for one axis.

    Parameters
    ----------
    filter_ : DiscreteFilter
        Discretised ``K_hat``.
    lower, upper : float, optional
        Output limits (same unit as the reference).  Infinite by default.
    transition_time : float, optional
        Duration of the bumpless fade in and out, s (0 switches at once).
    anti_windup : bool, optional
        Use observer-based anti-windup; without it the states integrate the
        unsaturated output (for comparison only).
    enabled : bool, optional
        Start enabled (with a fade-in on the first sample).

    Notes
    -----
    Per sample the filter costs two small matrix-vector products::

        x[k+1] = A x[k] + B [r; y] + L (u_applied - u[k]),   u[k] = C x[k] + D [r; y]

    * pass-through: while disabled, or when the measurement is stale, the
      output is the reference itself (clipped to the limits only if it is
      outside them); on a stale measurement the controller state is frozen and
      its last correction fades out over `transition_time` (at once if that is
      0), so a dropped sample does not kick the platform;
    * bumpless transfer: on enabling (and on a fresh measurement after a stale
      one) the state is set to the steady state for the present reference and
      ``y = r`` (the nominal closed-loop steady state, ``G_D(0) = 1``), and the
      output fades from the reference to the controller output with a
      raised-cosine weight over `transition_time`; disabling fades back the same
      way;
    * output limits with observer-based anti-windup (Astrom & Wittenmark,
      Computer-Controlled Systems, sec. 9.4): the state update is corrected by
      ``L (u_applied - u)`` so that, when saturated, the controller states follow
      the command actually applied; ``L`` is the steady-state Kalman gain of
      ``(A, C)`` (dual discrete Riccati equation, `anti_windup_gain`), so
      ``A - L C`` is stable and the states cannot wind up, and the correction is
      zero while unsaturated.

    Examples
    --------
    >>> import control
    >>> k_hat = control.ss([[-10.0]], [[10.0, -10.0]], [[1.0]], [[0.0, 0.0]])
    >>> axis = AxisCompensator(discretise(k_hat, 1e-3))
    >>> axis.step(1.5, 0.0, True)  # disabled: pass-through
    1.5
    """

    def __init__(self, filter_, lower=-np.inf, upper=np.inf, transition_time=0.05,
                 anti_windup=True, enabled=False):
        if not lower < upper:
            raise ValueError('lower limit must be below upper limit')
        self.filter = filter_
        self.lower = float(lower)
        self.upper = float(upper)
        self.anti_windup = bool(anti_windup)
        self._a = np.ascontiguousarray(filter_.a)
        self._b = np.ascontiguousarray(filter_.b)
        self._c = np.ascontiguousarray(filter_.c)
        self._d = np.ascontiguousarray(filter_.d)
        self._gain = anti_windup_gain(filter_) if self.anti_windup else np.zeros(self._a.shape[0])
        identity = np.eye(self._a.shape[0])
        # Steady state for constant inputs (r, y = r): x = (I - A)^-1 B [1, 1] r.
        self._steady_direction = linalg.solve(identity - self._a, self._b @ np.ones(2)) \
            if self._a.size else np.zeros(0)
        self._fade_step = 1.0 if transition_time <= 0.0 else filter_.dt / transition_time
        self.reset()
        if enabled:
            self.enable()

    @property
    def enabled(self):
        """Whether the compensator is (being) switched on."""
        return self._enabled

    @property
    def blend(self):
        """Present weight of the controller output in the command, 0 ... 1."""
        return 0.5 - 0.5 * np.cos(np.pi * self._progress)

    def reset(self):
        """Zero the state; disabled, no fade in progress."""
        self._state = np.zeros(self._a.shape[0])
        self._enabled = False
        self._progress = 0.0
        self._needs_start = True
        self._correction = 0.0

    def enable(self):
        """Switch on; the next fresh sample starts a bumpless fade-in."""
        if not self._enabled:
            self._enabled = True
            if self._progress == 0.0:
                self._needs_start = True

    def disable(self):
        """Switch off; the output fades back to the reference."""
        self._enabled = False

    def _clip(self, value):
        return min(max(value, self.lower), self.upper)

    def step(self, reference, measured, measurement_fresh=True):
        """Advance one sample.

        Parameters
        ----------
        reference : float
            User reference acceleration ``r`` (m/s^2 or rad/s^2).
        measured : float
            Sensed endplate acceleration ``y`` (same unit).
        measurement_fresh : bool, optional
            False if ``measured`` is stale (no new sample): the controller
            state is frozen and the last correction (command minus
            reference) fades out, leaving the plain reference after
            `transition_time`.  If fresh data return before that, the
            frozen controller resumes and fades back in; later, it restarts
            bumplessly as on `enable`.

        Returns
        -------
        float
            Command ``u`` to the dynamic controller.
        """
        reference = float(reference)
        if not measurement_fresh:
            self._progress = max(0.0, self._progress - self._fade_step)
            if self._progress == 0.0:
                self._needs_start = True
                return self._clip(reference)
            return self._clip(reference + self.blend * self._correction)
        if self._enabled and self._needs_start:
            self._state = self._steady_direction * reference
            self._needs_start = False
        if self._progress == 0.0 and not self._enabled:
            return self._clip(reference)
        inputs = np.array([reference, float(measured)])
        unsaturated = float(self._c @ self._state + self._d @ inputs)
        applied = self._clip(unsaturated)
        self._correction = applied - reference
        command = self._clip(reference + self.blend * self._correction)
        self._state = self._a @ self._state + self._b @ inputs \
            + self._gain * (applied - unsaturated)
        if self._enabled:
            self._progress = min(1.0, self._progress + self._fade_step)
        else:
            self._progress = max(0.0, self._progress - self._fade_step)
            if self._progress == 0.0:
                self._needs_start = True
        return command


class AccelerationCompensator:
    """Compensators for all axes, each a chain of `AxisCompensator` stages.

    Parameters
    ----------
    axes : sequence
        One entry per axis (six for surge, sway, heave, roll, pitch, yaw):
        an `AxisCompensator` or a sequence of them, innermost first.  The
        innermost stage drives the dynamic controller; each outer stage (a
        later design round of `hinf_accel.iteration.iterate`) gives its
        command as the reference of the stage inside it.

    Examples
    --------
    >>> import control
    >>> k_hat = control.ss([[-10.0]], [[10.0, -10.0]], [[1.0]], [[0.0, 0.0]])
    >>> filters = [AxisCompensator(discretise(k_hat, 1e-3)) for _ in range(6)]
    >>> AccelerationCompensator(filters).step(np.ones(6), np.zeros(6)).tolist()
    [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    """

    def __init__(self, axes):
        self.axes = [tuple(axis) if isinstance(axis, (list, tuple)) else (axis,)
                     for axis in axes]

    def __len__(self):
        return len(self.axes)

    def stages(self):
        """All stages of all axes, flattened."""
        return [stage for chain in self.axes for stage in chain]

    def enable(self):
        """Enable every stage (bumpless)."""
        for stage in self.stages():
            stage.enable()

    def disable(self):
        """Disable every stage (bumpless fade-out)."""
        for stage in self.stages():
            stage.disable()

    def reset(self):
        """Reset every stage."""
        for stage in self.stages():
            stage.reset()

    def step(self, reference, measured, measurement_fresh=True):
        """Advance all axes by one sample.

        Parameters
        ----------
        reference, measured : array_like, shape (axes,)
            User reference and sensed accelerations per axis.
        measurement_fresh : bool or array_like of bool, optional
            Freshness of the measurement, for all or per axis.

        Returns
        -------
        ndarray, shape (axes,)
            Commands to the dynamic controller.
        """
        reference = np.asarray(reference, dtype=float)
        measured = np.asarray(measured, dtype=float)
        fresh = np.broadcast_to(np.asarray(measurement_fresh, dtype=bool), reference.shape)
        command = np.empty(len(self.axes))
        for index, chain in enumerate(self.axes):
            value = reference[index]
            for stage in reversed(chain):
                value = stage.step(value, measured[index], bool(fresh[index]))
            command[index] = value
        return command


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
    AccelerationCompensator
    """
    count = len(stages_per_axis)
    lower = np.broadcast_to(np.asarray(lower, dtype=float), (count,))
    upper = np.broadcast_to(np.asarray(upper, dtype=float), (count,))
    axes = []
    for index, stages in enumerate(stages_per_axis):
        chain = [AxisCompensator(stage, lower[index], upper[index], transition_time,
                                 enabled=enabled) for stage in stages]
        if not chain:
            chain = [_PassThrough()]
        axes.append(chain)
    return AccelerationCompensator(axes)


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


def frequency_mismatch(k_hat, filter_, omega):
    """Relative difference of discrete and continuous ``K_hat`` responses.

    Parameters
    ----------
    k_hat : control.StateSpace
        Continuous controller.
    filter_ : DiscreteFilter
        Its discretisation.
    omega : array_like
        Frequencies, rad/s (below Nyquist).

    Returns
    -------
    ndarray, shape (2, n)
        ``|K_d(e^{jw dt}) - K(jw)| / |K(jw)|`` for the reference and the
        measurement input.
    """
    continuous = response(k_hat, omega)[0]
    discrete = response(filter_.as_statespace(), omega)[0]
    return np.abs(discrete - continuous) / np.abs(continuous)
