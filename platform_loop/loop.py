"""One period of the loop (read -> feedback -> control -> drive -> write) and its two runners.

`ControlLoop.run_period` is the whole period with every hand-off in memory; `run_realtime`
calls it on absolute deadlines of the steady clock (an overrun skips whole periods, which are
counted), `run_lockstep` one period after another on the hardware's own time, waiting for
the reference when the ROS side feeds it sample by sample.
"""

from dataclasses import dataclass
import time

import numpy as np
import pinocchio as pin

from parallel_platform.control import DesiredState
from parallel_platform.drive.state import COUNTER_NAMES, DriveState
from parallel_platform.reference_sampling import at_rest, EXTRAPOLATION_LIMIT, reference_at
from platform_loop import exchange as ex
from platform_loop.timing import collect_young, now_ns, sleep_until

_DRIVE_CODES = {state: float(index) for index, state in
                enumerate(DriveState(name) for name in ex.DRIVE_STATES)}
#: Status block layout: loop figures, then the drive's counters, then the stages'.
STATUS_LOOP = ('periods', 'skipped_periods', 'deadline_misses', 'slips', 'bridge_lost',
               'reference_samples', 'reference_stale', 'tared', 'feedback_enabled',
               'feedback_blend', 'kinematics_failures', 'rejected_references',
               'clipped_references', 'late_references', 'hardware_fault', 'drive_state',
               'accelerometer_offset_x', 'accelerometer_offset_y', 'accelerometer_offset_z')
STATUS_NAMES = STATUS_LOOP + COUNTER_NAMES


@dataclass(frozen=True)
class LoopSettings:
    """Settings of :class:`ControlLoop` (validated by the ROS side's parameters).

    Attributes
    ----------
    period : float
        Control period [s].
    lockstep : bool
        Lockstep (tests): periods back to back on the hardware's time; else the wall clock.
    reference_hold : float
        How long the newest reference sample is carried on
        (`parallel_platform.reference_sampling.reference_at`) before the pose it reached
        is held at rest [s].
    bridge_timeout : float
        Real time: a ROS side silent this long is lost: controlled stop [s].
    lockstep_timeout : float
        Lockstep: wall time to wait for a period's reference sample before running on
        with the newest (counted as a late reference) [s]; long, so that a loaded machine
        never makes a run differ (a publisher that has stopped costs it once).
    lockstep_start_timeout : float
        Lockstep: wall time to wait for the first reference sample [s].
    enable_on_start : bool
        Enable the drive at the first valid command (lockstep tests).
    status_every : int
        Periods between rewrites of the status block.
    true_state_every : int
        Periods between readings of the hardware's true state (simulation only).
    max_catch_up : int
        Real time: an overrun of up to this many periods is caught up (the periods are
        skipped, the hardware's time runs on); a longer one re-bases the schedule instead
        (a slip, counted), so that a simulated hardware never races the wall clock.
    """

    period: float
    lockstep: bool = False
    reference_hold: float = EXTRAPOLATION_LIMIT
    bridge_timeout: float = 0.5
    lockstep_timeout: float = 20.0
    lockstep_start_timeout: float = 120.0
    enable_on_start: bool = False
    status_every: int = 20
    true_state_every: int = 10
    max_catch_up: int = 50


class ControlLoop:
    """The stages of one period, the hardware, and the exchange with the ROS side.

    Parameters
    ----------
    hardware : parallel_platform.hardware.HardwareInterface
    control : platform_loop.stages.ControlStage
    drive : parallel_platform.drive.MotorDrive
        With ``deferred_maintenance`` set: its holding-torque refresh runs after the write.
    feedback : platform_loop.stages.FeedbackStage or None
        None: the controller follows the reference directly.
    exchange : platform_loop.exchange.Exchange
    settings : LoopSettings
    initial_position : numpy.ndarray, shape (3,)
        The pose held until the first reference sample [m].
    """

    def __init__(self, hardware, control, drive, feedback, exchange, settings,
                 initial_position):
        self.hardware, self.control, self.drive = hardware, control, drive
        self.feedback, self.exchange, self.settings = feedback, exchange, settings
        self.period = settings.period
        self.period_ns = int(round(settings.period * 1e9))
        self.initial = DesiredState(np.asarray(initial_position, dtype=float), np.eye(3))
        self.rotation = np.eye(3)
        self.position = self.initial.position.copy()
        self.record = np.zeros(ex.RECORD_WIDTH)
        self.slices = ex.RECORD_SLICES
        self.request_seen = 0
        self.enable_pending = settings.enable_on_start
        self.hardware_fault_seen = ''
        self.bridge_lost = False
        self.counts = {'periods': 0, 'skipped_periods': 0, 'deadline_misses': 0,
                       'late_references': 0, 'slips': 0}
        self.reference_stale = False
        self.output = drive.update(0.0)
        self.stop_reason = ''
        self.setup = ''
        self.shutting_down = False
        self.now_ns = now_ns            # the steady clock; a test may give a virtual one
        self.time_s = 0.0               # the hardware time of the last period [s]
        self.reference_stamp = 0

    # -- inputs from the ROS side ------------------------------------------------------------

    def reference(self, time_s):
        """The user reference at ``time_s``: the newest sample at or before it, extrapolated."""
        origin = int(self.exchange.header[ex.H_ORIGIN_NS])
        now_ns = origin + int(round(time_s * 1e9))
        count, stamp_ns, values = self.exchange.read_reference(now_ns)
        self.reference_stamp = stamp_ns
        if count == 0:
            return self.initial, np.nan
        age = (now_ns - stamp_ns) * 1e-9       # exact in nanoseconds: 0 at a sample's stamp
        sample = DesiredState(values[0:3], pin.Quaternion(
            values[6], values[3], values[4], values[5]).toRotationMatrix(), values[7:13],
            values[13:19])
        if age < 0.0:
            return at_rest(sample), age     # before the first sample: its pose, at rest
        return reference_at(sample, age, self.settings.reference_hold), age

    def serve_requests(self, time_s):
        """Apply a service request posted since the last period, and acknowledge it."""
        pending = self.exchange.pending_request(self.request_seen)
        if pending is None:
            return
        sequence, kind = pending
        self.request_seen = sequence
        drive = self.drive
        if kind == ex.REQUEST_ENABLE:
            if self.hardware_fault_seen and drive.state is DriveState.FAULT:
                ok, message = False, 'enable refused: hardware fault latched (reset first)'
            else:
                ok, message = drive.enable(time_s)
        elif kind == ex.REQUEST_DISABLE:
            ok, message = drive.disable(time_s, 'operator disable')
        elif kind == ex.REQUEST_EMERGENCY_STOP:
            ok, message = drive.emergency_stop(time_s)
        elif kind == ex.REQUEST_RESET:
            ok, message = drive.reset(time_s)
            if ok:
                self.hardware.reset_fault()
                self.hardware_fault_seen = ''
        elif kind in (ex.REQUEST_FEEDBACK_ON, ex.REQUEST_FEEDBACK_OFF):
            if self.feedback is None:
                ok, message = False, 'no acceleration feedback in this loop'
            elif kind == ex.REQUEST_FEEDBACK_ON:
                self.feedback.enable()
                ok, message = True, 'compensator enabled'
            else:
                self.feedback.disable()
                ok, message = True, 'compensator disabled'
        else:
            ok, message = False, f'unknown request {kind}'
        self.exchange.acknowledge(sequence, ok, message)

    def skip(self, first, count):
        """Periods ``first`` .. ``first + count - 1`` were skipped (an overrun).

        The hardware's time runs on through them; so do the discrete-time parts that
        must see every period: the compensator and its integrated command step through
        each with the reference of its instant and no new measurement, and the
        controller's velocity estimate spans them at its next step.
        """
        if self.feedback is not None:
            for index in range(first, first + count):
                user, _ = self.reference(index * self.period)
                self.feedback.step(user, False)
        self.control.periods_since_last += count

    def check_bridge(self, time_s):
        """Real time: the ROS side's heartbeat; a silent one ends in the controlled stop."""
        beat = int(self.exchange.header[ex.H_HEARTBEAT_NS])
        if self.bridge_lost or beat == 0:
            return
        silent = time.monotonic_ns() - beat
        if silent > self.settings.bridge_timeout * 1e9:
            self.lose_bridge(time_s, f'ROS side silent for {silent * 1e-9:.2f} s')

    def lose_bridge(self, time_s, why):
        """The ROS side is gone: stop the platform under control (lower it to the park pose)."""
        if not self.bridge_lost:
            self.bridge_lost = True
            self.stop_reason = why
            self.drive.request_stop(time_s, why)

    # -- the period --------------------------------------------------------------------------

    def run_period(self, index, due_ns=None):
        """Run period ``index`` (its instant ``index * period`` on the hardware's time).

        Returns
        -------
        numpy.ndarray
            The period's record (a view rewritten by the next period).
        """
        time_s = self.time_s = index * self.period
        drive, control, feedback = self.drive, self.control, self.feedback
        record, s = self.record, self.slices
        reading = self.hardware.read(time_s)
        resets = drive.counters['resets']
        self.serve_requests(time_s)
        # A reading taken before this period's reset does not latch its fault again.
        if (reading.fault and reading.fault != self.hardware_fault_seen
                and drive.counters['resets'] == resets):
            self.hardware_fault_seen = reading.fault
            drive.hardware_fault(time_s, reading.fault, f'{reading.fault} reported by the '
                                 'hardware (its own watchdog braked)')
        fresh = reading.imu is not None
        user, age = self.reference(time_s)
        if feedback is not None:
            if fresh:
                record[s['measured']] = feedback.observe(reading.imu, self.rotation,
                                                         self.position)
            command, desired = feedback.step(user, fresh)
            record[s['feedback_reference']] = user.acceleration
        else:
            command, desired = user.acceleration, user
            record[s['feedback_reference']] = user.acceleration
        output, stop_reason = control.step(reading.angles, desired)
        if stop_reason:
            drive.request_stop(time_s, stop_reason)
        drive.joint_state(reading.angles, reading.velocities, time_s)
        if output is not None:
            drive.command(output.actuator_torques, time_s)
            if self.enable_pending:
                ok, _ = drive.enable(time_s)
                self.enable_pending = not ok
        result = self.output = drive.update(time_s)
        self.hardware.write(result.torques, result.brake, time_s)
        written = self.now_ns()
        drive.maintain(time_s)
        record[s['period']] = index
        record[s['angles']] = reading.angles
        record[s['velocities']] = reading.velocities
        record[s['imu_fresh']] = fresh
        if fresh:
            record[s['imu_force']] = reading.imu.specific_force
            record[s['imu_rate']] = reading.imu.angular_velocity
            record[s['imu_time']] = reading.imu.time
        record[s['accel_command']] = command
        record[s['motor_torques']] = result.torques
        record[s['brake']] = result.brake
        record[s['drive_state']] = _DRIVE_CODES[result.state]
        record[s['reference_age']] = age
        record[s['reference_stamp']] = self.reference_stamp % (1 << 52)  # exact in a float
        record[s['hardware_fault']] = bool(reading.fault)
        if output is not None:
            self.rotation = output.rotation
            self.position = output.position
            record[s['torque_command']] = output.actuator_torques
            record[s['fk_position']] = output.position
            record[s['fk_rotation']] = output.rotation.ravel()
            record[s['fk_twist']] = output.twist
        true_state = getattr(self.hardware, 'true_state', None)
        record[s['true_valid']] = 0.0
        if true_state is not None and index % self.settings.true_state_every == 0:
            position, rotation, twist = true_state()
            record[s['true_valid']] = 1.0
            record[s['true_position']] = position
            record[s['true_rotation']] = rotation.ravel()
            record[s['true_twist']] = twist
        record[s['latency']] = (written - due_ns) * 1e-9 if due_ns is not None else 0.0
        self.counts['periods'] += 1
        return record

    def write_status(self):
        """Rewrite the status block of the exchange (counters, stage states, texts)."""
        drive, control, feedback = self.drive, self.control, self.feedback
        tared = enabled = blend = 0.0
        offset = np.zeros(3)
        if feedback is not None:
            on, level = feedback.status()
            tared, enabled, blend = float(feedback.tared), float(on), level
            offset = feedback.measurement.offset
        count = int(self.exchange.header[ex.H_REFERENCE_COUNT])
        counts = self.counts
        values = [counts['periods'], counts['skipped_periods'], counts['deadline_misses'],
                  counts['slips'], float(self.bridge_lost), count, float(self.reference_stale),
                  tared, enabled, blend, control.counters['kinematics_failures'],
                  control.counters['rejected_references'],
                  control.counters['clipped_references'], counts['late_references'],
                  float(bool(self.hardware_fault_seen)),
                  _DRIVE_CODES[self.output.state], *offset]
        values += [drive.counters[name] for name in COUNTER_NAMES]
        output = self.output
        self.exchange.write_status(values, [output.reason, output.fault or '',
                                            control.last_error, self.stop_reason, self.setup])


def _announce(loop, origin_ns):
    """Publish the time line (``origin_ns`` is the ROS stamp of period 0) and the status,
    then report the loop running."""
    header = loop.exchange.header
    header[ex.H_ORIGIN_NS] = origin_ns
    header[ex.H_PERIOD_NS] = loop.period_ns
    loop.write_status()
    header[ex.H_LOOP_STATE] = ex.LOOP_RUNNING


def run_realtime(loop, stop, clock=now_ns, sleep=sleep_until):
    """Run ``loop`` on absolute deadlines of the steady clock until ``stop()`` is true.

    An overrun skips whole periods (counted as missed); a period whose write lands after
    the next period's deadline is a deadline miss. The young generation of the garbage
    collector is collected after the write, in the period's slack. ``clock`` and
    ``sleep`` (the steady clock [ns] and an absolute sleep) may be a test's virtual ones.
    """
    now_ns, sleep_until = clock, sleep
    loop.now_ns = clock
    exchange = loop.exchange
    header = exchange.header
    period_ns = loop.period_ns
    _announce(loop, time.time_ns())
    origin = now_ns()
    status_every = loop.settings.status_every
    counts = loop.counts
    record_slices = ex.RECORD_SLICES
    index = 0
    while not stop():
        due = origin + index * period_ns
        sleep_until(due)
        wake = now_ns()
        late = wake - due
        if late >= period_ns:
            skip = int(late // period_ns)
            counts['skipped_periods'] += skip
            if skip > loop.settings.max_catch_up:
                counts['slips'] += 1
                origin += skip * period_ns
                # The stamps stay on the wall clock: period k is due at origin + k T.
                header[ex.H_ORIGIN_NS] += skip * period_ns
            else:
                loop.skip(index, skip)
                index += skip
            due = origin + index * period_ns
            late = wake - due
        loop.check_bridge(index * loop.period)
        stall = int(header[ex.H_INJECT_STALL_US])
        if stall:
            # Fault injection (tests): the thread stalls once, as a page fault or a
            # higher-priority task would stall it.
            header[ex.H_INJECT_STALL_US] = 0
            sleep_until(now_ns() + stall * 1000)
        record = loop.run_period(index, due)
        finished = now_ns()
        record[record_slices['wake_late']] = late * 1e-9
        record[record_slices['execution']] = (finished - wake) * 1e-9
        record[record_slices['skipped']] = counts['skipped_periods']
        if finished > due + period_ns:
            counts['deadline_misses'] += 1
        exchange.append_record(record)
        if index % status_every == 0:
            loop.write_status()
        if now_ns() < due + period_ns // 2:
            collect_young()
        index += 1
    loop.write_status()
    return index


def run_lockstep(loop, stop):
    """Run ``loop`` period after period on the hardware's own time until ``stop()`` is true.

    Before period ``k`` the loop publishes its time (the ROS side turns it into
    ``/clock``) and waits until the reference slot holds a sample stamped at ``t_k`` or
    later (the ROS side's publisher answers each clock tick), at most
    ``lockstep_timeout`` of wall time, after which it runs on with the newest sample
    until a new one arrives (counted). A run is then deterministic for a publisher that
    stamps its samples on the clock.
    """
    exchange = loop.exchange
    header = exchange.header
    period_ns = loop.period_ns
    _announce(loop, 0)
    settings = loop.settings
    status_every = settings.status_every
    record_slices = ex.RECORD_SLICES
    index = 0
    first = True
    last_count = 0
    while not stop():
        stamp = index * period_ns
        header[ex.H_WAITING_FOR_NS] = stamp
        count = int(header[ex.H_REFERENCE_COUNT])
        if not loop.shutting_down and (not loop.reference_stale or count != last_count):
            loop.reference_stale = False
            timeout = settings.lockstep_start_timeout if first else settings.lockstep_timeout
            started = time.monotonic()
            while not stop():
                newest = exchange.newest_reference_stamp()
                if newest is not None and newest >= stamp:
                    break
                # A service waits for its answer and holds the ROS side's executor, which
                # also takes the references: answer it here, before this period.
                loop.serve_requests(index * loop.period)
                if time.monotonic() - started > timeout:
                    loop.reference_stale = True
                    loop.counts['late_references'] += 1
                    break
                time.sleep(20e-6)
            first = False
            last_count = int(header[ex.H_REFERENCE_COUNT])
        if stop():
            break
        tic = now_ns()
        record = loop.run_period(index, tic)
        record[record_slices['execution']] = (now_ns() - tic) * 1e-9
        exchange.append_record(record)
        while int(header[ex.H_RING_COUNT]) - int(header[ex.H_RING_READ]) > ex.RING_LENGTH // 2:
            time.sleep(1e-4)            # the ROS side is behind: never overwrite unread records
            if stop():
                break
        if index % status_every == 0:
            loop.write_status()
        if index % 100 == 0:
            collect_young()
        index += 1
    loop.write_status()
    return index
