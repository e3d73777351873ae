"""Resolved acceleration (dynamic) control of the platform and a plain PD baseline.

Seed section 2: measure theta_1, differentiate it, forward kinematics to
x_E, endplate velocity by eq. 2, the acceleration to generate by eq. 3, and
the actuator torques by the virtual-cut inverse dynamics (eq. 4-6).
"""

from dataclasses import dataclass, field
import math

import numpy as np
from pinocchio import exp3

from parallel_platform.dynamics import VirtualCutInverseDynamics
from parallel_platform.kinematics import (KinematicsError, PlatformKinematics, rotation_error,
                                          solve)


class ReferenceRejected(ValueError):
    """A reference is not finite, not a rotation, or outside the workspace."""


@dataclass(frozen=True)
class DesiredState:
    """Reference endplate motion, base-frame axes (see README, "Conventions").

    Attributes
    ----------
    position : numpy.ndarray, shape (3,)
        Endplate origin [m].
    rotation : numpy.ndarray, shape (3, 3)
        Endplate orientation (endplate to base).
    twist : numpy.ndarray, shape (6,)
        ``[v, w]`` [m/s, rad/s].
    acceleration : numpy.ndarray, shape (6,)
        Classical ``[dv/dt, dw/dt]`` [m/s^2, rad/s^2].
    """

    position: np.ndarray
    rotation: np.ndarray
    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(6))


@dataclass(frozen=True)
class ControlGains:
    """Task-space PD gains of eq. 3, one natural frequency and damping per axis.

    Attributes
    ----------
    natural_frequency : numpy.ndarray, shape (6,)
        omega_n per axis (surge, sway, heave, roll, pitch, yaw) [rad/s].
    damping_ratio : numpy.ndarray, shape (6,)
        zeta per axis [-].
    """

    natural_frequency: np.ndarray
    damping_ratio: np.ndarray

    @property
    def position_gain(self):
        """K_P = omega_n^2 [1/s^2]."""
        return self.natural_frequency ** 2

    @property
    def velocity_gain(self):
        """K_D = 2 zeta omega_n [1/s]."""
        return 2.0 * self.damping_ratio * self.natural_frequency

    @classmethod
    def uniform(cls, natural_frequency, damping_ratio=1.0):
        """The same omega_n [rad/s] and zeta on all six axes."""
        return cls(np.full(6, float(natural_frequency)), np.full(6, float(damping_ratio)))


@dataclass(frozen=True)
class ControlOutput:
    """What one control cycle computed.

    Attributes
    ----------
    actuator_torques : numpy.ndarray, shape (6,)
        Torques sent to the motors, after the torque limit [N m].
    unsaturated_torques : numpy.ndarray, shape (6,)
        Torques before the limit [N m].
    position, rotation : numpy.ndarray
        Endplate pose from forward kinematics.
    twist : numpy.ndarray, shape (6,)
        Endplate twist from eq. 2.
    commanded_acceleration : numpy.ndarray, shape (6,)
        x_hat_ddot_E of eq. 3 (zero for the PD controller).
    actuator_velocities : numpy.ndarray, shape (6,)
        Differentiated crank rates [rad/s].
    """

    actuator_torques: np.ndarray
    unsaturated_torques: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    twist: np.ndarray
    commanded_acceleration: np.ndarray
    actuator_velocities: np.ndarray


def pose_error(desired_position, desired_rotation, position, rotation):
    """Six-vector pose error ``[p_d - p, log(R_d R^T)]``, base-frame axes [m, rad]."""
    return np.concatenate([desired_position - position,
                           rotation_error(desired_rotation, rotation)])


def check_reference(platform, reference, acceleration_limit=None):
    """Reject a reference that must never reach the motors.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    reference : DesiredState
    acceleration_limit : float, optional
        Largest accepted linear acceleration magnitude [m/s^2].

    Raises
    ------
    ReferenceRejected
        With the reason: a non-finite number, a matrix that is not a rotation,
        or a pose outside the design workspace.
    """
    values = (reference.position, reference.rotation, reference.twist, reference.acceleration)
    if not all(np.all(np.isfinite(value)) for value in values):
        raise ReferenceRejected('reference contains a non-finite number')
    rotation = reference.rotation
    if (np.max(np.abs(rotation @ rotation.T - np.eye(3))) > 1e-6
            or np.linalg.det(rotation) < 0.0):
        raise ReferenceRejected('reference orientation is not a rotation')
    offset = pose_error(reference.position, rotation, platform.home_position, np.eye(3))
    if np.max(np.abs(offset[:3])) > platform.workspace_translation + 1e-9:
        raise ReferenceRejected(f'reference position {np.round(offset[:3], 3).tolist()} m '
                                'from home is outside the workspace')
    if np.linalg.norm(offset[3:]) > math.sqrt(3.0) * platform.workspace_rotation + 1e-9:
        raise ReferenceRejected('reference orientation is outside the workspace')
    if acceleration_limit is not None and np.linalg.norm(
            reference.acceleration[:3]) > acceleration_limit:
        raise ReferenceRejected('reference acceleration above the limit')


class _ActuatorDifferentiator:
    """Backward difference of the crank angles, optionally low-passed (first order)."""

    def __init__(self, period, cutoff_frequency):
        self.period = period
        self.blend = (1.0 if not cutoff_frequency else
                      1.0 - math.exp(-2.0 * math.pi * cutoff_frequency * period))
        self.previous = None
        self.velocity = np.zeros(6)

    def reset(self, angles):
        self.previous = np.array(angles, dtype=float)
        self.velocity = np.zeros(6)

    def update(self, angles):
        if self.previous is None:
            self.reset(angles)
        raw = (angles - self.previous) / self.period
        self.previous = np.array(angles, dtype=float)
        self.velocity = self.velocity + self.blend * (raw - self.velocity)
        return self.velocity


class _ControllerBase:
    def __init__(self, platform, period, velocity_cutoff_frequency):
        self.platform = platform
        self.period = period
        self.kinematics = PlatformKinematics(platform)
        self.differentiator = _ActuatorDifferentiator(period, velocity_cutoff_frequency)
        self._forward_kinematics = self.kinematics.forward_kinematics
        self.position = platform.home_position.copy()
        self.rotation = np.eye(3)
        self.twist = np.zeros(6)

    def reset(self, angles, position=None, rotation=None):
        """Start from measured ``angles`` with the pose guess (home when omitted)."""
        self.differentiator.reset(angles)
        self.position = self.platform.home_position.copy() if position is None else position
        self.rotation = np.eye(3) if rotation is None else rotation
        self.twist = np.zeros(6)
        self._measure(np.asarray(angles, dtype=float))

    def _measure(self, angles):
        """Seed steps 1, 2 and eq. 2: crank rates, endplate pose and twist."""
        velocities = self.differentiator.update(angles)
        # Warm start one period ahead along the last twist: one Newton step then suffices.
        guess_position = self.position + self.period * self.twist[:3]
        guess_rotation = exp3(self.period * self.twist[3:]) @ self.rotation
        position, rotation, jacobian, _ = self._forward_kinematics(
            angles, guess_position, guess_rotation)
        self.position, self.rotation = position, rotation
        self.twist = solve(jacobian, velocities)
        return velocities

    def _limit(self, torques):
        limit = self.platform.actuator.torque_limit
        return np.minimum(np.maximum(torques, -limit), limit)  # np.clip, without its overhead


class ResolvedAccelerationController(_ControllerBase):
    """Dynamic control of the seed's Figure 2 (resolved acceleration control).

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    gains : ControlGains
        K_P and K_D of eq. 3.
    period : float
        Control period [s].
    inverse_dynamics : VirtualCutInverseDynamics, optional
        Built (serial) when omitted; pass one with a process-pool executor to
        run the legs in parallel.
    evaluate_dynamics_at : {'measured', 'desired'}
        State at which the legs are evaluated. ``'measured'`` (default) is the
        textbook resolved acceleration control: the forward-kinematics pose and
        eq. 2 twist. ``'desired'`` is the seed's unified algorithm (eq. 7): the
        reference pose and twist, so the leg segment need not wait for forward
        kinematics.
    velocity_cutoff_frequency : float or None
        Low-pass corner on the differentiated crank angles [Hz]; None for the
        raw backward difference.
    """

    def __init__(self, platform, gains, period, inverse_dynamics=None,
                 evaluate_dynamics_at='measured', velocity_cutoff_frequency=None):
        super().__init__(platform, period, velocity_cutoff_frequency)
        if evaluate_dynamics_at not in ('measured', 'desired'):
            raise ValueError("evaluate_dynamics_at must be 'measured' or 'desired'")
        self.gains = gains
        self.evaluate_dynamics_at = evaluate_dynamics_at
        self.inverse_dynamics = inverse_dynamics or VirtualCutInverseDynamics(platform)
        # A fused or pool executor brings forward kinematics that hands its leg data over.
        executor_kinematics = getattr(getattr(self.inverse_dynamics, 'executor', None),
                                      'forward_kinematics', None)
        if executor_kinematics is not None:
            self._forward_kinematics = executor_kinematics

    @property
    def gains(self):
        """The :class:`ControlGains` of eq. 3 (K_P and K_D are cached when set)."""
        return self._gains

    @gains.setter
    def gains(self, gains):
        self._gains = gains
        self._velocity_gain = gains.velocity_gain
        self._position_gain = gains.position_gain

    def commanded_acceleration(self, reference):
        """x_hat_ddot_E of eq. 3 at the current measured state, SO(3) error for rotation."""
        error = pose_error(reference.position, reference.rotation, self.position, self.rotation)
        return (reference.acceleration + self._velocity_gain * (reference.twist - self.twist)
                + self._position_gain * error)

    def update(self, angles, reference):
        """One control cycle.

        Parameters
        ----------
        angles : numpy.ndarray, shape (6,)
            Measured crank angles theta_1 [rad].
        reference : DesiredState
            Desired endplate motion at this instant.

        Returns
        -------
        ControlOutput

        Raises
        ------
        parallel_platform.kinematics.KinematicsError
            If forward kinematics fails (the caller must stop the platform).
        """
        velocities = self._measure(np.asarray(angles, dtype=float))
        acceleration = self.commanded_acceleration(reference)
        if self.evaluate_dynamics_at == 'measured':
            state = (self.position, self.rotation, self.twist)
        else:
            state = (reference.position, reference.rotation, reference.twist)
        result = self.inverse_dynamics.actuator_torques(*state, acceleration)
        torques = result.actuator_torques
        return ControlOutput(self._limit(torques), torques, self.position, self.rotation,
                             self.twist, acceleration, velocities)


class JointPDController(_ControllerBase):
    """Plain PD position control of the crank angles (the seed's baseline of Figure 6).

    ``tau = Lambda_jj(home) (K_P (theta_d - theta) + K_D (theta_dot_d - theta_dot)) + g(home)``:
    decentralised PD with the same per-axis gains as the dynamic controller,
    scaled by the diagonal of the actuator-space inertia at home, plus the
    constant gravity torques of the home pose. No model of the motion and no
    acceleration feed-forward.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    gains : ControlGains
        Only the heave entry is used (one gain for all joints) [rad/s, -].
    period : float
        Control period [s].
    velocity_cutoff_frequency : float or None
        As for :class:`ResolvedAccelerationController`.
    """

    def __init__(self, platform, gains, period, velocity_cutoff_frequency=None):
        super().__init__(platform, period, velocity_cutoff_frequency)
        dynamics = VirtualCutInverseDynamics(platform)
        home = (platform.home_position, np.eye(3), np.zeros(6))
        gravity = dynamics.actuator_torques(*home, np.zeros(6))
        jacobian = gravity.actuator_jacobian
        inertia = np.column_stack([
            dynamics.actuator_torques(*home, np.linalg.solve(jacobian, unit)).actuator_torques
            - gravity.actuator_torques for unit in np.eye(6)])
        self.joint_inertia = np.diag(inertia).copy()
        self.gravity_torques = gravity.actuator_torques
        self.position_gain = gains.position_gain[2]
        self.velocity_gain = gains.velocity_gain[2]

    def update(self, angles, reference):
        """One control cycle; ``reference`` as for the dynamic controller."""
        angles = np.asarray(angles, dtype=float)
        velocities = self._measure(angles)
        try:
            desired_angles = self.kinematics.crank_angles(reference.position, reference.rotation)
        except KinematicsError as error:
            raise ReferenceRejected(str(error)) from error
        desired_velocities = self.kinematics.actuator_jacobian(
            reference.position, reference.rotation, desired_angles) @ reference.twist
        torques = self.gravity_torques + self.joint_inertia * (
            self.position_gain * (desired_angles - angles)
            + self.velocity_gain * (desired_velocities - velocities))
        return ControlOutput(self._limit(torques), torques, self.position, self.rotation,
                             self.twist, np.zeros(6), velocities)
