"""Virtual-cut inverse dynamics checked against independent routes."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from parallel_platform.closed_chain import ClosedChainPlatform
from parallel_platform.dynamics import SerialLegExecutor, VirtualCutInverseDynamics
from parallel_platform.kinematics import retract
from parallel_platform.leg_executors import ProcessPoolLegExecutor
from parallel_platform.model import RigidBodyInertia

STATES = 60


@pytest.fixture(scope='module')
def dynamics(platform):
    return VirtualCutInverseDynamics(platform)


@pytest.fixture(scope='module')
def closed_chain(platform, dynamics):
    return ClosedChainPlatform(platform, dynamics.leg_chains)


def random_state(platform, rng):
    """A pose inside the workspace box, a brisk twist and a large acceleration."""
    position = platform.home_position + rng.uniform(-1.0, 1.0, 3) * platform.workspace_translation
    rotation = pin.exp3(rng.uniform(-1.0, 1.0, 3) * platform.workspace_rotation)
    twist = np.concatenate([rng.normal(0.0, 0.5, 3), rng.normal(0.0, 1.0, 3)])
    acceleration = np.concatenate([rng.normal(0.0, 10.0, 3), rng.normal(0.0, 20.0, 3)])
    return position, rotation, twist, acceleration


def test_closed_chain_lagrange_multipliers_reproduce_the_commanded_acceleration(
        platform, dynamics, closed_chain):
    """Apply tau_1 to the closed chain (KKT with multipliers): it must yield x_hat_ddot."""
    rng = np.random.default_rng(20261214)
    errors = []
    for _ in range(STATES):
        position, rotation, twist, acceleration = random_state(platform, rng)
        torques = dynamics.actuator_torques(position, rotation, twist, acceleration)
        q = closed_chain.configuration(position, rotation)
        v = closed_chain.velocity(q, twist)
        result = closed_chain.forward_dynamics(q, v, torques.actuator_torques)
        errors.append(np.linalg.norm(result.endplate_acceleration - acceleration)
                      / np.linalg.norm(acceleration))
        # The closed chain's own assembly (Newton on constraints) agrees with the closed form.
        np.testing.assert_allclose(closed_chain.actuator_angles(q),
                                   [leg.configuration(position, rotation)[0]
                                    for leg in dynamics.leg_chains], atol=1e-11)
    assert max(errors) < 1e-8, f'worst relative acceleration error {max(errors):.2e}'


def test_forward_then_inverse_dynamics_round_trip(platform, dynamics, closed_chain):
    """Random torques through the closed chain, then back through the virtual cut."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        position, rotation, twist, _ = random_state(platform, rng)
        torques = rng.normal(0.0, 300.0, 6)
        q = closed_chain.configuration(position, rotation)
        v = closed_chain.velocity(q, twist)
        acceleration = closed_chain.forward_dynamics(q, v, torques).endplate_acceleration
        recovered = dynamics.actuator_torques(position, rotation, twist, acceleration)
        np.testing.assert_allclose(recovered.actuator_torques, torques, rtol=1e-8, atol=1e-7)


def two_axis_trajectory(platform, time):
    """Smooth 6-DOF motion with analytic twist and classical acceleration.

    R(t) = exp(n1 a(t)) exp(n2 b(t)): w = n1 a' + R1 n2 b',
    dw/dt = n1 a'' + R1 n2 b'' + (n1 a') x (R1 n2 b').
    """
    n1 = np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81])
    n2 = np.array([1.0, 0.4, -0.2]) / np.linalg.norm([1.0, 0.4, -0.2])
    amplitude = np.array([0.08, 0.06, 0.1])
    omega = np.array([3.1, 4.3, 5.7])
    phase = np.array([0.2, 1.1, 2.3])
    position = platform.home_position + amplitude * np.sin(omega * time + phase)
    velocity = amplitude * omega * np.cos(omega * time + phase)
    linear_acceleration = -amplitude * omega ** 2 * np.sin(omega * time + phase)
    a, da, dda = 0.15 * np.sin(2.7 * time), 0.15 * 2.7 * np.cos(2.7 * time), \
        -0.15 * 2.7 ** 2 * np.sin(2.7 * time)
    b, db, ddb = 0.12 * np.sin(3.9 * time + 0.5), 0.12 * 3.9 * np.cos(3.9 * time + 0.5), \
        -0.12 * 3.9 ** 2 * np.sin(3.9 * time + 0.5)
    first = pin.exp3(n1 * a)
    rotation = first @ pin.exp3(n2 * b)
    angular_velocity = n1 * da + first @ n2 * db
    angular_acceleration = n1 * dda + first @ n2 * ddb + np.cross(n1 * da, first @ n2 * db)
    return (position, rotation, np.concatenate([velocity, angular_velocity]),
            np.concatenate([linear_acceleration, angular_acceleration]))


def test_trajectory_helper_is_self_consistent(platform):
    """The analytic twist and acceleration of the test trajectory match finite differences."""
    h = 1e-5
    for time in (0.1, 0.77, 1.3):
        before, now, after = (two_axis_trajectory(platform, time + d) for d in (-h, 0.0, h))
        angular = pin.log3(after[1] @ before[1].T) / (2 * h)
        np.testing.assert_allclose(angular, now[2][3:], atol=1e-8)
        np.testing.assert_allclose((after[2] - before[2]) / (2 * h), now[3], atol=1e-6)


def test_actuator_power_equals_rate_of_change_of_energy(platform, dynamics, closed_chain):
    """sum(tau_1 * theta_dot_1) = d/dt (kinetic + potential) along a smooth trajectory."""
    h = 1e-4

    def energy(time):
        position, rotation, twist, _ = two_axis_trajectory(platform, time)
        q = closed_chain.configuration(position, rotation)
        v = closed_chain.velocity(q, twist)
        return closed_chain.kinetic_energy(q, v) + closed_chain.potential_energy(q)

    powers, rates = [], []
    for time in np.linspace(0.05, 1.5, 12):
        position, rotation, twist, acceleration = two_axis_trajectory(platform, time)
        result = dynamics.actuator_torques(position, rotation, twist, acceleration)
        powers.append(result.actuator_torques @ (result.actuator_jacobian @ twist))
        rates.append((energy(time + h) - energy(time - h)) / (2 * h))
    powers, rates = np.array(powers), np.array(rates)
    scale = np.max(np.abs(powers))
    assert scale > 100.0, 'trajectory too gentle to test anything'
    assert np.max(np.abs(powers - rates)) < 1e-6 * scale, np.c_[powers, rates]


def test_static_torques_do_the_virtual_work_of_gravity(platform, dynamics, closed_chain):
    """At rest S^T tau_1 equals the gradient of potential energy in endplate coordinates."""
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(5):
        position, rotation, _, _ = random_state(platform, rng)
        result = dynamics.actuator_torques(position, rotation, np.zeros(6), np.zeros(6))
        gradient = np.zeros(6)
        for k in range(6):
            step = np.zeros(6)
            step[k] = h
            upper = closed_chain.potential_energy(
                closed_chain.configuration(*retract(position, rotation, step)))
            lower = closed_chain.potential_energy(
                closed_chain.configuration(*retract(position, rotation, -step)))
            gradient[k] = (upper - lower) / (2 * h)
        np.testing.assert_allclose(result.actuator_jacobian.T @ result.actuator_torques,
                                   gradient, rtol=1e-6, atol=1e-5)


def test_static_torques_hold_the_payload_weight_with_massless_legs(platform):
    """With massless legs, S^T tau_1 is exactly the wrench that holds the moving platform."""
    massless = RigidBodyInertia(0.0, np.zeros(3), np.zeros((3, 3)))
    light = dataclasses.replace(platform, crank=massless, rod=massless)
    dynamics = VirtualCutInverseDynamics(light)
    rotation = pin.exp3(np.array([0.1, -0.2, 0.15]))
    position = light.home_position + np.array([0.05, -0.1, 0.07])
    result = dynamics.actuator_torques(position, rotation, np.zeros(6), np.zeros(6))
    moving = light.moving_platform
    force = -moving.mass * light.gravity
    moment = np.cross(rotation @ moving.center_of_mass, force)
    np.testing.assert_allclose(result.actuator_jacobian.T @ result.actuator_torques,
                               np.concatenate([force, moment]), rtol=1e-10, atol=1e-9)
    assert force[2] == pytest.approx(120.0 * 9.81)


def test_two_g_heave_is_within_the_motor_torque_limit(platform, dynamics):
    up = np.array([0.0, 0.0, 2.0 * 9.81, 0.0, 0.0, 0.0])
    for acceleration in (up, -up):
        torques = dynamics.actuator_torques(platform.home_position, np.eye(3), np.zeros(6),
                                            acceleration).actuator_torques
        assert np.max(np.abs(torques)) < platform.actuator.torque_limit


def test_process_pool_executor_matches_serial(platform):
    rng = np.random.default_rng(11)
    serial = VirtualCutInverseDynamics(platform)
    assert isinstance(serial.executor, SerialLegExecutor)
    pooled = VirtualCutInverseDynamics(platform, ProcessPoolLegExecutor(platform, processes=2))
    try:
        for _ in range(5):
            state = random_state(platform, rng)
            np.testing.assert_array_equal(pooled.actuator_torques(*state).actuator_torques,
                                          serial.actuator_torques(*state).actuator_torques)
    finally:
        pooled.close()
