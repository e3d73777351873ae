"""Per-leg serial chains of the virtual-cut method, as Pinocchio models.

Each leg is an independent 6-DOF serial chain ending at the endplate frame (`LegChain`); together
the six chains hold every body of the closed mechanism exactly once.
"""

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from parallel_platform.kinematics import inverse, KinematicsError

#: Name of the end-link frame of every chain, which coincides with the endplate frame.
ENDPLATE_FRAME = 'endplate'
LOCAL_WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: Largest accepted magnitude of the second universal angle [rad], 5 deg short of its singularity.
UNIVERSAL_JOINT_LIMIT = math.radians(85.0)


def _rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation_x(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rotation_y(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def pinocchio_inertia(body, frame_offset=np.zeros(3)):
    """Pinocchio inertia of ``body`` in a frame whose origin sits at ``frame_offset``.

    Parameters
    ----------
    body : parallel_platform.model.RigidBodyInertia
        Mass properties in the body frame.
    frame_offset : numpy.ndarray, shape (3,)
        Origin of the target frame in body-frame coordinates (same axes) [m].
    """
    return pin.Inertia(body.mass, body.center_of_mass - frame_offset, body.rotational_inertia)


class LegStepResult(NamedTuple):
    """Everything one leg contributes to one control cycle (seed step 4 (a)-(d)).

    Attributes
    ----------
    inverse_jacobian : numpy.ndarray, shape (6, 6)
        G_i = J_i^-1, endplate twist to leg joint velocities.
    joint_torques : numpy.ndarray, shape (6,)
        tau_i: virtual joint torques of the open chain [N m].
    configuration, joint_velocities, joint_accelerations : numpy.ndarray
        theta_i (nq = 7), theta_dot_i and theta_ddot_i (nv = 6).

    Notes
    -----
    A named tuple rather than a dataclass: it is built six times per control
    cycle and crosses process boundaries in the pool executor.
    """

    inverse_jacobian: np.ndarray
    joint_torques: np.ndarray
    configuration: np.ndarray
    joint_velocities: np.ndarray
    joint_accelerations: np.ndarray


class LegChain:
    """One leg as a serial chain ending at the endplate.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
        Geometry and inertias.
    index : int
        Leg index, 0..5.
    kinematics : parallel_platform.kinematics.PlatformKinematics
        Closed-form kinematics of the platform (gives this leg's assembly branch
        and home crank angle; the universal and spherical joints are defined to
        be at zero, identity, at home).
    carries_endplate : bool
        Whether the end link has the endplate and payload mass (exactly one leg).

    Notes
    -----
    Each leg is an independent 6-DOF serial chain (seed, section 2, "Unified
    Computation"): actuator revolute, universal joint (two revolutes),
    spherical joint, and an end link whose frame coincides with the endplate
    frame. The end link of one leg carries the real endplate and payload;
    those of the other five are massless, so that the six chains together
    hold every body of the closed mechanism exactly once.

    Joint order (configuration ``q``, nq = 7; velocity, nv = 6): ``[actuator
    angle, universal angle about the actuator axis, universal angle about the
    cross axis, spherical joint (quaternion x, y, z, w)]``; velocities
    ``[actuator, universal 1, universal 2, spherical angular velocity in the
    endplate frame]``.

    The universe frame of every chain is the platform base frame; the leg's
    base attitude ``B_i`` and offset ``b_i`` of the seed's eq. 7 are the
    placement of the first joint, so the desired end-link pose of eq. 7 is
    the endplate pose itself.
    """

    def __init__(self, platform, kinematics, index, carries_endplate):
        leg = platform.legs[index]
        self.index = index
        self.leg_kinematics = kinematics.legs[index]
        self.crank_length = platform.crank_length
        self.rod_length = platform.rod_length
        actuator_attitude = self.leg_kinematics.attitude
        home_angle = kinematics.home_angles[index]

        # Universal-joint frame on the crank tip: x along the actuator axis, z along
        # the part of the home rod direction normal to it, so that the universal
        # angles are zero at home and far from their singularity (rod along x).
        home_joint = self.leg_kinematics.joint_in_actuator_frame(platform.home_position,
                                                                 np.eye(3))
        home_rod = _rotation_z(home_angle).T @ (
            np.array(home_joint) - self.crank_length * np.array(
                [math.cos(home_angle), math.sin(home_angle), 0.0]))
        z_axis = np.array([home_rod[0], home_rod[1], 0.0])
        z_axis /= np.linalg.norm(z_axis)
        tip_attitude = np.column_stack([[0.0, 0.0, 1.0], np.cross(z_axis, [0.0, 0.0, 1.0]),
                                        z_axis])
        self.tip_attitude_in_crank = tip_attitude
        self._tip_attitude_transpose = tip_attitude.T.tolist()
        first, second = self._universal_angles(home_angle, home_joint)
        rod_home = (actuator_attitude @ _rotation_z(home_angle) @ tip_attitude
                    @ _rotation_x(first) @ _rotation_y(second))

        model = pin.Model()
        model.name = f'leg_{index}'
        model.gravity = pin.Motion(platform.gravity, np.zeros(3))
        actuator = model.addJoint(0, pin.JointModelRZ(),
                                  pin.SE3(actuator_attitude, leg.pivot), 'actuator')
        model.appendBodyToJoint(actuator, pinocchio_inertia(platform.crank), pin.SE3.Identity())
        universal_1 = model.addJoint(
            actuator, pin.JointModelRX(),
            pin.SE3(tip_attitude, np.array([self.crank_length, 0.0, 0.0])), 'universal_1')
        universal_2 = model.addJoint(universal_1, pin.JointModelRY(), pin.SE3.Identity(),
                                     'universal_2')
        model.appendBodyToJoint(universal_2, pinocchio_inertia(platform.rod), pin.SE3.Identity())
        self.spherical_joint = model.addJoint(
            universal_2, pin.JointModelSpherical(),
            pin.SE3(rod_home.T, np.array([0.0, 0.0, self.rod_length])), 'spherical')
        if carries_endplate:
            model.appendBodyToJoint(
                self.spherical_joint,
                pinocchio_inertia(platform.moving_platform, leg.endplate_joint),
                pin.SE3.Identity())
        self.endplate_frame = model.addFrame(pin.Frame(
            ENDPLATE_FRAME, self.spherical_joint, 0, pin.SE3(np.eye(3), -leg.endplate_joint),
            pin.FrameType.OP_FRAME))
        self.model = model
        self.data = model.createData()
        self._zero_acceleration = np.zeros(model.nv)
        self._identity_sphere = np.array([0.0, 0.0, 0.0, 1.0])

    def _universal_angles(self, crank_angle, joint):
        """Universal-joint angles for the crank angle and actuator-frame joint centre."""
        cos_crank, sin_crank = math.cos(crank_angle), math.sin(crank_angle)
        x = joint[0] - self.crank_length * cos_crank
        y = joint[1] - self.crank_length * sin_crank
        rod = (cos_crank * x + sin_crank * y, -sin_crank * x + cos_crank * y, joint[2])
        (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = self._tip_attitude_transpose
        length = self.rod_length
        direction_x = (a0 * rod[0] + a1 * rod[1] + a2 * rod[2]) / length
        direction_y = (b0 * rod[0] + b1 * rod[1] + b2 * rod[2]) / length
        direction_z = (c0 * rod[0] + c1 * rod[1] + c2 * rod[2]) / length
        # Rx(a) Ry(b) e_z = (sin b, -sin a cos b, cos a cos b)
        return (math.atan2(-direction_y, direction_z),
                math.asin(max(-1.0, min(1.0, direction_x))))

    def configuration(self, position, rotation):
        """All joint coordinates theta_i of this leg for an endplate pose (eq. 1, closed form).

        Parameters
        ----------
        position, rotation
            Endplate pose in the base frame.

        Returns
        -------
        numpy.ndarray, shape (7,)
            Pinocchio configuration of the chain.

        Raises
        ------
        KinematicsError
            If the leg cannot reach the pose or its universal joint comes within
            5 deg of its singularity.
        """
        joint = self.leg_kinematics.joint_in_actuator_frame(position, rotation)
        crank_angle = self.leg_kinematics.crank_angle(joint)
        first, second = self._universal_angles(crank_angle, joint)
        if abs(second) > UNIVERSAL_JOINT_LIMIT:
            raise KinematicsError(f'leg {self.index}: universal joint near its singularity')
        q = np.array([crank_angle, first, second, 0.0, 0.0, 0.0, 1.0])
        # The spherical joint's parent frame from the chain itself, then the rest.
        pin.forwardKinematics(self.model, self.data, q)
        spherical = self.data.oMi[self.spherical_joint].rotation.T @ rotation
        # Column-major: eigenpy 3.13 leaks the copy it makes of a row-major matrix for
        # Quaternion(Matrix3), about 80 bytes a call (conversions._set_pose says more).
        q[3:] = pin.Quaternion(np.asfortranarray(spherical)).coeffs()
        return q

    def step(self, position, rotation, twist, acceleration):
        """One leg's whole share of a control cycle: seed step 4 (a)-(d).

        Parameters
        ----------
        position, rotation
            Endplate pose at which the dynamics are evaluated.
        twist : numpy.ndarray, shape (6,)
            Endplate twist ``[v, w]`` (base-frame axes) [m/s, rad/s].
        acceleration : numpy.ndarray, shape (6,)
            Commanded classical endplate acceleration ``x_hat_ddot_E`` [m/s^2, rad/s^2].

        Returns
        -------
        LegStepResult
            G_i, tau_i and the leg's joint motion (eq. 4 and 5, then Newton-Euler).
        """
        model, data = self.model, self.data
        q = self.configuration(position, rotation)
        jacobian = pin.computeFrameJacobian(model, data, q, self.endplate_frame,
                                            LOCAL_WORLD_ALIGNED)
        inverse_jacobian = inverse(jacobian)
        velocities = inverse_jacobian @ twist
        pin.forwardKinematics(model, data, q, velocities, self._zero_acceleration)
        drift = pin.getFrameClassicalAcceleration(model, data, self.endplate_frame,
                                                  LOCAL_WORLD_ALIGNED).vector
        accelerations = inverse_jacobian @ (acceleration - drift)
        torques = pin.rnea(model, data, q, velocities, accelerations)
        return LegStepResult(inverse_jacobian, torques.copy(), q, velocities, accelerations)

    def endplate_jacobian(self, q):
        """J_i = d x_E / d theta_i at configuration ``q`` (base-frame axes), shape (6, 6)."""
        return pin.computeFrameJacobian(self.model, self.data, q, self.endplate_frame,
                                        LOCAL_WORLD_ALIGNED).copy()

    def endplate_pose(self, q):
        """Endplate pose reached by this chain at ``q``: (position, rotation)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        placement = self.data.oMf[self.endplate_frame]
        return placement.translation.copy(), placement.rotation.copy()
