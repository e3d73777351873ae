"""Fault injection on the lockstep simulator under the drive supervisor (no ROS).

Each run (``bench/fault_table.py``) follows a 1 g heave sine under the
guarded dynamic controller and injects one fault mid-motion. Every run must
keep the cranks inside their hard limits, every output torque step inside
the torque-rate limit, no crank faster than the park speed once the
deceleration phase is over, and end at rest with the brake on and no torque.

The deceleration phase: for a controlled stop, the drive's own
``deceleration_phase_end`` (its reference down to the lowering speed, plus
the servo's settling, at most ``MotorDrive.deceleration_bound``); for a stop
that brakes at once, :data:`fault_table.BRAKE_RING_DOWN` after the brake,
while the cranks ring down on the transmission springs behind the held
motor shafts (which stop at once).
"""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from parallel_platform.drive import DriveState, load_default_drive_limits, MotorDrive

_SPEC = importlib.util.spec_from_file_location(
    'fault_table', Path(__file__).resolve().parents[1] / 'bench' / 'fault_table.py')
fault_table = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(fault_table)

CONTROLLED_STOPS = ('operator_disable', 'command_stream_stops', 'nan_command_burst',
                    'controller_kinematics_fails')
WITHOUT_FAULT = ('operator_disable', 'reference_far_outside')
BRAKE_STOPS = ('joint_state_stream_stops', 'inconsistent_joint_reading')


@pytest.fixture(scope='module')
def limits(platform):
    return load_default_drive_limits(platform)


@pytest.fixture(scope='module')
def drive(platform, limits):
    return MotorDrive(platform, limits, 0.001)


@pytest.fixture(scope='module')
def runs(platform, limits):
    """Each scenario run once, on first use (about 3 s of simulation each)."""
    cache = {}

    def run(scenario):
        if scenario not in cache:
            cache[scenario] = fault_table.run_fault(scenario, platform, limits=limits)
        return cache[scenario]
    return run


@pytest.mark.parametrize('scenario', fault_table.SCENARIOS)
def test_limits_hold_and_the_platform_ends_at_rest(runs, limits, drive, scenario):
    run = runs(scenario)
    assert run.reaction_time is not None, 'the drive never reacted'
    # Joint limits and torque limits, over the whole run.
    assert run.max_crank_angle < limits.position_limits[1]
    assert np.max(np.abs(run.torques)) <= limits.torque_limit
    assert run.max_torque_step <= limits.torque_rate_limit * run.period + 1e-9
    # No crank faster than the park speed once the deceleration phase is over.
    assert run.deceleration_phase_end is not None
    assert run.max_speed_after(run.deceleration_phase_end) <= limits.park_speed
    assert run.slow_from <= run.deceleration_phase_end
    # At rest: brake on, no torque, a state only an operator leaves.
    final = run.final_output
    assert final.brake and not np.any(final.torques)
    assert final.state in (DriveState.PARKED, DriveState.BRAKED, DriveState.FAULT)
    assert (final.fault is None) == (scenario in WITHOUT_FAULT)
    assert run.final_speed < 0.1
    assert final.reason


@pytest.mark.parametrize('scenario', CONTROLLED_STOPS)
def test_a_controlled_stop_lowers_to_the_park_pose(runs, limits, drive, scenario):
    run = runs(scenario)
    phase = run.deceleration_phase_end - run.stop_instant
    assert 0.0 < phase <= drive.deceleration_bound(lower=True)
    assert run.distance_from_park <= limits.park_tolerance
    assert run.rest_offset[2] == pytest.approx(-0.12, abs=0.005)
    # The brake closed with the motors below rest_velocity; the cranks behind the springs
    # still ring down a little (measured 0.027 rad/s at most over the last 0.1 s).
    assert run.final_speed <= 2.5 * limits.rest_velocity
    assert not np.any(run.motor_velocities[-fault_table.REST_CHECK_PERIODS:])
    expected = DriveState.PARKED if scenario in WITHOUT_FAULT else DriveState.FAULT
    assert run.final_output.state is expected
    assert 'park' in run.final_output.reason
    # The stop never drives the platform on into the workspace edge.
    assert run.overshoot < 0.02


@pytest.mark.parametrize('scenario', ('command_stream_stops', 'nan_command_burst'))
def test_the_watchdog_reacts_within_two_periods_past_its_timeout(runs, scenario):
    run = runs(scenario)
    assert run.final_output.fault == 'command_timeout'
    assert 0.0 <= run.watchdog_lateness <= 2.0 * run.period + 1e-9
    if scenario == 'nan_command_burst':
        assert run.counters['commands_rejected'] >= 1
        assert run.counters['watchdog_trips'] == 1


@pytest.mark.parametrize('scenario', BRAKE_STOPS)
def test_where_lowering_is_impossible_the_drive_brakes(runs, limits, scenario):
    run = runs(scenario)
    expected = {'joint_state_stream_stops': 'joint_state_stale',
                'inconsistent_joint_reading': 'forward_kinematics'}[scenario]
    assert run.final_output.fault == expected
    assert run.final_output.state is DriveState.FAULT
    assert 'braked where it is' in run.final_output.reason
    braked = run.after(run.stop_instant + run.period)
    assert run.brakes[braked].all()
    assert not np.any(run.motor_velocities[braked])  # the held motor shafts stop at once
    if scenario == 'joint_state_stream_stops':
        assert 0.0 <= run.watchdog_lateness <= 2.0 * run.period + 1e-9
    else:
        assert run.reaction_time <= run.period  # the first inconsistent reading
    # Braked in place: not lowered.
    assert run.distance_from_park > math.radians(10.0)


def test_emergency_stop_mid_motion_stops_in_place(runs, limits, drive):
    run = runs('emergency_stop')
    assert run.reaction_time == 0.0
    assert run.final_output.fault == 'emergency_stop'
    assert run.final_output.state is DriveState.FAULT
    assert 'braked in place' in run.final_output.reason
    phase = run.deceleration_phase_end - run.stop_instant
    assert 0.0 < phase <= drive.deceleration_bound(lower=False)
    assert run.overshoot < 0.02  # stops within 2 cm of where the button was pressed
    assert run.distance_from_park > math.radians(10.0)


def test_the_fault_table_names_every_run(runs, limits):
    text = fault_table.table([runs(scenario) for scenario in fault_table.SCENARIOS], limits)
    assert text.count('\n| ') == len(fault_table.SCENARIOS) + 1
    for scenario in fault_table.SCENARIOS:
        assert fault_table.DESCRIPTIONS[scenario] in text


def test_a_controller_losing_forward_kinematics_holds_then_asks_for_a_stop(runs):
    run = runs('controller_kinematics_fails')
    hold_cycles = fault_table.load_default_guard_config().forward_kinematics_hold_cycles
    # The last good command is held for hold_cycles periods; the next failure asks.
    assert run.reaction_time == pytest.approx(hold_cycles * run.period)
    assert run.final_output.fault == 'stop_requested'
    assert 'forward kinematics failed' in run.final_output.reason
    assert run.counters['stop_requests'] == 1


def test_a_reference_far_outside_is_clipped_never_followed(runs, platform):
    run = runs('reference_far_outside')
    assert run.clips > 0 and run.reaction_time == 0.0
    # Held at the workspace edge until the operator's disable, never beyond it.
    offsets = run.positions - platform.home_position
    assert np.max(np.abs(offsets)) <= platform.workspace_translation + 0.01
    assert run.final_output.state is DriveState.PARKED and run.final_output.fault is None
