"""The per-leg results of one cycle as stacked arrays, and the torque transformation on them."""

import math

import numpy as np

from parallel_platform.kinematics import KinematicsError, solve
from parallel_platform.leg_chain import LegStepResult


class StackedLegResults:
    """The per-leg results of one cycle as a sequence of :class:`LegStepResult`.

    Built lazily from the stacked arrays of a fused evaluation (one object per
    cycle instead of six named tuples); indexing gives leg ``i``'s result as
    views into those arrays.
    """

    __slots__ = ('inverse_jacobians', 'joint_torques', 'configurations', 'joint_velocities',
                 'joint_accelerations')

    def __init__(self, inverse_jacobians, joint_torques, configurations, joint_velocities,
                 joint_accelerations):
        self.inverse_jacobians = inverse_jacobians
        self.joint_torques = joint_torques
        self.configurations = configurations
        self.joint_velocities = joint_velocities
        self.joint_accelerations = joint_accelerations

    def __len__(self):
        return len(self.joint_torques)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return tuple(self[i] for i in range(len(self))[index])
        return LegStepResult(self.inverse_jacobians[index], self.joint_torques[index],
                             self.configurations[index], self.joint_velocities[index],
                             self.joint_accelerations[index])

    def __iter__(self):
        return (self[i] for i in range(len(self)))


def combine_stacked(inverse_jacobians, joint_torques, joint_accelerations, rotor_inertia):
    """Seed steps 5-6 on stacked arrays: S, W and ``tau_1 = S^-T sum_i G_i^T tau_i``.

    Parameters
    ----------
    inverse_jacobians : numpy.ndarray, shape (6, 6, 6)
        G_i per leg (leg, joint, twist component).
    joint_torques, joint_accelerations : numpy.ndarray, shape (6, 6)
        tau_i [N m] and theta_ddot_i [rad/s^2] per leg.
    rotor_inertia : float
        Reflected rotor inertia of each actuator [kg m^2].

    Returns
    -------
    torques, actuator_jacobian, actuator_accelerations : numpy.ndarray
        tau_1 (6,) [N m], S (6, 6) and theta_ddot_1 (6,) [rad/s^2].
    """
    actuator_jacobian = inverse_jacobians[:, 0, :].copy()
    actuator_accelerations = joint_accelerations[:, 0].copy()
    generalized_force = joint_torques.reshape(-1) @ inverse_jacobians.reshape(-1, 6)
    torques = solve(actuator_jacobian.T, generalized_force)
    torques += rotor_inertia * actuator_accelerations
    if not np.maximum.reduce(np.abs(torques)) < math.inf:  # non-finite: a singular G_i
        raise KinematicsError('singular configuration: Jacobian not invertible')
    return torques, actuator_jacobian, actuator_accelerations
