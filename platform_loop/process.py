"""The loop as a process of its own: built from the ROS side's settings, run, shut down.

``python -m platform_loop.process --exchange NAME --settings JSON``: attaches to the shared
segment the ROS side made, builds hardware and stages from the configuration files, sets up
real-time scheduling where the machine allows, and runs until the ROS side asks it to stop
(or dies): then it stops the platform under control before it exits. It imports no rclpy.
"""

import argparse
import dataclasses
import json
import os
from pathlib import Path
import signal
import sys
import time

import numpy as np

from hinf_accel.acceleration_loop import ANCHOR_FREQUENCY, COMPLEMENT_FREQUENCY
from hinf_accel.design_file import load_design
from parallel_platform.config import default_config_dir
from parallel_platform.control_config import load_dynamic_control_config
from parallel_platform.drive import DriveState, load_drive_limits, MotorDrive
from parallel_platform.guards import ForwardKinematicsHold, load_guard_config, WorkspaceGuard
from parallel_platform.hardware import SimulatedHardware
from parallel_platform.hardware.cia402 import build_cia402_hardware
from parallel_platform.hardware.cia402_config import load_cia402_config
from parallel_platform.leg_executors import build_dynamic_controller
from parallel_platform.measurement import ImuMeasurement
from parallel_platform.model import load_platform
from parallel_platform.reference_sampling import EXTRAPOLATION_LIMIT
from parallel_platform.simulator import load_simulator_config
from platform_loop import exchange as ex
from platform_loop.loop import ControlLoop, LoopSettings, run_lockstep, run_realtime
from platform_loop.stages import ControlStage, FeedbackStage
from platform_loop.timing import freeze_heap, setup_real_time

#: Seconds a shutdown waits for the controlled stop to end before the loop exits anyway.
SHUTDOWN_STOP_TIMEOUT = 20.0


def _path(value, default_name):
    return Path(value) if value else default_config_dir() / default_name


def build_loop(settings, exchange):
    """The `ControlLoop` of ``settings`` (the ROS side's validated parameters, a dict).

    Returns
    -------
    ControlLoop
    """
    rate = float(settings['rate_hz'])
    period = 1.0 / rate
    platform = load_platform(_path(settings.get('platform_file'), 'platform.yaml'))
    control_config = load_dynamic_control_config(
        _path(settings.get('control_file'), 'dynamic_control.yaml'))
    control_config = dataclasses.replace(control_config, rate=rate)
    position = settings.get('initial_position') or [0.0]
    position = (platform.home_position if list(position) == [0.0]
                else np.asarray(position, dtype=float))
    simulator_config = load_simulator_config(_path(settings.get('simulator_file'),
                                                   'simulator.yaml'))
    limits = load_drive_limits(_path(settings.get('drive_file'), 'drive.yaml'), platform)
    command_timeout = float(settings.get('hardware_command_timeout_s', 0.01))
    lockstep = settings.get('mode', 'realtime') == 'lockstep'
    if settings.get('hardware', 'simulated') == 'cia402':
        hardware = build_cia402_hardware(
            load_cia402_config(_path(settings.get('cia402_file'), 'cia402.yaml')), platform,
            period, simulator_config, position, command_timeout, limits.torque_limit, lockstep)
    else:
        hardware = SimulatedHardware(platform, period, simulator_config, position=position,
                                     command_timeout=command_timeout)
    controller = build_dynamic_controller(platform, control_config,
                                          settings.get('executor', 'auto'))
    guard_config = load_guard_config(_path(settings.get('guards_file'), 'guards.yaml'))
    control = ControlStage(controller, WorkspaceGuard(platform, guard_config),
                           ForwardKinematicsHold(guard_config.forward_kinematics_hold_cycles),
                           platform, position)
    drive = MotorDrive(platform, limits, period)
    drive.deferred_maintenance = True
    if hasattr(hardware, 'follow'):
        hardware.follow(drive)          # the drives' state machine follows the supervisor
    hardware.configure()
    hardware.activate()
    feedback = None
    if settings.get('feedback', True):
        design = load_design(_path(settings.get('design_file'), 'acceleration_feedback.yaml'))
        compensator = design.compensator(transition_time=settings.get('transition_time_s',
                                                                      0.05),
                                         enabled=settings.get('enabled', True))
        imu = load_simulator_config(_path(settings.get('imu_file'), 'simulator.yaml')).imu
        measurement = ImuMeasurement(imu.mounting_rotation, imu.mounting_position,
                                     platform.gravity, period,
                                     settings.get('angular_filter_frequency', 300.0))
        feedback = FeedbackStage(compensator, measurement, period,
                                 settings.get('anchor_frequency', ANCHOR_FREQUENCY),
                                 settings.get('tare_time_s', 1.0),
                                 settings.get('tare_skip_s', 0.2),
                                 settings.get('complement_frequency', COMPLEMENT_FREQUENCY))
    loop_settings = LoopSettings(
        period=period, lockstep=lockstep,
        reference_hold=settings.get('reference_hold_s', EXTRAPOLATION_LIMIT),
        bridge_timeout=settings.get('bridge_timeout_s', 0.5),
        lockstep_timeout=settings.get('lockstep_timeout_s', 20.0),
        true_state_every=int(settings.get('decimation', 10))
        * int(settings.get('true_state_decimation', 10)),
        enable_on_start=bool(settings.get('enable_on_start', False)))
    return ControlLoop(hardware, control, drive, feedback, exchange, loop_settings, position)


class Shutdown:
    """When to leave the loop: once asked (ROS side, signal, lost bridge), after the stop.

    The first call that sees the request disables the drive (the controlled stop to the
    park pose, if it was moving); the loop then runs on until the drive is at rest with
    its brakes engaged, or ``SHUTDOWN_STOP_TIMEOUT`` of wall time has passed.
    """

    def __init__(self, loop, bridge_pid):
        self.loop = loop
        self.bridge_pid = bridge_pid
        self.parent = os.getppid()
        self.signalled = False
        self.since = None

    def bridge_alive(self):
        """Whether the ROS side's process (this one's parent) still runs.

        A dead parent reparents this process (a zombie still answers ``kill(pid, 0)``).
        """
        if not self.bridge_pid:
            return True
        return os.getppid() == self.parent == self.bridge_pid

    def __call__(self):
        loop = self.loop
        header = loop.exchange.header
        if self.since is None:
            if not (self.signalled or header[ex.H_STOP]):
                return False
            self.since = time.monotonic()
            header[ex.H_LOOP_STATE] = ex.LOOP_STOPPING
            now = loop.time_s
            loop.shutting_down = True
            if loop.drive.state is DriveState.ENABLED:
                if loop.settings.lockstep:
                    # A simulation ending: stop where it is (the short stop), not a park.
                    loop.drive.emergency_stop(now, 'shutdown')
                else:
                    loop.drive.disable(now, 'shutdown')
        state = loop.output.state
        resting = state not in (DriveState.ENABLED, DriveState.STOPPING)
        return resting or time.monotonic() - self.since > SHUTDOWN_STOP_TIMEOUT


def run_in_thread(settings, exchange, stop_event):
    """The loop in a thread of the ROS side's process (the ``thread`` arrangement)."""
    header = exchange.header
    try:
        loop = build_loop(settings, exchange)
    except Exception as error:
        header[ex.H_LOOP_STATE] = ex.LOOP_FAILED
        print(f'loop: {type(error).__name__}: {str(error).splitlines()[0]}', file=sys.stderr)
        return
    shutdown = Shutdown(loop, 0)
    # Option (a) of the GIL question: the executor's thread must give the GIL back quickly.
    sys.setswitchinterval(0.0002)
    runner = run_lockstep if loop.settings.lockstep else run_realtime
    original = shutdown.__call__

    def stop():
        shutdown.signalled = shutdown.signalled or stop_event.is_set()
        return original()
    try:
        runner(loop, stop)
    finally:
        header[ex.H_LOOP_STATE] = ex.LOOP_EXITED
        loop.control.controller.inverse_dynamics.close()
        loop.hardware.deactivate()
        loop.hardware.close()


def main(argv=None):
    """Entry point of the loop process (started by ``platform_nodes.loop_host``)."""
    parser = argparse.ArgumentParser(prog='platform_loop.process')
    parser.add_argument('--exchange', required=True, help='shared-memory segment name')
    parser.add_argument('--settings', required=True, help='the loop settings, JSON')
    arguments = parser.parse_args(argv)
    settings = json.loads(arguments.settings)
    exchange = ex.Exchange(arguments.exchange)
    header = exchange.header
    header[ex.H_LOOP_PID] = os.getpid()
    bridge_pid = int(header[ex.H_BRIDGE_PID])
    early = []
    signal.signal(signal.SIGINT, lambda *_: early.append(True))
    signal.signal(signal.SIGTERM, lambda *_: early.append(True))
    try:
        loop = build_loop(settings, exchange)
    except Exception as error:      # every configuration error ends here, in one line
        header[ex.H_LOOP_STATE] = ex.LOOP_FAILED
        _say(f'loop: {type(error).__name__}: {str(error).splitlines()[0]}')
        exchange.close(unlink=False)
        return 2
    shutdown = Shutdown(loop, bridge_pid)
    shutdown.signalled = bool(early)

    def on_signal(number, frame):
        shutdown.signalled = True
        if not shutdown.bridge_alive():
            loop.lose_bridge(loop.time_s, 'ROS side process died')
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    lines = setup_real_time(int(settings.get('rt_priority', 0)), tuple(settings.get('cpus', ())),
                            bool(settings.get('lock_memory', False)))
    loop.setup = '; '.join(lines)
    _say(f'loop: real-time set-up: {loop.setup or "default scheduling"}')
    load = getattr(loop.hardware, 'bus_load', None)
    if load is not None:
        _say(f'loop: CiA 402 bus load {100 * load.load:.0f} % ({load.bits_per_cycle} bits '
             f'per SYNC at worst, {1e3 * load.cycle_time:.2f} ms of each period)')
    freeze_heap()
    runner = run_lockstep if loop.settings.lockstep else run_realtime
    try:
        periods = runner(loop, shutdown)
    finally:
        header[ex.H_LOOP_STATE] = ex.LOOP_EXITED
        loop.control.controller.inverse_dynamics.close()
        loop.hardware.deactivate()
        loop.hardware.close()
        orphaned = not shutdown.bridge_alive()
        exchange.close(unlink=orphaned)
    counts = loop.counts
    _say(f'loop: exited after {periods} periods ({counts["skipped_periods"]} skipped, '
         f'{counts["deadline_misses"]} late, {counts["slips"]} slips), drive '
         f'{loop.output.state.value}: '
         f'{loop.output.reason}' + (f' ({loop.stop_reason})' if loop.stop_reason else ''))
    return 0


def _say(line):
    """One line on stderr, which may be gone with the ROS side (then nothing is said)."""
    try:
        print(line, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


if __name__ == '__main__':
    raise SystemExit(main())
