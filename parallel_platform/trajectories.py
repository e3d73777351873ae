"""Sampled reference trajectories of the endplate: from accelerations, steps, sines, holds."""

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from parallel_platform.control import check_reference, DesiredState, ReferenceRejected
from parallel_platform.model import HEAVE


@dataclass(frozen=True)
class ReferenceTrajectory:
    """Sampled reference motion of the endplate, base frame (see README, "Conventions").

    Attributes
    ----------
    time : numpy.ndarray, shape (n,)
        Sample instants from 0 [s].
    position : numpy.ndarray, shape (n, 3)
        Endplate origin [m].
    rotation : numpy.ndarray, shape (n, 3, 3)
        Endplate orientation (endplate to base).
    twist : numpy.ndarray, shape (n, 6)
        ``[v, w]`` [m/s, rad/s].
    acceleration : numpy.ndarray, shape (n, 6)
        Classical ``[dv/dt, dw/dt]`` [m/s^2, rad/s^2].
    """

    time: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    twist: np.ndarray
    acceleration: np.ndarray

    def __len__(self):
        return len(self.time)

    @property
    def period(self):
        """Sample period [s]."""
        return float(self.time[1] - self.time[0])

    def state(self, index):
        """The reference at sample ``index`` as a ``DesiredState``."""
        return DesiredState(self.position[index], self.rotation[index], self.twist[index],
                            self.acceleration[index])


def acceleration_trajectory(accelerations, rate, start_position, start_rotation=None):
    """Reference from sampled accelerations, integrated as a zero-order hold from rest.

    The accelerations are held over each period (the way the loop applies
    them): ``v_{k+1} = v_k + a_k T`` and ``p_{k+1} = p_k + v_k T + a_k T^2 / 2``,
    exact for the linear part; the orientation advances by
    ``R_{k+1} = exp(w_k T + alpha_k T^2 / 2) R_k`` (base-frame increments,
    exact for a fixed rotation axis). Use it for identification inputs such as
    M-sequences on one axis.

    Parameters
    ----------
    accelerations : numpy.ndarray, shape (n, 6)
        Classical ``[dv/dt, dw/dt]`` per sample, base-frame axes [m/s^2, rad/s^2].
    rate : float
        Sample rate [Hz].
    start_position : numpy.ndarray, shape (3,)
        Position at rest at sample 0 [m].
    start_rotation : numpy.ndarray, shape (3, 3), optional
        Orientation at sample 0 (identity when omitted).

    Returns
    -------
    ReferenceTrajectory
    """
    accelerations = np.asarray(accelerations, dtype=float)
    count = len(accelerations)
    period = 1.0 / rate
    twist = np.zeros((count, 6))
    twist[1:] = np.cumsum(accelerations[:-1], axis=0) * period
    position = np.empty((count, 3))
    position[0] = start_position
    increments = twist[:-1, :3] * period + 0.5 * accelerations[:-1, :3] * period ** 2
    position[1:] = position[0] + np.cumsum(increments, axis=0)
    rotation = np.empty((count, 3, 3))
    rotation[0] = np.eye(3) if start_rotation is None else start_rotation
    turns = twist[:-1, 3:] * period + 0.5 * accelerations[:-1, 3:] * period ** 2
    for index, turn in enumerate(turns):
        rotation[index + 1] = pin.exp3(turn) @ rotation[index]
    return ReferenceTrajectory(np.arange(count) * period, position, rotation, twist,
                               accelerations.copy())


def heave_step_accelerations(levels, durations, rate, rest_before=0.1, rest_after=0.4):
    """Piecewise-constant heave accelerations, one row per sample, zero on the other axes.

    Parameters
    ----------
    levels : sequence of float
        Vertical accelerations [m/s^2], e.g. ``(10.0, -10.0)`` (seed Figure 6).
    durations : sequence of float
        How long each level lasts [s].
    rate : float
        Sample rate [Hz] (the control rate).
    rest_before, rest_after : float
        At rest before the first level, and holding after the last one [s].

    Returns
    -------
    numpy.ndarray, shape (n, 6)
        ``[dv/dt, dw/dt]`` per sample, base-frame axes [m/s^2, rad/s^2].
    """
    segments = [(0.0, rest_before)] + list(zip(levels, durations)) + [(0.0, rest_after)]
    heave = np.concatenate([np.full(int(round(duration * rate)), float(level))
                            for level, duration in segments])
    accelerations = np.zeros((len(heave), 6))
    accelerations[:, HEAVE] = heave
    return accelerations


def vertical_acceleration_steps(levels, durations, rate, start_position, rest_before=0.1,
                                rest_after=0.4):
    """Heave reference from piecewise-constant accelerations, integrated exactly.

    Parameters
    ----------
    levels : sequence of float
        Vertical accelerations [m/s^2], e.g. ``(10.0, -10.0)`` (seed Figure 6).
    durations : sequence of float
        How long each level lasts [s], e.g. ``(0.1, 0.1)``.
    rate : float
        Sample rate [Hz] (the control rate).
    start_position : numpy.ndarray, shape (3,)
        Endplate position at rest before the first step [m]; orientation identity.
    rest_before, rest_after : float
        At rest before the first level, and holding after the last one [s].

    Returns
    -------
    ReferenceTrajectory
        Position and velocity are the exact integrals of the steps, so the
        three signals are consistent at the sample instants; the acceleration
        at sample ``k`` is the level acting on ``[t_k, t_{k+1})``.
    """
    accelerations = heave_step_accelerations(levels, durations, rate, rest_before, rest_after)
    return acceleration_trajectory(accelerations, rate, start_position)


def check_trajectory(platform, reference):
    """Reject a reference with any sample outside the workspace (or not finite).

    Raises
    ------
    parallel_platform.control.ReferenceRejected
        Naming the first offending sample time and the reason.
    """
    for index in range(len(reference)):
        try:
            check_reference(platform, reference.state(index))
        except ReferenceRejected as error:
            raise ReferenceRejected(f'reference at t = {reference.time[index]:.4f} s: '
                                    f'{error}') from error


def _smooth_ramp(time, duration):
    """C2 ramp from 0 to 1 over ``duration`` and its first two derivatives."""
    if duration <= 0.0:
        return np.ones_like(time), np.zeros_like(time), np.zeros_like(time)
    s = np.clip(time / duration, 0.0, 1.0)
    inside = (time > 0.0) & (time < duration)
    value = s ** 3 * (10.0 - 15.0 * s + 6.0 * s ** 2)
    first = np.where(inside, 30.0 * s ** 2 * (1.0 - s) ** 2 / duration, 0.0)
    second = np.where(inside, 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / duration ** 2, 0.0)
    return value, first, second


def sine_trajectory(home_position, amplitudes, frequencies, duration, rate, phases=None,
                    ramp_duration=0.5):
    """Smooth 6-DOF sine motion about a pose, faded in from rest.

    Each axis ``i`` (surge, sway, heave, roll, pitch, yaw) follows
    ``e(t) A_i sin(2 pi f_i t + phase_i)`` with a C2 fade-in ``e`` over
    ``ramp_duration``. The rotation is ``exp(r(t))`` of the rotation vector
    ``r`` made of the three angular axes; the angular velocity is
    ``J_l(r) r_dot`` (left Jacobian of SO(3)) and the angular acceleration its
    central difference (step 1e-5 s, error far below 1e-6 rad/s^2).

    Parameters
    ----------
    home_position : numpy.ndarray, shape (3,)
        Centre of the motion [m]; the centre orientation is identity.
    amplitudes : numpy.ndarray, shape (6,)
        [m, m, m, rad, rad, rad].
    frequencies : numpy.ndarray, shape (6,)
        [Hz].
    duration, rate : float
        [s], [Hz].
    phases : numpy.ndarray, shape (6,), optional
        [rad]; zero when omitted (the motion then starts at rest at the centre).
    ramp_duration : float
        Fade-in time [s].

    Returns
    -------
    ReferenceTrajectory
    """
    amplitudes = np.asarray(amplitudes, dtype=float)
    omega = 2.0 * np.pi * np.asarray(frequencies, dtype=float)
    phases = np.zeros(6) if phases is None else np.asarray(phases, dtype=float)
    count = int(round(duration * rate))
    time = np.arange(count) / rate

    def axes(t):
        envelope, envelope_rate, envelope_acceleration = _smooth_ramp(t, ramp_duration)
        angle = omega * t[:, None] + phases
        wave = amplitudes * np.sin(angle)
        wave_rate = amplitudes * omega * np.cos(angle)
        wave_acceleration = -amplitudes * omega ** 2 * np.sin(angle)
        value = envelope[:, None] * wave
        rate_ = envelope_rate[:, None] * wave + envelope[:, None] * wave_rate
        acceleration = (envelope_acceleration[:, None] * wave
                        + 2.0 * envelope_rate[:, None] * wave_rate
                        + envelope[:, None] * wave_acceleration)
        return value, rate_, acceleration

    def angular_velocity(t):
        value, rate_, _ = axes(t)
        return np.array([pin.Jexp3(-r) @ r_dot for r, r_dot in zip(value[:, 3:], rate_[:, 3:])])

    value, rate_, acceleration = axes(time)
    step = 1e-5
    angular = angular_velocity(time)
    angular_acceleration = (angular_velocity(time + step)
                            - angular_velocity(time - step)) / (2.0 * step)
    position = np.asarray(home_position, dtype=float) + value[:, :3]
    rotation = np.array([pin.exp3(r) for r in value[:, 3:]])
    twist = np.concatenate([rate_[:, :3], angular], axis=1)
    accelerations = np.concatenate([acceleration[:, :3], angular_acceleration], axis=1)
    return ReferenceTrajectory(time, position, rotation, twist, accelerations)


def hold_trajectory(position, rotation, duration, rate):
    """Stand still at a pose for ``duration`` [s]."""
    count = int(round(duration * rate))
    return ReferenceTrajectory(np.arange(count) / rate,
                               np.tile(np.asarray(position, dtype=float), (count, 1)),
                               np.tile(np.asarray(rotation, dtype=float), (count, 1, 1)),
                               np.zeros((count, 6)), np.zeros((count, 6)))
