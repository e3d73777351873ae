"""Built-in reference profiles of the driving simulator: hold, the seed's steps, a sine."""

from dataclasses import dataclass

import numpy as np

from parallel_platform.trajectories import (acceleration_trajectory, hold_trajectory,
                                            sine_trajectory)

#: Profile names accepted by :func:`make_profile`.
PROFILES = ('hold', 'seed_steps', 'sine')
#: The seed's Figure 7 heave steps [m/s^2] and their durations [s].
SEED_STEP_LEVELS = (5.0, -5.0)
SEED_STEP_DURATIONS = (0.2, 0.2)


@dataclass(frozen=True)
class ReferenceProfile:
    """A reference motion sampled at its rate: a lead-in, then a loop repeated forever.

    Pose, twist and acceleration are mutually consistent at every sample
    (the acceleration at sample ``k`` acts on ``[t_k, t_k+1)``), also across
    the loop's seam, which returns to the loop's first state.

    Attributes
    ----------
    name : str
    lead : parallel_platform.trajectories.ReferenceTrajectory
        Played once from time 0.
    loop : parallel_platform.trajectories.ReferenceTrajectory
        Played after the lead, repeated.
    """

    name: str
    lead: object
    loop: object

    @property
    def period(self):
        """Sample period [s]."""
        return self.loop.period

    def index(self, time):
        """Sample index at ``time`` [s] from the profile's start (0 before it)."""
        return max(0, int(round(time / self.period)))

    def state(self, index):
        """The reference at sample ``index`` (`DesiredState`, base frame)."""
        lead = len(self.lead)
        if index < lead:
            return self.lead.state(index)
        return self.loop.state((index - lead) % len(self.loop))

    def state_at(self, time):
        """The reference at ``time`` [s] from the profile's start."""
        return self.state(self.index(time))

    def start_state(self):
        """The pose at rest where the profile starts."""
        return self.state(0)


def _seed_steps(home, rate):
    """Home -> half the travel below it, then the seed's steps up and mirrored back down."""
    travel = 0.0
    velocity = 0.0
    for level, duration in zip(SEED_STEP_LEVELS, SEED_STEP_DURATIONS):
        travel += velocity * duration + 0.5 * level * duration ** 2
        velocity += level * duration
    # Lead-in: one sine period of acceleration over 1 s (zero net velocity), scaled to end at
    # rest half the travel below home, then 0.5 s of rest.
    samples = int(round(rate))
    shape = -np.sin(2.0 * np.pi * np.arange(samples) / samples)
    lead_acceleration = np.zeros((samples + int(round(0.5 * rate)), 6))
    lead_acceleration[:samples, 2] = shape
    unit = acceleration_trajectory(lead_acceleration, rate, np.zeros(3))
    lead_acceleration *= -0.5 * travel / unit.position[-1, 2]
    lead = acceleration_trajectory(lead_acceleration, rate, home)
    start = lead.position[-1]
    segment = []
    for sign in (1.0, -1.0):
        for level, duration in zip(SEED_STEP_LEVELS, SEED_STEP_DURATIONS):
            segment.append(np.full(int(round(duration * rate)), sign * level))
        segment.append(np.zeros(int(round(0.6 * rate))))
    loop_acceleration = np.zeros((sum(len(part) for part in segment), 6))
    loop_acceleration[:, 2] = np.concatenate(segment)
    loop = acceleration_trajectory(loop_acceleration, rate, start)
    return lead, loop


def make_profile(name, home_position, rate, amplitude=None, frequency=0.5):
    """A built-in profile about a home pose.

    Parameters
    ----------
    name : {'hold', 'seed_steps', 'sine'}
        ``hold``: stand still at home. ``seed_steps``: a 1 s lead-in to 0.1 m
        below home, then the seed's Figure 7 heave steps (+5 m/s^2 for
        0.2 s, -5 m/s^2 for 0.2 s) up to 0.1 m above home, 0.6 s of rest, the
        mirrored steps back down and 0.6 s of rest, repeated (2 s a loop).
        ``sine``: a heave sine of ``amplitude`` faded in over 0.5 s.
    home_position : numpy.ndarray, shape (3,)
        Base frame [m]; orientation identity.
    rate : float
        Sample rate [Hz]: the reference rate at which the profile is published
        (`parallel_platform.reference_sampling.reference_at` carries each sample on
        to the control periods in between, exactly, the acceleration being held);
        ``seed_steps``' edges (0.2 s and 0.6 s apart after a 1.5 s lead-in) fall
        on samples at any rate with 0.1 s a whole number of periods (100, 250 Hz).
    amplitude : numpy.ndarray, shape (6,), optional
        For ``sine``: [m, m, m, rad, rad, rad]; 0.05 m heave when omitted.
    frequency : float
        For ``sine`` [Hz]; rounded so that a period is a whole number of samples.

    Returns
    -------
    ReferenceProfile

    Raises
    ------
    ValueError
        For an unknown name.
    """
    home = np.asarray(home_position, dtype=float)
    if name == 'hold':
        return ReferenceProfile(name, hold_trajectory(home, np.eye(3), 0.0, rate),
                                hold_trajectory(home, np.eye(3), 1.0, rate))
    if name == 'seed_steps':
        return ReferenceProfile(name, *_seed_steps(home, rate))
    if name == 'sine':
        if amplitude is None:
            amplitude = np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0])
        samples = max(2, int(round(rate / frequency)))
        frequency = rate / samples
        ramp = 0.5
        lead_samples = int(round(ramp * rate))
        whole = sine_trajectory(home, amplitude, np.full(6, frequency),
                                (lead_samples + samples) / rate, rate, ramp_duration=ramp)
        lead = _slice(whole, 0, lead_samples)
        loop = _slice(whole, lead_samples, lead_samples + samples)
        return ReferenceProfile(name, lead, loop)
    raise ValueError(f'profile must be one of {", ".join(PROFILES)}, got {name!r}')


def _slice(trajectory, start, stop):
    return type(trajectory)(trajectory.time[start:stop] - trajectory.time[start],
                            trajectory.position[start:stop], trajectory.rotation[start:stop],
                            trajectory.twist[start:stop], trajectory.acceleration[start:stop])
