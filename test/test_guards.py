"""Controller-side guards: configuration, stamps, hygiene, workspace, singularity, FK hold."""

import dataclasses
import itertools

import numpy as np
import pinocchio as pin
import pytest
import yaml

from parallel_platform.config import ConfigError, default_config_dir
from parallel_platform.control import DesiredState
from parallel_platform.guards import (check_joint_names, check_vector, ForwardKinematicsHold,
                                      guard_config_from_dict, is_from_future, is_stale,
                                      load_default_guard_config, load_guard_config,
                                      WorkspaceGuard)

NAMES = tuple(f'actuator_{index}' for index in range(6))


@pytest.fixture(scope='module')
def config():
    return load_default_guard_config()


@pytest.fixture(scope='module')
def guard(platform, config):
    return WorkspaceGuard(platform, config)


def _document():
    return yaml.safe_load((default_config_dir() / 'guards.yaml').read_text())


# -- configuration ---------------------------------------------------------------------------


def test_default_guard_config(config):
    assert config.joint_names == NAMES
    assert config.max_condition_number >= 9.0  # the workspace's worst is 9.0
    assert config.forward_kinematics_hold_cycles >= 1
    assert config.joint_state_max_age == pytest.approx(0.005)


@pytest.mark.parametrize('path, value, message', [
    (('max_condition_number',), 0.5, r'guards\.max_condition_number: must be >= 1\.0'),
    (('forward_kinematics_hold_cycles',), -1,
     r'guards\.forward_kinematics_hold_cycles: must be >= 0'),
    (('forward_kinematics_hold_cycles',), 1.5,
     r'guards\.forward_kinematics_hold_cycles: expected an integer'),
    (('workspace', 'joint_limit_margin_deg'), 50.0,
     r'guards\.workspace\.joint_limit_margin_deg: must be <= 45\.0'),
    (('workspace', 'clip_tolerance'), 0.0, r'guards\.workspace\.clip_tolerance: must be > 0'),
    (('stamps', 'future_tolerance'), -0.1, r'guards\.stamps\.future_tolerance: must be >= 0'),
    (('stamps', 'imu_max_age'), 'soon', r'guards\.stamps\.imu_max_age: expected a finite'),
    (('joint_names',), ['a', 'b'], r'guards\.joint_names: expected a list of 6'),
    (('joint_names',), ['a'] * 6, r'guards\.joint_names: names must be distinct'),
    (('stamps', 'bogus'), 1.0, r'guards\.stamps\.bogus: unknown key'),
])
def test_a_bad_guard_field_is_named_with_its_range(path, value, message):
    document = _document()
    node = document['guards']
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(ConfigError, match=message):
        guard_config_from_dict(document)


def test_a_guard_file_that_cannot_be_read_is_named(tmp_path):
    path = tmp_path / 'guards.yaml'
    path.write_text('guards: {')
    with pytest.raises(ConfigError, match='cannot read guards file'):
        load_guard_config(path)
    with pytest.raises(ConfigError, match='top-level mapping "guards"'):
        guard_config_from_dict({'guard': {}})


# -- stamps and hygiene ----------------------------------------------------------------------


def test_stamp_checks():
    assert not is_stale(0.996, 1.0, 0.005)
    assert is_stale(0.994, 1.0, 0.005)
    assert not is_stale(np.float64(1.002), np.float32(1.0), 0.005)  # future is not stale
    assert is_stale(float('nan'), 1.0, 1.0) and is_stale(0.0, float('inf'), 1.0)
    assert is_stale(None, 1.0, 1.0) and is_stale(True, 1.0, 1.0)
    assert not is_from_future(1.0005, 1.0, 0.001)
    assert is_from_future(1.002, 1.0, 0.001)
    assert not is_from_future(0.0, 1.0, 0.001)
    assert is_from_future(float('nan'), 1.0, 0.001)


@pytest.mark.parametrize('values, fragment', [
    ([0.0, 1.0, float('nan')], 'torque[2] is not finite'),
    ([0.0, float('-inf'), 1.0], 'torque[1] is not finite'),
    ([0.0, 1.0], 'has 2 values, expected 3'),
    ([[0.0, 1.0, 2.0]], 'flat array'),
    (['a', 'b', 'c'], 'expected real numbers'),
    ([True, False, True], 'expected real numbers'),
    (5.0, 'flat array'),
])
def test_check_vector_rejects(values, fragment):
    ok, reason = check_vector(values, 3, 'torque')
    assert not ok and fragment in reason


def test_check_vector_accepts_numpy_and_integers():
    assert check_vector(np.arange(3, dtype=np.float32), 3, 'x') == (True, '')
    assert check_vector([1, 2, 3], 3, 'x') == (True, '')


@pytest.mark.parametrize('names, fragment', [
    (list(NAMES[:5]) + ['wheel'], "unknown joint name 'wheel'"),
    (list(NAMES[:5]), "joint name 'actuator_5' missing"),
    (list(NAMES[:5]) + ['actuator_0'], "joint name 'actuator_0' repeated"),
    (list(NAMES[1::-1]) + list(NAMES[2:]), 'wrong order'),
    (list(NAMES[:5]) + [3], 'is not a string'),
    (None, 'not a list'),
])
def test_check_joint_names_rejects(names, fragment):
    ok, reason = check_joint_names(names, NAMES)
    assert not ok and fragment in reason


def test_check_joint_names_accepts_the_joint_order():
    assert check_joint_names(list(NAMES), NAMES) == (True, '')


# -- workspace and singularity ---------------------------------------------------------------


def test_the_design_workspace_box_is_accepted(platform, guard):
    span = (-1.0, 1.0)
    for signs in itertools.islice(itertools.product(span, repeat=6), 0, 64, 3):
        signs = np.array(signs)
        position = platform.home_position + 0.999 * signs[:3] * platform.workspace_translation
        rotation = pin.rpy.rpyToMatrix(*(0.999 * signs[3:] * platform.workspace_rotation))
        ok, reason = guard.check(position, rotation)
        assert ok, reason
        result = guard.clip(position, rotation)
        assert not result.clipped and result.fraction == 1.0
        assert np.array_equal(result.position, position)


def test_a_pose_outside_moves_along_the_line_to_home(platform, guard, config):
    home = platform.home_position
    offset = np.array([0.30, 0.06, 0.0])
    result = guard.clip(home + offset, np.eye(3))
    assert result.clipped and 'surge' not in result.reason and 'outside' in result.reason
    # Surge 0.30 m against a 0.15 m box: half-way, to the bisection's tolerance.
    assert result.fraction == pytest.approx(0.5, abs=config.clip_tolerance)
    assert result.fraction <= 0.5
    moved = result.position - home
    assert np.linalg.norm(np.cross(moved, offset)) < 1e-12  # on the line to home
    assert guard.check(result.position, result.rotation)[0]


def test_an_orientation_outside_is_clipped_too(platform, guard):
    rotation = pin.rpy.rpyToMatrix(0.0, np.radians(40.0), 0.0)
    result = guard.clip(platform.home_position, rotation)
    assert result.clipped and 'roll/pitch/yaw' in result.reason
    pitch = pin.rpy.matrixToRpy(result.rotation)[1]
    assert np.radians(14.0) < pitch <= platform.workspace_rotation


def test_joint_limit_margin_clips_inside_the_box(platform, config):
    strict = WorkspaceGuard(platform, dataclasses.replace(config,
                                                          joint_limit_margin=np.radians(30.0)))
    # The workspace corner with the largest crank angle (71.7 deg, beyond 80 - 30 deg).
    position = platform.home_position + np.array([-0.15, -0.15, -0.15])
    rotation = pin.rpy.rpyToMatrix(*np.radians([15.0, 15.0, -15.0]))
    ok, reason = strict.check(position, rotation)
    assert not ok and 'crank angles' in reason
    result = strict.clip(position, rotation)
    assert result.clipped and 0.0 < result.fraction < 1.0
    assert strict.check(result.position, result.rotation)[0]


def test_non_poses_are_refused(platform, guard):
    for position, rotation in (([np.nan, 0.0, 0.8], np.eye(3)),
                               (platform.home_position, 2.0 * np.eye(3)),
                               (platform.home_position, np.diag([1.0, 1.0, -1.0])),
                               (platform.home_position[:2], np.eye(3))):
        result = guard.clip(position, rotation)
        assert result.position is None and result.clipped and result.reason.startswith('refused')


def test_clip_reference_holds_the_clipped_pose(platform, guard):
    inside = DesiredState(platform.home_position.copy(), np.eye(3), np.ones(6), np.ones(6))
    reference, clipped, reason = guard.clip_reference(inside)
    assert reference is inside and not clipped and reason == ''
    outside = DesiredState(platform.home_position + [0.0, 0.0, 0.5], np.eye(3), np.ones(6),
                           np.ones(6))
    reference, clipped, reason = guard.clip_reference(outside)
    assert clipped and guard.check(reference.position, reference.rotation)[0]
    assert not np.any(reference.twist) and not np.any(reference.acceleration)
    bad = DesiredState(platform.home_position.copy(), np.eye(3), np.full(6, np.nan), np.ones(6))
    reference, clipped, reason = guard.clip_reference(bad)
    assert reference is None and clipped and 'twist' in reason


def test_singularity_refusal(platform, config, guard):
    home = platform.home_position
    ok, condition, reason = guard.check_singularity(home, np.eye(3))
    assert ok and condition == pytest.approx(4.1, abs=0.1) and reason == ''
    strict = WorkspaceGuard(platform, dataclasses.replace(config, max_condition_number=3.0))
    ok, condition, reason = strict.check_singularity(home, np.eye(3))
    assert not ok and 'cond(S) 4.1 above 3' in reason
    assert not strict.check(home, np.eye(3))[0]
    ok, condition, reason = guard.check_singularity(home, np.eye(3), np.zeros((6, 6)))
    assert not ok


# -- forward kinematics hold -----------------------------------------------------------------


def test_forward_kinematics_hold_then_stop():
    hold = ForwardKinematicsHold(3)
    first = hold.update(False, error='diverged')
    assert first.request_stop and first.value is None  # nothing good to hold yet
    assert hold.update(True, 'good').value == 'good'
    decisions = [hold.update(False, error='diverged') for _ in range(5)]
    assert [decision.holding for decision in decisions] == [True] * 5
    assert [decision.request_stop for decision in decisions] == [False] * 3 + [True] * 2
    assert all(decision.value == 'good' for decision in decisions)
    assert 'diverged' in decisions[-1].reason
    recovered = hold.update(True, 'better')
    assert recovered.failures == 0 and not recovered.holding and recovered.value == 'better'
    assert hold.total_failures == 6
    with pytest.raises(ValueError):
        ForwardKinematicsHold(-1)
    immediate = ForwardKinematicsHold(0)
    immediate.update(True, 1)
    assert immediate.update(False).request_stop
