"""Offline closed loop: a controller and the simulator in one process, in lockstep.

Also the reference trajectories the experiments use, the dynamic-control
configuration (``config/dynamic_control.yaml``) and the conversion of IMU
samples to the endplate acceleration in the base frame.

Timing of one control period ``k`` (control rate, e.g. 1 kHz; simulator rate
a whole multiple of it):

1. read the encoders at ``t_k`` (state at ``t_k``);
2. the controller computes the motor torques from them and the reference at ``t_k``;
3. the torques go to the simulator (they act from ``t_k + delay``) and it
   integrates to ``t_{k+1}``. Its first step evaluates the acceleration at
   ``t_k`` under the torque applied from ``t_k``; the IMU samples it there.

So with the delay disabled the torque computed at ``t_k`` acts on ``[t_k, t_{k+1})``
(zero-order hold); with one control period of delay it acts on ``[t_{k+1}, t_{k+2})``.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from parallel_platform.config import FieldReader
from parallel_platform.control import (check_reference, ControlGains, DesiredState,
                                       JointPDController, ReferenceRejected,
                                       ResolvedAccelerationController)
from parallel_platform.dynamics import VirtualCutInverseDynamics
from parallel_platform.config import ConfigError, default_config_dir, read_config_document

# -- reference trajectories ------------------------------------------------------------------


@dataclass(frozen=True)
class ReferenceTrajectory:
    """Sampled reference motion of the endplate, base frame (see README, "Conventions").

    Attributes
    ----------
    time : numpy.ndarray, shape (n,)
        Sample instants from 0 [s].
    position : numpy.ndarray, shape (n, 3)
        Endplate origin [m].
    rotation : numpy.ndarray, shape (n, 3, 3)
        Endplate orientation (endplate to base).
    twist : numpy.ndarray, shape (n, 6)
        ``[v, w]`` [m/s, rad/s].
    acceleration : numpy.ndarray, shape (n, 6)
        Classical ``[dv/dt, dw/dt]`` [m/s^2, rad/s^2].
    """

    time: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    twist: np.ndarray
    acceleration: np.ndarray

    def __len__(self):
        return len(self.time)

    @property
    def period(self):
        """Sample period [s]."""
        return float(self.time[1] - self.time[0])

    def state(self, index):
        """The reference at sample ``index`` as a ``DesiredState``."""
        return DesiredState(self.position[index], self.rotation[index], self.twist[index],
                            self.acceleration[index])


def acceleration_trajectory(accelerations, rate, start_position, start_rotation=None):
    """Reference from sampled accelerations, integrated as a zero-order hold from rest.

    The accelerations are held over each period (the way the loop applies
    them): ``v_{k+1} = v_k + a_k T`` and ``p_{k+1} = p_k + v_k T + a_k T^2 / 2``,
    exact for the linear part; the orientation advances by
    ``R_{k+1} = exp(w_k T + alpha_k T^2 / 2) R_k`` (base-frame increments,
    exact for a fixed rotation axis). Use it for identification inputs such as
    M-sequences on one axis.

    Parameters
    ----------
    accelerations : numpy.ndarray, shape (n, 6)
        Classical ``[dv/dt, dw/dt]`` per sample, base-frame axes [m/s^2, rad/s^2].
    rate : float
        Sample rate [Hz].
    start_position : numpy.ndarray, shape (3,)
        Position at rest at sample 0 [m].
    start_rotation : numpy.ndarray, shape (3, 3), optional
        Orientation at sample 0 (identity when omitted).

    Returns
    -------
    ReferenceTrajectory
    """
    accelerations = np.asarray(accelerations, dtype=float)
    count = len(accelerations)
    period = 1.0 / rate
    twist = np.zeros((count, 6))
    twist[1:] = np.cumsum(accelerations[:-1], axis=0) * period
    position = np.empty((count, 3))
    position[0] = start_position
    increments = twist[:-1, :3] * period + 0.5 * accelerations[:-1, :3] * period ** 2
    position[1:] = position[0] + np.cumsum(increments, axis=0)
    rotation = np.empty((count, 3, 3))
    rotation[0] = np.eye(3) if start_rotation is None else start_rotation
    turns = twist[:-1, 3:] * period + 0.5 * accelerations[:-1, 3:] * period ** 2
    for index, turn in enumerate(turns):
        rotation[index + 1] = pin.exp3(turn) @ rotation[index]
    return ReferenceTrajectory(np.arange(count) * period, position, rotation, twist,
                               accelerations.copy())


def vertical_acceleration_steps(levels, durations, rate, start_position, rest_before=0.1,
                                rest_after=0.4):
    """Heave reference from piecewise-constant accelerations, integrated exactly.

    Parameters
    ----------
    levels : sequence of float
        Vertical accelerations [m/s^2], e.g. ``(10.0, -10.0)`` (seed Figure 6).
    durations : sequence of float
        How long each level lasts [s], e.g. ``(0.1, 0.1)``.
    rate : float
        Sample rate [Hz] (the control rate).
    start_position : numpy.ndarray, shape (3,)
        Endplate position at rest before the first step [m]; orientation identity.
    rest_before, rest_after : float
        At rest before the first level, and holding after the last one [s].

    Returns
    -------
    ReferenceTrajectory
        Position and velocity are the exact integrals of the steps, so the
        three signals are consistent at the sample instants; the acceleration
        at sample ``k`` is the level acting on ``[t_k, t_{k+1})``.
    """
    segments = [(0.0, rest_before)] + list(zip(levels, durations)) + [(0.0, rest_after)]
    heave = np.concatenate([np.full(int(round(duration * rate)), float(level))
                            for level, duration in segments])
    accelerations = np.zeros((len(heave), 6))
    accelerations[:, 2] = heave
    return acceleration_trajectory(accelerations, rate, start_position)


def check_trajectory(platform, reference):
    """Reject a reference with any sample outside the workspace (or not finite).

    Raises
    ------
    parallel_platform.control.ReferenceRejected
        Naming the first offending sample time and the reason.
    """
    for index in range(len(reference)):
        try:
            check_reference(platform, reference.state(index))
        except ReferenceRejected as error:
            raise ReferenceRejected(f'reference at t = {reference.time[index]:.4f} s: '
                                    f'{error}') from error


def _smooth_ramp(time, duration):
    """C2 ramp from 0 to 1 over ``duration`` and its first two derivatives."""
    if duration <= 0.0:
        return np.ones_like(time), np.zeros_like(time), np.zeros_like(time)
    s = np.clip(time / duration, 0.0, 1.0)
    inside = (time > 0.0) & (time < duration)
    value = s ** 3 * (10.0 - 15.0 * s + 6.0 * s ** 2)
    first = np.where(inside, 30.0 * s ** 2 * (1.0 - s) ** 2 / duration, 0.0)
    second = np.where(inside, 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / duration ** 2, 0.0)
    return value, first, second


def sine_trajectory(home_position, amplitudes, frequencies, duration, rate, phases=None,
                    ramp_duration=0.5):
    """Smooth 6-DOF sine motion about a pose, faded in from rest.

    Each axis ``i`` (surge, sway, heave, roll, pitch, yaw) follows
    ``e(t) A_i sin(2 pi f_i t + phase_i)`` with a C2 fade-in ``e`` over
    ``ramp_duration``. The rotation is ``exp(r(t))`` of the rotation vector
    ``r`` made of the three angular axes; the angular velocity is
    ``J_l(r) r_dot`` (left Jacobian of SO(3)) and the angular acceleration its
    central difference (step 1e-5 s, error far below 1e-6 rad/s^2).

    Parameters
    ----------
    home_position : numpy.ndarray, shape (3,)
        Centre of the motion [m]; the centre orientation is identity.
    amplitudes : numpy.ndarray, shape (6,)
        [m, m, m, rad, rad, rad].
    frequencies : numpy.ndarray, shape (6,)
        [Hz].
    duration, rate : float
        [s], [Hz].
    phases : numpy.ndarray, shape (6,), optional
        [rad]; zero when omitted (the motion then starts at rest at the centre).
    ramp_duration : float
        Fade-in time [s].

    Returns
    -------
    ReferenceTrajectory
    """
    amplitudes = np.asarray(amplitudes, dtype=float)
    omega = 2.0 * np.pi * np.asarray(frequencies, dtype=float)
    phases = np.zeros(6) if phases is None else np.asarray(phases, dtype=float)
    count = int(round(duration * rate))
    time = np.arange(count) / rate

    def axes(t):
        envelope, envelope_rate, envelope_acceleration = _smooth_ramp(t, ramp_duration)
        angle = omega * t[:, None] + phases
        wave = amplitudes * np.sin(angle)
        wave_rate = amplitudes * omega * np.cos(angle)
        wave_acceleration = -amplitudes * omega ** 2 * np.sin(angle)
        value = envelope[:, None] * wave
        rate_ = envelope_rate[:, None] * wave + envelope[:, None] * wave_rate
        acceleration = (envelope_acceleration[:, None] * wave
                        + 2.0 * envelope_rate[:, None] * wave_rate
                        + envelope[:, None] * wave_acceleration)
        return value, rate_, acceleration

    def angular_velocity(t):
        value, rate_, _ = axes(t)
        return np.array([pin.Jexp3(-r) @ r_dot for r, r_dot in zip(value[:, 3:], rate_[:, 3:])])

    value, rate_, acceleration = axes(time)
    step = 1e-5
    angular = angular_velocity(time)
    angular_acceleration = (angular_velocity(time + step)
                            - angular_velocity(time - step)) / (2.0 * step)
    position = np.asarray(home_position, dtype=float) + value[:, :3]
    rotation = np.array([pin.exp3(r) for r in value[:, 3:]])
    twist = np.concatenate([rate_[:, :3], angular], axis=1)
    accelerations = np.concatenate([acceleration[:, :3], angular_acceleration], axis=1)
    return ReferenceTrajectory(time, position, rotation, twist, accelerations)


def hold_trajectory(position, rotation, duration, rate):
    """Stand still at a pose for ``duration`` [s]."""
    count = int(round(duration * rate))
    return ReferenceTrajectory(np.arange(count) / rate,
                               np.tile(np.asarray(position, dtype=float), (count, 1)),
                               np.tile(np.asarray(rotation, dtype=float), (count, 1, 1)),
                               np.zeros((count, 6)), np.zeros((count, 6)))


# -- dynamic control configuration -----------------------------------------------------------


@dataclass(frozen=True)
class DynamicControlConfig:
    """Parameters of the dynamic controller (``config/dynamic_control.yaml``).

    Attributes
    ----------
    rate : float
        Control rate [Hz].
    natural_frequency : numpy.ndarray, shape (6,)
        omega_n of eq. 3 per axis [rad/s].
    damping_ratio : numpy.ndarray, shape (6,)
        zeta per axis [-].
    velocity_cutoff_frequency : float or None
        Low-pass corner on the differentiated encoder angles [Hz]; None: raw
        backward difference.
    evaluate_dynamics_at : str
        ``'measured'`` or ``'desired'`` (see
        :class:`~parallel_platform.control.ResolvedAccelerationController`).
    """

    rate: float = 1000.0
    natural_frequency: np.ndarray = None
    damping_ratio: np.ndarray = None
    velocity_cutoff_frequency: float = None
    evaluate_dynamics_at: str = 'measured'

    @property
    def period(self):
        """Control period [s]."""
        return 1.0 / self.rate

    @property
    def gains(self):
        """The :class:`~parallel_platform.control.ControlGains`."""
        return ControlGains(np.array(self.natural_frequency, dtype=float),
                            np.array(self.damping_ratio, dtype=float))


def dynamic_control_config_from_dict(document, source='dynamic_control'):
    """Build a :class:`DynamicControlConfig` from a parsed YAML document.

    Raises
    ------
    parallel_platform.config.ConfigError
        Naming the field, e.g. ``dynamic_control.natural_frequency``.
    """
    if not isinstance(document, dict) or not isinstance(document.get('dynamic_control'), dict):
        raise ConfigError(f'{source}: expected a top-level mapping "dynamic_control"')
    root = FieldReader(document['dynamic_control'], 'dynamic_control')
    root.reject_unknown({'rate', 'natural_frequency', 'damping_ratio',
                         'velocity_cutoff_frequency', 'evaluate_dynamics_at'})
    rate = root.number('rate', strictly_positive=True)
    cutoff = root.number('velocity_cutoff_frequency', None, strictly_positive=True,
                         optional=True)
    if cutoff is not None and cutoff >= 0.5 * rate:
        raise ConfigError(f'dynamic_control.velocity_cutoff_frequency: {cutoff} Hz is not '
                          f'below the Nyquist frequency {0.5 * rate} Hz')
    return DynamicControlConfig(
        rate=rate,
        natural_frequency=root.number_or_vector('natural_frequency', 6, strictly_positive=True),
        damping_ratio=root.number_or_vector('damping_ratio', 6, strictly_positive=True),
        velocity_cutoff_frequency=cutoff,
        evaluate_dynamics_at=root.choice('evaluate_dynamics_at', ('measured', 'desired'),
                                         'measured'))


def load_dynamic_control_config(path):
    """Load a :class:`DynamicControlConfig` from a YAML file."""
    path = Path(path)
    document = read_config_document(path, 'dynamic control')
    return dynamic_control_config_from_dict(document, source=str(path))


def load_default_dynamic_control_config():
    """Load ``dynamic_control.yaml`` from :func:`parallel_platform.config.default_config_dir`."""
    return load_dynamic_control_config(default_config_dir() / 'dynamic_control.yaml')


def heave_inertia(platform):
    """Actuator-space inertia the heave motion sees at home, per actuator [kg m^2].

    Heave is an eigenvector of the actuator-space inertia at home (the
    platform is symmetric under 120 deg turns); this is its eigenvalue,
    motors included: the torque per actuator for a unit heave acceleration
    divided by the crank acceleration it causes.
    """
    dynamics = VirtualCutInverseDynamics(platform)
    home = (platform.home_position, np.eye(3), np.zeros(6))
    static = dynamics.actuator_torques(*home, np.zeros(6))
    heave = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    moving = dynamics.actuator_torques(*home, heave)
    crank_accelerations = static.actuator_jacobian @ heave
    return float(np.mean((moving.actuator_torques - static.actuator_torques)
                         / crank_accelerations))


def build_controller(platform, config, kind='dynamic'):
    """The dynamic controller, or the PD baseline with the same gains.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    config : DynamicControlConfig
    kind : {'dynamic', 'pd'}
        ``'pd'`` is :class:`~parallel_platform.control.JointPDController` (plain
        joint PD plus the home gravity torques, no feed-forward) with its
        per-joint inertia set to :func:`heave_inertia`: in heave, the axis of the
        seed's Figures 6 and 7, its closed-loop poles at home are then those of
        the dynamic controller (the heave ``omega_n``, ``zeta``), so the two
        differ only by what the model adds (acceleration feed-forward, the
        dynamics along the motion). Scaled by the diagonal of the actuator-space
        inertia instead (the class default, 155 kg m^2 against 19 kg m^2 in
        heave) the PD would be 2.9 times faster in heave than the dynamic
        controller and no longer "the same gains".

    Returns
    -------
    ResolvedAccelerationController or JointPDController
    """
    if kind == 'dynamic':
        return ResolvedAccelerationController(
            platform, config.gains, config.period,
            evaluate_dynamics_at=config.evaluate_dynamics_at,
            velocity_cutoff_frequency=config.velocity_cutoff_frequency)
    if kind == 'pd':
        controller = JointPDController(platform, config.gains, config.period,
                                       velocity_cutoff_frequency=config.velocity_cutoff_frequency)
        controller.joint_inertia = np.full(len(platform.legs), heave_inertia(platform))
        return controller
    raise ValueError(f"kind must be 'dynamic' or 'pd', got {kind!r}")


# -- stability of the sampled loop ------------------------------------------------------------


@dataclass(frozen=True)
class SampledLoopAnalysis:
    """Eigenvalues of the linearised, sampled closed loop (controller + simulator).

    Attributes
    ----------
    eigenvalues : numpy.ndarray
        Discrete-time eigenvalues ``z`` of one control period.
    period : float
        Control period [s].
    """

    eigenvalues: np.ndarray
    period: float

    @property
    def spectral_radius(self):
        """Largest ``|z|``; below 1 for a stable loop."""
        return float(np.max(np.abs(self.eigenvalues)))

    @property
    def continuous_eigenvalues(self):
        """``s = log(z) / T`` [1/s] (z = 0 from the delay line left out)."""
        z = self.eigenvalues[np.abs(self.eigenvalues) > 1e-12]
        return np.log(z.astype(complex)) / self.period

    @property
    def slowest_decay_rate(self):
        """Smallest ``-Re(s)`` [1/s]: the loop's slowest transient dies as ``exp(-rate t)``."""
        return float(-np.max(self.continuous_eigenvalues.real))


def sampled_closed_loop(simulator, controller, position=None, rotation=None, step=1e-7):
    """Linearise controller and simulator about rest at a pose and close the sampled loop.

    The simulator's :meth:`~parallel_platform.simulator.PlatformSimulator.linearized_plant`
    is discretised with a zero-order hold over the control period; the
    controller is linearised by central differences of its torque in the
    encoder angles now and one period ago (its only memory without a
    velocity filter); the actuation delay adds whole periods of delay line.
    Friction and encoder quantisation are left out.

    Parameters
    ----------
    simulator : parallel_platform.simulator.PlatformSimulator
    controller : ResolvedAccelerationController or JointPDController
        Without a velocity low-pass filter.
    position, rotation : numpy.ndarray, optional
        Pose held (home when omitted).
    step : float
        Central-difference step on the angles [rad].

    Returns
    -------
    SampledLoopAnalysis

    Raises
    ------
    ValueError
        If the actuation delay is not a whole number of control periods or the
        controller filters its velocities.
    """
    from scipy.linalg import expm

    if controller.differentiator.blend != 1.0:
        raise ValueError('linearise a controller without velocity_cutoff_frequency')
    platform = simulator.platform
    position = platform.home_position if position is None else np.asarray(position)
    rotation = np.eye(3) if rotation is None else np.asarray(rotation)
    period = controller.period
    steps_per_period = period * simulator.config.rate
    delay_periods = simulator.delay_steps / steps_per_period
    if abs(delay_periods - round(delay_periods)) > 1e-9:
        raise ValueError(f'actuation delay of {simulator.delay_steps} simulator steps is not '
                         'a whole number of control periods')
    delay_periods = int(round(delay_periods))
    plant = simulator.linearized_plant(position, rotation)
    state_matrix, input_matrix, output_matrix = (plant.state_matrix, plant.input_matrix,
                                                 plant.output_matrix)
    size, inputs = input_matrix.shape
    augmented = np.zeros((size + inputs, size + inputs))
    augmented[:size, :size] = state_matrix
    augmented[:size, size:] = input_matrix
    exponential = expm(augmented * period)
    discrete_state, discrete_input = exponential[:size, :size], exponential[:size, size:]

    reference = DesiredState(position, rotation)
    angles = plant.encoder_angles

    def torque(previous, now):
        controller.reset(previous, position, rotation)
        return controller.update(now, reference).unsaturated_torques

    gain_now = np.zeros((inputs, inputs))
    gain_previous = np.zeros((inputs, inputs))
    for column in range(inputs):
        offset = np.zeros(inputs)
        offset[column] = step
        gain_now[:, column] = (torque(angles, angles + offset)
                               - torque(angles, angles - offset)) / (2.0 * step)
        gain_previous[:, column] = (torque(angles + offset, angles)
                                    - torque(angles - offset, angles)) / (2.0 * step)
    controller.reset(angles, position, rotation)

    # z = [x, encoder angles one period ago, the delay line (oldest command last)].
    line = inputs * delay_periods
    total = size + inputs + line
    loop = np.zeros((total, total))
    command_from_state = gain_now @ output_matrix
    if delay_periods == 0:
        loop[:size, :size] = discrete_state + discrete_input @ command_from_state
        loop[:size, size:size + inputs] = discrete_input @ gain_previous
    else:
        loop[:size, :size] = discrete_state
        loop[:size, total - inputs:] = discrete_input
        first = slice(size + inputs, size + 2 * inputs)
        loop[first, :size] = command_from_state
        loop[first, size:size + inputs] = gain_previous
        for index in range(1, delay_periods):
            rows = slice(size + inputs * (index + 1), size + inputs * (index + 2))
            columns = slice(size + inputs * index, size + inputs * (index + 1))
            loop[rows, columns] = np.eye(inputs)
    loop[size:size + inputs, :size] = output_matrix
    return SampledLoopAnalysis(np.linalg.eigvals(loop), period)


# -- IMU to base-frame acceleration ----------------------------------------------------------


def imu_acceleration_in_base(specific_force, angular_velocity, rotation, mounting_rotation,
                             gravity, mounting_position=None, period=None):
    """Endplate-origin acceleration in the base frame from IMU samples and an orientation.

    ``a_sensor = R R_mount f + g`` removes gravity with the orientation ``R``
    (forward kinematics on the real machine). If the IMU is not at the
    endplate origin, the rigid lever arm ``r = R p_mount`` is removed:
    ``a_origin = a_sensor - alpha x r - w x (w x r)`` with ``w = R R_mount
    gyro`` and ``alpha`` its central difference over the series (so
    ``period`` is then needed).

    Parameters
    ----------
    specific_force, angular_velocity : numpy.ndarray, shape (n, 3)
        IMU samples in the sensor frame [m/s^2, rad/s].
    rotation : numpy.ndarray, shape (n, 3, 3)
        Endplate orientation at each sample (endplate to base).
    mounting_rotation : numpy.ndarray, shape (3, 3)
        Sensor axes in the endplate frame.
    gravity : numpy.ndarray, shape (3,)
        [m/s^2], base frame.
    mounting_position : numpy.ndarray, shape (3,), optional
        Sensor origin in the endplate frame [m]; zero when omitted.
    period : float, optional
        Sample period [s], needed for a non-zero ``mounting_position``.

    Returns
    -------
    numpy.ndarray, shape (n, 3)
        Linear acceleration of the endplate origin, base frame [m/s^2].
    """
    sensor = np.asarray(rotation) @ np.asarray(mounting_rotation)
    acceleration = np.einsum('nij,nj->ni', sensor, specific_force) + np.asarray(gravity)
    if mounting_position is None or not np.any(mounting_position):
        return acceleration
    if period is None:
        raise ValueError('period is needed to remove the lever arm of an offset IMU')
    rates = np.einsum('nij,nj->ni', sensor, angular_velocity)
    angular_acceleration = np.gradient(rates, period, axis=0)
    lever = np.asarray(rotation) @ np.asarray(mounting_position)
    return (acceleration - np.cross(angular_acceleration, lever)
            - np.cross(rates, np.cross(rates, lever)))


# -- the closed loop -------------------------------------------------------------------------


@dataclass(frozen=True)
class ClosedLoopRecord:
    """Time series of one closed-loop run, one row per control period.

    Poses are base frame; twists ``[v, w]`` and accelerations ``[dv/dt, dw/dt]``
    base-frame axes (README, "Conventions").

    Attributes
    ----------
    time : numpy.ndarray, shape (n,)
        Control instants ``t_k`` [s].
    reference_position, reference_rotation, reference_twist, reference_acceleration
        The reference at ``t_k``: (n, 3), (n, 3, 3), (n, 6), (n, 6).
    measured_angles : numpy.ndarray, shape (n, 6)
        Encoder angles read at ``t_k`` [rad].
    crank_angles : numpy.ndarray, shape (n, 6)
        True crank angles at ``t_k`` [rad].
    fk_position, fk_rotation, fk_twist
        The controller's forward-kinematics pose and eq. 2 twist at ``t_k``.
    true_position, true_rotation, true_twist
        The simulator's endplate state at ``t_k``.
    true_acceleration : numpy.ndarray, shape (n, 6)
        True classical acceleration at ``t_k``, under the torque acting from ``t_k``.
    imu_time : numpy.ndarray, shape (n,)
        Instant of the latest IMU sample at the end of period ``k`` [s].
    imu_specific_force, imu_angular_velocity : numpy.ndarray, shape (n, 3)
        That sample, sensor frame [m/s^2, rad/s].
    motor_torques : numpy.ndarray, shape (n, 6)
        Torques the controller sent (after its limit) [N m].
    applied_torques : numpy.ndarray, shape (n, 6)
        Torques acting on the motors during the first step of period ``k`` [N m].
    commanded_acceleration : numpy.ndarray, shape (n, 6)
        x_hat_ddot_E of eq. 3 (zero for the PD controller).
    max_constraint_violation : float
        Largest loop-closure error of the simulator during the run [m].
    """

    time: np.ndarray
    reference_position: np.ndarray
    reference_rotation: np.ndarray
    reference_twist: np.ndarray
    reference_acceleration: np.ndarray
    measured_angles: np.ndarray
    crank_angles: np.ndarray
    fk_position: np.ndarray
    fk_rotation: np.ndarray
    fk_twist: np.ndarray
    true_position: np.ndarray
    true_rotation: np.ndarray
    true_twist: np.ndarray
    true_acceleration: np.ndarray
    imu_time: np.ndarray
    imu_specific_force: np.ndarray
    imu_angular_velocity: np.ndarray
    motor_torques: np.ndarray
    applied_torques: np.ndarray
    commanded_acceleration: np.ndarray
    max_constraint_violation: float

    def imu_acceleration(self, simulator_config, gravity):
        """IMU-measured endplate linear acceleration in the base frame, gravity removed.

        Uses the forward-kinematics orientation, as the real machine must
        (:func:`imu_acceleration_in_base`), shape (n, 3) [m/s^2].
        """
        imu = simulator_config.imu
        return imu_acceleration_in_base(self.imu_specific_force, self.imu_angular_velocity,
                                        self.fk_rotation, imu.mounting_rotation, gravity,
                                        imu.mounting_position,
                                        float(self.time[1] - self.time[0]))


def run_closed_loop(simulator, controller, reference, reset_controller=True, check=True):
    """Run a controller against the simulator along a reference, in lockstep.

    Parameters
    ----------
    simulator : parallel_platform.simulator.PlatformSimulator
        Its state is the start (usually at rest at the reference's first pose).
    controller : ResolvedAccelerationController or JointPDController
        Anything with ``period``, ``reset(angles, position, rotation)`` and
        ``update(angles, DesiredState) -> ControlOutput``.
    reference : ReferenceTrajectory
        Sampled at the control period.
    reset_controller : bool
        Reset the controller on the first encoder reading (and the
        reference's first pose as the forward-kinematics guess).
    check : bool
        Reject the whole reference first if any sample leaves the workspace
        (:func:`check_trajectory`).

    Returns
    -------
    ClosedLoopRecord

    Raises
    ------
    ValueError
        If the periods do not match or the simulator rate is not a multiple
        of the control rate.
    parallel_platform.control.ReferenceRejected
        If ``check`` and the reference leaves the workspace.
    parallel_platform.kinematics.KinematicsError
        If the controller's forward kinematics fails.
    """
    period = controller.period
    if abs(reference.period - period) > 1e-12:
        raise ValueError(f'reference period {reference.period} s differs from the control '
                         f'period {period} s')
    substeps = period * simulator.config.rate
    if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
        raise ValueError(f'simulator rate {simulator.config.rate} Hz is not a multiple of '
                         f'the control rate {1.0 / period} Hz')
    substeps = int(round(substeps))
    count = len(reference)
    if check:
        check_trajectory(simulator.platform, reference)
    if reset_controller:
        controller.reset(simulator.encoder_angles(), reference.position[0],
                         reference.rotation[0])

    def empty(*shape):
        return np.zeros((count,) + shape)

    six = ('measured_angles', 'crank_angles', 'fk_twist', 'true_twist', 'true_acceleration',
           'motor_torques', 'applied_torques', 'commanded_acceleration')
    three = ('fk_position', 'true_position', 'imu_specific_force', 'imu_angular_velocity')
    series = {name: empty(6) for name in six}
    series.update({name: empty(3) for name in three})
    series.update({name: empty(3, 3) for name in ('fk_rotation', 'true_rotation')})
    series['imu_time'] = empty()
    for index in range(count):
        angles = simulator.encoder_angles()
        position, rotation = simulator.endplate_pose()
        series['measured_angles'][index] = angles
        series['crank_angles'][index] = simulator.crank_angles()
        series['true_position'][index] = position
        series['true_rotation'][index] = rotation
        series['true_twist'][index] = simulator.endplate_twist()
        output = controller.update(angles, reference.state(index))
        series['fk_position'][index] = output.position
        series['fk_rotation'][index] = output.rotation
        series['fk_twist'][index] = output.twist
        series['motor_torques'][index] = output.actuator_torques
        series['commanded_acceleration'][index] = output.commanded_acceleration
        simulator.command(output.actuator_torques)
        simulator.step()
        series['true_acceleration'][index] = simulator.acceleration
        series['applied_torques'][index] = simulator.applied_torques
        for _ in range(substeps - 1):
            simulator.step()
        sample = simulator.imu_sample()
        series['imu_time'][index] = sample.time
        series['imu_specific_force'][index] = sample.specific_force
        series['imu_angular_velocity'][index] = sample.angular_velocity
    return ClosedLoopRecord(
        time=reference.time.copy(), reference_position=reference.position.copy(),
        reference_rotation=reference.rotation.copy(), reference_twist=reference.twist.copy(),
        reference_acceleration=reference.acceleration.copy(),
        max_constraint_violation=simulator.max_constraint_violation, **series)
