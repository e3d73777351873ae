"""Virtual-cut inverse dynamics of the closed-chain platform (seed eq. 4-6), leg by leg."""

from dataclasses import dataclass

import numpy as np

from parallel_platform.kinematics import PlatformKinematics, solve
from parallel_platform.leg_chain import LegChain

ENDPLATE_LEG = 0


@dataclass(frozen=True)
class InverseDynamicsResult:
    """Actuator torques of one cycle and what produced them.

    Attributes
    ----------
    actuator_torques : numpy.ndarray, shape (6,)
        tau_1, including the reflected rotor inertia [N m].
    actuator_jacobian : numpy.ndarray, shape (6, 6)
        S = d theta_1 / d x_E gathered from the first rows of the G_i.
    actuator_accelerations : numpy.ndarray, shape (6,)
        theta_ddot_1 [rad/s^2].
    legs : tuple of parallel_platform.leg_chain.LegStepResult
        The per-leg results.
    """

    actuator_torques: np.ndarray
    actuator_jacobian: np.ndarray
    actuator_accelerations: np.ndarray
    legs: tuple


def build_leg_chains(platform, kinematics=None):
    """The six per-leg chains; the endplate and payload ride on leg ``ENDPLATE_LEG``."""
    kinematics = kinematics or PlatformKinematics(platform)
    return tuple(LegChain(platform, kinematics, index, index == ENDPLATE_LEG)
                 for index in range(len(platform.legs)))


def combine_leg_results(leg_results, rotor_inertia):
    """Seed steps 5-6: gather S and W from the G_i and transform the torques (eq. 6).

    Parameters
    ----------
    leg_results : sequence of parallel_platform.leg_chain.LegStepResult
        One result per leg, in leg order.
    rotor_inertia : float
        Reflected rotor inertia of each actuator [kg m^2]; it is not part of
        the link chains and adds ``rotor_inertia * theta_ddot_1`` directly.

    Returns
    -------
    InverseDynamicsResult
    """
    count = len(leg_results)
    actuator_jacobian = np.empty((count, 6))
    actuator_accelerations = np.empty(count)
    generalized_force = np.zeros(6)
    for index, leg in enumerate(leg_results):
        actuator_jacobian[index] = leg.inverse_jacobian[0]
        actuator_accelerations[index] = leg.joint_accelerations[0]
        generalized_force += leg.joint_torques @ leg.inverse_jacobian
    torques = solve(actuator_jacobian.T, generalized_force)
    torques += rotor_inertia * actuator_accelerations
    return InverseDynamicsResult(torques, actuator_jacobian, actuator_accelerations,
                                 tuple(leg_results))


class SerialLegExecutor:
    """Runs the six leg steps one after another in this process."""

    name = 'serial'

    def __init__(self, leg_chains):
        self.leg_chains = leg_chains

    def map(self, position, rotation, twist, acceleration):
        """Return the six :class:`LegStepResult` for one cycle."""
        return [leg.step(position, rotation, twist, acceleration) for leg in self.leg_chains]

    def status(self):
        """Diagnostics: ``{'name': 'serial'}``."""
        return {'name': 'serial'}

    def close(self):
        """Nothing to release."""


class VirtualCutInverseDynamics:
    """Actuator torques for a commanded endplate acceleration (seed eq. 4-6).

    The closed mechanism is cut at the spherical joints of five legs; each leg
    becomes a serial chain ending at the endplate (:mod:`parallel_platform.leg_chain`),
    the six chains are evaluated independently (one parallel segment per cycle)
    and their virtual torques are mapped to the six actuators by
    ``tau_1 = S^-T W^T tau_0 = S^-T sum_i G_i^T tau_i``.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
        Platform model.
    executor : object, optional
        Runs the leg steps; :class:`SerialLegExecutor` when omitted, or any of
        :func:`parallel_platform.leg_executors.make_leg_executor`'s. An
        executor with an ``inverse_dynamics`` method (fused, shared-memory
        pool) computes the whole result itself; otherwise its ``map`` gives
        the per-leg results and :func:`combine_leg_results` the torques.

    Examples
    --------
    >>> from parallel_platform.model import load_default_platform
    >>> platform = load_default_platform()
    >>> dynamics = VirtualCutInverseDynamics(platform)
    >>> result = dynamics.actuator_torques(platform.home_position, np.eye(3),
    ...                                    np.zeros(6), np.zeros(6))
    >>> result.actuator_torques.shape
    (6,)
    """

    def __init__(self, platform, executor=None):
        self.platform = platform
        self.leg_chains = build_leg_chains(platform)
        self.executor = executor or SerialLegExecutor(self.leg_chains)
        self._whole = getattr(self.executor, 'inverse_dynamics', None)

    def actuator_torques(self, position, rotation, twist, acceleration):
        """tau_1 that gives the endplate ``acceleration`` at the state ``(pose, twist)``.

        Parameters
        ----------
        position : numpy.ndarray, shape (3,)
            Endplate origin, base frame [m].
        rotation : numpy.ndarray, shape (3, 3)
            Endplate orientation (endplate to base).
        twist : numpy.ndarray, shape (6,)
            Endplate ``[v, w]``, base-frame axes [m/s, rad/s].
        acceleration : numpy.ndarray, shape (6,)
            Classical endplate acceleration ``[dv/dt, dw/dt]``, base-frame axes
            [m/s^2, rad/s^2].

        Returns
        -------
        InverseDynamicsResult
        """
        twist = np.asarray(twist, dtype=float)
        acceleration = np.asarray(acceleration, dtype=float)
        if self._whole is not None:
            return self._whole(position, rotation, twist, acceleration)
        leg_results = self.executor.map(position, rotation, twist, acceleration)
        return combine_leg_results(leg_results, self.platform.actuator.rotor_inertia)

    def close(self):
        """Release the executor."""
        self.executor.close()
