"""All legs (or a subset) in one Pinocchio model, and the executor built on it."""

import math

import numpy as np
import pinocchio as pin

from parallel_platform.dynamics import build_leg_chains, InverseDynamicsResult
from parallel_platform.kinematics import KinematicsError, PlatformKinematics, TWO_PI
from parallel_platform.leg_chain import UNIVERSAL_JOINT_LIMIT
from parallel_platform.leg_executors.stacked import combine_stacked, StackedLegResults

LEG_NQ = 7
LEG_NV = 6
_SINE_OF_UNIVERSAL_LIMIT = math.sin(UNIVERSAL_JOINT_LIMIT)


try:  # numpy's batched LAPACK inverse without np.linalg.inv's Python-level checks
    from numpy.linalg import _umath_linalg

    def _batched_inverse(matrices):
        return _umath_linalg.inv(matrices, signature='d->d')
except (ImportError, AttributeError):  # pragma: no cover
    _batched_inverse = np.linalg.inv


# _NEGATIVE_SKEW @ p is skew(-p), the matrix of -p x (.).
_NEGATIVE_SKEW = np.zeros((3, 3, 3))
for _row, _column, _axis, _sign in ((0, 1, 2, 1.0), (0, 2, 1, -1.0), (1, 0, 2, -1.0),
                                    (1, 2, 0, 1.0), (2, 0, 1, 1.0), (2, 1, 0, -1.0)):
    _NEGATIVE_SKEW[_row, _column, _axis] = _sign


class FusedLegModel:
    """A subset of the leg chains as subtrees of one Pinocchio model.

    One ``computeJointJacobians``, one ``computeJointJacobiansTimeVariation``
    and one ``rnea`` serve all the legs of the subset; the closed-form leg
    configurations and the 6x6 inverses are vectorised over the legs. The
    joints, placements and inertias are copied from the per-leg
    :class:`~parallel_platform.leg_chain.LegChain` models, so the numbers are
    those of :meth:`LegChain.step` to rounding.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    kinematics : parallel_platform.kinematics.PlatformKinematics
    leg_chains : sequence of parallel_platform.leg_chain.LegChain
        All six chains (only those in ``leg_indices`` are used).
    leg_indices : sequence of int
        Legs of this subset, ascending.

    Notes
    -----
    Configuration of the fused model: leg ``k`` of the subset occupies
    ``q[7 k: 7 k + 7]`` and ``v[6 k: 6 k + 6]`` in the leg chain's own order.
    """

    def __init__(self, platform, kinematics, leg_chains, leg_indices):
        self.leg_indices = np.array(leg_indices, dtype=int)
        count = len(self.leg_indices)
        self.count = count
        model = pin.Model()
        model.name = 'legs_' + '_'.join(str(i) for i in self.leg_indices)
        model.gravity = pin.Motion(platform.gravity, np.zeros(3))
        tip_transposed, rod_home = [], []
        for index in self.leg_indices:
            chain = leg_chains[index]
            ids = {0: 0}
            for joint in range(1, chain.model.njoints):
                ids[joint] = model.addJoint(ids[chain.model.parents[joint]],
                                            chain.model.joints[joint],
                                            chain.model.jointPlacements[joint],
                                            f'{chain.model.names[joint]}_{index}')
                model.appendBodyToJoint(ids[joint], chain.model.inertias[joint],
                                        pin.SE3.Identity())
            tip_transposed.append(chain.tip_attitude_in_crank.T)
            rod_home.append(chain.model.jointPlacements[chain.spherical_joint].rotation.T)
        if model.nq != LEG_NQ * count or model.nv != LEG_NV * count:
            raise ValueError('leg chains must have nq = 7 and nv = 6')
        self.model = model
        self.data = model.createData()
        self.crank_length = platform.crank_length
        self.rod_length = platform.rod_length
        self._attitudes_transposed = kinematics._attitudes_transposed[self.leg_indices]
        self._tip_transposed = np.array(tip_transposed)
        self._rod_home = np.array(rod_home)
        # Heading of the universal frame's z axis (horizontal) in the crank frame [rad].
        self._tip_heading = np.array([math.atan2(tip[2, 1], tip[2, 0])
                                      for tip in self._tip_transposed])
        self._rod_frame = np.zeros((count, 3, 3))
        self._kinematics = kinematics
        self._configuration = np.empty((count, LEG_NQ))
        self._shift = np.eye(6)

    def configuration(self, position, rotation, joints, crank_angles):
        """Stacked leg configurations theta_i (closed form, eq. 1), shape (k, 7).

        Parameters
        ----------
        position, rotation
            Endplate pose in the base frame.
        joints : numpy.ndarray, shape (k, 3)
            Spherical-joint centres in each leg's actuator frame [m].
        crank_angles : numpy.ndarray, shape (k,)
            Assembly-branch crank angles at that pose [rad].

        Raises
        ------
        KinematicsError
            If a universal joint comes within 5 deg of its singularity.
        """
        cosines, sines = np.cos(crank_angles), np.sin(crank_angles)
        # Rod from crank tip to spherical joint, actuator frame [m].
        rod = joints.copy()
        rod[:, 0] -= self.crank_length * cosines
        rod[:, 1] -= self.crank_length * sines
        unit = rod * (1.0 / self.rod_length)
        axial = unit[:, 2]  # sin of the second universal angle (first axis = actuator axis)
        if not np.maximum.reduce(np.abs(axial)) <= _SINE_OF_UNIVERSAL_LIMIT:
            leg = self.leg_indices[int(np.argmax(np.abs(axial)))]
            raise KinematicsError(f'leg {leg}: universal joint near its singularity')
        second = np.arcsin(axial)
        # First universal angle: heading of the rod about the actuator axis, from the
        # crank and the universal frame's zero heading.
        first = np.arctan2(rod[:, 1], rod[:, 0]) - crank_angles - self._tip_heading
        if not np.maximum.reduce(np.abs(first)) <= math.pi:
            first -= TWO_PI * np.rint(first * (1.0 / TWO_PI))
        # Rod frame (universal_2) in the actuator frame, as rows: x = (u - sin b z) / cos b,
        # y = (z x u) / cos b, z = rod direction, with u the actuator axis.
        cos_second = np.cos(second)
        scaled = unit[:, :2] * (1.0 / cos_second)[:, None]
        frame = self._rod_frame
        frame[:, 2, :] = unit
        frame[:, 0, :2] = scaled * (-axial)[:, None]
        frame[:, 0, 2] = cos_second
        frame[:, 1, 0] = scaled[:, 1]
        frame[:, 1, 1] = -scaled[:, 0]
        # Spherical joint rotation: (its parent frame at identity)^T R.
        spherical = self._rod_home @ frame @ (self._attitudes_transposed @ rotation)
        q = self._configuration
        q[:, 0] = crank_angles
        q[:, 1] = first
        q[:, 2] = second
        _quaternions_into(spherical, q[:, 3:])
        return q

    def inverse_jacobians(self, position, q):
        """G_i = J_i^-1 for every leg at the stacked configuration ``q``, shape (k, 6, 6).

        ``J_i`` is the endplate-frame Jacobian in base-frame axes
        (``LOCAL_WORLD_ALIGNED``), shifted from Pinocchio's world-frame joint
        Jacobians to the endplate origin ``position`` [m]; :meth:`dynamics`
        then works at that position.
        """
        world = pin.computeJointJacobians(self.model, self.data, q.reshape(-1))
        # Spatial velocity at the world origin to [velocity of the endplate origin, w].
        shift = self._shift
        shift[:3, 3:] = _NEGATIVE_SKEW @ position
        return _batched_inverse(shift @ world.reshape(6, self.count, LEG_NV).transpose(1, 0, 2))

    def dynamics(self, q, inverse_jacobians, twist, acceleration):
        """Joint motion (eq. 4, 5) and RNEA torques of every leg of the subset.

        Evaluated at the endplate position of the last :meth:`inverse_jacobians`.

        Parameters
        ----------
        q : numpy.ndarray, shape (k, 7)
            Stacked leg configurations.
        inverse_jacobians : numpy.ndarray, shape (k, 6, 6)
            G_i from :meth:`inverse_jacobians`.
        twist, acceleration : numpy.ndarray, shape (6,)
            Endplate twist [m/s, rad/s] and commanded classical acceleration
            [m/s^2, rad/s^2], base-frame axes.

        Returns
        -------
        joint_torques, joint_velocities, joint_accelerations : numpy.ndarray, shape (k, 6)
        """
        velocities = inverse_jacobians @ twist
        velocity = velocities.reshape(-1)
        configuration = q.reshape(-1)
        world_rate = pin.computeJointJacobiansTimeVariation(self.model, self.data,
                                                            configuration, velocity)
        # dJ_w theta_dot per leg: drift of the spatial velocity at the world origin; shifted
        # to the endplate origin it is a_p - w x v, so the classical drift adds w x v.
        spatial = (world_rate.reshape(6, self.count, LEG_NV).transpose(1, 0, 2)
                   @ velocities[:, :, None])[:, :, 0]
        vx, vy, vz, wx, wy, wz = twist.tolist()
        target = acceleration - (wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx,
                                 0.0, 0.0, 0.0)
        accelerations = (inverse_jacobians
                         @ (target - spatial @ self._shift.T)[:, :, None])[:, :, 0]
        torques = pin.rnea(self.model, self.data, configuration, velocity,
                           accelerations.reshape(-1))
        return torques.reshape(self.count, LEG_NV), velocities, accelerations

    def evaluate(self, position, rotation, twist, acceleration, joints, crank_angles):
        """All of seed step 4 for the subset: (G, tau, q, theta_dot, theta_ddot), stacked."""
        q = self.configuration(position, rotation, joints, crank_angles)
        inverse_jacobians = self.inverse_jacobians(position, q)
        torques, velocities, accelerations = self.dynamics(q, inverse_jacobians, twist,
                                                           acceleration)
        return inverse_jacobians, torques, q.copy(), velocities, accelerations


# Flattened rotation (row major) to (4 w x, 4 w y, 4 w z, trace) of its quaternion.
_QUATERNION_TERMS = np.zeros((9, 4))
_QUATERNION_TERMS[[7, 2, 3], [0, 1, 2]] = 1.0
_QUATERNION_TERMS[[5, 6, 1], [0, 1, 2]] = -1.0
_QUATERNION_TERMS[[0, 4, 8], 3] = 1.0
_QUATERNION_OFFSET = np.array([0.0, 0.0, 0.0, 1.0])


def _quaternions_into(rotations, out):
    """Unit quaternions (x, y, z, w) of stacked rotations into ``out`` (k, 4).

    Eigen's (and so Pinocchio's) formula for a positive trace, ``t = trace + 1``:
    ``(R21 - R12, R02 - R20, R10 - R01, t) / (2 sqrt(t))``; rotations of 120 deg
    or more (never reached by a spherical joint in the workspace) go through
    :class:`pinocchio.Quaternion` one by one.
    """
    terms = rotations.reshape(-1, 9) @ _QUATERNION_TERMS + _QUATERNION_OFFSET
    if np.minimum.reduce(terms[:, 3]) > 1.0:
        out[...] = terms * (0.5 / np.sqrt(terms[:, 3]))[:, None]
        return
    for row, rotation in zip(out, rotations):
        row[:] = pin.Quaternion(np.asfortranarray(rotation)).coeffs()   # no eigenpy leak


class _LegForwardKinematics:
    """Forward kinematics that keeps its last pose's per-leg data for the dynamics."""

    def __init__(self, kinematics):
        self.kinematics = kinematics
        self.pose = None
        self.joints = None
        self.crank_angles = None

    def solve(self, angles, initial_position, initial_rotation, tolerance, max_iterations):
        position, rotation, joints, crank, iterations = (
            self.kinematics.forward_kinematics_with_legs(
                angles, initial_position, initial_rotation, tolerance, max_iterations))
        self.pose, self.joints, self.crank_angles = (position, rotation), joints, crank
        return position, rotation, joints, crank, iterations

    def legs_at(self, position, rotation):
        """Joint centres and crank angles at the pose: from the last solve when it is this pose.

        The hand-over is by identity of the pose arrays (the controller passes
        the very arrays forward kinematics returned) and happens once.
        """
        pose = self.pose
        if pose is not None and pose[0] is position and pose[1] is rotation:
            self.pose = None
            return self.joints, self.crank_angles
        joints = self.kinematics.leg_joints(position, rotation)
        return joints, self.kinematics.crank_angles_of_joints(joints)


class FusedLegExecutor:
    """All six legs in one Pinocchio model, with forward kinematics handing over its leg data.

    Use as ``VirtualCutInverseDynamics(platform, FusedLegExecutor(platform))``;
    :class:`~parallel_platform.control.ResolvedAccelerationController` then
    also takes its :meth:`forward_kinematics`, whose last pose's crank angles,
    joint centres and leg Jacobians the next :meth:`inverse_dynamics` at that
    pose reuses.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    """

    name = 'fused'

    def __init__(self, platform):
        self.platform = platform
        self.kinematics = PlatformKinematics(platform)
        self.leg_chains = build_leg_chains(platform, self.kinematics)
        self.model = FusedLegModel(platform, self.kinematics, self.leg_chains,
                                   range(len(platform.legs)))
        self.rotor_inertia = platform.actuator.rotor_inertia
        self._jacobian_pose = None
        self._jacobians = None
        self.cycles = 0

    def forward_kinematics(self, angles, initial_position, initial_rotation, tolerance=1e-10,
                           max_iterations=20):
        """As :meth:`PlatformKinematics.forward_kinematics`; S from the leg Jacobians.

        The returned S is gathered from the first rows of the ``G_i`` at the
        converged pose, which the following :meth:`inverse_dynamics` at that
        pose reuses (equal to the closed-form S to rounding).
        """
        position, rotation, joints, crank, iterations = (
            self.kinematics.forward_kinematics_with_legs(
                np.asarray(angles, dtype=float), initial_position, initial_rotation,
                tolerance, max_iterations))
        model = self.model
        self._jacobians = model.inverse_jacobians(
            position, model.configuration(position, rotation, joints, crank))
        self._jacobian_pose = (position, rotation)
        return position, rotation, self._jacobians[:, 0, :].copy(), iterations

    def inverse_dynamics(self, position, rotation, twist, acceleration):
        """The whole virtual-cut inverse dynamics (seed steps 4-6) for one cycle.

        Arguments as for
        :meth:`~parallel_platform.dynamics.VirtualCutInverseDynamics.actuator_torques`.

        Returns
        -------
        parallel_platform.dynamics.InverseDynamicsResult
        """
        model = self.model
        pose = self._jacobian_pose
        if pose is not None and pose[0] is position and pose[1] is rotation:
            self._jacobian_pose = None
            q = model._configuration
            inverse_jacobians = self._jacobians
        else:
            self._jacobian_pose = None  # the configuration buffer is about to change
            joints = self.kinematics.leg_joints(position, rotation)
            q = model.configuration(position, rotation, joints,
                                    self.kinematics.crank_angles_of_joints(joints))
            inverse_jacobians = model.inverse_jacobians(position, q)
        torques, velocities, accelerations = model.dynamics(q, inverse_jacobians, twist,
                                                            acceleration)
        actuator_torques, jacobian, actuator_accelerations = combine_stacked(
            inverse_jacobians, torques, accelerations, self.rotor_inertia)
        self.cycles += 1
        return InverseDynamicsResult(actuator_torques, jacobian, actuator_accelerations,
                                     StackedLegResults(inverse_jacobians, torques, q.copy(),
                                                       velocities, accelerations))

    def map(self, position, rotation, twist, acceleration):
        """The six :class:`LegStepResult` for one cycle (the generic executor interface)."""
        return list(self.inverse_dynamics(position, rotation, twist, acceleration).legs)

    def status(self):
        """Diagnostics: ``{'name', 'cycles'}``."""
        return {'name': self.name, 'cycles': self.cycles}

    def close(self):
        """Nothing to release."""
