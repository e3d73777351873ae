"""Fused and shared-memory pool leg executors give the per-leg serial path's torques."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pinocchio as pin
import pytest

from parallel_platform.control import DesiredState, ResolvedAccelerationController
from parallel_platform.control_config import build_controller, load_default_dynamic_control_config
from parallel_platform.dynamics import SerialLegExecutor, VirtualCutInverseDynamics
from parallel_platform.kinematics import KinematicsError
from parallel_platform.leg_executors import (build_dynamic_controller, FusedLegExecutor,
                                             LEG_EXECUTORS, make_leg_executor,
                                             SharedMemoryPoolLegExecutor)
from parallel_platform.simulator import PlatformSimulator
from parallel_platform.trajectories import sine_trajectory

RELATIVE = 1e-10
WAIT = 30.0  # bound on every wait for a process [s]; never reached when all is well


@pytest.fixture(scope='module')
def serial(platform):
    return VirtualCutInverseDynamics(platform)


@pytest.fixture(scope='module')
def pool(platform):
    executor = SharedMemoryPoolLegExecutor(platform, workers=1)
    yield executor
    executor.close()


def random_state(platform, rng):
    """A pose inside the workspace box, a brisk twist and a large acceleration."""
    position = platform.home_position + rng.uniform(-1.0, 1.0, 3) * platform.workspace_translation
    rotation = pin.exp3(rng.uniform(-1.0, 1.0, 3) * platform.workspace_rotation)
    twist = np.concatenate([rng.normal(0.0, 0.5, 3), rng.normal(0.0, 1.0, 3)])
    acceleration = np.concatenate([rng.normal(0.0, 10.0, 3), rng.normal(0.0, 20.0, 3)])
    return position, rotation, twist, acceleration


def relative_difference(actual, expected):
    return np.max(np.abs(actual - expected)) / np.max(np.abs(expected))


def assert_same_result(result, expected):
    """Torques to RELATIVE; S, theta_ddot_1 and every leg's G_i, tau_i, joint motion close."""
    assert relative_difference(result.actuator_torques, expected.actuator_torques) < RELATIVE
    np.testing.assert_allclose(result.actuator_jacobian, expected.actuator_jacobian,
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(result.actuator_accelerations, expected.actuator_accelerations,
                               rtol=1e-9, atol=1e-9)
    assert len(result.legs) == len(expected.legs)
    for leg, reference in zip(result.legs, expected.legs):
        configuration = leg.configuration.copy()
        if np.dot(configuration[3:], reference.configuration[3:]) < 0.0:
            configuration[3:] *= -1.0  # the same spherical rotation
        np.testing.assert_allclose(configuration, reference.configuration, atol=1e-12)
        for name in ('inverse_jacobian', 'joint_torques', 'joint_velocities',
                     'joint_accelerations'):
            np.testing.assert_allclose(getattr(leg, name), getattr(reference, name),
                                       rtol=1e-9, atol=1e-9, err_msg=name)


def process_exists(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def process_state(pid):
    """The state letter of /proc/PID/stat ('R', 'S', 'T' for stopped, ...)."""
    with open(f'/proc/{pid}/stat') as stream:
        return stream.read().rsplit(')', 1)[1].split()[0]


def wait_until(condition, timeout=WAIT):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(1e-3)
    return True


def test_executor_names(platform):
    assert set(LEG_EXECUTORS) >= {'serial', 'fused', 'pool', 'auto'}
    assert isinstance(make_leg_executor('serial', platform), SerialLegExecutor)
    assert isinstance(make_leg_executor('fused', platform), FusedLegExecutor)
    with pytest.raises(ValueError, match='executor must be one of'):
        make_leg_executor('threads', platform)


def test_fused_and_pool_match_serial_at_random_states(platform, serial, pool):
    rng = np.random.default_rng(20261215)
    fused = VirtualCutInverseDynamics(platform, FusedLegExecutor(platform))
    pooled = VirtualCutInverseDynamics(platform, pool)
    for _ in range(200):
        state = random_state(platform, rng)
        expected = serial.actuator_torques(*state)
        assert_same_result(fused.actuator_torques(*state), expected)
        assert_same_result(pooled.actuator_torques(*state), expected)
    assert pool.status()['cycles'] >= 200


def test_pool_with_two_workers_matches_serial(platform, serial):
    rng = np.random.default_rng(5)
    executor = SharedMemoryPoolLegExecutor(platform, workers=2, steal_unstarted=False,
                                           join_timeout=WAIT)
    try:
        pooled = VirtualCutInverseDynamics(platform, executor)
        for _ in range(20):
            state = random_state(platform, rng)
            assert_same_result(pooled.actuator_torques(*state), serial.actuator_torques(*state))
        status = executor.status()
        # The parent waited for every worker: each cycle came from them.
        assert status['worker_cycles'] == 2 * 20 and status['fallbacks'] == 0
    finally:
        executor.close()


def test_an_unreachable_pose_raises_as_on_the_serial_path(platform, serial, pool):
    position = platform.home_position + np.array([0.0, 0.0, 2.0])
    state = (position, np.eye(3), np.zeros(6), np.zeros(6))
    with pytest.raises(KinematicsError):
        serial.actuator_torques(*state)
    for executor in (FusedLegExecutor(platform), pool):
        with pytest.raises(KinematicsError):
            VirtualCutInverseDynamics(platform, executor).actuator_torques(*state)
    # The pool is still usable afterwards.
    rng = np.random.default_rng(3)
    state = random_state(platform, rng)
    assert_same_result(VirtualCutInverseDynamics(platform, pool).actuator_torques(*state),
                       serial.actuator_torques(*state))


def test_closed_loop_of_3000_cycles_every_executor_gives_the_serial_torques(platform, pool):
    """The serial controller drives the simulated platform; the others shadow it."""
    config = load_default_dynamic_control_config()
    reference = sine_trajectory(platform.home_position,
                                [0.06, 0.05, 0.08, 0.08, 0.07, 0.1],
                                [0.7, 0.9, 1.1, 0.6, 0.8, 0.5], 3.0, config.rate)
    simulator = PlatformSimulator(platform, position=reference.position[0],
                                  rotation=reference.rotation[0])
    substeps = int(round(simulator.config.rate * config.period))

    def controller(executor):
        return ResolvedAccelerationController(
            platform, config.gains, config.period,
            inverse_dynamics=VirtualCutInverseDynamics(platform, executor),
            evaluate_dynamics_at=config.evaluate_dynamics_at,
            velocity_cutoff_frequency=config.velocity_cutoff_frequency)

    driver = controller(None)
    shadows = {'fused': controller(FusedLegExecutor(platform)), 'pool': controller(pool)}
    angles = simulator.encoder_angles()
    for each in (driver, *shadows.values()):
        each.reset(angles, reference.position[0], reference.rotation[0])
    worst = dict.fromkeys(shadows, 0.0)
    assert len(reference) >= 3000
    for index in range(3000):
        angles = simulator.encoder_angles()
        desired = reference.state(index)
        output = driver.update(angles, desired)
        for name, shadow in shadows.items():
            shadowed = shadow.update(angles, desired)
            worst[name] = max(worst[name], relative_difference(
                shadowed.unsaturated_torques, output.unsaturated_torques))
            assert relative_difference(shadowed.position, output.position) < RELATIVE
            np.testing.assert_allclose(shadowed.twist, output.twist, rtol=1e-8, atol=1e-10)
        simulator.command(output.actuator_torques)
        for _ in range(substeps):
            simulator.step()
    assert max(worst.values()) < RELATIVE, worst


def test_killed_worker_falls_back_then_restarts(platform, serial):
    executor = SharedMemoryPoolLegExecutor(platform, workers=1, steal_unstarted=False,
                                           join_timeout=WAIT)
    segments = [worker.memory.name for worker in executor.workers]
    try:
        pooled = VirtualCutInverseDynamics(platform, executor)
        rng = np.random.default_rng(99)
        first_pid = executor.workers[0].process.pid
        for cycle in range(40):
            if cycle == 10:
                os.kill(first_pid, signal.SIGKILL)
                assert wait_until(lambda: not executor.workers[0].alive())
            state = random_state(platform, rng)
            assert_same_result(pooled.actuator_torques(*state), serial.actuator_torques(*state))
            if cycle == 10:
                status = executor.status()
                # Detected in that very cycle, computed by the parent, worker restarted.
                assert status['fallbacks_dead'] == 1 and status['restarts'] == 1
                assert status['last_fallback']['reason'] == 'dead'
        assert wait_until(lambda: executor.workers[0].ready)
        served = executor.status()['worker_cycles']
        for _ in range(10):
            state = random_state(platform, rng)
            assert_same_result(pooled.actuator_torques(*state), serial.actuator_torques(*state))
        status = executor.status()
        assert status['worker_cycles'] == served + 10  # the restarted worker serves again
        assert status['workers'][0]['pid'] != first_pid
        assert wait_until(lambda: not process_exists(first_pid))
        pids = [worker.process.pid for worker in executor.workers]
    finally:
        executor.close()
    assert wait_until(lambda: not any(process_exists(pid) for pid in pids))
    assert not any(os.path.exists('/dev/shm/' + name) for name in segments)


def test_start_and_stop_leave_no_process_or_shared_memory(platform):
    executor = SharedMemoryPoolLegExecutor(platform, workers=2)
    pids = [worker.process.pid for worker in executor.workers]
    segments = [worker.memory.name for worker in executor.workers]
    assert all(process_exists(pid) for pid in pids)
    assert all(os.path.exists('/dev/shm/' + name) for name in segments)
    executor.close()
    executor.close()  # idempotent
    assert wait_until(lambda: not any(process_exists(pid) for pid in pids))
    assert not any(os.path.exists('/dev/shm/' + name) for name in segments)


def test_dispatch_round_trip_is_answered(pool):
    elapsed = [pool.dispatch_round_trip() for _ in range(50)]
    assert all(0.0 < value < WAIT for value in elapsed)


def test_auto_picks_one_by_a_timed_trial_and_closes_the_rest(platform, serial):
    executor = make_leg_executor('auto', platform, workers=1)
    try:
        selection = executor.selection
        assert selection['chosen'] == executor.name
        assert set(selection['trial_median_us']) == {'serial', 'fused', 'pool'}
        assert all(value > 0.0 for value in selection['trial_median_us'].values())
        rng = np.random.default_rng(8)
        state = random_state(platform, rng)
        assert_same_result(VirtualCutInverseDynamics(platform, executor).actuator_torques(
            *state), serial.actuator_torques(*state))
    finally:
        executor.close()


CHILD = '''
import time
from parallel_platform.leg_executors import SharedMemoryPoolLegExecutor
from parallel_platform.model import load_default_platform
if __name__ == '__main__':
    pool = SharedMemoryPoolLegExecutor(load_default_platform(), workers=1)
    print(pool.workers[0].process.pid, pool.workers[0].memory.name, flush=True)
    time.sleep(600)
'''


def test_workers_and_shared_memory_go_when_the_parent_is_killed(tmp_path):
    """A node that crashes (SIGKILL, no clean-up code runs) leaves nothing behind."""
    script = tmp_path / 'child.py'
    script.write_text(CHILD)
    repository = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    environment = dict(os.environ, PYTHONPATH=os.pathsep.join(
        filter(None, [repository, os.environ.get('PYTHONPATH')])))
    child = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                             env=environment)
    try:
        line = child.stdout.readline().split()
        assert len(line) == 2, 'the child did not start its pool'
        worker_pid, segment = int(line[0]), line[1]
        assert process_exists(worker_pid) and os.path.exists('/dev/shm/' + segment)
        child.kill()
        child.wait(WAIT)
        # The worker sees end of file on its wake pipe; the resource tracker unlinks.
        assert wait_until(lambda: not process_exists(worker_pid))
        assert wait_until(lambda: not os.path.exists('/dev/shm/' + segment))
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(WAIT)


def test_build_dynamic_controller_is_build_controller_on_another_executor(platform):
    config = load_default_dynamic_control_config()
    reference_controller = build_controller(platform, config)
    controller = build_dynamic_controller(platform, config, executor='fused')
    try:
        assert controller.inverse_dynamics.executor.name == 'fused'
        assert controller.period == reference_controller.period
        assert controller.evaluate_dynamics_at == reference_controller.evaluate_dynamics_at
        rng = np.random.default_rng(17)
        position, rotation, _, _ = random_state(platform, rng)
        angles = controller.kinematics.crank_angles(position, rotation)
        for each in (controller, reference_controller):
            each.reset(angles, position, rotation)
        desired = DesiredState(position + 0.01, rotation)
        expected = reference_controller.update(angles, desired)
        actual = controller.update(angles, desired)
        assert relative_difference(actual.actuator_torques, expected.actuator_torques) < RELATIVE
    finally:
        controller.inverse_dynamics.close()


def test_a_worker_that_never_gets_to_run_is_benched(platform, serial):
    """A stopped worker (as on a machine too loaded to schedule it) stops being offered work."""
    executor = SharedMemoryPoolLegExecutor(platform, workers=1, bench_window=10,
                                           bench_cycles=5)
    pid = executor.workers[0].process.pid
    try:
        pooled = VirtualCutInverseDynamics(platform, executor)
        rng = np.random.default_rng(41)
        os.kill(pid, signal.SIGSTOP)
        assert wait_until(lambda: process_state(pid) == 'T')
        for cycle in range(12):
            state = random_state(platform, rng)
            assert_same_result(pooled.actuator_torques(*state), serial.actuator_torques(*state))
        status = executor.status()
        assert status['fallbacks_not_started'] == 10 and status['benchings'] == 1
        assert status['benched'] == 2 and status['workers'][0]['benched']
        for cycle in range(4):  # benched for five cycles, then offered work again
            state = random_state(platform, rng)
            assert_same_result(pooled.actuator_torques(*state), serial.actuator_torques(*state))
        status = executor.status()
        assert status['benched'] == 5 and status['fallbacks_not_started'] == 11
    finally:
        os.kill(pid, signal.SIGCONT)
        executor.close()
