"""Closed-chain model of the whole platform with Lagrange multipliers.

One Pinocchio tree, closed by point constraints and solved as one KKT system: the independent
check of the virtual-cut inverse dynamics and the rigid core of the platform simulator.
"""

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from parallel_platform.kinematics import KinematicsError
from parallel_platform.leg_chain import pinocchio_inertia

LOCAL_WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: Velocity coordinates of the free-flying endplate (first in ``v``).
FREE_FLYER_DOF = 6
#: Joints per leg in the tree (crank, universal 1, universal 2), and constraint rows per leg.
LEG_DOF = 3


@dataclass(frozen=True)
class ConstrainedAcceleration:
    """Result of one forward-dynamics evaluation.

    Attributes
    ----------
    joint_accelerations : numpy.ndarray, shape (24,)
        dv [tree coordinates].
    constraint_forces : numpy.ndarray, shape (18,)
        lambda: force on each rod tip from the endplate, base-frame axes [N].
    endplate_acceleration : numpy.ndarray, shape (6,)
        Classical endplate acceleration, base-frame axes [m/s^2, rad/s^2].
    """

    joint_accelerations: np.ndarray
    constraint_forces: np.ndarray
    endplate_acceleration: np.ndarray


class ClosedChainPlatform:
    """Free-flying endplate plus six legs, closed by point constraints.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
        Geometry and inertias.
    leg_chains : sequence of parallel_platform.leg_chain.LegChain
        Only the placements of their first three joints are read (the physical
        geometry of crank and universal joint); no kinematics or dynamics of
        the chains are used.
    include_rotor_inertia : bool
        Add the reflected rotor inertia to the crank joints (rigid
        transmission). A simulator with a compliant transmission models the
        rotors as separate bodies and passes False.

    Notes
    -----
    This is the seed's "earlier method" and is deliberately built differently
    from the controller's per-leg chains: one tree holding a free-flying
    endplate and six crank-universal-rod legs, closed by eighteen point
    constraints (rod tip on endplate joint centre). Leg joint positions come
    from Newton iteration on the constraints, not from the controller's
    closed-form inverse kinematics.

    Coordinates: ``q = [p (3), quaternion x, y, z, w (4), leg 0 (crank, u1, u2), ...]``
    (nq = 25) and ``v = [v_local (3), w_local (3), leg 0 rates (3), ...]`` (nv = 24),
    where the free-flyer velocity is expressed in the endplate frame (Pinocchio's
    convention).
    """

    def __init__(self, platform, leg_chains, include_rotor_inertia=True):
        self.platform = platform
        self.rotor_inertia = platform.actuator.rotor_inertia if include_rotor_inertia else 0.0
        model = pin.Model()
        model.name = 'closed_chain_platform'
        model.gravity = pin.Motion(platform.gravity, np.zeros(3))
        endplate = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), 'endplate')
        model.appendBodyToJoint(endplate, pinocchio_inertia(platform.moving_platform),
                                pin.SE3.Identity())
        self.endplate_frame = model.addFrame(pin.Frame(
            'endplate', endplate, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
        self.rod_tip_frames = []
        self.endplate_joint_frames = []
        self.actuator_velocity_indices = []
        for index, (leg, chain) in enumerate(zip(platform.legs, leg_chains)):
            placements = chain.model.jointPlacements
            crank = model.addJoint(0, pin.JointModelRZ(), placements[1], f'actuator_{index}')
            model.appendBodyToJoint(crank, pinocchio_inertia(platform.crank), pin.SE3.Identity())
            first = model.addJoint(crank, pin.JointModelRX(), placements[2],
                                   f'universal_1_{index}')
            second = model.addJoint(first, pin.JointModelRY(), placements[3],
                                    f'universal_2_{index}')
            model.appendBodyToJoint(second, pinocchio_inertia(platform.rod), pin.SE3.Identity())
            self.rod_tip_frames.append(model.addFrame(pin.Frame(
                f'rod_tip_{index}', second, 0,
                pin.SE3(np.eye(3), np.array([0.0, 0.0, platform.rod_length])),
                pin.FrameType.OP_FRAME)))
            self.endplate_joint_frames.append(model.addFrame(pin.Frame(
                f'endplate_joint_{index}', endplate, 0, pin.SE3(np.eye(3), leg.endplate_joint),
                pin.FrameType.OP_FRAME)))
            self.actuator_velocity_indices.append(model.joints[crank].idx_v)
        self.model = model
        self.data = model.createData()
        self.leg_velocity_slices = [slice(FREE_FLYER_DOF + LEG_DOF * k,
                                          FREE_FLYER_DOF + LEG_DOF * (k + 1))
                                    for k in range(len(platform.legs))]
        self.actuator_velocity_indices = np.array(self.actuator_velocity_indices)
        self.constraint_count = LEG_DOF * len(platform.legs)
        neutral = pin.neutral(model)
        self._last_legs = neutral[7:].copy()

    # -- state on the constraint manifold ---------------------------------------------------

    def configuration(self, position, rotation, initial_legs=None, tolerance=1e-13,
                      max_iterations=30):
        """Tree configuration for an endplate pose, legs solved by Newton on the constraints.

        Parameters
        ----------
        position, rotation
            Endplate pose in the base frame.
        initial_legs : numpy.ndarray, shape (18,), optional
            Starting leg angles; the previous solution when omitted.

        Returns
        -------
        numpy.ndarray, shape (25,)

        Raises
        ------
        KinematicsError
            If the constraints are not met to ``tolerance`` [m].
        """
        model, data = self.model, self.data
        # Column-major: eigenpy leaks its copy of a row-major matrix (see leg_chain).
        q = np.concatenate([position, pin.Quaternion(np.asfortranarray(rotation)).coeffs(),
                            self._last_legs if initial_legs is None else initial_legs])
        for _ in range(max_iterations):
            residual = self.constraint_residual(q)
            if np.max(np.abs(residual)) < tolerance:
                self._last_legs = q[7:].copy()
                return q
            pin.computeJointJacobians(model, data, q)
            for k, frame in enumerate(self.rod_tip_frames):
                jacobian = pin.getFrameJacobian(model, data, frame, LOCAL_WORLD_ALIGNED)
                legs = self.leg_velocity_slices[k]
                rows = slice(LEG_DOF * k, LEG_DOF * (k + 1))
                step = np.linalg.solve(jacobian[:3, legs], -residual[rows])
                q[legs.start + 1:legs.stop + 1] += step
        raise KinematicsError('closed-chain assembly did not converge '
                              f'(residual {np.max(np.abs(residual)):.3g} m)')

    def constraint_residual(self, q):
        """Rod-tip minus endplate-joint positions, stacked, base frame [m], shape (18,)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        frames = self.data.oMf
        return np.concatenate([frames[tip].translation - frames[joint].translation
                               for tip, joint in zip(self.rod_tip_frames,
                                                     self.endplate_joint_frames)])

    def constraint_jacobian(self, q):
        """Jc (18 x 24): rate of the constraint residual; needs no prior computation."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        return np.vstack([
            pin.getFrameJacobian(model, data, tip, LOCAL_WORLD_ALIGNED)[:3]
            - pin.getFrameJacobian(model, data, joint, LOCAL_WORLD_ALIGNED)[:3]
            for tip, joint in zip(self.rod_tip_frames, self.endplate_joint_frames)])

    def velocity(self, q, twist):
        """Tree velocity for an endplate twist ``[v, w]`` (base-frame axes), shape (24,)."""
        rotation = pin.Quaternion(q[3:7]).toRotationMatrix()
        v = np.zeros(self.model.nv)
        v[:3] = rotation.T @ twist[:3]
        v[3:6] = rotation.T @ twist[3:]
        jacobian = self.constraint_jacobian(q)
        # Jc v = 0 splits into one 3x3 system per leg (endplate part moved right).
        for k, legs in enumerate(self.leg_velocity_slices):
            rows = slice(LEG_DOF * k, LEG_DOF * (k + 1))
            v[legs] = np.linalg.solve(jacobian[rows, legs], -jacobian[rows, :6] @ v[:6])
        return v

    def endplate_state(self, q, v):
        """Endplate pose and twist from the tree state: (position, rotation, twist)."""
        rotation = pin.Quaternion(q[3:7]).normalized().toRotationMatrix()
        twist = np.concatenate([rotation @ v[:3], rotation @ v[3:6]])
        return q[:3].copy(), rotation, twist

    def actuator_angles(self, q):
        """Crank angles theta_1 in leg order [rad], shape (6,)."""
        return q[7::LEG_DOF].copy()

    def actuator_velocities(self, v):
        """Crank rates [rad/s], shape (6,)."""
        return v[self.actuator_velocity_indices].copy()

    # -- dynamics ---------------------------------------------------------------------------

    def mass_matrix(self, q):
        """Joint-space inertia (with the rotor inertia on the cranks if included), (24, 24)."""
        mass = pin.crba(self.model, self.data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        actuators = self.actuator_velocity_indices
        mass[actuators, actuators] += self.rotor_inertia
        return mass

    def forward_dynamics(self, q, v, actuator_torques, stabilisation=(0.0, 0.0)):
        """Accelerations and constraint forces under actuator torques (KKT solve).

        Parameters
        ----------
        q, v : numpy.ndarray
            Tree state.
        actuator_torques : numpy.ndarray, shape (6,)
            Torques on the cranks [N m]. Further joint torques (friction, the
            transmission) may be passed as a full ``(24,)`` vector instead.
        stabilisation : tuple of float
            Baumgarte gains ``(alpha, beta)``: the constraint acceleration obeys
            ``ddphi + 2 alpha dphi + beta^2 phi = 0``; zero for an exact state.

        Returns
        -------
        ConstrainedAcceleration

        Notes
        -----
        The dynamics

            M(q) dv + h(q, v) = B^T tau + Jc^T lambda,    Jc dv = -gamma - stabilisation

        are solved as one KKT system for ``dv`` and ``lambda``; ``B^T tau``
        places the actuator torques on the crank joints, ``gamma`` is the
        constraint drift (the second derivative of the constraint residual at
        ``dv = 0``) and the stabilisation is the Baumgarte term of
        `stabilisation`.
        """
        model, data = self.model, self.data
        torques = np.asarray(actuator_torques, dtype=float)
        if torques.shape == (len(self.actuator_velocity_indices),):
            generalized = np.zeros(model.nv)
            generalized[self.actuator_velocity_indices] = torques
        else:
            generalized = torques
        mass = self.mass_matrix(q)
        bias = pin.nonLinearEffects(model, data, q, v)
        jacobian = self.constraint_jacobian(q)
        drift = self._constraint_drift(q, v)
        alpha, beta = stabilisation
        if alpha or beta:
            drift = drift + 2.0 * alpha * (jacobian @ v) + beta ** 2 * self.constraint_residual(q)
        size, count = model.nv, self.constraint_count
        kkt = np.zeros((size + count, size + count))
        kkt[:size, :size] = mass
        kkt[:size, size:] = -jacobian.T
        kkt[size:, :size] = jacobian
        solution = np.linalg.solve(kkt, np.concatenate([generalized - bias, -drift]))
        accelerations = solution[:size]
        pin.forwardKinematics(model, data, q, v, accelerations)
        endplate = pin.getFrameClassicalAcceleration(model, data, self.endplate_frame,
                                                     LOCAL_WORLD_ALIGNED).vector
        return ConstrainedAcceleration(accelerations, solution[size:], endplate.copy())

    def _constraint_drift(self, q, v):
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
        return np.concatenate([
            pin.getFrameClassicalAcceleration(model, data, tip, LOCAL_WORLD_ALIGNED).linear
            - pin.getFrameClassicalAcceleration(model, data, joint, LOCAL_WORLD_ALIGNED).linear
            for tip, joint in zip(self.rod_tip_frames, self.endplate_joint_frames)])

    def kinetic_energy(self, q, v):
        """Kinetic energy of all links, payload and rotors [J]."""
        return 0.5 * v @ self.mass_matrix(q) @ v

    def potential_energy(self, q):
        """Gravitational potential energy, zero at the base-frame origin [J]."""
        return pin.computePotentialEnergy(self.model, self.data, q)
