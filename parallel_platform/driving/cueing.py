"""Classical washout motion cueing: vehicle specific force and rates to platform references."""

import itertools
import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin
from scipy import linalg, signal

from parallel_platform.config import ConfigError
from parallel_platform.control import DesiredState
from parallel_platform.driving.motion import STANDARD_GRAVITY
from parallel_platform.kinematics import KinematicsError, PlatformKinematics

#: Impulse-response length, in multiples of the slowest time constant, over
#: which the L1 norms bounding the excursions are summed.
_IMPULSE_TIME_CONSTANTS = 60.0


def _polynomial(*factors):
    result = np.array([1.0])
    for factor in factors:
        result = np.polymul(result, factor)
    return result


def translation_filter(channel, axis):
    """Continuous ``(num, den)`` from scaled vehicle acceleration to platform acceleration.

    ``s^2 / (s^2 + 2 zeta w s + w^2)``, times ``s / (s + w_b)`` for the third
    order (unit gain: the scale is applied before the clip); the platform
    position is this over ``s^2``.
    """
    omega = channel.washout_frequency[axis]
    zeta = channel.damping_ratio[axis]
    second = [1.0, 2.0 * zeta * omega, omega ** 2]
    if channel.order == 3:
        return (np.array([1.0, 0.0, 0.0, 0.0]),
                _polynomial(second, [1.0, channel.return_frequency[axis]]))
    return np.array([1.0, 0.0, 0.0]), np.array(second)


def rotation_filter(channel, axis):
    """Continuous ``(num, den)`` from scaled vehicle rate to platform angular acceleration.

    The rate goes through ``s^2 / (s^2 + 2 zeta w s + w^2)`` and the smoothing
    low-pass ``w_c / (s + w_c)``; the angular acceleration is ``s`` times
    that, still proper. The platform angle is this over ``s^2``.
    """
    omega = channel.washout_frequency[axis]
    zeta = channel.damping_ratio[axis]
    smoothing = channel.smoothing_frequency
    return (smoothing * np.array([1.0, 0.0, 0.0, 0.0]),
            _polynomial([1.0, 2.0 * zeta * omega, omega ** 2], [1.0, smoothing]))


def _discretise(filters, period):
    """Tustin-discretised ``(b, a)`` of each filter."""
    result = []
    for numerator, denominator in filters:
        b, a, _ = signal.cont2discrete((numerator, denominator), period, method='bilinear')
        result.append((np.ravel(b), np.ravel(a)))
    return result


def _stacked_state_space(discrete_filters):
    """Discrete filters stacked block-diagonally: ``(A, B, C, D)``, one input and output each."""
    blocks = [signal.tf2ss(b, a) for b, a in discrete_filters]
    a_matrix = linalg.block_diag(*(block[0] for block in blocks))
    b_matrix = linalg.block_diag(*(block[1] for block in blocks))
    c_matrix = linalg.block_diag(*(block[2] for block in blocks))
    d_matrix = np.diag([float(block[3].ravel()[0]) for block in blocks])
    return a_matrix, b_matrix, c_matrix, d_matrix


def integrated_impulse_l1(b, a, period, steps):
    """L1 norm of the position response of one channel to a unit input sample [unit s^2].

    The position is the filter output integrated twice the way
    :class:`ClassicalWashout` integrates it (``v += a h``,
    ``p += v h + a h^2 / 2``), so ``sum_k |p_k|`` times the input bound
    bounds ``|p|`` for every input history: the channel is linear after
    the clip.
    """
    impulse = np.zeros(steps)
    impulse[0] = 1.0
    acceleration = signal.lfilter(b, a, impulse)
    velocity = period * np.concatenate([[0.0], np.cumsum(acceleration)[:-1]])
    position = np.cumsum(velocity * period + 0.5 * acceleration * period ** 2)
    return float(np.sum(np.abs(position)))


def _cross(first, second):
    """Cross product of two 3-vectors (``numpy.cross`` costs ten times more at this size)."""
    ax, ay, az = first
    bx, by, bz = second
    return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])


def euler_rates_to_angular_velocity(angles, rates, accelerations):
    """Angular velocity and acceleration (base-frame axes) of ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    Parameters
    ----------
    angles, rates, accelerations : numpy.ndarray, shape (3,)
        Roll, pitch, yaw and their first and second time derivatives
        [rad, rad/s, rad/s^2].

    Returns
    -------
    omega, omega_dot : numpy.ndarray, shape (3,)
        ``w = yaw' e_z + pitch' u_y + roll' u_x`` with ``u_y = Rz e_y``,
        ``u_x = Rz Ry e_x``; ``w'`` adds the rotation of ``u_y`` by
        ``yaw' e_z`` and of ``u_x`` by ``yaw' e_z + pitch' u_y``.
    """
    _, pitch, yaw = angles
    roll_rate, pitch_rate, yaw_rate = rates
    cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
    cos_pitch, sin_pitch = math.cos(pitch), math.sin(pitch)
    axis_z = np.array([0.0, 0.0, 1.0])
    axis_y = np.array([-sin_yaw, cos_yaw, 0.0])
    axis_x = np.array([cos_yaw * cos_pitch, sin_yaw * cos_pitch, -sin_pitch])
    omega = yaw_rate * axis_z + pitch_rate * axis_y + roll_rate * axis_x
    partial = yaw_rate * axis_z + pitch_rate * axis_y
    omega_dot = (accelerations[2] * axis_z + accelerations[1] * axis_y
                 + accelerations[0] * axis_x
                 + pitch_rate * yaw_rate * _cross(axis_z, axis_y)
                 + roll_rate * _cross(partial, axis_x))
    return omega, omega_dot


class WashoutParts(NamedTuple):
    """The washout's reference of one period before the parts are summed (Euler coordinates).

    Attributes
    ----------
    coordinates, rates, accelerations : numpy.ndarray, shape (6,)
        The high-pass part ``[x, y, z, roll, pitch, yaw]`` and its first and
        second derivatives [m, rad; /s; /s^2], tilt not included.
    tilt, tilt_rate, tilt_acceleration : numpy.ndarray, shape (2,)
        The tilt-coordination part ``[roll, pitch]`` [rad, rad/s, rad/s^2].
    """

    coordinates: np.ndarray
    rates: np.ndarray
    accelerations: np.ndarray
    tilt: np.ndarray
    tilt_rate: np.ndarray
    tilt_acceleration: np.ndarray


def check_excursion_box(kinematics, bounds, workspace, name):
    """Raise ConfigError unless all 3^6 corners of the box ``home +- bounds`` pass the IK checks.

    Parameters
    ----------
    kinematics : parallel_platform.kinematics.PlatformKinematics
    bounds : numpy.ndarray, shape (6,)
        Half-widths ``[x, y, z, roll, pitch, yaw]`` about home [m, rad]; the
        corners' orientations are ``Rz(yaw) Ry(pitch) Rx(roll)``.
    workspace : parallel_platform.driving.cueing_config.WorkspaceCheck
        Crank-angle margin and largest cond(S) at every corner.
    name : str
        The configuration the box belongs to, for the error.
    """
    platform = kinematics.platform
    lower, upper = platform.actuator.angle_limits
    margin = workspace.crank_angle_margin
    for signs in itertools.product((-1.0, 0.0, 1.0), repeat=6):
        offset = np.array(signs) * bounds
        position = platform.home_position + offset[:3]
        rotation = pin.rpy.rpyToMatrix(*offset[3:])
        try:
            angles = kinematics.crank_angles(position, rotation)
        except KinematicsError as error:
            raise ConfigError(f'{name}: excursion corner {np.round(offset, 3).tolist()} is '
                              f'unreachable: {error}') from error
        if np.any(angles < lower + margin) or np.any(angles > upper - margin):
            raise ConfigError(
                f'{name}.workspace.crank_angle_margin_deg: crank angles '
                f'{np.round(np.rad2deg(angles), 1).tolist()} deg at excursion corner '
                f'{np.round(offset, 3).tolist()} come within the margin of the limits')
        condition = np.linalg.cond(kinematics.actuator_jacobian(position, rotation, angles))
        if condition > workspace.max_condition:
            raise ConfigError(f'{name}.workspace.max_condition: cond(S) {condition:.1f} at '
                              f'excursion corner {np.round(offset, 3).tolist()}')


def platform_reference(platform, kinematics, coordinates, rates, accelerations, source):
    """A cue's pose coordinates and their rates as the platform reference, crank limits checked.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    kinematics : parallel_platform.kinematics.PlatformKinematics
    coordinates, rates, accelerations : numpy.ndarray, shape (6,)
        Offset from home and roll-pitch-yaw angles, their rates and accelerations
        [m, rad, m/s, rad/s, m/s^2, rad/s^2].
    source : str
        What made the cue, for the error message.

    Returns
    -------
    reference : parallel_platform.control.DesiredState
        The pose with the base-frame twist and acceleration of the Euler rates.
    margin : float
        Smallest distance of a crank from its limits [rad].

    Raises
    ------
    parallel_platform.kinematics.KinematicsError
        If a crank is at or beyond its limit.
    """
    rotation = pin.rpy.rpyToMatrix(*coordinates[3:])
    omega, omega_dot = euler_rates_to_angular_velocity(coordinates[3:], rates[3:],
                                                       accelerations[3:])
    position = platform.home_position + coordinates[:3]
    angles = kinematics.crank_angles(position, rotation)
    lower, upper = platform.actuator.angle_limits
    margin = float(min(np.min(angles - lower), np.min(upper - angles)))
    if margin <= 0.0:
        raise KinematicsError(f'{source} pose outside the crank limits (margin '
                              f'{math.degrees(margin):.2f} deg)')
    return DesiredState(position, rotation, np.concatenate([rates[:3], omega]),
                        np.concatenate([accelerations[:3], omega_dot])), margin


class ClassicalWashout:
    """Classical washout with tilt coordination, inside the platform's workspace by construction.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
        The platform; its home pose is neutral and its inverse kinematics
        checks the workspace.
    config : parallel_platform.driving.cueing_config.CueingConfig
        A preset from :func:`parallel_platform.driving.cueing_config.load_cueing_config`.
    period : float
        Step period [s] (the control period, e.g. 0.001).

    Raises
    ------
    parallel_platform.config.ConfigError
        If the excursions that the preset can produce do not fit the
        platform's workspace with the configured margins.

    Notes
    -----
    Frames. The vehicle frame is x forward, y left, z up (ISO 8855). The
    driver sits facing the base frame's +x, so at home the vehicle axes are
    the base (and endplate) axes: vehicle surge, sway, heave map to base x,
    y, z and vehicle roll, pitch, yaw rates to rotations about base x, y, z.
    The specific force is what an accelerometer in the vehicle reads,
    ``R_v^T (a_v - g)``: at rest on level ground ``[0, 0, +9.81]``.

    Per step, with ``f`` and ``w`` the vehicle's specific force and rate:

    1. acceleration ``a = f - [0, 0, 9.81]``, scaled and clipped per axis,
       high-passed (second or third order); the platform translation is its
       double integral (``p += v h + a h^2/2``, ``v += a h``, the scheme of
       :class:`parallel_platform.reference.ReferenceIntegrator`), so pose,
       twist and acceleration agree exactly;
    2. rate ``w`` scaled, clipped, high-passed (second order) and smoothed;
       the filter's output is the Euler-angle acceleration, integrated alike;
    3. tilt: targets ``pitch* = -asin(k f_x / g)``, ``roll* = asin(k f_y / g)``
       (clipped to ``max_tilt``) are followed by a critically damped
       second-order low-pass whose rate is held within ``rate_limit``: the
       angular acceleration is clipped so that the next rate stays inside.
       Tilting by ``theta`` shows ``-g sin(theta)`` of surge specific force
       in the endplate frame (``R^T [0, 0, g]``), as braking does;
    4. orientation ``Rz(yaw) Ry(pitch) Rx(roll)`` of the summed angles, with
       angular velocity and acceleration from the Euler rates.

    The channels are linear after the input clip, so each pose coordinate is
    bounded by the clip times the L1 norm of its impulse response (plus
    ``max_tilt`` on roll and pitch). The constructor checks that box, corner
    by corner, with the platform's inverse kinematics (crank angles inside
    their limits by the margin, S well conditioned, inside the design
    workspace); every step checks its own pose again
    (:attr:`smallest_crank_margin`).
    """

    def __init__(self, platform, config, period):
        if not period > 0.0:
            raise ValueError(f'period must be > 0, got {period!r}')
        self.platform = platform
        self.config = config
        self.period = float(period)
        self.kinematics = PlatformKinematics(platform)
        self.gravity = float(np.linalg.norm(platform.gravity)) or STANDARD_GRAVITY
        filters = ([translation_filter(config.translation, axis) for axis in range(3)]
                   + [rotation_filter(config.rotation, axis) for axis in range(3)])
        self._discrete_filters = _discretise(filters, self.period)
        self._a, self._b, self._c, self._d = _stacked_state_space(self._discrete_filters)
        self._input_limit = np.concatenate([config.translation.input_limit,
                                            config.rotation.input_limit])
        self._input_scale = np.concatenate([config.translation.scale, config.rotation.scale])
        self.bounds = self._excursion_bounds()
        self._check_workspace()
        self.reset()

    # -- construction-time guarantees ----------------------------------------------------------

    def _excursion_bounds(self):
        """Largest ``|pose coordinate|`` any input can produce, ``[x, y, z, roll, pitch, yaw]``."""
        slowest = min(np.min(self.config.translation.washout_frequency
                             * self.config.translation.damping_ratio),
                      np.min(self.config.translation.return_frequency),
                      np.min(self.config.rotation.washout_frequency
                             * self.config.rotation.damping_ratio))
        steps = int(math.ceil(_IMPULSE_TIME_CONSTANTS / slowest / self.period))
        l1 = np.array([integrated_impulse_l1(b, a, self.period, steps)
                       for b, a in self._discrete_filters])
        bounds = l1 * self._input_limit
        if self.config.tilt.enabled:
            bounds[3:5] += self.config.tilt.max_tilt
        return bounds

    def _check_workspace(self):
        """Raise ConfigError unless every corner of the excursion box is inside with margin."""
        platform = self.platform
        name = f'cueing.presets.{self.config.name}'
        if np.any(self.bounds[:3] > platform.workspace_translation):
            raise ConfigError(
                f'{name}.translation: guaranteed excursion {np.round(self.bounds[:3], 3).tolist()}'
                f' m exceeds the workspace +-{platform.workspace_translation} m; lower scale or '
                'input_limit, or raise washout_frequency')
        if np.any(self.bounds[3:] > platform.workspace_rotation):
            raise ConfigError(
                f'{name}.rotation: guaranteed excursion '
                f'{np.round(np.rad2deg(self.bounds[3:]), 2).tolist()} deg (tilt included) exceeds '
                f'the workspace +-{math.degrees(platform.workspace_rotation):.1f} deg; lower '
                'scale, input_limit_deg or tilt.max_tilt_deg')
        check_excursion_box(self.kinematics, self.bounds, self.config.workspace, name)

    # -- running ---------------------------------------------------------------------------------

    def reset(self):
        """Return to neutral: home pose at rest, every filter state zero."""
        self._state = np.zeros(self._a.shape[0])
        self._coordinates = np.zeros(6)     # x, y, z, roll, pitch, yaw of the washout part
        self._rates = np.zeros(6)
        self._tilt = np.zeros(2)            # roll, pitch of the tilt part
        self._tilt_rate = np.zeros(2)
        self.steps = 0
        self.input_limited_steps = 0
        self.tilt_rate_limited_steps = 0
        self.smallest_crank_margin = math.inf
        self.parts = WashoutParts(np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(2),
                                  np.zeros(2), np.zeros(2))

    def neutral_state(self):
        """The home pose at rest, as a ``DesiredState``."""
        return DesiredState(self.platform.home_position.copy(), np.eye(3))

    def _tilt_acceleration(self, specific_force):
        """Tilt angular acceleration ``[roll, pitch]`` for this period, rate limit respected."""
        tilt = self.config.tilt
        if not tilt.enabled:
            return np.zeros(2)
        limit = math.sin(tilt.max_tilt)
        ratios = np.clip(tilt.scale * specific_force[[1, 0]] / self.gravity, -limit, limit)
        target = np.arcsin(ratios) * np.array([1.0, -1.0])   # roll = asin(f_y), pitch = -asin(f_x)
        frequency = tilt.frequency
        wanted = frequency ** 2 * (target - self._tilt) - 2.0 * frequency * self._tilt_rate
        h = self.period
        low = (-tilt.rate_limit - self._tilt_rate) / h
        high = (tilt.rate_limit - self._tilt_rate) / h
        acceleration = np.clip(wanted, low, high)
        if np.any(acceleration != wanted):
            self.tilt_rate_limited_steps += 1
        return acceleration

    def step(self, specific_force, angular_velocity):
        """Advance one period and return the platform reference for its start.

        Parameters
        ----------
        specific_force : array_like, shape (3,)
            Vehicle specific force, vehicle frame (x forward, y left, z up)
            [m/s^2]; ``[0, 0, 9.81]`` at rest. Maps to base x, y, z.
        angular_velocity : array_like, shape (3,)
            Vehicle angular velocity, vehicle frame [rad/s]; roll, pitch and
            yaw rates map to rotations about base x, y, z.

        Returns
        -------
        parallel_platform.control.DesiredState
            Pose, twist ``[v, w]`` and classical acceleration ``[dv/dt, dw/dt]``,
            base frame, mutually consistent: integrating the acceleration over
            the period (held) gives the next pose and twist.

        Raises
        ------
        ValueError
            If an input is not three finite numbers.
        parallel_platform.kinematics.KinematicsError
            If the pose left the workspace, which the construction-time
            check rules out.
        """
        specific_force = np.asarray(specific_force, dtype=float).reshape(3)
        angular_velocity = np.asarray(angular_velocity, dtype=float).reshape(3)
        if not (np.all(np.isfinite(specific_force)) and np.all(np.isfinite(angular_velocity))):
            raise ValueError('vehicle motion contains a non-finite number')
        acceleration_in = specific_force - np.array([0.0, 0.0, self.gravity])
        raw = self._input_scale * np.concatenate([acceleration_in, angular_velocity])
        inputs = np.clip(raw, -self._input_limit, self._input_limit)
        if np.any(inputs != raw):
            self.input_limited_steps += 1
        accelerations = self._c @ self._state + self._d @ inputs
        self._state = self._a @ self._state + self._b @ inputs
        tilt_acceleration = self._tilt_acceleration(specific_force)

        coordinates = self._coordinates.copy()
        rates = self._rates.copy()
        coordinates[3:5] += self._tilt
        rates[3:5] += self._tilt_rate
        total_accelerations = accelerations.copy()
        total_accelerations[3:5] += tilt_acceleration
        reference = self._reference(coordinates, rates, total_accelerations)
        self.parts = WashoutParts(self._coordinates.copy(), self._rates.copy(), accelerations,
                                  self._tilt.copy(), self._tilt_rate.copy(), tilt_acceleration)

        h = self.period
        self._coordinates += self._rates * h + 0.5 * accelerations * h * h
        self._rates += accelerations * h
        self._tilt += self._tilt_rate * h + 0.5 * tilt_acceleration * h * h
        self._tilt_rate += tilt_acceleration * h
        self.steps += 1
        return reference

    def step_motion(self, motion):
        """:meth:`step` with a :class:`parallel_platform.driving.motion.VehicleMotion`."""
        return self.step(motion.specific_force, motion.angular_velocity)

    def _reference(self, coordinates, rates, accelerations):
        reference, margin = platform_reference(self.platform, self.kinematics, coordinates,
                                               rates, accelerations, 'washout')
        self.smallest_crank_margin = min(self.smallest_crank_margin, margin)
        return reference
