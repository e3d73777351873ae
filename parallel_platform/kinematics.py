"""Closed-form leg kinematics, actuator Jacobian S and forward kinematics of the platform.

Conventions (see README, "Conventions"): poses are an endplate origin position
``p`` [m] and rotation matrix ``R`` (endplate to base), both in the base
frame; twists are ``[v, w]`` with ``v`` the velocity of the endplate origin
and ``w`` the angular velocity, both in base-frame axes; accelerations are
the classical (not spatial) ``[dv/dt, dw/dt]`` in base-frame axes.
"""

import math

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

IDENTITY_6 = np.eye(6)
TWO_PI = 2.0 * math.pi
_ONE = np.ones(1)


class KinematicsError(RuntimeError):
    """A pose is outside the reachable workspace or forward kinematics did not converge."""


def solve(matrix, right_hand_side):
    """Solve ``matrix @ x = right_hand_side`` by LAPACK dgesv (far less overhead than numpy).

    Raises
    ------
    KinematicsError
        If the matrix is exactly singular.
    """
    _, _, solution, info = lapack.dgesv(matrix, right_hand_side)
    if info != 0:
        raise KinematicsError('singular configuration: Jacobian not invertible')
    return solution


def inverse(matrix):
    """Inverse of a 6x6 matrix via :func:`solve`."""
    return solve(matrix, IDENTITY_6)


def skew(vector):
    """Return the 3x3 cross-product matrix of ``vector``."""
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_error(desired, actual):
    """Rotation vector taking ``actual`` to ``desired``, in base-frame axes [rad].

    ``desired = exp(skew(e)) @ actual``; this is the SO(3) orientation error
    used by the resolved acceleration controller.
    """
    return pin.log3(desired @ actual.T)


def retract(position, rotation, delta):
    """Apply a base-frame twist increment ``delta = [dp, dtheta]`` to a pose."""
    return position + delta[:3], pin.exp3(delta[3:]) @ rotation


class LegKinematics:
    """Closed-form inverse kinematics of one R-U-S leg, in scalar arithmetic.

    Parameters
    ----------
    leg : parallel_platform.model.LegGeometry
        The leg.
    crank_length, rod_length : float
        [m].
    branch : float
        +1 or -1: which of the two crank solutions is the assembly branch.

    Notes
    -----
    In the actuator frame (x along the crank at angle zero, z along the
    axis) the spherical-joint centre is ``w``; the crank angle solves
    ``|w - L (cos t, sin t, 0)| = l``, i.e. ``w1 cos t + w2 sin t = C`` with
    ``C = (|w|^2 + L^2 - l^2) / (2 L)``. Scalar ``math`` is used because it
    is several times faster than numpy for three-vectors.
    """

    def __init__(self, leg, crank_length, rod_length, branch=1.0):
        self.pivot = leg.pivot
        self.endplate_joint = leg.endplate_joint
        self.attitude = np.column_stack([leg.crank_zero_direction,
                                         leg.crank_quarter_direction, leg.axis])
        self.crank_length = crank_length
        self.rod_length = rod_length
        self.branch = branch

    def joint_in_actuator_frame(self, position, rotation):
        """Spherical-joint centre in the actuator frame, as a list of three floats [m]."""
        return (self.attitude.T @ (position + rotation @ self.endplate_joint
                                   - self.pivot)).tolist()

    def crank_solutions(self, joint):
        """Both crank angles reaching ``joint`` (actuator-frame list) [rad]: (+, -)."""
        w1, w2, w3 = joint
        length = self.crank_length
        c = (w1 * w1 + w2 * w2 + w3 * w3 + length * length
             - self.rod_length * self.rod_length) / (2.0 * length)
        radius = math.hypot(w1, w2)
        if not abs(c) < radius:
            raise KinematicsError('pose unreachable: rod cannot span the gap to the crank')
        centre = math.atan2(w2, w1)
        spread = math.acos(c / radius)
        return _wrap(centre + spread), _wrap(centre - spread)

    def crank_angle(self, joint):
        """Crank angle on the assembly branch for an actuator-frame joint centre [rad]."""
        plus, minus = self.crank_solutions(joint)
        return plus if self.branch > 0 else minus


class PlatformKinematics:
    """Closed-form kinematics of the six R-U-S legs.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
        The platform geometry.

    Notes
    -----
    Of the two crank solutions of each leg, the assembly branch is the one
    closer to angle zero at home, fixed at construction so that the branch
    never changes inside the workspace.
    """

    def __init__(self, platform):
        self.platform = platform
        self.legs = []
        for leg in platform.legs:
            kinematics = LegKinematics(leg, platform.crank_length, platform.rod_length)
            plus, minus = kinematics.crank_solutions(
                kinematics.joint_in_actuator_frame(platform.home_position, np.eye(3)))
            kinematics.branch = 1.0 if abs(plus) <= abs(minus) else -1.0
            self.legs.append(kinematics)
        self.pivots = np.array([leg.pivot for leg in platform.legs])
        self.axes = np.array([leg.axis for leg in platform.legs])
        self.zero_directions = np.array([leg.crank_zero_direction for leg in platform.legs])
        self.quarter_directions = np.array([leg.crank_quarter_direction
                                            for leg in platform.legs])
        self.endplate_joints = np.array([leg.endplate_joint for leg in platform.legs])
        self._attitudes_transposed = np.array([leg.attitude.T for leg in self.legs])
        self._branches = np.array([leg.branch for leg in self.legs])
        self._attitudes = np.array([leg.attitude for leg in self.legs])
        self._endplate_joint_skews = np.array([skew(joint) for joint in self.endplate_joints])
        joint_map = np.zeros((len(self.legs), 3, 13))
        for leg, (attitude_t, joint, pivot) in enumerate(zip(
                self._attitudes_transposed, self.endplate_joints, self.pivots)):
            # w[a] = sum_bc At[a, b] R[b, c] r[c] + sum_b At[a, b] p[b] - (At pivot)[a]
            joint_map[leg, :, :9] = np.einsum('ab,c->abc', attitude_t, joint).reshape(3, 9)
            joint_map[leg, :, 9:12] = attitude_t
            joint_map[leg, :, 12] = -attitude_t @ pivot
        self._joint_map = joint_map.reshape(-1, 13)
        self._half_over_crank = np.full(3, 0.5 / platform.crank_length)
        self._crank_constant = (platform.crank_length ** 2 - platform.rod_length ** 2) * (
            0.5 / platform.crank_length)
        self.home_angles = self.crank_angles(platform.home_position, np.eye(3))

    def joint_centres(self, position, rotation):
        """Spherical-joint centres in the base frame, shape (6, 3) [m]."""
        return position + self.endplate_joints @ rotation.T

    def crank_angles(self, position, rotation):
        """Actuator angles theta_1 for an endplate pose (inverse kinematics, eq. 1).

        Parameters
        ----------
        position : numpy.ndarray, shape (3,)
            Endplate origin in the base frame [m].
        rotation : numpy.ndarray, shape (3, 3)
            Endplate orientation (endplate to base).

        Returns
        -------
        numpy.ndarray, shape (6,)
            Crank angles [rad], each in (-pi, pi].

        Raises
        ------
        KinematicsError
            If a leg cannot reach the pose.
        """
        offsets = position + self.endplate_joints @ rotation.T - self.pivots
        joints = (self._attitudes_transposed @ offsets[:, :, None])[:, :, 0].tolist()
        return np.array([leg.crank_angle(joint) for leg, joint in zip(self.legs, joints)])

    def leg_joints(self, position, rotation):
        """Spherical-joint centres in each leg's actuator frame, shape (6, 3) [m].

        ``A_i^T (p + R r_i - pivot_i)``, affine in ``(R, p)``: one (18, 13)
        matrix product on ``[R (row major), p, 1]``.
        """
        return (self._joint_map @ np.concatenate((rotation.reshape(-1), position, _ONE))
                ).reshape(-1, 3)

    def crank_angles_of_joints(self, joints):
        """Assembly-branch crank angles for actuator-frame joint centres, vectorised [rad].

        The closed form of :meth:`LegKinematics.crank_angle` for all legs at
        once: numpy on (6,) arrays instead of six scalar evaluations.

        Raises
        ------
        KinematicsError
            If a leg cannot reach its joint centre.
        """
        w1, w2 = joints[:, 0], joints[:, 1]
        # c / radius with c = (|w|^2 + L^2 - l^2) / (2 L); arccos needs it inside (-1, 1).
        ratio = ((joints * joints) @ self._half_over_crank + self._crank_constant) / np.hypot(
            w1, w2)
        if not np.maximum.reduce(np.abs(ratio)) < 1.0:
            raise KinematicsError('pose unreachable: rod cannot span the gap to the crank')
        angles = np.arctan2(w2, w1) + self._branches * np.arccos(ratio)
        if not np.maximum.reduce(np.abs(angles)) <= math.pi:
            angles -= TWO_PI * np.rint(angles * (1.0 / TWO_PI))  # into [-pi, pi]
        return angles

    def forward_kinematics_with_legs(self, angles, initial_position, initial_rotation,
                                     tolerance=1e-10, max_iterations=20):
        """Forward kinematics vectorised over the legs, returning their data at the pose.

        The Newton iteration of :meth:`forward_kinematics` (same residual, same
        S, same steps); S is formed only for the steps taken, not at the
        converged pose, whose actuator-frame joint centres and crank angles are
        returned for the dynamics instead.

        Returns
        -------
        position : numpy.ndarray, shape (3,)
        rotation : numpy.ndarray, shape (3, 3)
        joints : numpy.ndarray, shape (6, 3)
            Spherical-joint centres in the actuator frames at that pose [m].
        crank_angles : numpy.ndarray, shape (6,)
            Closed-form crank angles at that pose [rad] (within ``tolerance``
            of ``angles``).
        iterations : int
            Newton steps taken.

        Raises
        ------
        KinematicsError
            As :meth:`forward_kinematics`.
        """
        position, rotation = initial_position, initial_rotation
        for iteration in range(max_iterations + 1):
            joints = self.leg_joints(position, rotation)
            current = self.crank_angles_of_joints(joints)
            residual = angles - current
            largest = np.maximum.reduce(np.abs(residual))
            if not largest <= math.pi:  # wrapped across +-pi: the shorter way round
                residual -= TWO_PI * np.rint(residual * (1.0 / TWO_PI))
                largest = np.maximum.reduce(np.abs(residual))
            if largest <= tolerance:
                return position, rotation, joints, current, iteration
            if iteration == max_iterations:
                break
            step = solve(self._jacobian_of(rotation, joints, current), residual)
            position, rotation = retract(position, rotation, step)
        raise KinematicsError(
            f'forward kinematics did not converge in {max_iterations} iterations '
            f'(largest residual {largest:.3g} rad)')

    def _jacobian_of(self, rotation, joints, angles):
        """S of :meth:`actuator_jacobian` from actuator-frame joint centres and crank angles.

        In the actuator frame the rod is ``w - L (cos t, sin t, 0)`` and the
        denominator ``rod . (axis x crank)`` is ``L (cos t w_2 - sin t w_1)``;
        the lever cross product is ``R (r_i x R^T rod)``.
        """
        cosines, sines = np.cos(angles), np.sin(angles)
        local = joints.copy()
        local[:, 0] -= self.platform.crank_length * cosines
        local[:, 1] -= self.platform.crank_length * sines
        rods = (self._attitudes @ local[:, :, None])[:, :, 0]
        levers = ((self._endplate_joint_skews @ (rods @ rotation)[:, :, None])[:, :, 0]
                  @ rotation.T)
        denominators = self.platform.crank_length * (cosines * joints[:, 1]
                                                     - sines * joints[:, 0])
        return np.concatenate((rods, levers), axis=1) / denominators[:, None]

    def universal_joint_centres(self, angles):
        """Universal-joint centres (crank tips) in the base frame, shape (6, 3) [m]."""
        return self.pivots + self.platform.crank_length * (
            np.cos(angles)[:, None] * self.zero_directions
            + np.sin(angles)[:, None] * self.quarter_directions)

    def actuator_jacobian(self, position, rotation, angles=None):
        """S = d theta_1 / d x_E, in closed form from the rod constraints.

        Parameters
        ----------
        position, rotation
            Endplate pose.
        angles : numpy.ndarray, shape (6,), optional
            Crank angles at that pose; computed when omitted.

        Returns
        -------
        numpy.ndarray, shape (6, 6)
            Row ``i`` maps the endplate twist ``[v, w]`` to the speed of actuator
            ``i`` [rad/s]; differentiating ``|s - c|^2 = l^2`` gives
            ``(s - c) . (v + w x R r - theta_dot (u x (c - pivot))) = 0``.
        """
        if angles is None:
            angles = self.crank_angles(position, rotation)
        lever = self.endplate_joints @ rotation.T
        cosines, sines = np.cos(angles)[:, None], np.sin(angles)[:, None]
        crank = self.platform.crank_length * (cosines * self.zero_directions
                                              + sines * self.quarter_directions)
        rods = position + lever - self.pivots - crank
        # axis x crank, using axis x zero = quarter and axis x quarter = -zero
        crank_speed = self.platform.crank_length * (cosines * self.quarter_directions
                                                    - sines * self.zero_directions)
        denominators = (rods * crank_speed).sum(axis=1)
        jacobian = np.empty((6, 6))
        jacobian[:, :3] = rods
        jacobian[:, 3:] = _cross_rows(lever, rods)
        return jacobian / denominators[:, None]

    def forward_kinematics(self, angles, initial_position, initial_rotation,
                           tolerance=1e-10, max_iterations=20):
        """Endplate pose from measured crank angles, by Newton iteration on SE(3).

        Parameters
        ----------
        angles : numpy.ndarray, shape (6,)
            Measured actuator angles theta_1 [rad].
        initial_position, initial_rotation
            Starting pose; warm-start with the last cycle's result.
        tolerance : float
            Convergence bound on the largest crank-angle residual [rad].
        max_iterations : int
            Newton steps before giving up.

        Returns
        -------
        position : numpy.ndarray, shape (3,)
        rotation : numpy.ndarray, shape (3, 3)
        jacobian : numpy.ndarray, shape (6, 6)
            S at the returned pose (for eq. 2, ``x_dot_E = S^-1 theta_dot_1``).
        iterations : int
            Newton steps taken.

        Raises
        ------
        KinematicsError
            If a leg cannot reach an iterate, or the residual is still above
            ``tolerance`` after ``max_iterations`` steps; never a silent wrong pose.
        """
        angles = np.asarray(angles, dtype=float)
        position, rotation = initial_position, initial_rotation
        for iteration in range(max_iterations + 1):
            current = self.crank_angles(position, rotation)
            residual = np.angle(np.exp(1j * (angles - current)))
            jacobian = self.actuator_jacobian(position, rotation, current)
            if np.max(np.abs(residual)) <= tolerance:
                return position, rotation, jacobian, iteration
            if iteration == max_iterations:
                break
            step = solve(jacobian, residual)
            position, rotation = retract(position, rotation, step)
        raise KinematicsError(
            f'forward kinematics did not converge in {max_iterations} iterations '
            f'(largest residual {np.max(np.abs(residual)):.3g} rad)')


def _cross_rows(first, second):
    """Row-wise cross product of two (n, 3) arrays (np.cross is slow for small arrays)."""
    (ax, ay, az), (bx, by, bz) = first.T, second.T
    return np.column_stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])


def _wrap(angle):
    return math.remainder(angle, 2.0 * math.pi)
