"""Linearisation of the simulator about rest and the modes of the linearised plant."""

import dataclasses

import numpy as np

from parallel_platform.kinematics import retract
from parallel_platform.simulator.records import LinearizedPlant, Mode


def linearize(simulator, position=None, rotation=None, clamp_motors=False, step=1e-6):
    """The simulator linearised about rest at a pose: ``x_dot = A x + B u``, ``y = C x``.

    The state ``x`` is ``[delta (6), twist (6), motor angles (6), motor
    rates (6)]``: the endplate pose offset as a base-frame twist increment,
    the endplate twist, and (compliant transmission, not clamped) the motor
    states about their equilibrium. The input ``u`` is the motor torque
    about the static torques of the pose; the output ``y`` the encoder
    angles (motor side; crank side for a rigid transmission) about
    theirs. Friction is left out: the smoothed Coulomb term would
    linearise into a viscous damper of slope ``F / w_s``, which the real
    (sticking) joint is not.

    Parameters
    ----------
    simulator : parallel_platform.simulator.platform.PlatformSimulator
        Evaluated at the perturbed states; its state, applied torques and
        configuration are restored afterwards.
    position, rotation : numpy.ndarray, optional
        Pose of the linearisation (home when omitted).
    clamp_motors : bool
        Hold the motor angles fixed (an infinitely stiff motor servo); then
        ``B`` and ``C`` are zero. Ignored for a rigid transmission.
    step : float
        Central-difference step [m, rad, m/s, rad/s, N m].

    Returns
    -------
    LinearizedPlant
        With n = 24 states (compliant) or 12 (rigid or clamped).
    """
    position = simulator.platform.home_position if position is None else position
    rotation = np.eye(3) if rotation is None else rotation
    chain = simulator.chain
    base_q = chain.configuration(position, rotation)
    holding = simulator.static_torques(base_q)
    crank = chain.actuator_angles(base_q)
    base_motor = crank + holding / simulator.stiffness if simulator.compliant else crank
    with_motors = simulator.compliant and not clamp_motors
    size = 24 if with_motors else 12
    legs = simulator._leg_count
    saved = (simulator.q, simulator.v, simulator.motor_angles, simulator.motor_velocities,
             simulator.applied_torques, simulator.config)
    simulator.config = dataclasses.replace(
        simulator.config,
        friction=dataclasses.replace(simulator.config.friction, enabled=False))

    def derivative(state, torque):
        offset_position, offset_rotation = retract(position, rotation, state[:6])
        simulator.q = chain.configuration(offset_position, offset_rotation,
                                          initial_legs=base_q[7:])
        simulator.v = chain.velocity(simulator.q, state[6:12])
        simulator.applied_torques = holding + torque
        if with_motors:
            simulator.motor_angles = base_motor + state[12:18]
            simulator.motor_velocities = state[18:24]
        else:
            simulator.motor_angles = base_motor
            simulator.motor_velocities = np.zeros(legs)
        _, motor_accelerations = simulator._evaluate()
        parts = [state[6:12], simulator.acceleration]
        if with_motors:
            parts += [state[18:24], motor_accelerations]
        return np.concatenate(parts)

    def central(column_count, offset_of):
        columns = []
        for column in range(column_count):
            plus, minus = offset_of(column, step), offset_of(column, -step)
            columns.append((derivative(*plus) - derivative(*minus)) / (2.0 * step))
        return np.column_stack(columns)

    def state_offset(column, amount):
        offset = np.zeros(size)
        offset[column] = amount
        return offset, np.zeros(legs)

    def torque_offset(column, amount):
        offset = np.zeros(legs)
        offset[column] = amount
        return np.zeros(size), offset

    try:
        state_matrix = central(size, state_offset)
        clamped = simulator.compliant and clamp_motors
        input_matrix = (np.zeros((size, legs)) if clamped
                        else central(legs, torque_offset))
        # S: crank angle increments per endplate pose increment.
        jacobian = np.column_stack([chain.velocity(base_q, unit)[simulator.actuator_indices]
                                    for unit in np.eye(6)])
    finally:
        (simulator.q, simulator.v, simulator.motor_angles, simulator.motor_velocities,
         simulator.applied_torques, simulator.config) = saved
        chain._last_legs = simulator.q[7:].copy()
    output_matrix = np.zeros((legs, size))
    if with_motors:
        output_matrix[:, 12:18] = np.eye(legs)
    elif not simulator.compliant:
        output_matrix[:, :6] = jacobian
    return LinearizedPlant(state_matrix, input_matrix, output_matrix, jacobian, holding,
                           base_motor.copy())


def oscillatory_modes(plant):
    """Oscillatory modes of a linearised plant, lowest frequency first.

    Parameters
    ----------
    plant : parallel_platform.simulator.records.LinearizedPlant
        From :func:`linearize`; with 24 states the transmission deflection of
        each mode is measured, with 12 it is 0.

    Returns
    -------
    list of parallel_platform.simulator.records.Mode
    """
    with_motors = plant.state_matrix.shape[0] == 24
    eigenvalues, eigenvectors = np.linalg.eig(plant.state_matrix)
    result = []
    for value, vector in zip(eigenvalues, eigenvectors.T):
        if value.imag <= 1e-6 * max(1.0, abs(value)):
            continue
        shape = np.abs(vector[:6])
        norm = np.linalg.norm(shape)
        deflection = 0.0
        if with_motors:
            crank = plant.actuator_jacobian @ vector[:6]
            motor = vector[12:18]
            deflection = float(np.linalg.norm(motor - crank)
                               / max(np.linalg.norm(motor), np.linalg.norm(crank), 1e-300))
        result.append(Mode(float(abs(value)), float(-value.real / abs(value)),
                           shape / norm if norm > 0.0 else shape, deflection))
    return sorted(result, key=lambda mode: mode.frequency)


def dominant_transmission_mode(modes, clamp_motors=False):
    """The transmission mode with the largest heave participation (the seed's vibration).

    Among the modes that wind the transmission up (relative motor-crank
    deflection above half their motion: not the slow modes in which motors
    and structure move together under the constant holding torques), the
    one whose endplate motion is most nearly heave. With the motors
    clamped every mode winds the springs up.

    Parameters
    ----------
    modes : list of parallel_platform.simulator.records.Mode
        From :func:`oscillatory_modes`.
    clamp_motors : bool
        Whether the modes are those of the plant with the motors clamped.

    Returns
    -------
    Mode or None
        None when there is no oscillatory transmission mode (rigid transmission).
    """
    transmission = [mode for mode in modes
                    if clamp_motors or mode.transmission_deflection > 0.5]
    if not transmission:
        return None
    return max(transmission, key=lambda mode: (round(mode.heave_participation, 6),
                                               mode.frequency))
