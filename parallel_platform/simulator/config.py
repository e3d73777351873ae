"""Configuration of the simulated platform (``config/simulator.yaml``) and its loader."""

import dataclasses
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from parallel_platform.config import (ConfigError, default_config_dir, FieldReader,
                                      load_config_file)


@dataclass(frozen=True)
class TransmissionConfig:
    """Compliant transmission between each motor and its crank.

    Attributes
    ----------
    enabled : bool
        False: rigid transmission (rotor inertia on the crank, encoder on the crank).
    motor_inertia : float or None
        Motor-side inertia at the crank shaft [kg m^2]; None takes the
        platform's ``actuator.rotor_inertia`` (what the controller's model assumes).
    target_mode_frequency : float or None
        Undamped natural frequency [rad/s] of the dominant (heave) mode of the
        linearised simulator at home; the stiffness is solved for it. None uses
        ``stiffness``.
    stiffness : float or None
        Torsional stiffness [N m/rad], used when ``target_mode_frequency`` is None.
    damping_ratio : float
        Damping of the transmission as a fraction of critical for the dominant
        mode: ``c = 2 zeta k / omega`` [-].
    """

    enabled: bool = True
    motor_inertia: float = None
    target_mode_frequency: float = 100.0
    stiffness: float = None
    damping_ratio: float = 0.05


@dataclass(frozen=True)
class JointFriction:
    """Coulomb and viscous friction of one kind of joint.

    Attributes
    ----------
    coulomb : float
        Coulomb torque [N m].
    viscous : float
        Viscous coefficient [N m s/rad].
    """

    coulomb: float = 0.0
    viscous: float = 0.0


@dataclass(frozen=True)
class FrictionConfig:
    """Joint friction; ``actuator`` acts on the motor (or the crank if the transmission is rigid).

    Attributes
    ----------
    enabled : bool
    smoothing_velocity : float
        ``w_s`` of ``F tanh(w / w_s)`` [rad/s].
    actuator, universal, spherical : JointFriction
        Per motor, per universal-joint axis, per spherical joint (on the
        magnitude of the relative angular velocity).
    """

    enabled: bool = True
    smoothing_velocity: float = 0.02
    actuator: JointFriction = JointFriction()
    universal: JointFriction = JointFriction()
    spherical: JointFriction = JointFriction()


@dataclass(frozen=True)
class ImuConfig:
    """IMU on the endplate.

    Attributes
    ----------
    rate : float
        Sample rate [Hz]; the simulator rate must be a multiple of it.
    mounting_position : numpy.ndarray, shape (3,)
        Sensor origin in the endplate frame [m].
    mounting_rotation : numpy.ndarray, shape (3, 3)
        Sensor axes in the endplate frame (sensor to endplate).
    noise_enabled : bool
    accelerometer_noise : float
        Standard deviation per sample and axis [m/s^2].
    gyroscope_noise : float
        Standard deviation per sample and axis [rad/s].
    bias_enabled : bool
    accelerometer_bias, gyroscope_bias : numpy.ndarray, shape (3,)
        Constant biases in the sensor frame [m/s^2, rad/s].
    """

    rate: float = 1000.0
    mounting_position: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    mounting_rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    noise_enabled: bool = True
    accelerometer_noise: float = 0.0
    gyroscope_noise: float = 0.0
    bias_enabled: bool = True
    accelerometer_bias: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    gyroscope_bias: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class SimulatorConfig:
    """Everything the simulator adds to the platform model (``config/simulator.yaml``).

    Attributes
    ----------
    rate : float
        Integration rate [Hz].
    seed : int
        Seed of the noise generator.
    transmission : TransmissionConfig
    friction : FrictionConfig
    torque_limit_enabled : bool
        Clip motor torques at the platform's ``actuator.torque_limit``.
    delay_enabled : bool
    delay : float
        Actuation delay [s]: a command given at ``t`` acts from ``t + delay``;
        a multiple of the integration step.
    encoder_quantisation_enabled : bool
    encoder_counts_per_revolution : int
        Counts per revolution of the crank shaft (after the gearbox).
    imu : ImuConfig
    baumgarte_alpha, baumgarte_beta : float
        Constraint stabilisation ``ddphi + 2 alpha dphi + beta^2 phi = 0`` [1/s].
        With semi-implicit Euler the steady error is about ``alpha dt gamma /
        beta^2`` for a constraint acceleration drift ``gamma``, and the discrete
        error dynamics are stable for ``2 alpha dt + (beta dt)^2 < 4``.
    projection_tolerance : float
        Constraint violation above which the state is projected [m].
    """

    rate: float = 2000.0
    seed: int = 0
    transmission: TransmissionConfig = TransmissionConfig()
    friction: FrictionConfig = FrictionConfig()
    torque_limit_enabled: bool = True
    delay_enabled: bool = True
    delay: float = 0.001
    encoder_quantisation_enabled: bool = True
    encoder_counts_per_revolution: int = 2 ** 22
    imu: ImuConfig = ImuConfig()
    baumgarte_alpha: float = 100.0
    baumgarte_beta: float = 1500.0
    projection_tolerance: float = 1e-7

    def ideal(self):
        """This configuration with everything the rigid model does not know switched off.

        Rigid transmission, no friction, no torque limit, no delay, no encoder
        quantisation, no IMU noise or bias: the plant the dynamic controller assumes.
        """
        return dataclasses.replace(
            self, transmission=dataclasses.replace(self.transmission, enabled=False),
            friction=dataclasses.replace(self.friction, enabled=False),
            torque_limit_enabled=False, delay_enabled=False,
            encoder_quantisation_enabled=False,
            imu=dataclasses.replace(self.imu, noise_enabled=False, bias_enabled=False))


def _friction(reader):
    reader.reject_unknown({'coulomb', 'viscous'})
    return JointFriction(reader.number('coulomb', minimum=0.0),
                         reader.number('viscous', minimum=0.0))


def simulator_config_from_dict(document, source='simulator'):
    """Build a :class:`SimulatorConfig` from a parsed YAML document.

    Parameters
    ----------
    document : dict
        Parsed YAML with a top-level ``simulator`` mapping (see ``config/simulator.yaml``).
    source : str
        Name used in the error for a missing top-level mapping.

    Returns
    -------
    SimulatorConfig

    Raises
    ------
    parallel_platform.config.ConfigError
        If a field is missing, unknown, of the wrong type or out of range; the
        message names it, e.g. ``simulator.friction.actuator.coulomb``.
    """
    if not isinstance(document, dict) or not isinstance(document.get('simulator'), dict):
        raise ConfigError(f'{source}: expected a top-level mapping "simulator"')
    root = FieldReader(document['simulator'], 'simulator')
    root.reject_unknown({'rate', 'seed', 'transmission', 'friction', 'torque_limit',
                         'actuation_delay', 'encoder', 'imu', 'constraints'})
    rate = root.number('rate', strictly_positive=True)

    node = root.section('transmission')
    node.reject_unknown({'enabled', 'motor_inertia', 'target_mode_frequency', 'stiffness',
                         'damping_ratio'})
    transmission = TransmissionConfig(
        enabled=node.flag('enabled'),
        motor_inertia=node.number('motor_inertia', None, strictly_positive=True, optional=True),
        target_mode_frequency=node.number('target_mode_frequency', None, strictly_positive=True,
                                          optional=True),
        stiffness=node.number('stiffness', None, strictly_positive=True, optional=True),
        damping_ratio=node.number('damping_ratio', minimum=0.0, maximum=1.0))
    if transmission.target_mode_frequency is None and transmission.stiffness is None:
        raise ConfigError('simulator.transmission.stiffness: give a stiffness or a '
                          'target_mode_frequency')
    if transmission.target_mode_frequency is not None and transmission.stiffness is not None:
        raise ConfigError('simulator.transmission.stiffness: give either stiffness or '
                          'target_mode_frequency, not both (set the other to null)')

    node = root.section('friction')
    node.reject_unknown({'enabled', 'smoothing_velocity', 'actuator', 'universal', 'spherical'})
    friction = FrictionConfig(
        enabled=node.flag('enabled'),
        smoothing_velocity=node.number('smoothing_velocity', strictly_positive=True),
        actuator=_friction(node.section('actuator')),
        universal=_friction(node.section('universal')),
        spherical=_friction(node.section('spherical')))

    limit = root.section('torque_limit')
    limit.reject_unknown({'enabled'})
    delay = root.section('actuation_delay')
    delay.reject_unknown({'enabled', 'duration'})
    delay_duration = delay.number('duration', minimum=0.0)
    steps = delay_duration * rate
    if abs(steps - round(steps)) > 1e-6:
        raise ConfigError(f'simulator.actuation_delay.duration: {delay_duration} s is not a '
                          f'multiple of the integration step 1/{rate:g} s')
    encoder = root.section('encoder')
    encoder.reject_unknown({'enabled', 'counts_per_revolution'})

    node = root.section('imu')
    node.reject_unknown({'rate', 'mounting', 'noise', 'bias'})
    imu_rate = node.number('rate', strictly_positive=True)
    ratio = rate / imu_rate
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(f'simulator.imu.rate: {imu_rate:g} Hz does not divide the '
                          f'simulator rate {rate:g} Hz')
    mounting = node.section('mounting')
    mounting.reject_unknown({'position', 'rpy_deg'})
    roll, pitch, yaw = np.deg2rad(mounting.vector('rpy_deg', 3))
    noise = node.section('noise')
    noise.reject_unknown({'enabled', 'accelerometer_std', 'gyroscope_std'})
    bias = node.section('bias')
    bias.reject_unknown({'enabled', 'accelerometer', 'gyroscope'})
    imu = ImuConfig(
        rate=imu_rate,
        mounting_position=mounting.vector('position', 3),
        mounting_rotation=pin.rpy.rpyToMatrix(roll, pitch, yaw),
        noise_enabled=noise.flag('enabled'),
        accelerometer_noise=noise.number('accelerometer_std', minimum=0.0),
        gyroscope_noise=noise.number('gyroscope_std', minimum=0.0),
        bias_enabled=bias.flag('enabled'),
        accelerometer_bias=bias.vector('accelerometer', 3),
        gyroscope_bias=bias.vector('gyroscope', 3))

    constraints = root.section('constraints')
    constraints.reject_unknown({'baumgarte_alpha', 'baumgarte_beta', 'projection_tolerance'})
    alpha = constraints.number('baumgarte_alpha', minimum=0.0)
    beta = constraints.number('baumgarte_beta', minimum=0.0)
    if 2.0 * alpha / rate + (beta / rate) ** 2 >= 4.0:
        raise ConfigError(f'simulator.constraints.baumgarte_beta: alpha {alpha:g} and beta '
                          f'{beta:g} 1/s make the discrete constraint correction unstable at '
                          f'{rate:g} Hz (need 2 alpha dt + (beta dt)^2 < 4)')
    return SimulatorConfig(
        rate=rate,
        seed=root.integer('seed', minimum=0),
        transmission=transmission,
        friction=friction,
        torque_limit_enabled=limit.flag('enabled'),
        delay_enabled=delay.flag('enabled'),
        delay=delay_duration,
        encoder_quantisation_enabled=encoder.flag('enabled'),
        encoder_counts_per_revolution=encoder.integer('counts_per_revolution', minimum=1),
        imu=imu,
        baumgarte_alpha=alpha,
        baumgarte_beta=beta,
        projection_tolerance=constraints.number('projection_tolerance',
                                                strictly_positive=True))


def load_simulator_config(path):
    """Load a :class:`SimulatorConfig` from a YAML file such as ``config/simulator.yaml``.

    Raises
    ------
    parallel_platform.config.ConfigError
        If the file cannot be read or a field is invalid (the message names it).
    """
    return load_config_file(path, 'simulator', simulator_config_from_dict)


def load_default_simulator_config():
    """Load ``simulator.yaml`` from :func:`parallel_platform.config.default_config_dir`."""
    return load_simulator_config(default_config_dir() / 'simulator.yaml')
