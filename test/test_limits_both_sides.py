"""Limits from both sides: each bound is met from above and from below, on every axis it has.

A limit checked on one side only lets a one-sided implementation through (``min`` where
``clip`` was meant, a bound compared without ``abs``, the margin taken off one end). Here the
washout's tilt rate and tilt angle, the guard's crank margin and workspace box, the
simulator's torque limit and the configuration readers' ranges are each driven past both
ends.
"""

import dataclasses
import itertools
import math

import numpy as np
import pinocchio as pin
import pytest

from parallel_platform.config import ConfigError, FieldReader
from parallel_platform.driving.cueing import ClassicalWashout
from parallel_platform.driving.cueing_config import load_cueing_config
from parallel_platform.guards import load_default_guard_config, WorkspaceGuard
from parallel_platform.simulator import load_default_simulator_config, PlatformSimulator

PERIOD = 0.001
REST = np.array([0.0, 0.0, 9.81])


# -- the washout's tilt coordination ---------------------------------------------------------


@pytest.fixture(scope='module')
def road_car(platform):
    return ClassicalWashout(platform, load_cueing_config(preset='road_car'), PERIOD)


# (specific-force axis, sign, twist index of the tilt it causes, sign of that tilt):
# braking (-x) tilts nose down (+pitch), accelerating (+x) nose up; a left turn (+y) rolls
# the right side down (+roll), so that gravity presses the driver to the right as the turn
# does, and a right turn the other way.
TILTS = [(0, -1.0, 4, 1.0), (0, 1.0, 4, -1.0), (1, 1.0, 3, 1.0), (1, -1.0, 3, -1.0)]


@pytest.mark.parametrize('axis, sign, index, tilt_sign', TILTS)
def test_tilt_rate_and_angle_stay_within_their_limits_both_ways(road_car, axis, sign, index,
                                                                tilt_sign):
    """A sustained 1 g, then released: the tilt ramps out and back, both rate signs bind."""
    tilt = road_car.config.tilt
    count, held = int(8.0 / PERIOD), int(4.0 / PERIOD)
    force = np.tile(REST, (count, 1))
    force[:held, axis] += sign * 9.81
    road_car.reset()
    references = [road_car.step(f, np.zeros(3)) for f in force]
    rate = np.array([reference.twist[index] for reference in references])
    angle = np.array([pin.rpy.matrixToRpy(reference.rotation)[index - 3]
                      for reference in references])
    assert np.max(np.abs(rate)) <= tilt.rate_limit + 1e-9
    assert np.max(np.abs(angle)) <= tilt.max_tilt + 1e-9
    # Both limits bind: towards the tilt, and back to level after the release.
    assert np.max(tilt_sign * rate) > 0.999 * tilt.rate_limit
    assert np.min(tilt_sign * rate) < -0.999 * tilt.rate_limit
    # Held long enough to settle on max_tilt (the low-pass at 4 rad/s, critically damped).
    assert tilt_sign * angle[held - 1] == pytest.approx(tilt.max_tilt, abs=1e-4)
    assert abs(angle[-1]) < math.radians(0.05)
    # Nothing but the tilt moves the other tilt axis.
    assert np.max(np.abs([reference.twist[7 - index] for reference in references])) < 1e-12


# -- the guard: crank margin and workspace box -----------------------------------------------


# The workspace corners (+-0.15 m, +-15 deg) with the largest and the smallest crank angle.
UPPER_CORNER = (-1.0, 1.0, -1.0, -1.0, 1.0, 1.0)     # a crank at +71.7 deg
LOWER_CORNER = (-1.0, -1.0, -1.0, 1.0, 1.0, -1.0)    # a crank at -71.7 deg


def _corner(platform, signs):
    signs = np.array(signs)
    return (platform.home_position + signs[:3] * platform.workspace_translation,
            pin.rpy.rpyToMatrix(*(signs[3:] * platform.workspace_rotation)))


@pytest.mark.parametrize('signs, side', [(UPPER_CORNER, 1.0), (LOWER_CORNER, -1.0)])
def test_the_crank_margin_clips_at_each_limit_to_the_margin(platform, signs, side):
    """With a 30 deg margin the +-80 deg limits become +-50 deg, at either end: the clip stops
    where the crank nearest that end reaches it (to the bisection's resolution)."""
    config = dataclasses.replace(load_default_guard_config(), joint_limit_margin=math.radians(30))
    strict = WorkspaceGuard(platform, config)
    lower, upper = platform.actuator.angle_limits
    bound = (upper if side > 0 else -lower) - config.joint_limit_margin
    position, rotation = _corner(platform, signs)
    angles = strict.kinematics.crank_angles(position, rotation)
    assert np.max(side * angles) == pytest.approx(math.radians(71.7), abs=math.radians(0.1))
    ok, reason = strict.check(position, rotation)
    assert not ok and 'crank angles' in reason
    result = strict.clip(position, rotation)
    assert result.clipped and 0.0 < result.fraction < 1.0
    clipped = strict.kinematics.crank_angles(result.position, result.rotation)
    extreme = np.max(side * clipped)
    assert bound - math.radians(0.2) <= extreme <= bound
    assert np.max(-side * clipped) < bound           # the other end is not what binds
    # The default 6 deg margin (limits +-74 deg) accepts the corner at either end.
    assert WorkspaceGuard(platform, load_default_guard_config()).check(position, rotation)[0]


@pytest.mark.parametrize('axis, sign', list(itertools.product(range(6), (1.0, -1.0))))
def test_the_workspace_box_clips_each_axis_at_each_face(platform, axis, sign):
    """20 % beyond a face of the box on one axis: refused, clipped back to that face."""
    guard = WorkspaceGuard(platform, load_default_guard_config())
    edge = platform.workspace_translation if axis < 3 else platform.workspace_rotation
    offset = np.zeros(6)
    offset[axis] = 1.2 * sign * edge
    position, rotation = platform.home_position + offset[:3], pin.rpy.rpyToMatrix(*offset[3:])
    ok, reason = guard.check(position, rotation)
    assert not ok and 'outside' in reason
    result = guard.clip(position, rotation)
    assert result.fraction == pytest.approx(1.0 / 1.2, abs=guard.config.clip_tolerance)
    assert result.fraction <= 1.0 / 1.2
    reached = np.concatenate([result.position - platform.home_position,
                              pin.rpy.matrixToRpy(result.rotation)])
    assert sign * reached[axis] == pytest.approx(edge, rel=2.0 * guard.config.clip_tolerance)
    inside = offset / 1.2 * 0.999
    assert guard.check(platform.home_position + inside[:3], pin.rpy.rpyToMatrix(*inside[3:]))[0]


# -- the simulator's torque limit ------------------------------------------------------------


def test_the_simulated_motors_saturate_at_both_signs(platform):
    config = dataclasses.replace(load_default_simulator_config(), delay_enabled=False)
    simulator = PlatformSimulator(platform, config)
    limit = simulator.torque_limit
    simulator.step(np.array([5000.0, -5000.0, 0.5 * limit, -0.5 * limit, -5000.0, 5000.0]))
    np.testing.assert_array_equal(simulator.applied_torques,
                                  [limit, -limit, 0.5 * limit, -0.5 * limit, -limit, limit])


# -- configuration ranges --------------------------------------------------------------------


def test_a_numeric_field_is_refused_beyond_either_end_and_accepted_at_both():
    def number(value):
        return FieldReader({'x': value}, 'section').number('x', minimum=-2.0, maximum=3.0)
    assert number(-2.0) == -2.0 and number(3.0) == 3.0
    with pytest.raises(ConfigError, match=r'section\.x: must be >= -2\.0'):
        number(-2.001)
    with pytest.raises(ConfigError, match=r'section\.x: must be <= 3\.0'):
        number(3.001)
    reader = FieldReader({'n': 0, 'v': [1.0, -0.5]}, 'section')
    assert reader.integer('n', minimum=0) == 0
    with pytest.raises(ConfigError, match=r'section\.n: must be >= 1'):
        reader.integer('n', minimum=1)
    with pytest.raises(ConfigError, match=r'section\.v\[1\]: must be >= 0'):
        reader.vector('v', 2, minimum=0.0)


def test_a_node_parameter_is_refused_beyond_either_end_of_its_range():
    from platform_nodes.runtime import ParameterError, ParameterSpec
    spec = ParameterSpec('rate_hz', 1000.0, 'control rate', bounds=(50.0, 2000.0))
    spec.check(50.0)
    spec.check(2000.0)
    for value in (49.99, 2000.01):
        with pytest.raises(ParameterError, match=r"'rate_hz'.*out of range"):
            spec.check(value)
    vector = ParameterSpec('amplitude', [0.0] * 6, 'per axis', bounds=(-1.0, 1.0), length=6)
    for bad in ([0.0] * 5 + [-1.5], [1.5] + [0.0] * 5):
        with pytest.raises(ParameterError, match='out of range'):
            vector.check(bad)


# -- the controller's reference check --------------------------------------------------------


@pytest.mark.parametrize('axis, sign', list(itertools.product(range(3), (1.0, -1.0))))
def test_the_controller_refuses_a_reference_beyond_each_face(platform, axis, sign):
    from parallel_platform.control import check_reference, DesiredState, ReferenceRejected
    offset = np.zeros(3)
    offset[axis] = sign * 0.98 * platform.workspace_translation
    check_reference(platform, DesiredState(platform.home_position + offset, np.eye(3)))
    offset[axis] = sign * 1.02 * platform.workspace_translation
    with pytest.raises(ReferenceRejected, match='outside the workspace'):
        check_reference(platform, DesiredState(platform.home_position + offset, np.eye(3)))


# -- the guard's fast box --------------------------------------------------------------------


@pytest.mark.parametrize('axis, sign', list(itertools.product(range(6), (1.0, -1.0))))
def test_the_fast_box_ends_at_each_face(platform, axis, sign):
    """The shortcut past the full check holds within 80 % of the box, on every axis and side."""
    from parallel_platform.control import DesiredState
    guard = WorkspaceGuard(platform, load_default_guard_config())
    edge = platform.workspace_translation if axis < 3 else platform.workspace_rotation
    for fraction, inside in ((0.79, True), (0.81, False)):
        offset = np.zeros(6)
        offset[axis] = fraction * sign * edge
        reference = DesiredState(platform.home_position + offset[:3],
                                 pin.rpy.rpyToMatrix(*offset[3:]))
        assert guard.well_inside(reference) is inside


def test_a_stricter_guard_is_honoured_inside_the_fast_box(platform):
    """A 30 deg crank margin (limits +-50 deg) refuses poses the default fast box would pass:
    a crank reaches 54 deg at 79 % of the upper corner. The loop's control stage (and the
    controller node, through the same guard) must clip it, not wave it through."""
    from parallel_platform.control import DesiredState
    from parallel_platform.guards import ForwardKinematicsHold
    from platform_loop.stages import ControlStage
    signs = 0.79 * np.array(UPPER_CORNER)
    position, rotation = _corner(platform, signs)
    reference = DesiredState(position, rotation)
    assert WorkspaceGuard(platform, load_default_guard_config()).well_inside(reference)
    config = dataclasses.replace(load_default_guard_config(), joint_limit_margin=math.radians(30))
    strict = WorkspaceGuard(platform, config)
    assert not strict.check(position, rotation)[0]
    assert not strict.well_inside(reference)
    stage = ControlStage(None, strict, ForwardKinematicsHold(5), platform,
                         platform.home_position)
    guarded, clipped, reason = stage.guarded(reference)
    assert clipped and 'crank angles' in reason
    assert strict.check(guarded.position, guarded.rotation)[0]
    # A condition bound stricter than the box meets turns the shortcut off too.
    tight = WorkspaceGuard(platform, dataclasses.replace(load_default_guard_config(),
                                                         max_condition_number=5.0))
    assert not tight.well_inside(DesiredState(platform.home_position, np.eye(3)))
