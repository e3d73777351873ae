"""Records the simulator returns: IMU samples, energy, modes, linearised plants."""

from dataclasses import dataclass

import numpy as np

from parallel_platform.model import HEAVE


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading, sensor frame.

    Attributes
    ----------
    time : float
        Instant the sample describes [s].
    specific_force : numpy.ndarray, shape (3,)
        ``R_s^T (a_s - g)`` plus bias and noise [m/s^2]; +9.81 along the up axis at rest.
    angular_velocity : numpy.ndarray, shape (3,)
        ``R_s^T w`` plus bias and noise [rad/s].
    """

    time: float
    specific_force: np.ndarray
    angular_velocity: np.ndarray


@dataclass(frozen=True)
class EnergyBalance:
    """Mechanical energy of the simulated platform [J].

    Attributes
    ----------
    kinetic : float
        Links, payload and rotors.
    gravitational : float
        Zero at the base-frame origin.
    elastic : float
        Transmission springs.
    actuator_work : float
        Work done by the motor torques since :meth:`PlatformSimulator.reset`.
    """

    kinetic: float
    gravitational: float
    elastic: float
    actuator_work: float

    @property
    def total(self):
        """Kinetic + gravitational + elastic [J]."""
        return self.kinetic + self.gravitational + self.elastic


@dataclass(frozen=True)
class Mode:
    """One oscillatory mode of the linearised simulator.

    Attributes
    ----------
    frequency : float
        Undamped natural frequency ``|lambda|`` [rad/s].
    damping_ratio : float
        ``-Re(lambda) / |lambda|`` [-].
    endplate_shape : numpy.ndarray, shape (6,)
        Magnitude of the endplate pose part of the eigenvector, normalised [-].
    transmission_deflection : float
        ``|dphi - S dx| / max(|dphi|, |S dx|)`` of the eigenvector: about 0
        when motors and cranks move together, 1 or more when the springs wind
        up (0 without motor states) [-].
    """

    frequency: float
    damping_ratio: float
    endplate_shape: np.ndarray
    transmission_deflection: float = 0.0

    @property
    def heave_participation(self):
        """Share of heave in the endplate motion of the mode [-]."""
        return float(self.endplate_shape[HEAVE])


@dataclass(frozen=True)
class LinearizedPlant:
    """The simulator linearised about rest: ``x_dot = A x + B u``, ``y = C x``.

    Attributes
    ----------
    state_matrix, input_matrix, output_matrix : numpy.ndarray
        ``A`` (n, n), ``B`` (n, 6) per N m of motor torque, ``C`` (6, n) to
        encoder angles [rad].
    actuator_jacobian : numpy.ndarray, shape (6, 6)
        S at the pose: crank angle per endplate pose increment.
    holding_torques : numpy.ndarray, shape (6,)
        Motor torques of the equilibrium [N m].
    encoder_angles : numpy.ndarray, shape (6,)
        Encoder angles of the equilibrium (unquantised) [rad].
    """

    state_matrix: np.ndarray
    input_matrix: np.ndarray
    output_matrix: np.ndarray
    actuator_jacobian: np.ndarray
    holding_torques: np.ndarray
    encoder_angles: np.ndarray
