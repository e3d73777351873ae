"""Motor drive supervisor: configuration, state machine, watchdog and limits, no simulator."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
import yaml

from parallel_platform.config import ConfigError, default_config_dir
from parallel_platform.drive import (DriveState, drive_limits_from_dict,
                                     load_default_drive_limits, load_drive_limits, MotorDrive)
from parallel_platform.kinematics import PlatformKinematics

PERIOD = 0.001


@pytest.fixture(scope='module')
def limits(platform):
    return load_default_drive_limits(platform)


@pytest.fixture(scope='module')
def home_angles(platform):
    return PlatformKinematics(platform).home_angles


def _document():
    return yaml.safe_load((default_config_dir() / 'drive.yaml').read_text())


def _ready_drive(platform, limits, home_angles, time=0.2):
    """A drive fed a static home joint state and holding commands up to ``time``, enabled."""
    drive = MotorDrive(platform, limits, PERIOD)
    holding = drive._refresh_holding(0.0, home_angles)
    for step in range(int(round(time / PERIOD)) + 1):
        now = step * PERIOD
        drive.joint_state(home_angles, np.zeros(6), now)
        drive.command(holding, now)
        drive.update(now)
    ok, message = drive.enable(now)
    assert ok, message
    return drive, holding, now


# -- configuration ---------------------------------------------------------------------------


def test_default_limits(platform, limits):
    assert limits.torque_limit == platform.actuator.torque_limit
    # 2 g needs up to 480 N m per 1 ms period; 100 N m per period bound inside the loop.
    assert limits.torque_rate_limit * PERIOD >= 480.0
    assert limits.command_timeout == pytest.approx(0.005)
    lower, upper = limits.position_limits
    assert platform.actuator.angle_limits[0] <= lower < upper <= platform.actuator.angle_limits[1]
    soft_lower, soft_upper = limits.soft_limits
    assert np.all((soft_lower < limits.park_angles) & (limits.park_angles < soft_upper))
    assert limits.rest_velocity < limits.lowering_speed < limits.park_speed
    assert limits.park_speed <= limits.velocity_limit <= platform.actuator.velocity_limit


def test_park_pose_is_the_lowered_level_platform(platform, limits):
    drive = MotorDrive(platform, limits, PERIOD)
    offset = drive.park_position - platform.home_position
    assert offset[2] == pytest.approx(-0.12, abs=1e-4)
    assert np.max(np.abs(offset[:2])) < 1e-4
    assert np.max(np.abs(drive.park_rotation - np.eye(3))) < 1e-4


@pytest.mark.parametrize('key, value, message', [
    ('torque_limit', 1500.0, r'drive\.torque_limit: must be in \(0, 1200\.0\] N m'),
    ('torque_limit', 0.0, r'drive\.torque_limit: must be in \(0, 1200\.0\]'),
    ('torque_rate_limit', -1.0, r'drive\.torque_rate_limit: must be > 0'),
    ('torque_rate_limit', '1e6', r'drive\.torque_rate_limit: expected a finite number'),
    ('position_limits_deg', [-85.0, 78.0],
     r'drive\.position_limits_deg: must be \[lower, upper\] with -80 deg <= lower < upper '
     r'<= 80 deg'),
    ('position_limits_deg', [10.0, -10.0], r'drive\.position_limits_deg: must be'),
    ('soft_zone_deg', 90.0, r'drive\.soft_zone: must be in \[0, 78\) deg'),
    ('velocity_limit', 10.0, r'drive\.velocity_limit: must be in \(0, 6\.0\] rad/s'),
    ('park_angles_deg', [80.0, 0, 0, 0, 0, 0],
     r'drive\.park_angles_deg\[0\]: must be inside the soft limits \(-74, 74\) deg'),
    ('park_angles_deg', [1.0, 2.0], r'drive\.park_angles_deg: expected a list of 6 numbers'),
    ('park_speed', 5.0, r'drive\.park_speed: must be in \(0, 3\.0\] rad/s'),
    ('lowering_speed', 0.3, r'drive\.lowering_speed: must be in \(0, 0\.25\) rad/s'),
    ('rest_velocity', 0.2, r'drive\.rest_velocity: must be in \(0, 0\.2\) rad/s'),
    ('command_timeout', 0.0, r'drive\.command_timeout: must be > 0'),
    ('brake_engage_time', -0.1, r'drive\.brake_engage_time: must be >= 0'),
    ('stop_damping_ratio', float('nan'), r'drive\.stop_damping_ratio: expected a finite'),
    ('bogus', 1.0, r'drive\.bogus: unknown key'),
])
def test_a_bad_drive_field_is_named_with_its_range(platform, key, value, message):
    document = _document()
    document['drive'][key] = value
    with pytest.raises(ConfigError, match=message):
        drive_limits_from_dict(document, platform=platform)


def test_an_angle_given_twice_or_missing_is_named(platform):
    document = _document()
    document['drive']['soft_zone'] = 0.05
    with pytest.raises(ConfigError, match=r'drive\.soft_zone: give either soft_zone'):
        drive_limits_from_dict(document, platform=platform)
    document = _document()
    del document['drive']['park_angles_deg']
    with pytest.raises(ConfigError, match=r'drive\.park_angles: missing'):
        drive_limits_from_dict(document, platform=platform)
    document = _document()
    del document['drive']['rearm']['rest_time']
    with pytest.raises(ConfigError, match=r'drive\.rearm\.rest_time: missing'):
        drive_limits_from_dict(document, platform=platform)
    with pytest.raises(ConfigError, match='top-level mapping "drive"'):
        drive_limits_from_dict({'driver': {}}, platform=platform)


def test_radian_keys_and_a_yaml_file(platform, limits, tmp_path):
    document = _document()
    node = document['drive']
    node['position_limits'] = np.deg2rad(node.pop('position_limits_deg')).tolist()
    node['park_angles'] = np.deg2rad(node.pop('park_angles_deg')).tolist()
    path = tmp_path / 'drive.yaml'
    path.write_text(yaml.safe_dump(document))
    loaded = load_drive_limits(path, platform)
    assert loaded.position_limits == pytest.approx(limits.position_limits)
    assert loaded.park_angles == pytest.approx(limits.park_angles)
    path.write_text('drive: [')
    with pytest.raises(ConfigError, match='cannot read drive file'):
        load_drive_limits(path, platform)


def test_a_park_pose_the_platform_cannot_reach_is_refused(platform, limits):
    angles = np.array([1.2, -1.2, 1.2, -1.2, -1.2, 1.2])
    unreachable = dataclasses.replace(limits, park_angles=angles)
    with pytest.raises(ConfigError, match='drive.park_angles: not a pose'):
        MotorDrive(platform, unreachable, PERIOD)


# -- state machine ---------------------------------------------------------------------------


def test_starts_disabled_braked_with_zero_torque(platform, limits):
    drive = MotorDrive(platform, limits, PERIOD)
    output = drive.update(0.0)
    assert output.state is DriveState.DISABLED and output.brake
    assert not np.any(output.torques) and output.fault is None and output.fault_time is None
    assert 'disabled' in output.reason
    assert set(drive.counters) >= {'commands_rejected', 'watchdog_trips', 'soft_limit_hits',
                                   'hard_limit_hits'}


def test_enable_needs_joint_state_commands_and_rest(platform, limits, home_angles):
    drive = MotorDrive(platform, limits, PERIOD)
    ok, message = drive.enable(0.0)
    assert not ok and 'joint state' in message
    drive.joint_state(home_angles, np.zeros(6), 0.0)
    ok, message = drive.enable(0.0)
    assert not ok and 'command' in message
    drive.command(np.zeros(6), 0.0)
    ok, message = drive.enable(0.0)
    assert not ok and 'rest' in message
    assert drive.counters['enables_refused'] == 3
    drive.joint_state(home_angles, np.zeros(6), 0.2)
    drive.command(np.zeros(6), 0.2)
    ok, message = drive.enable(np.float64(0.2))  # numpy scalars are fine
    assert ok, message
    assert drive.state is DriveState.ENABLED


def test_the_brake_is_released_only_after_the_release_time(platform, limits, home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    steps = int(round(limits.brake_release_time / PERIOD))
    brakes = []
    for step in range(1, steps + 3):
        t = now + step * PERIOD
        drive.joint_state(home_angles, np.zeros(6), t)
        drive.command(holding, t)
        output = drive.update(t)
        brakes.append(output.brake)
    assert brakes[0] and not brakes[-1]
    assert output.torques == pytest.approx(holding)


@pytest.mark.parametrize('bad', [
    [np.nan] * 6, [np.inf, 0, 0, 0, 0, 0], [0.0] * 5, [0.0] * 7, 'torque', None,
    [[0.0] * 6], [0.0, 0.0, 0.0, 0.0, 0.0, '1'],
])
def test_invalid_commands_are_rejected_and_counted(platform, limits, bad):
    drive = MotorDrive(platform, limits, PERIOD)
    assert not drive.command(bad, 0.0)
    assert not drive.command(np.zeros(6), float('nan'))
    assert drive.counters['commands_rejected'] == 2
    assert drive.command(np.zeros(6, dtype=np.float32), np.float32(0.0))


def test_invalid_joint_states_are_rejected_and_counted(platform, limits, home_angles):
    drive = MotorDrive(platform, limits, PERIOD)
    assert not drive.joint_state([np.nan] * 6, np.zeros(6), 0.0)
    assert not drive.joint_state(home_angles, [np.inf] * 6, 0.0)
    assert not drive.joint_state(home_angles[:5], np.zeros(6), 0.0)
    assert drive.joint_state(home_angles, None, 1.0)
    assert not drive.joint_state(home_angles, None, 0.5)  # older than the last one
    assert drive.counters['joint_states_rejected'] == 4


def test_watchdog_reacts_within_two_periods_past_its_timeout(platform, limits, home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    last_command = now
    for step in range(1, 50):
        t = now + step * PERIOD
        drive.joint_state(home_angles, np.zeros(6), t)
        output = drive.update(t)
        if output.state is not DriveState.ENABLED:
            break
    assert output.fault == 'command_timeout' and output.fault_time == t
    assert output.state is DriveState.STOPPING
    assert t - last_command - limits.command_timeout <= 2.0 * PERIOD + 1e-12
    assert drive.counters['watchdog_trips'] == 1
    assert 'no valid torque command' in output.reason and 'park' in output.reason


def test_a_nan_burst_is_dropped_until_the_watchdog_stops(platform, limits, home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    for step in range(1, 20):
        t = now + step * PERIOD
        drive.joint_state(home_angles, np.zeros(6), t)
        assert not drive.command(np.full(6, np.nan), t)
        output = drive.update(t)
        assert np.all(np.isfinite(output.torques))
    assert output.fault == 'command_timeout'
    assert drive.counters['commands_rejected'] == 19


def test_torque_clip_and_rate_limit(platform, limits, home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    previous = drive.update(now).torques
    step_limit = limits.torque_rate_limit * PERIOD
    command = np.array([5000.0, -5000.0, 300.0, -300.0, 0.0, 0.0])
    for step in range(1, 6):
        t = now + step * PERIOD
        drive.joint_state(home_angles, np.zeros(6), t)
        drive.command(command, t)
        output = drive.update(t)
        assert np.max(np.abs(output.torques - previous)) <= step_limit + 1e-9
        assert np.max(np.abs(output.torques)) <= limits.torque_limit
        previous = output.torques
    assert output.torques == pytest.approx(np.clip(command, -1200.0, 1200.0))
    assert drive.counters['torque_limit_clips'] > 0 and drive.counters['torque_rate_clips'] > 0


def test_stale_joint_state_brakes_holding_then_ramps_to_zero(platform, limits, home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    last_joint_state = now
    outputs = []
    for step in range(1, 60):
        t = now + step * PERIOD
        drive.command(holding, t)
        outputs.append(drive.update(t))
    tripped = next(index for index, output in enumerate(outputs)
                   if output.state is not DriveState.ENABLED)
    trip_time = now + (tripped + 1) * PERIOD
    assert trip_time - last_joint_state - limits.joint_state_timeout <= 2.0 * PERIOD + 1e-12
    braked = outputs[tripped]
    assert braked.state is DriveState.FAULT and braked.brake
    assert braked.fault == 'joint_state_stale' and 'braked' in braked.reason
    # The holding (gravity) torque of the last good state while the brake closes, then zero.
    assert braked.torques == pytest.approx(holding, abs=1e-6)
    engage_steps = int(round(limits.brake_engage_time / PERIOD))
    assert outputs[tripped + engage_steps - 1].torques == pytest.approx(holding, abs=1e-6)
    assert not np.any(outputs[-1].torques)
    step_limit = limits.torque_rate_limit * PERIOD
    torques = np.array([output.torques for output in outputs])
    assert np.max(np.abs(np.diff(torques, axis=0))) <= step_limit + 1e-9


def test_a_fault_needs_a_reset_and_the_reset_never_moves(platform, limits, home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    ok, message = drive.emergency_stop(now, 'operator button')
    assert ok and drive.fault == 'emergency_stop'
    t = now
    for step in range(1, 400):  # the static joint state is at rest: brakes in place at once
        t = now + step * PERIOD
        drive.joint_state(home_angles, np.zeros(6), t)
        drive.command(holding, t)
        output = drive.update(t)
        if output.state is DriveState.FAULT and not np.any(output.torques):
            break
    assert output.state is DriveState.FAULT and output.brake
    ok, message = drive.enable(t)
    assert not ok and 'reset first' in message
    ok, message = drive.reset(t)
    assert ok and drive.state is DriveState.BRAKED  # home is not the park pose
    output = drive.update(t + PERIOD)
    assert output.brake and not np.any(output.torques) and output.fault is None
    assert drive.state is DriveState.BRAKED
    ok, message = drive.reset(t)
    assert not ok and 'nothing to reset' in message


def test_emergency_stop_while_disabled_latches_a_fault(platform, limits):
    drive = MotorDrive(platform, limits, PERIOD)
    ok, _ = drive.emergency_stop(0.0, 'test')
    output = drive.update(0.0)
    assert ok and output.state is DriveState.FAULT and output.fault == 'emergency_stop'
    assert output.brake and not np.any(output.torques)


def test_hard_limit_brakes_at_once(platform, limits, home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    beyond = home_angles.copy()
    beyond[3] = limits.position_limits[0] - 0.01
    t = now + PERIOD
    drive.joint_state(beyond, np.zeros(6), t)
    drive.command(holding, t)
    output = drive.update(t)
    assert output.state is DriveState.FAULT and output.fault == 'hard_limit' and output.brake
    assert 'crank 3' in output.reason


def test_inconsistent_joint_reading_brakes(platform, limits, home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    inconsistent = home_angles.copy()
    inconsistent[0] += 1.0  # no pose has this crank so far from its neighbours
    t = now
    for step in range(1, 30):
        t = now + step * PERIOD
        drive.joint_state(inconsistent, np.zeros(6), t)
        drive.command(holding, t)
        output = drive.update(t)
        if output.state is not DriveState.ENABLED:
            break
    assert output.fault == 'forward_kinematics' and output.brake
    assert t - now <= limits.holding_update_period + 1e-9
    assert output.torques == pytest.approx(holding, abs=1e-6)


def test_request_stop_and_disable(platform, limits, home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    ok, message = drive.request_stop(now, 'forward kinematics lost for 5 cycles')
    assert ok and drive.state is DriveState.STOPPING and drive.fault == 'stop_requested'
    assert 'forward kinematics lost' in drive.reason
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    ok, message = drive.disable(now)
    assert ok and drive.state is DriveState.STOPPING and drive.fault is None
    assert drive.request_stop(now, 'late') == (True, 'already stopping')
    assert drive.enable(now)[0] is False


def _run_static(drive, angles, holding, start, seconds):
    """Feed a static joint state and holding commands; return the last output."""
    output = None
    for step in range(1, int(round(seconds / PERIOD)) + 1):
        t = start + step * PERIOD
        drive.joint_state(angles, np.zeros(6), t)
        drive.command(holding, t)
        output = drive.update(t)
    return output, t


def test_disable_at_the_park_pose_parks_and_enables_again(platform, limits):
    park = limits.park_angles
    drive, holding, now = _ready_drive(platform, limits, park)
    output, now = _run_static(drive, park, holding, now, 0.05)
    assert output.state is DriveState.ENABLED and not output.brake
    ok, message = drive.disable(now, 'end of ride')
    assert ok and drive.state is DriveState.STOPPING
    output, now = _run_static(drive, park, holding, now, 2.0 * limits.brake_engage_time)
    assert output.state is DriveState.PARKED and output.brake and not np.any(output.torques)
    assert output.fault is None and 'parked' in output.reason
    ok, message = drive.enable(now)
    assert ok, message
    drive.emergency_stop(now, 'test')
    output, now = _run_static(drive, park, holding, now, 2.0 * limits.brake_engage_time)
    assert output.state is DriveState.FAULT
    ok, message = drive.reset(now)
    assert ok and drive.state is DriveState.DISABLED and 'park' in message


def test_an_emergency_stop_during_a_lowering_stop_stops_in_place(platform, limits,
                                                                 home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    drive.disable(now)
    output, now = _run_static(drive, home_angles, holding, now, 0.01)
    assert output.state is DriveState.STOPPING and 'park' in output.reason
    drive.emergency_stop(now, 'test')
    output, now = _run_static(drive, home_angles, holding, now, 0.2)
    assert output.state is DriveState.FAULT and output.fault == 'emergency_stop'
    assert 'braked in place' in output.reason and not np.any(output.torques)


def test_a_frozen_encoder_during_a_stop_brakes_on_the_tracking_limit(platform, limits,
                                                                     home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    drive.disable(now)
    lowering = (limits.stop_tracking_limit / limits.lowering_speed
                + limits.lowering_speed / limits.park_acceleration)
    output, now = _run_static(drive, home_angles, holding, now, lowering + 0.1)
    assert output.state is DriveState.FAULT and output.fault == 'stop_tracking'
    assert 'from the stop reference' in output.reason
    assert drive.counters['tracking_faults'] == 1


def test_moving_outward_in_the_soft_zone_stops_inward_does_not(platform, limits):
    # The workspace corner with the largest crank angle (71.7 deg), and a soft zone
    # widened to start at 68 deg so that the corner lies inside it.
    limits = dataclasses.replace(limits, soft_zone=np.radians(10.0))
    soft_upper = limits.soft_limits[1]
    position = platform.home_position - 0.15
    rotation = pin.rpy.rpyToMatrix(*np.radians([15.0, 15.0, -15.0]))
    angles = PlatformKinematics(platform).crank_angles(position, rotation)
    assert np.max(np.abs(angles)) > soft_upper
    index = int(np.argmax(np.abs(angles)))
    outward = np.zeros(6)
    outward[index] = np.sign(angles[index]) * 0.5
    for direction, expected in ((-outward, DriveState.ENABLED), (outward, DriveState.STOPPING)):
        drive, holding, now = _ready_drive(platform, limits, angles)
        t = now + PERIOD
        drive.joint_state(angles, direction, t)
        drive.command(holding, t)
        output = drive.update(t)
        assert output.state is expected
    assert output.fault == 'soft_limit' and 'soft limit' in output.reason
    assert drive.counters['soft_limit_hits'] == 1


def test_an_overspeed_the_kinematics_explain_gets_a_controlled_stop(platform, limits,
                                                                    home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    t = now + PERIOD
    drive.joint_state(home_angles, np.full(6, 1.2 * limits.velocity_limit), t)
    drive.command(holding, t)
    output = drive.update(t)
    assert output.state is DriveState.STOPPING and output.fault == 'velocity_limit'
    assert np.max(np.abs(output.torques - holding)) <= limits.torque_rate_limit * PERIOD


def test_status_for_diagnostics(platform, limits, home_angles):
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    status = drive.status(now + 0.002)
    assert status['state'] == 'enabled' and status['fault'] is None
    assert status['command_age'] == pytest.approx(0.002)
    assert status['joint_state_age'] == pytest.approx(0.002)
    assert status['enables'] == 1 and 'watchdog_trips' in status
    assert MotorDrive(platform, limits, PERIOD).status(0.0)['command_age'] is None


def test_the_rate_limit_acts_over_the_callers_time(platform, limits, home_angles):
    limits = dataclasses.replace(limits, torque_rate_limit=1e5)  # 100 N m per period
    drive, holding, now = _ready_drive(platform, limits, home_angles)
    step_limit = limits.torque_rate_limit * PERIOD
    command = holding + 3.0 * step_limit
    drive.command(command, now)
    before = drive.update(now).torques
    again = drive.update(now).torques  # a second call at the same instant changes nothing
    assert np.array_equal(before, again)
    half = drive.update(now + 0.5 * PERIOD).torques
    assert np.max(np.abs(half - again)) == pytest.approx(0.5 * step_limit)
    late = drive.update(now + 10.0 * PERIOD).torques  # late: still one period's worth at most
    assert np.max(np.abs(late - half)) == pytest.approx(step_limit)
