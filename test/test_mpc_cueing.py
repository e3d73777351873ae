"""Model-predictive cueing: its limits under random input, faults and the washout fallback."""

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest
import yaml

from parallel_platform.config import ConfigError, default_config_dir
from parallel_platform.driving import scenarios
from parallel_platform.driving.cueing import ClassicalWashout
from parallel_platform.driving.cueing_config import load_mpc_config, mpc_config_from_dict
from parallel_platform.driving.mpc_channels import admissible_acceleration, Coordinate
from parallel_platform.driving.mpc_cueing import daqp_solver, MpcCueing, SolverFailure
from platform_reference import ReferencePlatform

PERIOD = 0.002          # control period of these tests (5 per cueing period)
TOLERANCE = 1e-9


@pytest.fixture(scope='module')
def configs():
    """The committed preset, its wall-clock deadline off: lateness is injected, never timed."""
    config, washout_config = load_mpc_config(preset='road_car_mpc')
    fallback = dataclasses.replace(config.fallback, deadline=math.inf)
    return dataclasses.replace(config, fallback=fallback), washout_config


@pytest.fixture(scope='module')
def reference_platform():
    path = default_config_dir() / 'platform.yaml'
    return ReferencePlatform(yaml.safe_load(path.read_text()))


def random_motion(seed, seconds):
    """Piecewise-constant random extremes, held 0.3 s: far beyond anything cueable."""
    generator = np.random.default_rng(seed)
    count = int(round(seconds / PERIOD))
    hold = int(round(0.3 / PERIOD))
    blocks = count // hold + 1
    force = np.repeat(generator.uniform(-12.0, 12.0, (blocks, 3)), hold, axis=0)[:count]
    force[:, 2] += 9.80665
    rate = np.repeat(generator.uniform(-1.0, 1.0, (blocks, 3)), hold, axis=0)[:count]
    return force, rate


def run(cueing, force, rate, preview=False):
    """References and the washout parts of every step (a washout run beside it, to compare)."""
    motion = np.hstack([force, rate])
    references, rotation_parts = [], []
    for k, (f, w) in enumerate(zip(force, rate)):
        future = None
        if preview and k % cueing.substeps == 0:
            future = motion[k::cueing.substeps][:cueing.steps_ahead]
        references.append(cueing.step(f, w, future))
        rotation_parts.append(cueing.washout.parts.coordinates[3:5].copy())
    return references, np.array(rotation_parts)


def check_limits(cueing, references, rotation_parts, reference_platform):
    """Every sample inside the box, tilt rate, joint limits and the braking set; consistent."""
    config = cueing.config
    home = cueing.platform.home_position
    positions = np.array([r.position for r in references]) - home
    twists = np.array([r.twist for r in references])
    accelerations = np.array([r.acceleration for r in references])
    euler = np.array([pin.rpy.matrixToRpy(r.rotation) for r in references])
    assert np.all(np.abs(positions) <= config.translation_box + TOLERANCE)
    assert np.all(np.abs(euler) <= config.rotation_box + TOLERANCE)
    # tilt: roll and pitch less the washout's rotation part, differenced between samples
    tilt = euler[:, :2] - rotation_parts
    tilt_rate = np.diff(tilt, axis=0) / PERIOD
    assert np.max(np.abs(tilt_rate)) <= config.tilt_rate_limit * (1.0 + 1e-6)
    # braking: the stopping distance at full deceleration fits before the box edge
    velocity = twists[:, :3]
    outward = np.where(velocity >= 0.0, positions, -positions)
    stop = velocity ** 2 / (2.0 * config.max_acceleration)
    assert np.all(outward + stop <= config.translation_box + 1e-6)
    assert np.all(np.abs(velocity) <= config.max_velocity + TOLERANCE)
    # joint limits by an IK written from scratch (every fifth sample)
    lower, upper = cueing.platform.actuator.angle_limits
    for reference in references[::5]:
        offset = np.concatenate([reference.position - home, pin.log3(reference.rotation)])
        angles = reference_platform.crank_angles(offset)
        assert np.all(angles > lower) and np.all(angles < upper)
    # consistency: the held acceleration integrates to the next pose and twist
    np.testing.assert_allclose(positions[1:], positions[:-1] + twists[:-1, :3] * PERIOD
                               + 0.5 * accelerations[:-1, :3] * PERIOD ** 2, atol=1e-12)
    np.testing.assert_allclose(twists[1:, :3], twists[:-1, :3] + accelerations[:-1, :3] * PERIOD,
                               atol=1e-12)


def test_admissible_interval_keeps_the_braking_set_invariant():
    coordinate = Coordinate('surge', 0.14, 0.8, 6.0)
    generator = np.random.default_rng(7)
    h = 0.01
    for _ in range(2000):
        velocity = generator.uniform(-0.8, 0.8)
        # a state of the set: |q| <= box, |q + T v| <= box
        chord = coordinate.braking_time
        low = max(-0.14, -0.14 - chord * velocity)
        high = min(0.14, 0.14 - chord * velocity)
        if low > high:
            continue
        position = generator.uniform(low, high)
        a_low, a_high = admissible_acceleration(position, velocity, coordinate, h)
        assert a_low <= a_high
        for acceleration in (a_low, a_high, generator.uniform(a_low, a_high)):
            q = position + velocity * h + 0.5 * acceleration * h * h
            v = velocity + acceleration * h
            assert abs(q) <= 0.14 + 1e-12 and abs(v) <= 0.8 + 1e-12
            assert abs(q + chord * v) <= 0.14 + 1e-12
            assert abs(acceleration) <= 6.0 + 1e-12


@pytest.mark.parametrize('seed, preview', [(11, False), (12, True)])
def test_random_input_keeps_every_limit(platform, configs, reference_platform, seed, preview):
    cueing = MpcCueing(platform, *configs, PERIOD)
    force, rate = random_motion(seed, 6.0)
    references, parts = run(cueing, force, rate, preview)
    check_limits(cueing, references, parts, reference_platform)
    assert cueing.counters['failed'] == 0


def test_late_solves_and_an_outage_keep_every_limit(platform, configs, reference_platform):
    cueing = MpcCueing(platform, *configs, PERIOD)
    generator = np.random.default_rng(5)
    late = generator.random(2000) < 0.05
    outage = range(100, 200)                 # cueing samples 1.0 s to 2.0 s

    def fault(sample):
        if sample in outage:
            return 'fail'
        return 'late' if late[sample] else None

    cueing.fault = fault
    scenario = scenarios.load_built_in('slalom')
    _, force, rate = scenario.resample(PERIOD, 6.0)
    weights = []
    references, parts = [], []
    for f, w in zip(force, rate):
        references.append(cueing.step(f, w))
        parts.append(cueing.washout.parts.coordinates[3:5].copy())
        weights.append(cueing.fade_weight)
    check_limits(cueing, references, np.array(parts), reference_platform)
    weights = np.array(weights)
    time = np.arange(len(weights)) * PERIOD
    assert cueing.counters['failed'] == len(outage)
    assert cueing.counters['late'] > 0
    assert weights[time < 1.0].max() == 0.0             # a single late solve does not fade
    assert weights[(time > 1.9) & (time < 2.0)].min() > 0.5
    assert weights[-1] == 0.0                           # faded back after the outage


def test_solver_failure_plays_the_shifted_plan_then_fades_to_the_washout(platform, configs):
    config, washout_config = configs
    solve = daqp_solver()
    state = {'fail_from': None, 'calls': 0}

    def failing(*qp):
        if state['fail_from'] is not None:
            raise SolverFailure('test')
        return solve(*qp)

    cueing = MpcCueing(platform, config, washout_config, PERIOD, solver=failing)
    washout = ClassicalWashout(platform, washout_config, PERIOD)
    scenario = scenarios.load_built_in('lane_change')
    _, force, rate = scenario.resample(PERIOD, 9.0)
    start = int(round(1.5 / PERIOD))            # in the lane change, a cueing instant
    assert start % cueing.substeps == 0
    references, washout_references, weights = [], [], []
    for k, (f, w) in enumerate(zip(force, rate)):
        if k == start:
            state['fail_from'] = k
            plan = cueing._plan.copy()
            expected = plan[1]
        references.append(cueing.step(f, w))
        washout_references.append(washout.step(f, w))
        weights.append(cueing.fade_weight)
        if k == start:
            np.testing.assert_allclose(references[-1].acceleration[:3], expected[:3],
                                       atol=1e-12)
    weights = np.array(weights)
    misses = config.fallback.misses_before_fade
    fade_start = start + (misses - 1) * cueing.substeps
    assert weights[fade_start - 1] == 0.0 and weights[fade_start] > 0.0
    full = fade_start + int(round(config.fallback.fade_time / PERIOD))
    assert weights[full] == 1.0
    # bumpless: the pose never jumps (consistent integration) and ends on the washout's
    positions = np.array([r.position for r in references])
    twists = np.array([r.twist for r in references])
    assert np.max(np.abs(np.diff(positions, axis=0))) <= np.max(np.abs(twists)) * PERIOD * 1.01
    final = slice(int(round(8.0 / PERIOD)), None)
    washout_positions = np.array([r.position for r in washout_references])
    assert np.max(np.abs(positions[final] - washout_positions[final])) < 1e-3
    washout_rotations = [r.rotation for r in washout_references]
    angle = max(np.linalg.norm(pin.log3(a.rotation @ b.T))
                for a, b in zip(references[final], washout_rotations[final]))
    assert angle < math.radians(0.05)


def test_bad_fields_are_named(configs):
    path = default_config_dir() / 'cueing.yaml'
    document = yaml.safe_load(path.read_text())
    document['cueing']['mpc_presets']['road_car_mpc']['tilt']['rate_limit_deg'] = 20.0
    with pytest.raises(ConfigError, match=r'cueing\.mpc_presets\.road_car_mpc\.tilt\.'
                                          r'rate_limit_deg: must be in \[0\.1, 10\.0\]'):
        mpc_config_from_dict(document, 'road_car_mpc')
    document = yaml.safe_load(path.read_text())
    document['cueing']['mpc_presets']['road_car_mpc']['fallback_preset'] = 'bus'
    with pytest.raises(ConfigError, match='fallback_preset: expected one of'):
        mpc_config_from_dict(document, 'road_car_mpc')


def test_a_box_outside_the_workspace_is_refused(platform, configs):
    config, washout_config = configs
    wide = dataclasses.replace(config, translation_box=np.array([0.15, 0.15, 0.15]),
                               rotation_box=np.radians([15.0, 15.0, 15.0]),
                               workspace=dataclasses.replace(config.workspace,
                                                             crank_angle_margin=0.3))
    with pytest.raises(ConfigError, match='crank_angle_margin_deg'):
        MpcCueing(platform, wide, washout_config, PERIOD)


def test_the_mpc_preset_is_a_cueing_preset_of_the_sources(platform):
    from parallel_platform.driving.sources import make_source, SourceSettings
    source = make_source(SourceSettings(source='scenario', scenario='brake',
                                        cueing_preset='road_car_mpc'), platform, 1.0 / PERIOD)
    assert isinstance(source.washout, MpcCueing)
    references = [source.reference(k * PERIOD) for k in range(-5, 600)]
    ok, _, values = source.status(600 * PERIOD)
    assert ok and values['cueing_preset'] == 'road_car_mpc'
    assert values['washout_steps'] == 605
    # braking: the platform pitches nose down (tilt coordination) within 1.2 s
    assert pin.rpy.matrixToRpy(references[-1].rotation)[1] > math.radians(0.5)


def test_a_replayed_stream_is_cued_by_both_and_scored(tmp_path):
    """A BeamNG capture of the slalom through the replay source: limits held, yaw better."""
    from parallel_platform.driving.pcap import write_pcap
    from platform_apps.cueing_comparison import goals, replay_rows
    from test_driving_sources import scenario_capture
    path = tmp_path / 'slalom.pcap'
    write_pcap(path, scenario_capture('slalom', 5.0), port=4444)
    rows = replay_rows(path, 'beamng', PERIOD, tail=1.0)
    washout, mpc = (row['score'] for row in rows)
    assert [row['algorithm'] for row in rows] == ['washout', 'mpc']
    # both saw the same stream, the slalom's +-5 m/s^2 of sway
    np.testing.assert_array_equal(washout['perceived_vehicle'], mpc['perceived_vehicle'])
    assert 3.0 < np.max(np.abs(washout['perceived_vehicle'][:, 1])) < 5.0
    for _, goal, value, met in goals(rows):
        if 'violation' in goal:
            assert met, (goal, value)
    # the MPC's yaw channel follows the yaw rate the washout high-passes away
    assert mpc['axes'][5]['rms_error'] < 0.5 * washout['axes'][5]['rms_error']
    assert rows[1]['counters']['failed'] == 0
