"""Classical washout: presets, return to neutral, tilt rate limit, workspace, consistency."""

import copy
import math

import numpy as np
import pinocchio as pin
import pytest
import yaml

from parallel_platform.config import ConfigError, default_config_dir
from parallel_platform.control import check_reference, pose_error
from parallel_platform.driving import scenarios
from parallel_platform.driving.cueing import ClassicalWashout
from parallel_platform.driving.cueing_config import (cueing_config_from_dict, load_cueing_config,
                                                     preset_names)
from parallel_platform.dynamics import build_leg_chains

PERIOD = 0.001
REST = np.array([0.0, 0.0, 9.81])


@pytest.fixture(scope='module')
def document():
    return yaml.safe_load((default_config_dir() / 'cueing.yaml').read_text())


@pytest.fixture(scope='module')
def road_car(platform):
    return ClassicalWashout(platform, load_cueing_config(preset='road_car'), PERIOD)


def offsets(platform, references):
    """Pose from home, ``[p - p_home, rotation vector]`` [m, rad]."""
    return np.array([pose_error(r.position, r.rotation, platform.home_position, np.eye(3))
                     for r in references])


def euler_offsets(platform, references):
    """Pose from home, ``[p - p_home, roll, pitch, yaw]`` (the washout's own coordinates)."""
    return np.array([np.concatenate([r.position - platform.home_position,
                                     pin.rpy.matrixToRpy(r.rotation)]) for r in references])


def run(washout, specific_force, angular_velocity=None):
    washout.reset()
    angular_velocity = (np.zeros_like(specific_force) if angular_velocity is None
                        else angular_velocity)
    return [washout.step(f, w) for f, w in zip(specific_force, angular_velocity)]


def test_presets_load(document):
    assert set(preset_names()) >= {'road_car', 'race_car'}
    assert load_cueing_config().name == document['cueing']['default_preset']
    race = load_cueing_config(preset='race_car')
    assert race.tilt.rate_limit == pytest.approx(math.radians(3.0))


@pytest.mark.parametrize('path, value, message', [
    (('tilt', 'rate_limit_deg'), 20.0,
     'cueing.presets.road_car.tilt.rate_limit_deg: must be in [0.1, 10.0]'),
    (('translation', 'order'), 4, 'cueing.presets.road_car.translation.order: must be 2 or 3'),
    (('translation', 'scale'), [0.5, -1.0, 0.5],
     'cueing.presets.road_car.translation.scale: every entry must be in [0.0, 2.0]'),
    (('rotation', 'smoothing_frequency'), 'fast',
     'cueing.presets.road_car.rotation.smoothing_frequency: expected a finite number'),
    (('tilt', 'enabled'), 'yes', 'cueing.presets.road_car.tilt.enabled: expected true or false'),
    (('tilt', 'max_tilt'), 5.0, 'cueing.presets.road_car.tilt.max_tilt: unknown key'),
])
def test_bad_fields_are_named_with_their_range(document, path, value, message):
    broken = copy.deepcopy(document)
    broken['cueing']['presets']['road_car'][path[0]][path[1]] = value
    with pytest.raises(ConfigError) as error:
        cueing_config_from_dict(broken, 'road_car')
    assert str(error.value).startswith(message)


def test_unknown_preset_and_missing_section(document):
    with pytest.raises(ConfigError, match="no preset 'truck'"):
        cueing_config_from_dict(document, 'truck')
    broken = copy.deepcopy(document)
    del broken['cueing']['presets']['road_car']['tilt']
    with pytest.raises(ConfigError, match='cueing.presets.road_car.tilt: missing'):
        cueing_config_from_dict(broken, 'road_car')


def test_preset_that_could_leave_the_workspace_is_refused(platform, document):
    greedy = copy.deepcopy(document)
    greedy['cueing']['presets']['road_car']['translation']['input_limit'] = 6.0
    with pytest.raises(ConfigError, match='translation: guaranteed excursion'):
        ClassicalWashout(platform, cueing_config_from_dict(greedy, 'road_car'), PERIOD)
    greedy = copy.deepcopy(document)
    greedy['cueing']['presets']['road_car']['tilt']['max_tilt_deg'] = 14.0
    with pytest.raises(ConfigError, match='rotation: guaranteed excursion'):
        ClassicalWashout(platform, cueing_config_from_dict(greedy, 'road_car'), PERIOD)


def test_step_and_ramp_return_to_neutral(platform, road_car):
    time = np.arange(int(40.0 / PERIOD)) * PERIOD
    step = np.where((time > 0.5) & (time < 15.5), 1.0, 0.0)
    ramp = np.clip((time - 0.5) / 3.0, 0.0, 1.0) - np.clip((time - 15.5) / 3.0, 0.0, 1.0)
    for shape in (step, ramp):
        force = np.tile(REST, (len(time), 1))
        force[:, 0] += 2.0 * shape          # surge
        force[:, 1] -= 1.5 * shape          # sway
        force[:, 2] += 2.0 * shape          # heave
        rate = np.zeros((len(time), 3))
        rate[:, 2] = 0.3 * shape            # sustained yaw rate
        offset = euler_offsets(platform, run(road_car, force, rate))
        peak = np.max(np.abs(offset), axis=0)
        held = int(15.4 / PERIOD)
        # sustained: translation and yaw washed out, the tilt holds the surge and sway cue
        assert np.all(np.abs(offset[held, :3]) < 0.05 * peak[:3] + 1e-6)
        assert abs(offset[held, 5]) < 0.01 * peak[5]
        assert abs(offset[held, 4]) > math.radians(3.0)
        # released and waited: everything back at neutral
        assert np.all(np.abs(offset[-1, :3]) < 5e-4)         # half a millimetre, decaying
        assert np.all(np.abs(offset[-1, 3:]) < math.radians(0.01))
        assert road_car.input_limited_steps > 0      # the clip engaged; still linear after it


def test_sustained_one_g_braking_tilts_nose_down_within_the_rate_limit(platform, road_car):
    config = road_car.config.tilt
    count = int(8.0 / PERIOD)
    force = np.tile([-9.81, 0.0, 9.81], (count, 1))
    references = run(road_car, force)
    offset = euler_offsets(platform, references)
    pitch_rate = np.array([reference.twist[4] for reference in references])
    # 1 g is more than the tilt can show: it saturates at max_tilt, nose down (+pitch)
    assert offset[-1, 4] == pytest.approx(config.max_tilt, abs=1e-6)
    assert np.max(np.abs(pitch_rate)) <= config.rate_limit + 1e-9
    # so it cannot get there faster than max_tilt / rate_limit
    reached = np.argmax(offset[:, 4] > 0.99 * config.max_tilt) * PERIOD
    assert reached >= 0.99 * config.max_tilt / config.rate_limit
    # the gravity component in the endplate frame pushes the driver forward, as braking does
    felt = references[-1].rotation.T @ np.array([0.0, 0.0, 9.81])
    assert felt[0] == pytest.approx(-9.81 * math.sin(config.max_tilt), abs=1e-5)
    assert road_car.tilt_rate_limited_steps > 0


@pytest.mark.parametrize('preset', ['road_car', 'race_car'])
def test_built_in_scenarios_stay_in_the_workspace_with_margin(platform, preset):
    period = 0.002
    washout = ClassicalWashout(platform, load_cueing_config(preset=preset), period)
    legs = build_leg_chains(platform)
    lower, upper = platform.actuator.angle_limits
    margin = washout.config.workspace.crank_angle_margin
    for name in scenarios.BUILT_IN:
        scenario = scenarios.load_built_in(name)
        _, force, rate = scenario.resample(period, scenario.duration + 3.0)
        references = run(washout, force, rate)
        for index, reference in enumerate(references):
            angles = washout.kinematics.crank_angles(reference.position, reference.rotation)
            assert np.all((angles > lower + margin) & (angles < upper - margin))
            check_reference(platform, reference)
            if index % 25 == 0:
                for leg in legs:      # raises within 5 deg of a universal-joint singularity
                    leg.configuration(reference.position, reference.rotation)
        offset = np.abs(euler_offsets(platform, references))
        assert np.all(offset.max(axis=0) <= washout.bounds + 1e-9), name


def test_random_input_stays_inside_the_guaranteed_box(platform):
    washout = ClassicalWashout(platform, load_cueing_config(preset='race_car'), 0.002)
    generator = np.random.default_rng(1234)
    count = 15000
    # piecewise-constant random extremes, far beyond the clip: the worst kind of input
    hold = 150
    force = np.repeat(generator.uniform(-25.0, 25.0, (count // hold, 3)), hold, axis=0)
    force[:, 2] += 9.81
    rate = np.repeat(generator.uniform(-2.0, 2.0, (count // hold, 3)), hold, axis=0)
    references = run(washout, force, rate)
    offset = np.abs(euler_offsets(platform, references))
    assert np.all(offset.max(axis=0) <= washout.bounds + 1e-9)
    tilt_rate = np.array([reference.twist[3:5] for reference in references])
    assert washout.input_limited_steps > 0
    assert np.all(np.isfinite(tilt_rate))


def test_pose_twist_and_acceleration_are_consistent(platform):
    washout = ClassicalWashout(platform, load_cueing_config(preset='race_car'), PERIOD)
    scenario = scenarios.load_built_in('slalom')
    _, force, rate = scenario.resample(PERIOD, 6.0)
    force[:, 0] += 3.0 * np.sin(np.arange(len(force)) * PERIOD * 2.0)   # surge too: tilt moves
    references = run(washout, force, rate)
    positions = np.array([r.position for r in references])
    twists = np.array([r.twist for r in references])
    accelerations = np.array([r.acceleration for r in references])
    # linear part: exactly the held-acceleration integration of ReferenceIntegrator
    np.testing.assert_allclose(positions[1:], positions[:-1] + twists[:-1, :3] * PERIOD
                               + 0.5 * accelerations[:-1, :3] * PERIOD ** 2, atol=1e-12)
    np.testing.assert_allclose(twists[1:, :3], twists[:-1, :3]
                               + accelerations[:-1, :3] * PERIOD, atol=1e-12)
    # angular part: central differences of the rotation and of the angular velocity
    omega_fd = np.array([pin.log3(references[k + 1].rotation @ references[k - 1].rotation.T)
                         for k in range(1, len(references) - 1)]) / (2 * PERIOD)
    omega = twists[1:-1, 3:]
    # the tilt-rate limit switches the angular acceleration on and off: a central
    # difference across such a switch is off by up to h times the jump
    jump = np.max(np.abs(np.diff(accelerations[:, 3:], axis=0)))
    assert np.max(np.abs(omega_fd - omega)) <= 1e-4 * np.max(np.abs(omega)) + PERIOD * jump
    # the angular velocity advances by the held angular acceleration (the scheme the
    # reference integrator and the plant use), to first order in h
    alpha_forward = (twists[1:, 3:] - twists[:-1, 3:]) / PERIOD
    assert np.max(np.abs(alpha_forward - accelerations[:-1, 3:])) <= 1e-4 * np.max(
        np.abs(accelerations[:, 3:]))
    # and the linear finite differences too, for good measure
    velocity_fd = (positions[2:] - positions[:-2]) / (2 * PERIOD)
    assert np.max(np.abs(velocity_fd - twists[1:-1, :3])) <= 1e-3 * np.max(
        np.abs(twists[:, :3])) + 1e-9


def test_non_finite_input_is_refused(road_car):
    with pytest.raises(ValueError, match='non-finite'):
        road_car.step([math.nan, 0.0, 9.81], [0.0, 0.0, 0.0])
