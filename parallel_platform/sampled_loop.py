"""Stability of the sampled closed loop: controller and simulator linearised about rest."""

from dataclasses import dataclass

import numpy as np

from parallel_platform.control import DesiredState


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
