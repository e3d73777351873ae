"""The drive's stop conditions fed in every state where they can arise, at both ends.

``test_drive.py`` meets most checks where they usually fire: a hard limit while following
commands, an overspeed while enabled, one end of each joint range. Here each condition is fed
while the drive is already stopping (lowering to the park pose, or an emergency stop), and
each limit at its upper and its lower end with speeds of both signs, so that a check weakened
in one state or on one side does not pass.
"""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from parallel_platform.drive import DriveState, load_default_drive_limits, MotorDrive
from parallel_platform.kinematics import PlatformKinematics

PERIOD = 0.001

# The workspace corners (+-0.15 m, +-15 deg) with the largest and the smallest crank angle.
CORNERS = {'upper': (-1.0, 1.0, -1.0, -1.0, 1.0, 1.0), 'lower': (-1.0, -1.0, -1.0, 1.0, 1.0, -1.0)}
SIDE = {'upper': 1.0, 'lower': -1.0}


@pytest.fixture(scope='module')
def limits(platform):
    return load_default_drive_limits(platform)


@pytest.fixture(scope='module')
def home_angles(platform):
    return PlatformKinematics(platform).home_angles


def _corner_angles(platform, side):
    """Crank angles at a workspace corner."""
    signs = np.array(CORNERS[side])
    position = platform.home_position + signs[:3] * platform.workspace_translation
    rotation = pin.rpy.rpyToMatrix(*(signs[3:] * platform.workspace_rotation))
    return PlatformKinematics(platform).crank_angles(position, rotation)


def _ready_drive(platform, limits, angles, time=0.2):
    """A drive fed a static joint state and its holding torque up to ``time``, enabled."""
    drive = MotorDrive(platform, limits, PERIOD)
    holding = drive._refresh_holding(0.0, angles)
    for step in range(int(round(time / PERIOD)) + 1):
        now = step * PERIOD
        drive.joint_state(angles, np.zeros(6), now)
        drive.command(holding, now)
        drive.update(now)
    ok, message = drive.enable(now)
    assert ok, message
    return drive, holding, now


def _feed(drive, angles, velocities, holding, start, seconds):
    """Feed one joint state (and the holding command) every period; return the outputs."""
    outputs = []
    for step in range(1, int(round(seconds / PERIOD)) + 1):
        t = start + step * PERIOD
        drive.joint_state(angles, velocities, t)
        drive.command(holding, t)
        outputs.append(drive.update(t))
    return outputs, t


def _stopping(platform, limits, angles, kind):
    """A drive in a stop of ``kind`` ('lowering' or 'emergency'), 10 ms into it.

    Crank 0 reads 1 rad/s when the stop begins, then the joint state stays static: the stop
    reference decelerates from that speed and moves 0.7 deg (emergency) or more, so the
    reading never arrives at it within the 0.5 deg park tolerance and the stop goes on, past
    the end of its deceleration phase (a lowering stop until the 6 deg tracking limit, 4.5 deg
    away at that instant).
    """
    drive, holding, now = _ready_drive(platform, limits, angles)
    moving = np.zeros(6)
    moving[0] = 1.0
    _, now = _feed(drive, angles, moving, holding, now, PERIOD)
    if kind == 'lowering':
        drive.disable(now, 'test')
    else:
        drive.emergency_stop(now, 'test')
    outputs, now = _feed(drive, angles, np.zeros(6), holding, now, 0.01)
    assert outputs[-1].state is DriveState.STOPPING, outputs[-1].reason
    return drive, holding, now


# -- hard limits -----------------------------------------------------------------------------


@pytest.mark.parametrize('side', ['upper', 'lower'])
def test_a_hard_limit_brakes_while_enabled_at_either_end(platform, limits, side):
    angles = _corner_angles(platform, side)
    drive, holding, now = _ready_drive(platform, limits, angles)
    index = int(np.argmax(SIDE[side] * angles))
    beyond = angles.copy()
    beyond[index] = limits.position_limits[side == 'upper'] + SIDE[side] * 0.005
    outputs, _ = _feed(drive, beyond, np.zeros(6), holding, now, PERIOD)
    assert outputs[-1].state is DriveState.FAULT and outputs[-1].fault == 'hard_limit'
    assert outputs[-1].brake and f'crank {index}' in outputs[-1].reason


@pytest.mark.parametrize('kind', ['lowering', 'emergency'])
@pytest.mark.parametrize('side', ['upper', 'lower'])
def test_a_hard_limit_brakes_during_a_stop(platform, limits, side, kind):
    """A crank crossing its hard limit while the drive stops: braked at once, as
    ``hard_limit``. The hard limits narrowed to +-72 deg, so that the workspace corner (a
    crank at 71.7 deg) is just inside; the crossing is a 0.5 deg step, well inside the 6 deg
    tracking allowance."""
    limits = dataclasses.replace(limits, position_limits=(-np.radians(72.0), np.radians(72.0)))
    start = _corner_angles(platform, side)
    index = int(np.argmax(SIDE[side] * start))
    drive, holding, now = _stopping(platform, limits, start, kind)
    beyond = start.copy()
    beyond[index] += SIDE[side] * np.radians(0.5)
    outputs, _ = _feed(drive, beyond, np.zeros(6), holding, now, PERIOD)
    braked = outputs[-1]
    assert braked.state is DriveState.FAULT and braked.brake
    assert 'hard limit' in braked.reason and f'crank {index}' in braked.reason
    assert drive.counters['hard_limit_hits'] == 1
    if kind == 'lowering':
        assert braked.fault == 'hard_limit'


@pytest.mark.parametrize('side', ['upper', 'lower'])
def test_enable_is_refused_beyond_either_hard_limit(platform, limits, side):
    angles = _corner_angles(platform, side)
    index = int(np.argmax(SIDE[side] * angles))
    angles[index] = limits.position_limits[side == 'upper'] + SIDE[side] * 0.005
    drive = MotorDrive(platform, limits, PERIOD)
    for step in range(201):
        drive.joint_state(angles, np.zeros(6), step * PERIOD)
        drive.command(np.zeros(6), step * PERIOD)
    ok, message = drive.enable(0.2)
    assert not ok and 'hard limit' in message


# -- soft zone, overspeed, rest: both ends, both signs ---------------------------------------


@pytest.mark.parametrize('side', ['upper', 'lower'])
def test_moving_outward_in_either_soft_zone_stops(platform, limits, side):
    """The soft zone widened to 10 deg (soft limits +-68 deg) so a corner crank lies in it."""
    limits = dataclasses.replace(limits, soft_zone=np.radians(10.0))
    angles = _corner_angles(platform, side)
    index = int(np.argmax(SIDE[side] * angles))
    assert SIDE[side] * angles[index] > limits.soft_limits[side == 'upper'] * SIDE[side]
    outward = np.zeros(6)
    outward[index] = SIDE[side] * 0.5
    for velocities, expected in ((-outward, DriveState.ENABLED), (outward, DriveState.STOPPING)):
        drive, holding, now = _ready_drive(platform, limits, angles)
        outputs, _ = _feed(drive, angles, velocities, holding, now, PERIOD)
        assert outputs[-1].state is expected, outputs[-1].reason
    assert outputs[-1].fault == 'soft_limit' and f'crank {index}' in outputs[-1].reason


@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_an_overspeed_of_either_sign_stops(platform, limits, home_angles, sign):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    velocities = np.zeros(6)
    velocities[4] = sign * 1.2 * limits.velocity_limit
    outputs, _ = _feed(drive, home_angles, velocities, holding, now, PERIOD)
    assert outputs[-1].state is DriveState.STOPPING and outputs[-1].fault == 'velocity_limit'


@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_enable_needs_rest_whichever_way_a_crank_moves(platform, limits, home_angles, sign):
    drive = MotorDrive(platform, limits, PERIOD)
    velocities = np.zeros(6)
    velocities[2] = sign * 2.0 * limits.rest_velocity
    for step in range(301):
        drive.joint_state(home_angles, velocities, step * PERIOD)
        drive.command(np.zeros(6), step * PERIOD)
    ok, message = drive.enable(0.3)
    assert not ok and 'at rest' in message


# -- speed checks while stopping -------------------------------------------------------------


@pytest.mark.parametrize('kind', ['lowering', 'emergency'])
@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_the_park_speed_binds_only_after_the_deceleration_phase(platform, limits, home_angles,
                                                                kind, sign):
    """1.5 x park_speed: allowed while the stop decelerates, braked once its phase is over;
    0.8 x park_speed after it: allowed."""
    velocities = np.zeros(6)
    drive, holding, now = _stopping(platform, limits, home_angles, kind)
    velocities[1] = sign * 1.5 * limits.park_speed
    outputs, now = _feed(drive, home_angles, velocities, holding, now, PERIOD)
    assert outputs[-1].state is DriveState.STOPPING, outputs[-1].reason
    # At rest again until the phase is over; then slower than park_speed: still stopping.
    while drive.deceleration_phase_end is None or now < drive.deceleration_phase_end:
        outputs, now = _feed(drive, home_angles, np.zeros(6), holding, now, PERIOD)
        assert outputs[-1].state is DriveState.STOPPING, outputs[-1].reason
        assert now < 1.0
    velocities[1] = sign * 0.8 * limits.park_speed
    outputs, now = _feed(drive, home_angles, velocities, holding, now, PERIOD)
    assert outputs[-1].state is DriveState.STOPPING, outputs[-1].reason
    velocities[1] = sign * 1.5 * limits.park_speed
    outputs, now = _feed(drive, home_angles, velocities, holding, now, PERIOD)
    braked = outputs[-1]
    assert braked.state is DriveState.FAULT and braked.brake
    assert 'park speed' in braked.reason
    if kind == 'lowering':
        assert braked.fault == 'park_speed'


@pytest.mark.parametrize('kind', ['lowering', 'emergency'])
@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_twice_the_velocity_limit_brakes_while_decelerating(platform, limits, home_angles, kind,
                                                            sign):
    velocities = np.zeros(6)
    velocities[3] = sign * 1.5 * limits.velocity_limit       # allowed: the stop slows it down
    drive, holding, now = _stopping(platform, limits, home_angles, kind)
    outputs, now = _feed(drive, home_angles, velocities, holding, now, PERIOD)
    assert outputs[-1].state is DriveState.STOPPING, outputs[-1].reason
    velocities[3] = sign * 2.1 * limits.velocity_limit
    outputs, now = _feed(drive, home_angles, velocities, holding, now, PERIOD)
    braked = outputs[-1]
    assert braked.state is DriveState.FAULT and braked.brake
    assert 'while stopping' in braked.reason
    if kind == 'lowering':
        assert braked.fault == 'velocity_limit'


# -- inputs and time while stopping ----------------------------------------------------------


@pytest.mark.parametrize('kind', ['lowering', 'emergency'])
def test_a_joint_state_stream_stopping_during_a_stop_brakes(platform, limits, home_angles,
                                                            kind):
    drive, holding, now = _stopping(platform, limits, home_angles, kind)
    last = now
    output = None
    for step in range(1, 20):
        now = last + step * PERIOD
        drive.command(holding, now)
        output = drive.update(now)
        if output.state is not DriveState.STOPPING:
            break
    assert output.state is DriveState.FAULT and output.brake
    assert 'no valid joint state' in output.reason
    assert now - last - limits.joint_state_timeout <= 2.0 * PERIOD + 1e-12
    if kind == 'lowering':
        assert output.fault == 'joint_state_stale'


def test_a_stop_that_outlasts_its_timeout_brakes(platform, limits, home_angles):
    limits = dataclasses.replace(limits, stop_timeout=0.05)
    drive, holding, now = _stopping(platform, limits, home_angles, 'lowering')
    outputs, _ = _feed(drive, home_angles, np.zeros(6), holding, now, 0.05)
    states = [output.state for output in outputs]
    assert DriveState.FAULT in states
    braked = outputs[states.index(DriveState.FAULT)]
    assert braked.fault == 'stop_timeout' and braked.brake and 'not finished' in braked.reason
    assert drive.counters['stop_timeouts'] == 1
