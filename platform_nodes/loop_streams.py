"""The loop host's non-real-time publisher: period records from the exchange become messages.

The real-time loop never publishes: it leaves one record per period in the exchange's ring
(`platform_loop.exchange`), and this thread turns them into the documented streams at their
rates, publishes ``/clock`` in lockstep, beats the heartbeat the loop watches, and turns the
status block into ``/diagnostics``.
"""

import threading
import time

import numpy as np
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool

from parallel_platform.loop_statistics import SampleWindow
from platform_loop import exchange as ex
from parallel_platform.drive.state import COUNTER_NAMES
from platform_loop.loop import STATUS_NAMES
from platform_nodes import conversions, interface
from platform_nodes.runtime import diagnostic_array, ERROR, OK, WARN

_LEVEL = {'enabled': OK, 'disabled': OK, 'parked': OK, 'stopping': WARN, 'braked': WARN,
          'fault': ERROR}


class StreamPublisher:
    """Reads the ring and publishes; one thread, started by :meth:`start`.

    Parameters
    ----------
    host : platform_nodes.loop_host.LoopHost
        Holds the nodes (their publishers), the exchange and the settings.
    """

    def __init__(self, host):
        self.host = host
        self.exchange = host.exchange
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=self._run, name='loop_streams', daemon=True)
        self.seen = 0
        self.lost = 0
        self.clock_ns = -1
        self.clock_wall = 0.0
        self.brake = None
        self.windows = {name: SampleWindow(20000) for name in
                        ('execution', 'latency', 'wake_late', 'interval', 'reference_to_torque')}
        self.reference_sample = None
        self.last_period = None
        self.next_diagnostics = 0.0
        self.next_minute = 0.0
        self.minute_counts = None
        self.minute_start = 0.0

    def start(self):
        """Start publishing."""
        self.thread.start()

    def stop(self):
        """Stop and join (bounded)."""
        self.stop_event.set()
        if self.thread.ident is not None:
            self.thread.join(5.0)

    def _run(self):
        header = self.exchange.header
        lockstep = self.host.lockstep
        while not self.stop_event.is_set():
            header[ex.H_HEARTBEAT_NS] = time.monotonic_ns()
            if lockstep:
                self._publish_clock()
            records, count, lost = self.exchange.records_since(self.seen)
            self.lost += lost
            self.seen = count
            header[ex.H_RING_READ] = count
            for number, record in enumerate(records):
                if number % 50 == 49:
                    # A backlog must not read as a dead ROS side: beat while working it off.
                    header[ex.H_HEARTBEAT_NS] = time.monotonic_ns()
                self._publish_record(record)
            now = time.monotonic()
            if now >= self.next_diagnostics:
                self.next_diagnostics = now + 1.0
                self.host.publish_diagnostics(self.diagnostics())
            if now >= self.next_minute:
                self._log_minute(now)
            if not len(records):
                time.sleep(0.0005 if lockstep else 0.002)

    def _log_minute(self, now):
        """One log line a minute: the loop's periods, misses and skips since the last one."""
        values, _ = self.exchange.read_status()
        status = dict(zip(STATUS_NAMES, values))
        current = (status['periods'], status['deadline_misses'], status['skipped_periods'])
        if self.minute_counts is not None:
            periods, late, skipped = (a - b for a, b in zip(current, self.minute_counts))
            total = periods + skipped
            self.host.host.get_logger().info(
                f'loop host: the last {now - self.minute_start:.0f} s: {int(periods)} periods, '
                f'{int(late)} late, {int(skipped)} skipped '
                f'({100.0 * (late + skipped) / total if total else 0.0:.3f} % missed)')
        self.minute_counts = current
        self.minute_start = now
        self.next_minute = now + 60.0

    def _publish_clock(self):
        """``/clock`` at the loop's time; repeated every 0.2 s while the loop waits there,
        so that a node that subscribes late still gets the tick it must answer."""
        stamp = int(self.exchange.header[ex.H_WAITING_FOR_NS])
        now = time.monotonic()
        if stamp > self.clock_ns or now - self.clock_wall > 0.2:
            self.clock_ns = max(stamp, self.clock_ns)
            self.clock_wall = now
            self.host.clock_publisher.publish(Clock(clock=conversions.time_msg(
                self.clock_ns)))

    def _stamp_of(self, time_s):
        """The stamp [ns] of an instant of the hardware's time [s]."""
        return int(self.exchange.header[ex.H_ORIGIN_NS]) + int(round(time_s * 1e9))

    def _stamp(self, period_index):
        header = self.exchange.header
        return int(header[ex.H_ORIGIN_NS]) + int(period_index) * int(header[ex.H_PERIOD_NS])

    def _publish_record(self, record):
        host, s = self.host, ex.RECORD_SLICES
        index = int(record[s['period']][0])
        stamp = self._stamp(index)
        settings = host.settings
        windows = self.windows
        windows['execution'].add(float(record[s['execution']][0]))
        windows['latency'].add(float(record[s['latency']][0]))
        windows['wake_late'].add(float(record[s['wake_late']][0]))
        if self.last_period is not None and index > self.last_period:
            windows['interval'].add((index - self.last_period) * host.period)
        self.last_period = index
        age = float(record[s['reference_age']][0])
        sample = float(record[s['reference_stamp']][0])
        if np.isfinite(age) and sample != self.reference_sample:
            # The first period on a new reference sample: from the sample's stamp (a
            # telemetry datagram's arrival, for a live source) to the torque it changes.
            windows['reference_to_torque'].add(age + float(record[s['latency']][0]))
        self.reference_sample = sample
        frame = interface.BASE_FRAME
        fresh = bool(record[s['imu_fresh']][0])
        imu_stamp = self._stamp_of(float(record[s['imu_time']][0])) if fresh else None
        # Before the first reference sample the loop holds the start pose: nothing to record.
        referenced = not np.isnan(record[s['reference_age']][0])
        if settings['record_streams'] and referenced:
            host.reference_publisher.publish(conversions.accel_msg(
                stamp, frame, record[s['feedback_reference']]))
            if fresh and host.with_feedback:
                host.measured_publisher.publish(conversions.accel_msg(
                    imu_stamp, frame, record[s['measured']]))
        brake = bool(record[s['brake']][0])
        if brake != self.brake:
            self.brake = brake
            host.brake_publisher.publish(Bool(data=brake))
        if index % settings['decimation']:
            return
        names = interface.ACTUATOR_JOINT_NAMES
        host.joint_publisher.publish(conversions.joint_state_msg(
            stamp, names, record[s['angles']], record[s['velocities']]))
        if fresh:
            host.imu_publisher.publish(conversions.imu_msg(
                imu_stamp, interface.IMU_FRAME, record[s['imu_force']], record[s['imu_rate']]))
        host.torque_command_publisher.publish(conversions.joint_state_msg(
            stamp, names, effort=record[s['torque_command']]))
        host.motor_torque_publisher.publish(conversions.joint_state_msg(
            stamp, names, effort=record[s['motor_torques']]))
        if host.with_feedback:
            host.command_publisher.publish(conversions.accel_msg(stamp, frame,
                                                                 record[s['accel_command']]))
        rotation = record[s['fk_rotation']]
        if np.any(rotation):
            host.state_publisher.publish(conversions.odometry_msg(
                stamp, frame, interface.ENDPLATE_FRAME, record[s['fk_position']],
                rotation.reshape(3, 3), record[s['fk_twist']]))
        if (index // settings['decimation']) % settings['true_state_decimation'] == 0 \
                and record[s['true_valid']][0]:
            host.true_state_publisher.publish(conversions.odometry_msg(
                stamp, frame, interface.ENDPLATE_FRAME, record[s['true_position']],
                record[s['true_rotation']].reshape(3, 3), record[s['true_twist']]))

    def diagnostics(self):
        """The statuses of the loop host and its three nodes from the status block."""
        values, texts = self.exchange.read_status()
        status = dict(zip(STATUS_NAMES, values))
        reason, fault, control_error, stop_reason, _ = texts
        header = self.exchange.header
        periods = status['periods']
        skipped = status['skipped_periods']
        misses = status['deadline_misses'] + skipped
        miss_fraction = misses / (periods + skipped) if periods + skipped else 0.0
        execution = self.windows['execution'].summary(1e3)
        latency = self.windows['latency'].summary(1e3)
        wake = self.windows['wake_late'].summary(1e3)
        reference = self.windows['reference_to_torque'].summary(1e3)
        interval = self.windows['interval'].percentile(50)
        rate = 1.0 / interval if interval and np.isfinite(interval) else float('nan')
        host = self.host
        loop_values = {
            'arrangement': host.settings['arrangement'], 'mode': host.settings['mode'],
            'cycles': int(periods), 'rate_hz': rate, 'skipped_periods': int(skipped),
            'slips': int(status['slips']),
            'deadline_misses': int(misses), 'deadline_miss_fraction': miss_fraction,
            'execution_ms_p50': execution['p50'], 'execution_ms_p99': execution['p99'],
            'execution_ms_max': execution['max'],
            'latency_ms_p50': latency['p50'], 'latency_ms_p99': latency['p99'],
            'latency_ms_max': latency['max'],
            'wake_late_ms_p50': wake['p50'], 'wake_late_ms_p99': wake['p99'],
            'wake_late_ms_max': wake['max'],
            'reference_to_torque_ms_p50': reference['p50'],
            'reference_to_torque_ms_p99': reference['p99'],
            'reference_to_torque_ms_max': reference['max'],
            'records_lost': self.lost, 'bridge_lost': bool(status['bridge_lost']),
            'reference_samples': int(status['reference_samples']),
            'late_references': int(status['late_references']),
            'loop_state': int(header[ex.H_LOOP_STATE]), 'setup': host.setup_text}
        loop_level = WARN if miss_fraction > 0.005 or self.lost else OK
        drive_state = ex.DRIVE_STATES[int(status['drive_state'])]
        drive_values = {'state': drive_state, 'fault': fault,
                        'brake': bool(self.brake), 'rejected_messages': 0,
                        'command_latency_ms_p50': latency['p50'],
                        'command_latency_ms_p99': latency['p99']}
        drive_values.update({name: int(status[name]) for name in COUNTER_NAMES})
        control_values = {'rate_hz': rate, 'execution_ms_p50': execution['p50'],
                          'execution_ms_p99': execution['p99'],
                          'latency_ms_p50': wake['p50'], 'latency_ms_p99': wake['p99'],
                          'deadline_miss_fraction': miss_fraction,
                          'executor': host.executor_name,
                          'late_inputs': int(status['late_references']),
                          'kinematics_failures': int(status['kinematics_failures']),
                          'rejected_references': int(status['rejected_references']),
                          'clipped_references': int(status['clipped_references']),
                          'rejected_messages': host.rejections.total()}
        control_level = ERROR if status['kinematics_failures'] else (
            WARN if status['rejected_references'] or status['clipped_references'] else OK)
        statuses = [('loop_host: loop', loop_level,
                     f'{miss_fraction * 100:.2f} % of periods missed', loop_values),
                    ('motor_driver: drive', _LEVEL[drive_state], reason, drive_values),
                    ('dynamics_control: loop', control_level, control_error or 'running',
                     control_values)]
        if host.with_feedback:
            feedback_values = {
                'enabled': bool(status['feedback_enabled']),
                'blend': float(status['feedback_blend']), 'tared': bool(status['tared']),
                'accelerometer_offset': np.round([status['accelerometer_offset_x'],
                                                  status['accelerometer_offset_y'],
                                                  status['accelerometer_offset_z']],
                                                 5).tolist(),
                'commands': int(periods), 'rejected_messages': host.rejections.total()}
            statuses.append(('acceleration_feedback: compensator',
                             OK if status['tared'] else WARN,
                             'on' if status['feedback_enabled'] else 'off (pass-through)',
                             feedback_values))
        if stop_reason:
            loop_values['stop_reason'] = stop_reason
        return statuses

    @staticmethod
    def message(statuses, stamp):
        """The ``DiagnosticArray`` of :meth:`diagnostics`."""
        return diagnostic_array(stamp, statuses)
