"""Fault injection on the simulated platform under the drive supervisor: the README fault table.

Run: ``.venv/bin/python bench/fault_table.py`` (about 15 s). No ROS: the
dynamic controller (``config/dynamic_control.yaml``), the controller-side
guards (``config/guards.yaml``), the :class:`~parallel_platform.drive.MotorDrive`
(``config/drive.yaml``) and the default flexible simulator run in lockstep at
the control rate, as the nodes would. Each run enables the drive at rest,
follows a 1 g heave sine (0.10 m at 1.58 Hz, with 0.05 m of surge at 0.8 Hz)
and injects one fault 0.75 s into the motion, near the top of the stroke and
still rising; then it runs until the drive is at rest with the brake on and
zero torque (or ``max_duration``).

Per control period ``k``: encoders (plus the injected fault) -> drive joint
state (velocities by backward difference, as the drive would) -> guarded
controller -> drive command -> ``drive.update`` -> brake and torques to the
simulator, which integrates one period.
"""

import argparse
from dataclasses import dataclass
import math

import numpy as np
import pinocchio as pin

from parallel_platform.control import DesiredState
from parallel_platform.control_config import build_controller, load_default_dynamic_control_config
from parallel_platform.drive import DriveState, load_default_drive_limits, MotorDrive
from parallel_platform.guards import (ForwardKinematicsHold, load_default_guard_config,
                                      WorkspaceGuard)
from parallel_platform.kinematics import KinematicsError
from parallel_platform.model import load_default_platform
from parallel_platform.simulator import load_default_simulator_config, PlatformSimulator
from parallel_platform.trajectories import sine_trajectory

#: Fault scenarios, in table order.
SCENARIOS = ('operator_disable', 'command_stream_stops', 'joint_state_stream_stops',
             'nan_command_burst', 'emergency_stop', 'inconsistent_joint_reading',
             'controller_kinematics_fails', 'reference_far_outside')
DESCRIPTIONS = {
    'operator_disable': 'operator disable mid-motion (no fault)',
    'command_stream_stops': 'torque-command stream stops',
    'joint_state_stream_stops': 'joint-state stream stops',
    'nan_command_burst': 'burst of 50 NaN torque commands',
    'emergency_stop': 'emergency stop mid-motion at 1 g',
    'inconsistent_joint_reading': 'inconsistent joint reading (crank 0 + 1 rad: FK fails)',
    'controller_kinematics_fails': "controller's FK fails (its reading only), held 5 cycles",
    'reference_far_outside': 'reference far outside the workspace (0.5 m up, 30 deg pitch), '
                             'operator disable 1 s later',
}
#: Where the far-outside reference jumps to: offset from home [m] and pitch [rad].
OUTSIDE_OFFSET = np.array([0.1, 0.0, 0.5])
OUTSIDE_PITCH = math.radians(30.0)
#: Time from the outside reference to the operator's disable [s].
OUTSIDE_HOLD = 1.0
HEAVE_AMPLITUDE = 0.10                                          # m
HEAVE_FREQUENCY = math.sqrt(9.81 / HEAVE_AMPLITUDE) / (2.0 * math.pi)  # Hz: 1 g peak
NAN_BURST_PERIODS = 50
INCONSISTENT_OFFSET = 1.0                                       # rad on crank 0
#: Periods after the last state change that must be at rest, brake on, zero torque.
REST_CHECK_PERIODS = 100
#: Shortest run after the reaction [s]: a brake stop's ring-down must be on record.
MIN_RECORD_AFTER_REACTION = 1.0
#: Ring-down allowance of a brake stop [s]: the motor shafts stop at once, but the cranks
#: swing on the transmission springs behind the held motors (the 36-100 rad/s structural
#: modes, lightly damped) until about 0.4 s after the brake.
BRAKE_RING_DOWN = 0.5


@dataclass(frozen=True)
class FaultRun:
    """What one fault-injection run measured (SI units unless the name says otherwise).

    Attributes
    ----------
    scenario : str
    fault_time : float
        Injection instant [s].
    reaction_time : float or None
        From the injection to the first drive output that is not ENABLED [s].
    watchdog_lateness : float or None
        For a stream that stops: reaction instant minus (last valid message +
        its timeout) [s].
    stop_instant : float or None
        First drive output after the injection that is not ENABLED [s].
    deceleration_phase_end : float or None
        Instant from which no crank may exceed the park speed [s]: the
        drive's own bound for a controlled stop; for a brake stop, the brake
        instant plus the transmission ring-down allowance.
    times : numpy.ndarray, shape (n,)
    crank_angles, crank_velocities, motor_velocities, torques : numpy.ndarray, shape (n, 6)
        True crank angles and rates, motor rates (encoder side) [rad, rad/s],
        drive output torques [N m], at the start of each period.
    positions : numpy.ndarray, shape (n, 3)
        True endplate origin [m].
    states : tuple of DriveState
    brakes : numpy.ndarray of bool
    final_output : parallel_platform.drive.DriveOutput
    counters : dict
        The drive's counters at the end.
    clips : int
        References the workspace guard clipped.
    """

    scenario: str
    fault_time: float
    reaction_time: object
    watchdog_lateness: object
    stop_instant: object
    deceleration_phase_end: object
    times: np.ndarray
    crank_angles: np.ndarray
    crank_velocities: np.ndarray
    motor_velocities: np.ndarray
    torques: np.ndarray
    positions: np.ndarray
    states: tuple
    brakes: np.ndarray
    final_output: object
    counters: dict
    clips: int
    home_position: np.ndarray
    park_angles: np.ndarray
    park_speed: float
    period: float

    def after(self, instant):
        """Boolean mask of the samples at or after ``instant``."""
        return self.times >= instant - 1e-12

    @property
    def max_torque_step(self):
        """Largest change of any output torque from one period to the next [N m]."""
        return float(np.max(np.abs(np.diff(self.torques, axis=0))))

    @property
    def max_crank_angle(self):
        """Largest true crank angle magnitude over the run [rad]."""
        return float(np.max(np.abs(self.crank_angles)))

    def max_speed_after(self, instant):
        """Largest true crank speed at or after ``instant`` [rad/s]."""
        mask = self.after(instant)
        return float(np.max(np.abs(self.crank_velocities[mask]))) if mask.any() else 0.0

    @property
    def slow_from(self):
        """First instant after the stop began from which no crank exceeds the park speed [s].

        The measured end of the deceleration phase (None without a stop).
        """
        if self.stop_instant is None:
            return None
        mask = self.after(self.stop_instant)
        fast = np.max(np.abs(self.crank_velocities), axis=1) > self.park_speed
        indices = np.flatnonzero(fast & mask)
        if len(indices) == 0:
            return self.stop_instant
        last = indices[-1] + 1
        return float(self.times[last]) if last < len(self.times) else math.inf

    @property
    def overshoot(self):
        """How far the endplate went on past the fault, along its velocity at the fault [m]."""
        index = int(np.searchsorted(self.times, self.fault_time - 1e-12))
        if index + 1 >= len(self.times):
            return 0.0
        velocity = (self.positions[index + 1] - self.positions[index]) / self.period
        speed = np.linalg.norm(velocity)
        if speed == 0.0:
            return 0.0
        travel = (self.positions[index:] - self.positions[index]) @ (velocity / speed)
        return float(max(0.0, np.max(travel)))

    @property
    def rest_offset(self):
        """Final endplate origin offset from home [m]."""
        return self.positions[-1] - self.home_position

    @property
    def distance_from_park(self):
        """Largest final crank offset from its park angle [rad]."""
        return float(np.max(np.abs(self.crank_angles[-1] - self.park_angles)))

    @property
    def final_speed(self):
        """Largest true crank speed over the last :data:`REST_CHECK_PERIODS` periods [rad/s]."""
        return float(np.max(np.abs(self.crank_velocities[-REST_CHECK_PERIODS:])))


def _fault_free_reference(platform, rate, duration):
    return sine_trajectory(platform.home_position, [0.05, 0.0, HEAVE_AMPLITUDE, 0.0, 0.0, 0.0],
                           [0.8, 0.0, HEAVE_FREQUENCY, 0.0, 0.0, 0.0], duration, rate)


def run_fault(scenario, platform=None, simulator_config=None, control_config=None,
              limits=None, guard_config=None, fault_time=0.75, max_duration=8.0):
    """Run one fault-injection scenario (one of :data:`SCENARIOS`).

    Parameters
    ----------
    scenario : str
    platform, simulator_config, control_config, limits, guard_config : optional
        The defaults from ``config/`` when omitted.
    fault_time : float
        Injection instant, after the enable [s].
    max_duration : float
        Bound on the simulated time after the injection [s].

    Returns
    -------
    FaultRun
    """
    if scenario not in SCENARIOS:
        raise ValueError(f'scenario must be one of {", ".join(SCENARIOS)}, got {scenario!r}')
    platform = platform or load_default_platform()
    simulator_config = simulator_config or load_default_simulator_config()
    control_config = control_config or load_default_dynamic_control_config()
    limits = limits or load_default_drive_limits(platform)
    guard_config = guard_config or load_default_guard_config()
    period = control_config.period
    substeps = int(round(period * simulator_config.rate))

    simulator = PlatformSimulator(platform, simulator_config)
    drive = MotorDrive(platform, limits, period)
    controller = build_controller(platform, control_config)
    controller.reset(simulator.encoder_angles(), platform.home_position, np.eye(3))
    workspace = WorkspaceGuard(platform, guard_config)
    hold = ForwardKinematicsHold(guard_config.forward_kinematics_hold_cycles)
    reference = _fault_free_reference(platform, control_config.rate, fault_time + 1.0)

    enable_step = int(math.ceil(limits.rearm_rest_time / period)) + 10
    fault_step = enable_step + int(round(fault_time / period))
    last_step = fault_step + int(round(max_duration / period))
    fault_instant = fault_step * period
    timeout = None
    if scenario in ('command_stream_stops', 'nan_command_burst'):
        timeout = limits.command_timeout
    elif scenario == 'joint_state_stream_stops':
        timeout = limits.joint_state_timeout

    series = {name: [] for name in ('times', 'crank_angles', 'crank_velocities',
                                    'motor_velocities', 'torques', 'positions', 'states',
                                    'brakes')}
    stop_instant = phase_end = first_clip = None
    clips = 0
    outside_disable_step = fault_step + int(round(OUTSIDE_HOLD / period))
    resting = 0
    output = None
    for step in range(last_step + 1):
        now = step * period
        faulty = step >= fault_step
        reading = simulator.encoder_angles()
        controller_reading = reading.copy()
        if scenario == 'inconsistent_joint_reading' and faulty:
            reading[0] += INCONSISTENT_OFFSET
        if scenario in ('inconsistent_joint_reading', 'controller_kinematics_fails') and faulty:
            controller_reading[0] += INCONSISTENT_OFFSET
        if not (scenario == 'joint_state_stream_stops' and faulty):
            drive.joint_state(reading, None, now)
        following = drive.state in (DriveState.DISABLED, DriveState.ENABLED)
        if following and not (scenario == 'command_stream_stops' and faulty):
            index = min(max(0, step - enable_step), len(reference) - 1)
            wanted = reference.state(index)
            if scenario == 'reference_far_outside' and faulty:
                wanted = DesiredState(platform.home_position + OUTSIDE_OFFSET,
                                      pin.rpy.rpyToMatrix(0.0, OUTSIDE_PITCH, 0.0))
            desired, clipped, _ = workspace.clip_reference(wanted)
            if clipped:
                clips += 1
                if first_clip is None:
                    first_clip = now
            try:
                decision = hold.update(True, controller.update(controller_reading,
                                                               desired).actuator_torques)
            except KinematicsError as error:
                decision = hold.update(False, error=str(error))
            if decision.request_stop:
                drive.request_stop(now, decision.reason)
            command = decision.value
            in_burst = fault_step <= step < fault_step + NAN_BURST_PERIODS
            if scenario == 'nan_command_burst' and in_burst:
                command = np.full(6, np.nan)
            if command is not None:
                drive.command(command, now)
        if step == enable_step:
            ok, message = drive.enable(now)
            if not ok:
                raise RuntimeError(f'{scenario}: the drive did not enable: {message}')
        if step == fault_step and scenario == 'emergency_stop':
            drive.emergency_stop(now, 'button pressed mid-motion')
        if step == fault_step and scenario == 'operator_disable':
            drive.disable(now, 'operator')
        if step == outside_disable_step and scenario == 'reference_far_outside':
            drive.disable(now, 'operator, after the clipped reference')
        output = drive.update(now)
        if faulty and stop_instant is None and output.state is not DriveState.ENABLED:
            stop_instant = now
            if output.brake and output.state is not DriveState.STOPPING:
                phase_end = now + BRAKE_RING_DOWN  # braked at once
        if phase_end is None and drive.deceleration_phase_end is not None:
            phase_end = drive.deceleration_phase_end
        series['times'].append(now)
        series['crank_angles'].append(simulator.crank_angles())
        series['crank_velocities'].append(simulator.crank_velocities())
        series['motor_velocities'].append(simulator.motor_velocities.copy()
                                          if simulator.compliant
                                          else simulator.crank_velocities())
        series['torques'].append(output.torques)
        series['positions'].append(simulator.endplate_pose()[0])
        series['states'].append(output.state)
        series['brakes'].append(output.brake)
        simulator.set_brake(output.brake)
        simulator.command(output.torques)
        for _ in range(substeps):
            simulator.step()
        at_rest = (output.brake and not np.any(output.torques)
                   and output.state in (DriveState.PARKED, DriveState.BRAKED,
                                        DriveState.FAULT))
        resting = resting + 1 if faulty and at_rest else 0
        if resting >= REST_CHECK_PERIODS and (
                now - stop_instant >= MIN_RECORD_AFTER_REACTION):
            break
    reaction_time = None if stop_instant is None else stop_instant - fault_instant
    if scenario == 'reference_far_outside':
        # The guard's clip is the reaction; the stop is the operator's, later.
        reaction_time = None if first_clip is None else first_clip - fault_instant
    watchdog_lateness = None
    if timeout is not None and stop_instant is not None:
        last_message = fault_instant - period
        watchdog_lateness = stop_instant - last_message - timeout
    arrays = {name: np.array(values) for name, values in series.items()
              if name not in ('states', 'brakes')}
    return FaultRun(scenario=scenario, fault_time=fault_instant, reaction_time=reaction_time,
                    watchdog_lateness=watchdog_lateness, stop_instant=stop_instant,
                    deceleration_phase_end=phase_end,
                    states=tuple(series['states']), brakes=np.array(series['brakes']),
                    final_output=output, counters=dict(drive.counters), clips=clips,
                    home_position=platform.home_position.copy(),
                    park_angles=limits.park_angles.copy(), park_speed=limits.park_speed,
                    period=period, **arrays)


def _reaction(run):
    output = run.final_output
    text = f'{output.fault or "-"}: {output.reason}'
    if run.clips:
        text = f'guard clipped {run.clips} references to the workspace edge; then {text}'
    return text


def table(runs, limits):
    """The README's fault table (Markdown) for finished runs."""
    lines = [
        '| fault | reaction (drive fault: reason) | fault to reaction [ms] | '
        'watchdog past timeout [periods] | decel. phase [ms] (bound) | overshoot [mm] | '
        'peak crank [deg] | largest torque step [N m] | came to rest |',
        '| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |']
    for run in runs:
        output = run.final_output
        offset = 1e3 * run.rest_offset
        lateness = ('' if run.watchdog_lateness is None
                    else f'{run.watchdog_lateness / run.period:.1f}')
        reaction = '' if run.reaction_time is None else f'{1e3 * run.reaction_time:.1f}'
        phase = ''
        if run.stop_instant is not None:
            phase = f'{1e3 * (run.slow_from - run.stop_instant):.0f}'
            if run.deceleration_phase_end is not None:
                phase += f' ({1e3 * (run.deceleration_phase_end - run.stop_instant):.0f})'
        rest = (f'{output.state.value}, brake {"on" if output.brake else "off"}, crank speed '
                f'{run.final_speed:.3f} rad/s, '
                f'{math.degrees(run.distance_from_park):.2f} deg from park, '
                f'offset from home [{offset[0]:.0f}, {offset[1]:.0f}, {offset[2]:.0f}] mm')
        lines.append(f'| {DESCRIPTIONS[run.scenario]} | {_reaction(run)} | {reaction} | '
                     f'{lateness} | {phase} | {1e3 * run.overshoot:.1f} | '
                     f'{math.degrees(run.max_crank_angle):.1f} | '
                     f'{run.max_torque_step:.0f} | {rest} |')
    lower, upper = limits.position_limits
    lines.append('')
    lines.append(f'Limits: hard +-{math.degrees(upper):g} deg, park speed '
                 f'{limits.park_speed:g} rad/s, torque step '
                 f'{limits.torque_rate_limit * 1e-3:g} N m per 1 ms period, command and '
                 f'joint-state timeouts {1e3 * limits.command_timeout:g} / '
                 f'{1e3 * limits.joint_state_timeout:g} ms.')
    return '\n'.join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', choices=SCENARIOS, action='append',
                        help='run only these (repeatable); all by default')
    arguments = parser.parse_args(argv)
    platform = load_default_platform()
    limits = load_default_drive_limits(platform)
    runs = [run_fault(scenario, platform, limits=limits)
            for scenario in (arguments.scenario or SCENARIOS)]
    print(table(runs, limits))


if __name__ == '__main__':
    main()
