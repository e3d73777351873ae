"""The compensated loop linearised about rest: simulator, controller, compensators, delays.

`loop_parts` linearises what does not depend on the compensator (the simulator
period by period with its actuation delay and IMU sampling, the dynamic
controller, the IMU measurement); `assemble` closes the loop with the six
compensators of a design as `SimulatedPlatformPlant` runs it, and `loop_margins`
breaks it at the compensators' commands for per-loop and disk margins.
"""

from dataclasses import dataclass

import control
import numpy as np
import pinocchio as pin

from parallel_platform.control import DesiredState
from parallel_platform.control_config import build_controller
from parallel_platform.lockstep import control_substeps
from parallel_platform.measurement import ImuMeasurement

AXES = 6


@dataclass(frozen=True)
class LoopParts:
    """The parts of the linearised loop that do not depend on the compensator.

    Period ``k`` of the plant (simulator with its actuation delay):
    ``p[k+1] = plant_state p + plant_input tau_k``; its outputs at ``t_k``
    (``outputs p + output_feedthrough tau_k``) stack the encoder angles (6),
    the IMU's linear acceleration as the measurement sees it before the lever
    correction (3: the sensor point's acceleration plus ``g x (theta_FK -
    theta)``, the tilt forward kinematics misreads), the gyro rate (3) and the
    true endplate acceleration at ``t_k`` (6), all about rest, base-frame axes.

    Attributes
    ----------
    plant_state, plant_input, outputs, output_feedthrough : numpy.ndarray
        Per-period plant, state ``[x (n), commands of the last periods still
        pending (6 each, newest first)]``.
    angle_gain, previous_angle_gain : numpy.ndarray, shape (6, 6)
        Controller torque per encoder angle now and one period ago [N m/rad].
    pose_gain, twist_gain, acceleration_gain : numpy.ndarray, shape (6, 6)
        Controller torque per desired pose increment (base-frame twist
        increment), desired twist and desired acceleration.
    gyro_period : float
        Period the measurement's gyro difference divides by [s].
    gyro_numerator, gyro_denominator : numpy.ndarray, shape (3,)
        Its Butterworth low-pass (``scipy.signal.butter`` coefficients).
    lever : numpy.ndarray, shape (3,)
        IMU position in the endplate frame [m].
    anchor_frequency : float
        Anchor pull of the integrated pose reference [rad/s].
    complement_frequency : float
        Corner of the complementary measurement
        (`hinf_accel.acceleration_loop.AccelerationLoop`) [rad/s].
    pose_per_angle : numpy.ndarray, shape (6, 6)
        Forward kinematics about rest: the pose increment (position, rotation
        vector) per encoder angle, the inverse of the actuator Jacobian.
    period : float
        Control period [s].
    """

    plant_state: np.ndarray
    plant_input: np.ndarray
    outputs: np.ndarray
    output_feedthrough: np.ndarray
    angle_gain: np.ndarray
    previous_angle_gain: np.ndarray
    pose_gain: np.ndarray
    twist_gain: np.ndarray
    acceleration_gain: np.ndarray
    gyro_period: float
    gyro_numerator: np.ndarray
    gyro_denominator: np.ndarray
    lever: np.ndarray
    anchor_frequency: float
    complement_frequency: float
    pose_per_angle: np.ndarray
    period: float


@dataclass(frozen=True)
class FullLoop:
    """The linearised compensated loop, one control period a step.

    Attributes
    ----------
    system : control.StateSpace
        Discrete, inputs the user reference ``r`` (6), the injected
        measurements of the broken axes, and with ``with_bias`` an
        accelerometer bias (3, base-frame axes); outputs the measurement ``y``
        (6), the command the compensators compute (6), the true endplate
        acceleration (6) [m/s^2, rad/s^2], the complementary measurement
        ``y'`` the compensators receive (6), the true endplate pose from rest
        (6) and the forward-kinematics pose of the encoders (6) [m, rad].
    loop_states : int
        The first ``loop_states`` states are the loop; the rest integrate the
        user reference for the anchor, driven by ``r`` alone (poles at 1, no
        part of the loop).
    broken : tuple of int
        Axes whose command is injected instead of computed.
    """

    system: object
    loop_states: int
    broken: tuple

    @property
    def poles(self):
        """Closed-loop eigenvalues ``z`` of the loop states."""
        count = self.loop_states
        return np.linalg.eigvals(self.system.A[:count, :count])

    @property
    def spectral_radius(self):
        """Largest ``|z|`` of the loop; below 1 for a stable loop."""
        return float(np.max(np.abs(self.poles)))

    def loop_transfer(self):
        """``L(z)`` of the broken axes, negative-feedback convention (python-control's).

        Returns
        -------
        control.StateSpace
            From the injected commands to minus the computed ones, loop states only.
        """
        count, broken = self.loop_states, list(self.broken)
        system = self.system
        injected = slice(AXES, AXES + len(broken))
        sensed = slice(3 * AXES, 4 * AXES)
        return control.ss(system.A[:count, :count], system.B[:count, injected],
                          -system.C[sensed][broken][:, :count],
                          -system.D[sensed][broken][:, injected], system.dt)


def _plant_per_period(simulator, linear, period):
    """The simulator's semi-implicit Euler steps of one period, linearised, with the delay."""
    step = simulator.timestep
    substeps = control_substeps(period, simulator.config.rate)
    delay = simulator.delay_steps
    lags = [max(0, -(-(delay - index) // substeps)) for index in range(substeps)]
    pending = max(lags)
    interval = simulator.imu_interval
    if interval > substeps or substeps % interval:
        raise ValueError(f'IMU every {interval} simulator steps is not sampled once or more '
                         f'in every control period of {substeps} steps')
    sample_step = substeps - interval          # the latest sample of the period
    a, b = linear.state_matrix, linear.input_matrix
    size = a.shape[0]
    blocks = np.arange(size).reshape(-1, AXES)
    positions, velocities = blocks[0::2].ravel(), blocks[1::2].ravel()
    transition = np.eye(size)
    transition[velocities] += step * a[velocities]
    transition[positions] += step * a[positions] @ transition
    drive = np.zeros((size, AXES))
    drive[velocities] = step * b[velocities]
    drive[positions] = step * a[positions] @ drive
    columns = size + AXES * pending + AXES      # [x, tau_k-1 ... tau_k-pending, tau_k]

    def command(lag):
        selector = np.zeros((AXES, columns))
        start = columns - AXES if lag == 0 else size + AXES * (lag - 1)
        selector[:, start:start + AXES] = np.eye(AXES)
        return selector

    state = np.eye(size, columns)
    acceleration_rows = slice(6, 12)
    for index in range(substeps):
        torque = command(lags[index])
        acceleration = a[acceleration_rows] @ state + b[acceleration_rows] @ torque
        if index == 0:
            true_acceleration = acceleration
            encoder = linear.output_matrix @ state
        if index == sample_step:
            linear_acceleration = (acceleration[:3] - _cross_matrix(linear_lever(simulator))
                                   @ acceleration[3:])
            tilt, rate = state[3:6], state[9:12]
        state = transition @ state + drive @ torque
    gravity = _cross_matrix(simulator.platform.gravity)
    fk_tilt = np.linalg.solve(linear.actuator_jacobian, encoder)[3:]
    measured_linear = linear_acceleration + gravity @ (fk_tilt - tilt)
    outputs = np.vstack([encoder, measured_linear, rate, true_acceleration])
    shift = np.zeros((AXES * pending, columns))
    if pending:
        shift[:AXES] = command(0)
        for lag in range(1, pending):
            shift[AXES * lag:AXES * (lag + 1)] = command(lag)
    following = np.vstack([state, shift])
    count = columns - AXES
    return following[:, :count], following[:, count:], outputs[:, :count], outputs[:, count:]


def linear_lever(simulator):
    """IMU position in the endplate frame [m] (the base frame's axes at rest)."""
    return np.asarray(simulator.config.imu.mounting_position, dtype=float)


def _cross_matrix(vector):
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _controller_gains(controller, plant, position, rotation, step):
    """Central differences of the controller's torque in its inputs about rest."""
    angles = plant.encoder_angles
    rest = DesiredState(position, rotation)

    def torque(previous, now, desired):
        controller.reset(previous, position, rotation)
        return controller.update(now, desired).unsaturated_torques

    def perturbed(kind, offset):
        if kind == 'pose':
            return DesiredState(position + offset[:3], pin.exp3(offset[3:]) @ rotation)
        if kind == 'twist':
            return DesiredState(position, rotation, twist=offset)
        return DesiredState(position, rotation, acceleration=offset)

    gains = {name: np.zeros((AXES, AXES))
             for name in ('now', 'previous', 'pose', 'twist', 'acceleration')}
    for column in range(AXES):
        offset = np.zeros(AXES)
        offset[column] = step
        gains['now'][:, column] = (torque(angles, angles + offset, rest)
                                   - torque(angles, angles - offset, rest)) / (2.0 * step)
        gains['previous'][:, column] = (torque(angles + offset, angles, rest)
                                        - torque(angles - offset, angles, rest)) / (2.0 * step)
        for kind in ('pose', 'twist', 'acceleration'):
            gains[kind][:, column] = (torque(angles, angles, perturbed(kind, offset))
                                      - torque(angles, angles, perturbed(kind, -offset))
                                      ) / (2.0 * step)
    controller.reset(angles, position, rotation)
    return gains


def loop_parts(plant, position=None, rotation=None, step=1e-7):
    """Linearise the simulator, the dynamic controller and the measurement about rest.

    Parameters
    ----------
    plant : hinf_accel.platform_plant.SimulatedPlatformPlant
        Its platform, simulator and controller configurations and settings
        (anchor, angular filter) are those linearised.
    position, rotation : numpy.ndarray, optional
        Pose at rest (the plant's start pose when omitted).
    step : float
        Central-difference step of the controller's inputs [rad, m, m/s, m/s^2].

    Returns
    -------
    LoopParts

    Raises
    ------
    ValueError
        If the controller filters its velocities, or the IMU is not sampled
        at least once every control period.

    Notes
    -----
    Left out, as in `parallel_platform.sampled_loop.sampled_closed_loop`:
    friction, encoder quantisation, the torque limit, IMU noise and bias
    (tared at rest).  The simulator's steps are its own semi-implicit Euler
    steps, not an exact zero-order hold, so the model follows the simulator
    sample by sample.
    """
    position = plant.start_position if position is None else np.asarray(position, dtype=float)
    rotation = plant.start_rotation if rotation is None else np.asarray(rotation, dtype=float)
    simulator = plant.simulator()
    controller = build_controller(plant.platform, plant.control_config)
    if controller.differentiator.blend != 1.0:
        raise ValueError('linearise a controller without velocity_cutoff_frequency')
    period = controller.period
    linear = simulator.linearized_plant(position, rotation)
    plant_state, plant_input, outputs, feedthrough = _plant_per_period(simulator, linear, period)
    gains = _controller_gains(controller, linear, position, rotation, step)
    measurement = ImuMeasurement.from_simulator_config(
        plant.simulator_config, plant.platform.gravity, plant.settings.angular_filter_frequency)
    gyro = measurement.filter
    return LoopParts(plant_state, plant_input, outputs, feedthrough, gains['now'],
                     gains['previous'], gains['pose'], gains['twist'], gains['acceleration'],
                     float(gyro.period), np.asarray(gyro.b, dtype=float),
                     np.asarray(gyro.a, dtype=float), linear_lever(simulator),
                     float(plant.settings.anchor_frequency),
                     float(plant.settings.complement_frequency),
                     np.linalg.inv(linear.actuator_jacobian), float(period))


class _Layout:
    """Slices of the loop's states and inputs in one vector ``[z, r, injected]``."""

    def __init__(self, sizes):
        self.slices, start = {}, 0
        for name, size in sizes:
            self.slices[name] = slice(start, start + size)
            start += size
        self.total = start

    def select(self, name):
        part = self.slices[name]
        selector = np.zeros((part.stop - part.start, self.total))
        selector[:, part] = np.eye(part.stop - part.start)
        return selector


def assemble(parts, stages_per_axis=None, broken=(), with_bias=False):
    """Close the linearised loop with the compensators as `SimulatedPlatformPlant` runs it.

    Period ``k``: ``r' = r + alpha`` (the anchor of the integrated command
    towards the integrated user reference), ``u = K_hat(r', y'_k)`` per axis, ``y'``
    the complementary measurement (``y`` less ``y - u`` low-passed)
    (outer stages first, each one's command the reference of the next),
    the controller's torque from the encoders of ``t_k`` and ``t_k-1`` and
    the integrated command; ``y_k+1`` is the IMU sample of period ``k``
    through the measurement (gyro difference and low-pass on the angular
    axes): one control period between the sample and the command it feeds.

    Parameters
    ----------
    parts : LoopParts
    stages_per_axis : sequence of sequence of hinf_accel.compensator.DiscreteFilter, optional
        Per axis, the stages innermost first (`DesignFile.axes`' ``discrete``);
        without, every axis passes its reference through (dynamic control alone).
    broken : sequence of int
        Axes whose measurement ``y'`` is an input instead of the loop's (for `loop_margins`).
    with_bias : bool
        Add an accelerometer bias input (after the injected ones), as the
        tare leaves it.

    Returns
    -------
    FullLoop
    """
    stages_per_axis = stages_per_axis or [()] * AXES
    orders = [[stage.a.shape[0] for stage in chain] for chain in stages_per_axis]
    for chain in stages_per_axis:
        for stage in chain:
            if abs(stage.dt - parts.period) > 1e-12:
                raise ValueError(f'a compensator stage made for dt={stage.dt} in a loop '
                                 f'of dt={parts.period}')
    broken = tuple(int(axis) for axis in broken)
    complement = AXES if parts.complement_frequency > 0.0 else 0
    layout = _Layout([('plant', parts.plant_state.shape[0]), ('previous_angles', AXES),
                      ('measured', AXES), ('gyro_previous', 3), ('gyro_filter', 6),
                      ('bias', complement), ('previous_command', complement),
                      ('compensator', sum(map(sum, orders))), ('commanded', 12), ('user', 12),
                      ('reference', AXES), ('injected', len(broken)),
                      ('accelerometer_bias', 3 if with_bias else 0)])
    select = layout.select
    h, anchor = parts.period, parts.anchor_frequency
    plant = select('plant')
    commanded, user, reference = select('commanded'), select('user'), select('reference')
    measured = select('measured')
    # The complementary measurement: b <- b + g (y - u_k-1 - b), y' = y - b.
    gain = 1.0 - np.exp(-parts.complement_frequency * h)
    if complement:
        bias = select('bias') + gain * (measured - select('previous_command') - select('bias'))
    else:
        bias = np.zeros_like(measured)
    complementary = measured - bias
    alpha = (anchor ** 2 * (user[:AXES] - commanded[:AXES])
             + 2.0 * anchor * (user[AXES:] - commanded[AXES:]))
    loop_reference = reference + alpha
    injected = select('injected')
    sensed = complementary.copy()
    for index, axis in enumerate(broken):
        sensed[axis] = injected[index]
    compensator = select('compensator')
    following = {'compensator': np.zeros_like(compensator)}
    computed = np.zeros((AXES, layout.total))
    offset = 0
    for axis, chain in enumerate(stages_per_axis):
        value = loop_reference[axis]
        for stage in reversed(chain):
            rows = slice(offset, offset + stage.a.shape[0])
            states = compensator[rows]
            inputs = (value, sensed[axis])
            following['compensator'][rows] = (stage.a @ states + np.outer(stage.b[:, 0], inputs[0])
                                              + np.outer(stage.b[:, 1], inputs[1]))
            value = stage.c @ states + stage.d[0] * inputs[0] + stage.d[1] * inputs[1]
            offset += stage.a.shape[0]
        computed[axis] = value
    command = computed
    encoder = parts.outputs[:AXES] @ plant
    torque = (parts.angle_gain @ encoder + parts.previous_angle_gain @ select('previous_angles')
              + parts.pose_gain @ commanded[:AXES] + parts.twist_gain @ commanded[AXES:]
              + parts.acceleration_gain @ command)
    outputs = parts.outputs @ plant + parts.output_feedthrough @ torque
    linear, rate, true_acceleration = outputs[AXES:9], outputs[9:12], outputs[12:18]
    difference = (rate - select('gyro_previous')) / parts.gyro_period
    filter_state = select('gyro_filter')
    b, a = parts.gyro_numerator, parts.gyro_denominator
    angular = b[0] * difference + filter_state[:3]
    following['gyro_filter'] = np.vstack([b[1] * difference - a[1] * angular + filter_state[3:],
                                          b[2] * difference - a[2] * angular])
    linear = linear + _cross_matrix(parts.lever) @ angular
    if with_bias:
        linear = linear + select('accelerometer_bias')
    following.update({
        'plant': parts.plant_state @ plant + parts.plant_input @ torque,
        'previous_angles': encoder, 'measured': np.vstack([linear, angular]),
        'bias': bias[:complement], 'previous_command': command[:complement],
        'gyro_previous': rate,
        'commanded': np.vstack([commanded[:AXES] + h * commanded[AXES:] + 0.5 * h * h * command,
                                commanded[AXES:] + h * command]),
        'user': np.vstack([user[:AXES] + h * user[AXES:] + 0.5 * h * h * reference,
                           user[AXES:] + h * reference])})
    names = ('plant', 'previous_angles', 'measured', 'gyro_previous', 'gyro_filter',
             'bias', 'previous_command', 'compensator', 'commanded', 'user')
    step = np.vstack([following[name] for name in names])
    states = step.shape[0]
    output = np.vstack([measured, computed, true_acceleration, complementary,
                        plant[:AXES], parts.pose_per_angle @ encoder])
    system = control.ss(step[:, :states], step[:, states:], output[:, :states],
                        output[:, states:], h)
    return FullLoop(system, states - 12, broken)


@dataclass(frozen=True)
class LoopMargins:
    """Margins of the linearised loop broken at the compensators' commands.

    Attributes
    ----------
    gain_margin : numpy.ndarray, shape (6,)
        Per axis, the other five loops closed: the factor on the loop gain
        that makes it unstable (python-control ``stability_margins`` on the
        sweep of `margin_frequencies`) [-].
    phase_margin : numpy.ndarray, shape (6,)
        [deg].
    crossover_frequency : numpy.ndarray, shape (6,)
        Gain crossover of each loop [rad/s].
    disk_margin : numpy.ndarray, shape (6,)
        Per axis, the balanced (skew 0) disk margin of that loop alone, the
        others closed [-].
    coupled_disk_margin : float
        The balanced disk margin of the six loops broken together (an upper
        bound of the structured singular value, SLICOT AB13MD) [-].
    coupled_disk_gain_margin, coupled_disk_phase_margin : float
        The gain [dB] and phase [deg] variation every loop tolerates at once.
    """

    gain_margin: np.ndarray
    phase_margin: np.ndarray
    crossover_frequency: np.ndarray
    disk_margin: np.ndarray
    coupled_disk_margin: float
    coupled_disk_gain_margin: float
    coupled_disk_phase_margin: float


def margin_frequencies(period, count=1000):
    """Frequencies of the margin sweeps: 0.1 rad/s to just below Nyquist [rad/s]."""
    return np.logspace(-1, np.log10(0.999 * np.pi / period), count)


def loop_margins(parts, stages_per_axis, frequencies=None):
    """Per-loop margins and the coupled disk margin of the compensated loop.

    Parameters
    ----------
    parts : LoopParts
    stages_per_axis : sequence of sequence of hinf_accel.compensator.DiscreteFilter
    frequencies : numpy.ndarray, optional
        Of the disk-margin sweeps [rad/s]; `margin_frequencies` by default.

    Returns
    -------
    LoopMargins
    """
    frequencies = margin_frequencies(parts.period) if frequencies is None else frequencies
    gain, phase, crossover, disk = (np.zeros(AXES) for _ in range(4))
    for axis in range(AXES):
        transfer = assemble(parts, stages_per_axis, broken=(axis,)).loop_transfer()
        margins = control.stability_margins(control.frd(transfer, frequencies))
        gain[axis], phase[axis], crossover[axis] = margins[0], margins[1], margins[4]
        disk[axis] = control.disk_margins(transfer, frequencies)[0]
    coupled = assemble(parts, stages_per_axis, broken=tuple(range(AXES))).loop_transfer()
    alpha, disk_gain, disk_phase = control.disk_margins(coupled, frequencies)
    return LoopMargins(gain, phase, crossover, disk, float(alpha), float(disk_gain),
                       float(disk_phase))
