"""Channels of the model-predictive cueing: linear models, condensed QPs, the safety filter."""

from dataclasses import dataclass
import math

import numpy as np
from scipy import linalg

from parallel_platform.driving.vestibular import discrete_state_space, state_space

#: Penalty on the one slack variable of a channel (quadratic and linear, in units of
#: the constraint bounds), large enough that a feasible plan never uses it.
SLACK_QUADRATIC = 1e6
SLACK_LINEAR = 1e4


@dataclass(frozen=True)
class Coordinate:
    """One platform coordinate of a channel: a double integrator with its limits.

    Attributes
    ----------
    name : str
        e.g. ``surge``, ``pitch_tilt``.
    box : float
        ``|q| <= box`` [m or rad].
    max_velocity : float
        ``|q'| <= max_velocity`` [m/s or rad/s] (the tilt-rate limit for a tilt).
    max_acceleration : float
        ``|q''| <= max_acceleration`` [m/s^2 or rad/s^2], also the braking
        deceleration of the braking constraint.
    """

    name: str
    box: float
    max_velocity: float
    max_acceleration: float

    @property
    def braking_time(self):
        """``T = v_max / a_max`` [s] of the braking chord ``|q + T q'| <= box``."""
        return self.max_velocity / self.max_acceleration


@dataclass(frozen=True)
class Perception:
    """A perceived output of a channel: a vestibular model on a combination of coordinates.

    The model's input is ``sum_i position[i] q_i + velocity[i] q_i' +
    acceleration[i] q_i''`` (e.g. ``q_x'' - g pitch`` for the surge otolith),
    compared with the same model on an external signal (the vehicle's).

    Attributes
    ----------
    name : str
    model : parallel_platform.driving.vestibular.OtolithModel or CanalModel
    position, velocity, acceleration : tuple of float
        One coefficient per coordinate of the channel.
    weight : float
        Cost per squared perceived error and sample [1/(unit^2)].
    """

    name: str
    model: object
    position: tuple
    velocity: tuple
    acceleration: tuple
    weight: float


def block_lengths(steps, first=4, longest=32):
    """Move-blocking lengths summing to ``steps``: ``first`` single periods, then 2, 2, 4, 4, ...

    Lengths double every second block up to ``longest``; the last is cut to fit.
    """
    lengths, length = [1] * min(first, steps), 2
    while sum(lengths) < steps:
        for _ in range(2):
            remaining = steps - sum(lengths)
            if remaining > 0:
                lengths.append(min(length, remaining))
        length = min(2 * length, longest)
    return lengths


class Channel:
    """One decoupled cueing channel and its condensed QP over the horizon.

    Parameters
    ----------
    name : str
    coordinates : list of Coordinate
        The inputs are their accelerations, in this order.
    perceptions : list of Perception
    period : float
        Cueing period [s] (the QP's sample time).
    steps : int
        Horizon in periods.
    position_weight, velocity_weight, acceleration_weight : sequence of float
        Per coordinate, cost per squared value and sample: a pull back to
        neutral that the perceived error trades against.
    trust_time : float
        The perceived errors' weights fall as ``exp(-t / trust_time)`` over
        the horizon [s]: a reference held constant (live) is trusted less
        the further ahead it is; ``inf`` for a preview.

    Notes
    -----
    State ``X = [q_1, q_1', ..., q_c, q_c', z_1, ..., z_p]`` with ``z_j``
    the states of perception ``j``'s model; zero-order hold of the
    accelerations (exact: the cueing output holds them over the period).
    Inputs are blocked (:func:`block_lengths`); the constraints (box, speed,
    braking chord) are imposed at block ends and softened by one slack
    variable whose penalty makes it zero whenever the plan can keep them.
    The decision vector is ``[blocked inputs, slack]``.
    """

    def __init__(self, name, coordinates, perceptions, period, steps, position_weight,
                 velocity_weight, acceleration_weight, trust_time=math.inf):
        self.name = name
        self.coordinates = list(coordinates)
        self.perceptions = list(perceptions)
        self.period = float(period)
        self.steps = int(steps)
        count = len(self.coordinates)
        self.inputs = count
        blocks = block_lengths(self.steps)
        self.blocks = blocks
        a_c, b_c, offsets = self._continuous()
        self.perception_offsets = offsets
        self.a, self.b = _zoh(a_c, b_c, self.period)
        n = self.a.shape[0]
        self.state_size = n
        # Prediction x_{k+1} for k = 0..N-1: x = Sx x0 + Su u.
        powers = [np.eye(n)]
        for _ in range(self.steps):
            powers.append(self.a @ powers[-1])
        sx = np.vstack(powers[1:])
        su = np.zeros((self.steps * n, self.steps * count))
        impulse = [power @ self.b for power in powers[:-1]]
        for k in range(self.steps):
            for j in range(k + 1):
                su[k * n:(k + 1) * n, j * count:(j + 1) * count] = impulse[k - j]
        blocking = np.zeros((self.steps * count, len(blocks) * count))
        start = 0
        for index, length in enumerate(blocks):
            for k in range(start, start + length):
                blocking[k * count:(k + 1) * count, index * count:(index + 1) * count] = np.eye(
                    count)
            start += length
        self.blocking = blocking
        sub = su @ blocking
        variables = len(blocks) * count
        self.variables = variables + 1
        hessian = np.zeros((variables, variables))
        state_gradient = np.zeros((variables, n))
        # Regularisation rows: positions and velocities at every sample.
        for index in range(count):
            for offset, weights in ((0, position_weight), (1, velocity_weight)):
                row = np.zeros(n)
                row[2 * index + offset] = 1.0
                f_rows = _rows(sub, row, n, self.steps)
                e_rows = _rows(sx, row, n, self.steps)
                hessian += weights[index] * f_rows.T @ f_rows
                state_gradient += weights[index] * f_rows.T @ e_rows
        input_weight = np.tile(np.asarray(acceleration_weight, dtype=float), self.steps)
        hessian += blocking.T @ (input_weight[:, None] * blocking)
        # Perceived outputs against their references.
        trust = np.exp(-np.arange(1, self.steps + 1) * self.period / trust_time)
        self._reference_maps = []
        for perception, (start_state, size) in zip(self.perceptions, offsets):
            _, _, c_f, d_f = state_space(perception.model)
            if np.any(d_f != 0.0):
                raise ValueError(f'{perception.name}: the vestibular model must be strictly '
                                 'proper')
            row = np.zeros(n)
            row[start_state:start_state + size] = c_f.ravel()
            f_rows = _rows(sub, row, n, self.steps)
            e_rows = _rows(sx, row, n, self.steps)
            weighted = (perception.weight * trust)[:, None] * f_rows
            hessian += weighted.T @ f_rows
            state_gradient += weighted.T @ e_rows
            self._reference_maps.append(_ReferenceMap(perception, self.period, self.steps,
                                                      weighted.T))
        self.hessian = np.zeros((self.variables, self.variables))
        self.hessian[:variables, :variables] = 0.5 * (hessian + hessian.T)
        self.hessian[-1, -1] = SLACK_QUADRATIC
        self.state_gradient = state_gradient
        self._constraints(sx, sub, n)
        self.lower = np.concatenate([np.tile([-c.max_acceleration for c in self.coordinates],
                                             len(blocks)), [0.0]])
        self.upper = np.concatenate([np.tile([c.max_acceleration for c in self.coordinates],
                                             len(blocks)), [1e3]])

    def _continuous(self):
        count = len(self.coordinates)
        sizes = [state_space(perception.model)[0].shape[0] for perception in self.perceptions]
        n = 2 * count + sum(sizes)
        a = np.zeros((n, n))
        b = np.zeros((n, count))
        for index in range(count):
            a[2 * index, 2 * index + 1] = 1.0
            b[2 * index + 1, index] = 1.0
        offsets = []
        start = 2 * count
        for perception, size in zip(self.perceptions, sizes):
            a_f, b_f, _, _ = state_space(perception.model)
            a[start:start + size, start:start + size] = a_f
            for index in range(count):
                a[start:start + size, 2 * index] += b_f[:, 0] * perception.position[index]
                a[start:start + size, 2 * index + 1] += b_f[:, 0] * perception.velocity[index]
                b[start:start + size, index] += b_f[:, 0] * perception.acceleration[index]
            offsets.append((start, size))
            start += size
        return a, b, offsets

    def _constraints(self, sx, sub, n):
        """Rows ``G z <= h - Gx x0`` at block ends: box, speed and braking chord, both signs."""
        ends = np.cumsum(self.blocks) - 1
        g_rows, gx_rows, bounds = [], [], []
        for index, coordinate in enumerate(self.coordinates):
            chord = coordinate.braking_time
            for weights, bound in (((1.0, 0.0), coordinate.box),
                                   ((0.0, 1.0), coordinate.max_velocity),
                                   ((1.0, chord), coordinate.box)):
                row = np.zeros(n)
                row[2 * index], row[2 * index + 1] = weights
                for sign in (1.0, -1.0):
                    for k in ends:
                        g_rows.append(sign * row @ sub[k * n:(k + 1) * n])
                        gx_rows.append(sign * row @ sx[k * n:(k + 1) * n])
                        bounds.append(bound)
        bounds = np.array(bounds)
        self.constraint_matrix = np.hstack([np.array(g_rows), -bounds[:, None]])
        self.constraint_state = np.array(gx_rows)
        self.constraint_bound = bounds

    # -- per solve --------------------------------------------------------------------------

    def reference_state_size(self, index):
        """Size of the external model state of perception ``index``."""
        return self._reference_maps[index].a.shape[0]

    def qp(self, state, references):
        """The QP of one solve: ``min 1/2 z'Hz + g'z``, ``A z <= b``, ``lower <= z <= upper``.

        Parameters
        ----------
        state : numpy.ndarray, shape (state_size,)
            The channel's state now.
        references : list of (numpy.ndarray, numpy.ndarray)
            Per perception: the external model's state now and the external
            signal over the horizon, shape (1,) (held) or (steps,) (preview).

        Returns
        -------
        hessian, gradient, matrix, upper_bound, lower, upper : numpy.ndarray
        """
        gradient = np.concatenate([self.state_gradient @ state, [SLACK_LINEAR]])
        for reference_map, (model_state, signal_values) in zip(self._reference_maps,
                                                               references):
            gradient[:-1] -= reference_map.gradient(model_state, signal_values)
        bound = self.constraint_bound - self.constraint_state @ state
        return self.hessian, gradient, self.constraint_matrix, bound, self.lower, self.upper

    def plan(self, solution):
        """Per-period accelerations of a solution, shape (steps, inputs)."""
        return (self.blocking @ solution[:-1]).reshape(self.steps, self.inputs)

    def advance(self, state, acceleration):
        """The channel state one period on with ``acceleration`` held."""
        return self.a @ state + self.b @ acceleration


class _ReferenceMap:
    """Perceived reference over the horizon of an external signal, as a gradient term."""

    def __init__(self, perception, period, steps, weighted_rows):
        a, b, c, _ = discrete_state_space(perception.model, period)
        self.a, self.b, self.c = a, b, c
        free = []
        forced = np.zeros((steps, steps))
        power = np.eye(a.shape[0])
        markov = []
        for _ in range(steps):
            markov.append((c @ power @ b).item())
            power = a @ power
            free.append((c @ power).ravel())
        for k in range(steps):
            forced[k, :k + 1] = markov[k::-1]
        self.free = weighted_rows @ np.array(free)             # (variables, states)
        self.forced = weighted_rows @ forced                   # (variables, steps)
        self.held = self.forced.sum(axis=1)                    # the signal held constant

    def gradient(self, model_state, signal_values):
        if len(signal_values) == 1:
            return self.free @ model_state + self.held * signal_values[0]
        return self.free @ model_state + self.forced @ signal_values

    def advance(self, model_state, value):
        return self.a @ model_state + self.b[:, 0] * value


def _rows(prediction, row, n, steps):
    """``row`` applied to every predicted state: shape (steps, columns)."""
    return np.einsum('j,kjc->kc', row, prediction.reshape(steps, n, -1))


def _zoh(a, b, period):
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a
    block[:n, n:] = b
    exponential = linalg.expm(block * period)
    return exponential[:n, :n], exponential[:n, n:]


def admissible_acceleration(position, velocity, coordinate, period):
    """Interval of accelerations held over ``period`` that keep a coordinate recoverable.

    The next state must satisfy ``|q| <= box``, ``|q'| <= max_velocity``,
    ``|q''| <= max_acceleration`` and the braking chord ``|q + T q'| <= box``
    with ``T = max_velocity / max_acceleration``: with it, full braking
    stops the coordinate inside its box (``q'^2 / (2 a_max) <= T |q'|``),
    and from any state of that set full braking (or stopping within the
    period) stays in the set, so the interval is never empty there.

    Returns
    -------
    (float, float)
        ``(low, high)`` [m/s^2 or rad/s^2].
    """
    h = period
    limit = coordinate.max_acceleration
    chord = coordinate.braking_time
    low, high = -limit, limit
    # speed
    low = max(low, (-coordinate.max_velocity - velocity) / h)
    high = min(high, (coordinate.max_velocity - velocity) / h)
    # position and chord: q + v h + a h^2/2 (+ T (v + a h))
    for gain_v, gain_a in ((h, 0.5 * h * h), (h + chord, 0.5 * h * h + chord * h)):
        free = position + gain_v * velocity
        high = min(high, (coordinate.box - free) / gain_a)
        low = max(low, (-coordinate.box - free) / gain_a)
    if low > high:
        # Outside the set (rounding, or a state handed over from elsewhere): brake.
        braking = -math.copysign(min(limit, abs(velocity) / h), velocity)
        return braking, braking
    return low, high
