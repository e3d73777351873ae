"""References between their samples: a sample's pose, twist and acceleration carried on in time.

A reference stream (pose, twist, acceleration at one stamp) arrives at its source's rate, slower
than the loop; `reference_at` gives the loop the reference of any instant after a sample by the
reference integrator's own law, and `ReferenceSamples` keeps a stream's recent samples.
"""

import bisect

import numpy as np
import pinocchio as pin

from parallel_platform.control import DesiredState

#: Longest time a sample is carried on [s]: past it the reference rests where it got to (a
#: stream of 20 Hz, the slowest telemetry, has a sample every 0.05 s).
EXTRAPOLATION_LIMIT = 0.1


def reference_at(sample, elapsed, limit=EXTRAPOLATION_LIMIT):
    """The reference ``elapsed`` seconds after ``sample``, its acceleration held.

    The law of `parallel_platform.reference.ReferenceIntegrator` over one step of
    ``elapsed``: ``p = p0 + v0 t + a t^2 / 2``, ``v = v0 + a t``,
    ``R = exp(w0 t + dw t^2 / 2) R0`` (base-frame increment), ``w = w0 + dw t``, the
    acceleration unchanged. A source whose acceleration is held between its samples
    (the washout, the profiles, `trajectories.acceleration_trajectory`) is reproduced
    exactly, the rotation exactly about a fixed axis.

    Parameters
    ----------
    sample : parallel_platform.control.DesiredState
        The newest reference sample at or before the instant, base frame.
    elapsed : float
        Time from the sample to the instant [s]; negative counts as 0.
    limit : float
        Longest ``elapsed`` carried on [s]; later the reference rests at the pose of
        ``limit``, twist and acceleration zero (a stream that stopped stops the
        reference instead of running it away).

    Returns
    -------
    parallel_platform.control.DesiredState
        Pose, twist and acceleration consistent with each other; the sample itself at 0.

    Examples
    --------
    >>> import numpy as np
    >>> start = DesiredState(np.zeros(3), np.eye(3), np.zeros(6), np.array([0, 0, 2.0, 0, 0, 0]))
    >>> later = reference_at(start, 0.05)
    >>> round(float(later.position[2]), 9), round(float(later.twist[2]), 9)
    (0.0025, 0.1)
    """
    elapsed = max(0.0, float(elapsed))
    resting = elapsed > limit
    if elapsed == 0.0:
        return sample
    t = min(elapsed, limit)
    twist = np.asarray(sample.twist, dtype=float)
    acceleration = np.asarray(sample.acceleration, dtype=float)
    position = np.asarray(sample.position, dtype=float) + twist[:3] * t \
        + 0.5 * acceleration[:3] * t * t
    rotation = pin.exp3(twist[3:] * t + 0.5 * acceleration[3:] * t * t) \
        @ np.asarray(sample.rotation, dtype=float)
    if resting:
        return DesiredState(position, rotation, np.zeros(6), np.zeros(6))
    return DesiredState(position, rotation, twist + acceleration * t, acceleration.copy())


def at_rest(sample):
    """The pose of ``sample`` with zero twist and acceleration."""
    return DesiredState(np.asarray(sample.position, dtype=float),
                        np.asarray(sample.rotation, dtype=float), np.zeros(6), np.zeros(6))


def hold_between(samples, sample_period, steps):
    """What a loop ``steps`` times faster than the samples sees of them: `reference_at`.

    Parameters
    ----------
    samples : sequence of parallel_platform.control.DesiredState
        One reference per sample period, in order.
    sample_period : float
        Time between the samples ``T`` [s].
    steps : int
        Loop periods per sample period (``T / h``).

    Returns
    -------
    list of parallel_platform.control.DesiredState
        ``len(samples) * steps`` references, the one at ``j T + i h`` being
        ``reference_at(samples[j], i h)``: the offline runner's reference equal to
        what the graph's consumers take from a stream of these samples.
    """
    if int(steps) != steps or steps < 1:
        raise ValueError(f'steps must be a positive integer, got {steps!r}')
    step = float(sample_period) / int(steps)
    return [reference_at(sample, index * step) for sample in samples
            for index in range(int(steps))]


class ReferenceSamples:
    """A reference stream's recent samples by stamp [ns], and the reference between them.

    Parameters
    ----------
    capacity : int
        Samples kept (the oldest go first).
    limit : float
        `reference_at`'s extrapolation limit [s].

    Notes
    -----
    Lockstep needs a rule that does not depend on when messages arrive: the
    reference of stamp ``t`` is taken once the stream holds a sample stamped at
    or after ``t`` (:meth:`covers`), which, the stream being in order, proves
    that every sample up to ``t`` is in. A publisher therefore sends, at each
    clock tick, its samples up to the first one at or after the consumers' next
    stamp; it need not start at zero nor publish every loop period: stamps
    before its first sample get that sample's pose at rest.

    Examples
    --------
    >>> import numpy as np
    >>> samples = ReferenceSamples()
    >>> samples.add(0, DesiredState(np.zeros(3), np.eye(3), np.array([1.0, 0, 0, 0, 0, 0])))
    >>> samples.covers(1_000_000), float(samples.at(4_000_000).position[0])
    (False, 0.004)
    """

    def __init__(self, capacity=64, limit=EXTRAPOLATION_LIMIT):
        self.capacity = int(capacity)
        self.limit = float(limit)
        self.stamps = []
        self.states = []
        #: References answered past the extrapolation limit (held at rest).
        self.held = 0

    def add(self, stamp, state):
        """Insert a sample (a repeated stamp replaces the earlier one)."""
        stamp = int(stamp)
        index = bisect.bisect_left(self.stamps, stamp)
        if index < len(self.stamps) and self.stamps[index] == stamp:
            self.states[index] = state
            return
        self.stamps.insert(index, stamp)
        self.states.insert(index, state)
        if len(self.stamps) > self.capacity:
            del self.stamps[0], self.states[0]

    def newest_stamp(self):
        """The newest stamp [ns], or None."""
        return self.stamps[-1] if self.stamps else None

    def covers(self, stamp):
        """Whether a sample at or after ``stamp`` [ns] is in (lockstep: every one up to it is)."""
        return bool(self.stamps) and self.stamps[-1] >= stamp

    def at(self, stamp):
        """The reference at ``stamp`` [ns]: `reference_at` of the newest sample not after it.

        Before the first sample the first sample's pose at rest; None while empty.
        """
        if not self.stamps:
            return None
        index = bisect.bisect_right(self.stamps, stamp)
        if index == 0:
            return at_rest(self.states[0])
        elapsed = (stamp - self.stamps[index - 1]) * 1e-9
        if elapsed > self.limit:
            self.held += 1
        return reference_at(self.states[index - 1], elapsed, self.limit)
