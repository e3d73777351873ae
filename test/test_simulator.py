"""The simulated platform: configuration, rigid core, energy, modes, sensors, stability."""

import dataclasses
import re

import numpy as np
import pinocchio as pin
import pytest
import yaml

from parallel_platform.config import ConfigError, default_config_dir
from parallel_platform.control import ReferenceRejected
from parallel_platform.control_config import (build_controller, dynamic_control_config_from_dict,
                                              load_default_dynamic_control_config)
from parallel_platform.dynamics import VirtualCutInverseDynamics
from parallel_platform.lockstep import run_closed_loop
from parallel_platform.measurement import imu_acceleration_in_base
from parallel_platform.sampled_loop import sampled_closed_loop
from parallel_platform.simulator import (load_default_simulator_config, load_simulator_config,
                                         PlatformSimulator, simulator_config_from_dict)
from parallel_platform.trajectories import (acceleration_trajectory, hold_trajectory,
                                            sine_trajectory, vertical_acceleration_steps)

TARGET_MODE = 100.0  # rad/s, seed Figures 7 and 8


@pytest.fixture(scope='module')
def config():
    return load_default_simulator_config()


@pytest.fixture(scope='module')
def control_config():
    return load_default_dynamic_control_config()


@pytest.fixture(scope='module')
def simulator(platform, config):
    """The default (flexible) simulator; tests that step it must reset it first."""
    return PlatformSimulator(platform, config)


def _simulator_document():
    return yaml.safe_load((default_config_dir() / 'simulator.yaml').read_text())


# -- configuration ---------------------------------------------------------------------------


def test_default_configuration(config):
    assert config.rate >= 2000.0
    assert config.transmission.enabled and config.friction.enabled
    assert config.delay_enabled and config.delay == pytest.approx(1e-3)
    assert config.imu.rate == pytest.approx(1000.0)
    ideal = config.ideal()
    assert not (ideal.transmission.enabled or ideal.friction.enabled or ideal.delay_enabled
                or ideal.torque_limit_enabled or ideal.encoder_quantisation_enabled
                or ideal.imu.noise_enabled or ideal.imu.bias_enabled)


@pytest.mark.parametrize('path, value, field', [
    (('friction', 'actuator', 'coulomb'), -1.0, 'simulator.friction.actuator.coulomb'),
    (('transmission', 'enabled'), 'yes', 'simulator.transmission.enabled'),
    (('transmission', 'stiffness'), 5e4, 'simulator.transmission.stiffness'),
    (('imu', 'rate'), 300.0, 'simulator.imu.rate'),
    (('imu', 'bias', 'accelerometer'), [0.0, 0.1], 'simulator.imu.bias.accelerometer'),
    (('imu', 'mounting', 'rpy_deg'), [0.0, 'x', 0.0], 'simulator.imu.mounting.rpy_deg[1]'),
    (('actuation_delay', 'duration'), 0.0007, 'simulator.actuation_delay.duration'),
    (('encoder', 'counts_per_revolution'), 1.5, 'simulator.encoder.counts_per_revolution'),
    (('constraints', 'baumgarte_beta'), 5000.0, 'simulator.constraints.baumgarte_beta'),
    (('rate',), 0.0, 'simulator.rate'),
    (('friction', 'spherical_joint'), {}, 'simulator.friction.spherical_joint'),
])
def test_a_bad_simulator_field_is_named(path, value, field):
    document = _simulator_document()
    node = document['simulator']
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(ConfigError, match='^' + re.escape(field)):
        simulator_config_from_dict(document)


def test_a_missing_simulator_field_is_named():
    document = _simulator_document()
    del document['simulator']['friction']['universal']['viscous']
    with pytest.raises(ConfigError, match='^simulator.friction.universal.viscous: missing'):
        simulator_config_from_dict(document)


def test_a_bad_field_in_a_yaml_file_is_named(tmp_path):
    document = _simulator_document()
    document['simulator']['imu']['noise']['gyroscope_std'] = 'loud'
    path = tmp_path / 'simulator.yaml'
    path.write_text(yaml.safe_dump(document))
    with pytest.raises(ConfigError, match='simulator.imu.noise.gyroscope_std'):
        load_simulator_config(path)


@pytest.mark.parametrize('key, value, field', [
    ('natural_frequency', [10.0, 20.0, 30.0], 'dynamic_control.natural_frequency'),
    ('damping_ratio', -1.0, 'dynamic_control.damping_ratio'),
    ('evaluate_dynamics_at', 'later', 'dynamic_control.evaluate_dynamics_at'),
    ('velocity_cutoff_frequency', 600.0, 'dynamic_control.velocity_cutoff_frequency'),
    ('rate', 'fast', 'dynamic_control.rate'),
])
def test_a_bad_dynamic_control_field_is_named(key, value, field):
    document = yaml.safe_load((default_config_dir() / 'dynamic_control.yaml').read_text())
    document['dynamic_control'][key] = value
    with pytest.raises(ConfigError, match=f'^{field}'):
        dynamic_control_config_from_dict(document)


# -- the rigid core --------------------------------------------------------------------------


def test_rigid_simulator_realises_the_virtual_cut_torques(platform, config):
    """Two independent models: virtual-cut inverse dynamics, Pinocchio constrained dynamics."""
    simulator = PlatformSimulator(platform, config.ideal())
    dynamics = VirtualCutInverseDynamics(platform)
    rng = np.random.default_rng(5)
    for _ in range(5):
        position = platform.home_position + rng.uniform(-0.08, 0.08, 3)
        rotation = pin.exp3(rng.uniform(-0.15, 0.15, 3))
        twist = rng.normal(0.0, 0.3, 6)
        acceleration = rng.normal(0.0, 3.0, 6)
        torques = dynamics.actuator_torques(position, rotation, twist,
                                            acceleration).actuator_torques
        simulator.q = simulator.chain.configuration(position, rotation)
        simulator.v = simulator.chain.velocity(simulator.q, twist)
        simulator.applied_torques = torques
        simulator._evaluate()
        np.testing.assert_allclose(simulator.endplate_acceleration(), acceleration,
                                   rtol=0.0, atol=1e-8 * np.abs(acceleration).max())
    simulator.reset()


def test_dynamic_control_tracks_a_6dof_trajectory_on_the_ideal_simulator(
        platform, config, control_config):
    """Flexibility, friction, noise and delay off: acceleration error below 1 % of the peak."""
    reference = sine_trajectory(platform.home_position, [0.05, 0.04, 0.05, 0.08, 0.06, 0.1],
                                [0.8, 0.6, 1.0, 0.7, 0.9, 0.5], 2.5, control_config.rate,
                                ramp_duration=1.0)
    simulator = PlatformSimulator(platform, config.ideal(), reference.position[0],
                                  reference.rotation[0])
    record = run_closed_loop(simulator, build_controller(platform, control_config), reference)
    error = record.true_acceleration - record.reference_acceleration
    for axes in (slice(0, 3), slice(3, 6)):
        peak = np.max(np.linalg.norm(reference.acceleration[:, axes], axis=1))
        assert peak > 1.0
        assert np.max(np.linalg.norm(error[:, axes], axis=1)) < 0.01 * peak
    assert np.max(np.abs(record.true_position - record.reference_position)) < 1e-3
    assert record.max_constraint_violation < 1e-6


# -- energy and constraints ------------------------------------------------------------------


@pytest.mark.parametrize('compliant', [False, True], ids=['rigid', 'compliant'])
def test_unforced_frictionless_simulator_conserves_energy(platform, config, compliant):
    """No gravity, no torque, no friction, no transmission damping: 10 s of free motion.

    Rigid: what drift there is (1.4e-5 of the initial energy, growing
    steadily) is work done by the Baumgarte position term ``beta^2 phi`` on
    the small steady constraint error, not integration error: it does not
    change with the step (2 or 4 kHz) or the proximal solver settings, and it
    falls to 2.9e-6 with ``beta`` = 700 1/s instead of 1500 1/s.
    """
    weightless = dataclasses.replace(platform, gravity=np.zeros(3))
    ideal = config.ideal()
    if compliant:
        ideal = dataclasses.replace(ideal, transmission=dataclasses.replace(
            config.transmission, damping_ratio=0.0))
    simulator = PlatformSimulator(weightless, ideal)
    simulator.v = simulator.chain.velocity(
        simulator.q, np.array([0.008, -0.006, 0.01, 0.008, -0.006, 0.01]))
    if compliant:  # the motors swing against the structure too
        simulator.motor_velocities = 1.5 * simulator.crank_velocities()
    initial = simulator.energy().total
    drift = []
    for _ in range(20):
        simulator.advance(0.5)
        energy = simulator.energy()
        assert abs(energy.actuator_work) < 1e-6  # holding torques are 0 without gravity
        drift.append(energy.total - initial)
    # Semi-implicit Euler: the energy error oscillates, bounded, it does not grow.
    assert np.max(np.abs(drift)) < (2e-3 if compliant else 2e-5) * initial
    assert simulator.max_constraint_violation < 1e-6


def test_energy_balance_with_gravity_and_holding_torques(platform, config):
    """Kinetic + potential + elastic - actuator work stays constant while the platform falls.

    Home is an unstable equilibrium under constant torques (the geometric
    stiffness of gravity is negative): kicked, the platform gains some 37 J in
    1.1 s. The first-order integrator's energy error is then ~0.2 % of it.
    """
    ideal = dataclasses.replace(config.ideal(), transmission=dataclasses.replace(
        config.transmission, damping_ratio=0.0))
    simulator = PlatformSimulator(platform, ideal)
    simulator.v = simulator.chain.velocity(simulator.q,
                                           np.array([0.02, -0.01, 0.03, 0.02, -0.01, 0.02]))
    simulator.motor_velocities = simulator.crank_velocities()
    start = simulator.energy()
    simulator.advance(1.1)
    end = simulator.energy()
    assert end.kinetic > 20.0 * start.kinetic
    assert end.actuator_work != 0.0
    balance = (end.total - end.actuator_work) - (start.total - start.actuator_work)
    assert abs(balance) < 5e-3 * end.kinetic
    assert simulator.max_constraint_violation < 1e-6


# -- modes -----------------------------------------------------------------------------------


def test_dominant_mode_is_the_tuned_heave_mode_near_100_rad_s(simulator, config):
    mode = simulator.dominant_mode()
    assert abs(mode.frequency / TARGET_MODE - 1.0) < 0.1
    assert mode.frequency == pytest.approx(config.transmission.target_mode_frequency, rel=1e-4)
    assert mode.heave_participation > 0.99
    assert mode.damping_ratio == pytest.approx(config.transmission.damping_ratio, rel=0.05)
    assert mode.transmission_deflection > 0.5
    # All transmission modes sit between the swing and the heave mode.
    frequencies = [m.frequency for m in simulator.modes() if m.transmission_deflection > 0.5]
    assert len(frequencies) == 6 and 40.0 < min(frequencies) <= max(frequencies) < 101.0


def test_a_stiffness_given_directly_gives_the_same_mode(platform, config, simulator):
    transmission = dataclasses.replace(config.transmission, target_mode_frequency=None,
                                       stiffness=simulator.stiffness)
    direct = PlatformSimulator(platform, dataclasses.replace(config, transmission=transmission))
    assert direct.stiffness == simulator.stiffness
    assert direct.damping == pytest.approx(simulator.damping, rel=1e-6)
    assert direct.dominant_mode().frequency == pytest.approx(TARGET_MODE, rel=1e-4)


def test_rigid_transmission_has_no_transmission_mode(platform, config):
    assert PlatformSimulator(platform, config.ideal()).dominant_mode() is None


# -- stability of the default gains ----------------------------------------------------------


def test_default_gains_are_stable_on_the_flexible_delayed_plant(platform, simulator,
                                                                control_config):
    """Linearised sampled loop with the one-period delay: every eigenvalue inside |z| = 1."""
    for kind in ('dynamic', 'pd'):
        analysis = sampled_closed_loop(simulator, build_controller(platform, control_config,
                                                                   kind))
        assert analysis.spectral_radius < 1.0, kind
        assert analysis.slowest_decay_rate > 0.5, kind
    # The heave vibration survives control lightly damped, near the open-loop mode.
    analysis = sampled_closed_loop(simulator, build_controller(platform, control_config))
    eigenvalues = analysis.continuous_eigenvalues
    vibration = eigenvalues[(np.abs(eigenvalues) > 90.0) & (np.abs(eigenvalues) < 110.0)]
    assert len(vibration) >= 2
    assert np.all(-vibration.real / np.abs(vibration) < 0.3)


@pytest.mark.parametrize('natural_frequency', [25.0, 50.0])
def test_faster_uniform_gains_stay_stable_on_the_crossed_layout(platform, simulator,
                                                                control_config,
                                                                natural_frequency):
    """The crossed rods keep the swing modes above 36 rad/s (motors held).

    On the earlier layout (near-radial rods, swing at 12 rad/s) uniform
    25 rad/s gains were unstable with the compliant gear and the delay; here
    even 50 rad/s keeps every sampled pole inside the unit circle. The
    configured per-axis gains are kept as a conservative tuning.
    """
    fast = dataclasses.replace(control_config, natural_frequency=np.full(6, natural_frequency))
    assert sampled_closed_loop(simulator, build_controller(platform, fast)).spectral_radius < 1.0


def test_the_flexible_loop_settles_after_a_kick(platform, config, control_config):
    """Nonlinear check of the same: a kicked platform under dynamic control calms down."""
    simulator = PlatformSimulator(platform, config)
    simulator.v = simulator.chain.velocity(simulator.q, np.full(6, 0.02))
    record = run_closed_loop(simulator, build_controller(platform, control_config),
                             hold_trajectory(platform.home_position, np.eye(3), 1.5,
                                             control_config.rate))
    torques = record.motor_torques
    early = np.max(np.abs(torques[:100] - torques[-1]))
    late = np.max(np.abs(torques[-200:] - torques[-1]))
    assert late < 0.5 * early
    assert np.max(np.abs(torques)) < platform.actuator.torque_limit


# -- sensors and imperfections ---------------------------------------------------------------


def test_imu_at_rest_reads_gravity_up_plus_bias(platform, config, simulator):
    simulator.reset()
    samples = []
    for _ in range(200):
        simulator.advance(1e-3)
        samples.append(simulator.imu_sample())
    force = np.array([sample.specific_force for sample in samples])
    rates = np.array([sample.angular_velocity for sample in samples])
    imu = config.imu
    expected = np.array([0.0, 0.0, 9.81]) + imu.accelerometer_bias
    tolerance = 4.0 * imu.accelerometer_noise / np.sqrt(len(samples))
    np.testing.assert_allclose(force.mean(axis=0), expected, atol=tolerance)
    np.testing.assert_allclose(rates.mean(axis=0), imu.gyroscope_bias,
                               atol=4.0 * imu.gyroscope_noise / np.sqrt(len(samples)))
    assert force.std(axis=0) == pytest.approx(np.full(3, imu.accelerometer_noise), rel=0.3)
    assert [sample.time for sample in samples[:3]] == pytest.approx([0.0, 1e-3, 2e-3])


def test_imu_reads_in_its_mounting_frame(platform, config):
    rotation = pin.rpy.rpyToMatrix(0.3, -0.5, 1.2)
    imu = dataclasses.replace(config.ideal().imu, mounting_rotation=rotation,
                              mounting_position=np.array([0.2, -0.1, 0.05]))
    simulator = PlatformSimulator(platform, dataclasses.replace(config.ideal(), imu=imu))
    np.testing.assert_allclose(simulator.imu_sample().specific_force,
                               rotation.T @ np.array([0.0, 0.0, 9.81]), atol=1e-8)


def test_imu_acceleration_in_base_removes_gravity_and_the_lever_arm(platform, config,
                                                                    control_config):
    """An offset, rotated IMU along a 6-DOF motion gives back the endplate-origin acceleration."""
    imu = dataclasses.replace(config.ideal().imu,
                              mounting_rotation=pin.rpy.rpyToMatrix(0.1, 0.2, -0.4),
                              mounting_position=np.array([0.3, -0.2, 0.1]))
    simulator_config = dataclasses.replace(config.ideal(), imu=imu)
    reference = sine_trajectory(platform.home_position, [0.03, 0.03, 0.04, 0.08, 0.08, 0.1],
                                [0.7, 0.9, 1.1, 0.8, 1.0, 0.6], 1.2, control_config.rate,
                                ramp_duration=0.5)
    simulator = PlatformSimulator(platform, simulator_config, reference.position[0],
                                  reference.rotation[0])
    record = run_closed_loop(simulator, build_controller(platform, control_config), reference)
    measured = record.imu_acceleration(simulator_config, platform.gravity)
    inner = slice(5, -5)  # central differences of the gyro need both neighbours
    error = measured[inner] - record.true_acceleration[inner, :3]
    # The lever arm needs the angular acceleration, here differentiated from the gyro:
    # it smooths the period-to-period steps of the true one (zero-order-hold torques).
    assert np.max(np.abs(error)) < 0.03
    assert np.sqrt(np.mean(error ** 2)) < 0.01
    # Without the lever-arm correction the error is far larger.
    uncorrected = imu_acceleration_in_base(record.imu_specific_force,
                                           record.imu_angular_velocity, record.fk_rotation,
                                           imu.mounting_rotation, platform.gravity)
    assert np.max(np.abs(uncorrected - record.true_acceleration[:, :3])) > 0.1


def test_encoder_reads_the_quantised_motor_side(simulator, config):
    simulator.reset()
    angles = simulator.encoder_angles()
    counts = angles / simulator.encoder_resolution
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.max(np.abs(angles - simulator.motor_angles)) <= 0.5 * simulator.encoder_resolution
    # The springs are wound up by the holding torque: motor and crank differ.
    np.testing.assert_allclose(simulator.motor_angles - simulator.crank_angles(),
                               simulator.holding_torques / simulator.stiffness, rtol=1e-9)


def test_actuation_delay_and_torque_limit(simulator, config):
    simulator.reset()
    held = simulator.applied_torques.copy()
    command = np.full(6, 5000.0)
    simulator.command(command)
    delay_steps = int(round(config.delay * config.rate))
    assert delay_steps == 2
    for _ in range(delay_steps):
        simulator.step()
        np.testing.assert_array_equal(simulator.applied_torques, held)
    simulator.step()
    np.testing.assert_array_equal(simulator.applied_torques,
                                  np.full(6, simulator.torque_limit))
    simulator.reset()


def test_without_delay_a_command_acts_at_once(platform, config):
    simulator = PlatformSimulator(platform, config.ideal())
    simulator.step(np.full(6, 12.0))
    np.testing.assert_array_equal(simulator.applied_torques, np.full(6, 12.0))


def test_friction_dissipates_energy(platform, config):
    weightless = dataclasses.replace(platform, gravity=np.zeros(3))
    rigid = dataclasses.replace(config.ideal(), friction=config.friction)
    simulator = PlatformSimulator(weightless, rigid)
    simulator.v = simulator.chain.velocity(simulator.q, np.array([0.05, 0.0, 0.05, 0.0, 0.05,
                                                                  0.0]))
    energies = [simulator.energy().total]
    for _ in range(10):
        simulator.advance(0.02)
        energies.append(simulator.energy().total)
    assert np.all(np.diff(energies) < 0.0)
    assert energies[-1] < 0.5 * energies[0]


def test_same_seed_same_series_other_seed_other_noise(platform, config, control_config):
    reference = hold_trajectory(platform.home_position, np.eye(3), 0.1, control_config.rate)

    def run(seed):
        simulator = PlatformSimulator(platform, dataclasses.replace(config, seed=seed))
        return run_closed_loop(simulator, build_controller(platform, control_config),
                               reference)

    first, second, other = run(3), run(3), run(4)
    for name in ('imu_specific_force', 'imu_angular_velocity', 'motor_torques',
                 'true_position', 'measured_angles'):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name))
    assert not np.array_equal(first.imu_specific_force, other.imu_specific_force)


def test_linearisation_leaves_the_state_and_configuration_alone(simulator, config):
    simulator.reset()
    simulator.advance(0.01)
    q, v, motors = simulator.q.copy(), simulator.v.copy(), simulator.motor_angles.copy()
    simulator.modes()
    assert simulator.config is config and simulator.config.friction.enabled
    np.testing.assert_array_equal(simulator.q, q)
    np.testing.assert_array_equal(simulator.v, v)
    np.testing.assert_array_equal(simulator.motor_angles, motors)


def test_acceleration_trajectory_integrates_consistently(control_config):
    rng = np.random.default_rng(2)
    accelerations = np.repeat(rng.normal(0.0, 0.5, (40, 6)), 25, axis=0)
    reference = acceleration_trajectory(accelerations, control_config.rate, np.zeros(3))
    period = reference.period
    np.testing.assert_allclose(np.diff(reference.twist, axis=0), accelerations[:-1] * period,
                               atol=1e-12)
    np.testing.assert_allclose(np.diff(reference.position, axis=0),
                               0.5 * (reference.twist[1:, :3] + reference.twist[:-1, :3])
                               * period, atol=1e-12)
    # For small steps the orientation's rate is the twist's angular part.
    rates = np.array([pin.log3(after @ before.T) for before, after
                      in zip(reference.rotation[:-1], reference.rotation[1:])]) / period
    np.testing.assert_allclose(rates, 0.5 * (reference.twist[1:, 3:] + reference.twist[:-1, 3:]),
                               atol=1e-6)


def test_a_reference_leaving_the_workspace_is_rejected_before_running(platform, config,
                                                                      control_config):
    reference = vertical_acceleration_steps((5.0, -5.0), (0.3, 0.3), control_config.rate,
                                            platform.home_position)  # 0.45 m of travel
    simulator = PlatformSimulator(platform, config.ideal())
    with pytest.raises(ReferenceRejected, match='outside the workspace'):
        run_closed_loop(simulator, build_controller(platform, control_config), reference)
    assert simulator.step_count == 0
