"""The simulator's motor holding brake (``PlatformSimulator.set_brake``)."""

import numpy as np
import pytest

from parallel_platform.simulator import load_default_simulator_config, PlatformSimulator


@pytest.fixture(scope='module')
def config():
    return load_default_simulator_config()


def test_compliant_brake_holds_the_motor_shafts(platform, config):
    simulator = PlatformSimulator(platform, config)
    assert not simulator.brake_engaged
    kick = simulator.holding_torques + np.array([300.0, -300.0, 200.0, -200.0, 100.0, -100.0])
    simulator.advance(0.02, kick)
    assert np.max(np.abs(simulator.motor_velocities)) > 0.01  # moving when braked
    simulator.set_brake(True)
    held = simulator.motor_angles.copy()
    assert not np.any(simulator.motor_velocities)
    rng = np.random.default_rng(3)
    for _ in range(100):
        simulator.step(rng.uniform(-1200.0, 1200.0, 6))  # the brake takes any torque
        assert not np.any(simulator.motor_velocities)
        assert np.array_equal(simulator.motor_angles, held)
    # The structure still swings on the springs behind the held motors, and settles.
    simulator.advance(1.0, np.zeros(6))
    assert np.max(np.abs(simulator.crank_velocities())) < 1e-2
    assert np.max(np.abs(simulator.encoder_angles() - held)) <= simulator.encoder_resolution
    simulator.set_brake(False)
    simulator.advance(0.01, np.zeros(6))  # unpowered and released: it starts to fall
    assert np.max(np.abs(simulator.motor_velocities)) > 1e-3
    simulator.set_brake(True)
    simulator.reset()
    assert not simulator.brake_engaged


def test_rigid_brake_holds_the_whole_platform(platform, config):
    simulator = PlatformSimulator(platform, config.ideal())
    simulator.advance(0.02, simulator.holding_torques + 200.0)
    assert np.max(np.abs(simulator.crank_velocities())) > 0.01
    simulator.set_brake(True)
    position, rotation = simulator.endplate_pose()
    simulator.advance(0.05, np.zeros(6))
    assert not np.any(simulator.v)
    assert np.array_equal(simulator.endplate_pose()[0], position)
    assert not np.any(simulator.endplate_acceleration())
    # An ideal IMU on a held platform reads gravity only: 9.81 m/s^2 up in the sensor frame.
    specific_force = simulator.imu_sample().specific_force
    assert specific_force == pytest.approx(rotation.T @ -platform.gravity, abs=1e-9)
    simulator.set_brake(False)
    simulator.advance(0.01, simulator.holding_torques + 200.0)
    assert np.max(np.abs(simulator.crank_velocities())) > 1e-3


def test_an_unused_brake_changes_nothing(platform, config):
    first, second = PlatformSimulator(platform, config), PlatformSimulator(platform, config)
    second.set_brake(False)
    torques = first.holding_torques + 50.0
    first.advance(0.05, torques)
    second.advance(0.05, torques)
    assert np.array_equal(first.q, second.q) and np.array_equal(first.v, second.v)
