"""The loop host: the three loop nodes in one process, their 1 kHz loop in a real-time one.

``dynamics_control``, ``acceleration_feedback`` and ``motor_driver`` are the ROS nodes they
are in the one-process-per-node graph (names, parameters with descriptors, services,
``/diagnostics``, the interface's topics), but their algorithms run in one real-time loop
(`platform_loop`) with the hardware interface, handing values to each other in memory, as
ros2_control's controller manager runs chained controllers. The ROS side only writes
latest-value slots (references, service requests) and publishes what the loop leaves.
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from hinf_accel.design_file import DesignFileError, design_path_for_rate, load_design
from parallel_platform.config import ConfigError, default_config_dir
from parallel_platform.reference_sampling import EXTRAPOLATION_LIMIT
from platform_loop import exchange as ex
from platform_nodes import acceleration_feedback_node, conversions, dynamics_control_node, \
    interface, motor_driver_node
from platform_nodes.loop_streams import StreamPublisher
from platform_nodes.runtime import (control_rate_hz, declare_parameters, ParameterError,
                                    ParameterSpec, Rejections)

#: The loop host's own parameters (node ``loop_host``).
PARAMETERS = (
    ParameterSpec('mode', 'realtime', 'realtime: the loop on absolute deadlines of the wall '
                  'clock; lockstep: one period after another on the hardware\'s time, '
                  'publishing /clock, waiting for each reference sample',
                  choices=('realtime', 'lockstep')),
    ParameterSpec('rate_hz', control_rate_hz, 'control rate [Hz]', bounds=(50.0, 2000.0)),
    ParameterSpec('arrangement', 'process', 'process: the real-time loop in a process of its '
                  'own that imports no rclpy (shared-memory hand-offs); thread: in a thread '
                  'of this process, beside the executor (shares its GIL)',
                  choices=('process', 'thread')),
    ParameterSpec('hardware', 'simulated', 'the hardware interface behind read()/write(): '
                  'the simulated platform, or CiA 402 drives over CANopen (cia402_file)',
                  choices=('simulated', 'cia402')),
    ParameterSpec('cia402_file', '', 'CiA 402 bus and drives YAML; empty: config/cia402.yaml'),
    ParameterSpec('simulator_file', '', 'simulator YAML; empty: config/simulator.yaml'),
    ParameterSpec('publish_rate_hz', 100.0, 'rate of the state streams (joint states, IMU, '
                  'torques, state, accel command) [Hz]; a divisor of the control rate',
                  bounds=(1.0, 2000.0)),
    ParameterSpec('record_streams', True, 'publish the measured acceleration and the '
                  'feedback reference at every period (what the G_D error is computed from)'),
    ParameterSpec('true_state_decimation', 10, 'publish the true endplate state every N '
                  'state-stream samples', bounds=(1, 10000)),
    ParameterSpec('rt_priority', 80, 'real time: SCHED_FIFO priority of the loop (1-99; 0: '
                  'the default scheduler); where the machine refuses it, the loop says so and '
                  'runs on the default scheduler', bounds=(0, 99)),
    ParameterSpec('cpus', [-1], 'CPU affinity of the loop ([-1]: the last CPU when there are '
                  'two or more, so that the ROS side keeps the others; [] : none)',
                  bounds=(-1, 1023)),
    ParameterSpec('lock_memory', True, 'mlockall the loop process (where allowed)'),
    ParameterSpec('bridge_timeout_s', 0.5, 'real time: the loop stops the platform (controlled '
                  'stop) when this side is silent this long [s]', bounds=(0.01, 10.0)),
    ParameterSpec('hardware_command_timeout_s', 0.01, 'the simulated drives\' own command '
                  'watchdog while their torque is on: they brake when the loop writes nothing '
                  'this long [s]', bounds=(0.0005, 1.0)),
    ParameterSpec('reference_hold_s', EXTRAPOLATION_LIMIT, 'the newest reference sample is '
                  'carried on this long (its twist and acceleration), then its pose is held at '
                  'rest [s]', bounds=(0.0, 5.0)),
    ParameterSpec('lockstep_timeout_s', 20.0, 'lockstep: wall time to wait for a period\'s '
                  'reference sample before running on with the newest [s]',
                  bounds=(0.01, 600.0)),
)

#: Seconds the ROS side waits for the loop to acknowledge a service request.
REQUEST_TIMEOUT = 2.0
#: Seconds the loop may take to build (the executor trial, the pool) and start.
START_TIMEOUT = 120.0


class LoopHost:
    """The loop host's nodes, exchange, loop (process or thread) and stream publisher.

    Raises
    ------
    ParameterError
        A bad parameter of any of its nodes (the message names the node and the range).
    """

    def __init__(self, context=None):
        self.nodes = []
        self.host = self._node('loop_host', PARAMETERS)
        values = self.host_values = self.values
        self.lockstep = values['mode'] == 'lockstep'
        self.control = self._node('dynamics_control', dynamics_control_node.PARAMETERS)
        control_values = self.values
        self.feedback = self._node('acceleration_feedback',
                                   acceleration_feedback_node.PARAMETERS)
        feedback_values = self.values
        self.driver = self._node('motor_driver', motor_driver_node.PARAMETERS)
        driver_values = self.values
        rate = values['rate_hz']
        for name, other in (('dynamics_control', control_values),
                            ('acceleration_feedback', feedback_values),
                            ('motor_driver', driver_values)):
            if abs(other['rate_hz'] - rate) > 1e-9:
                raise ParameterError(f"{name}: parameter 'rate_hz': {other['rate_hz']:g} Hz, "
                                     f'but the loop runs at {rate:g} Hz (set it once)')
        self.period = 1.0 / rate
        decimation = rate / values['publish_rate_hz']
        if abs(decimation - round(decimation)) > 1e-9 or round(decimation) < 1:
            raise ParameterError(f"loop_host: parameter 'publish_rate_hz': "
                                 f"{values['publish_rate_hz']:g} Hz does not divide the control "
                                 f'rate {rate:g} Hz')
        self.with_feedback = control_values['acceleration_source'] == 'feedback'
        if self.with_feedback:
            design_path = Path(feedback_values['design_file']
                               or design_path_for_rate(rate, default_config_dir()))
            feedback_values['design_file'] = str(design_path)
            try:
                design = load_design(design_path)
            except (OSError, DesignFileError) as error:
                raise ParameterError(f"acceleration_feedback: parameter 'design_file': "
                                     f'{design_path}: {error}') from error
            if abs(design.dt * rate - 1.0) > 1e-9:
                raise ParameterError(
                    f"acceleration_feedback: parameter 'rate_hz': {rate:g} Hz, but "
                    f'{design_path} is designed for {1.0 / design.dt:g} Hz')
        cpus = [cpu for cpu in values['cpus'] if cpu >= 0]
        if values['cpus'] == [-1]:
            count = os.cpu_count() or 1
            cpus = [count - 1] if count >= 2 else []
        self.executor_name = control_values['executor']
        self.settings = {
            'mode': values['mode'], 'rate_hz': rate, 'arrangement': values['arrangement'],
            'hardware': values['hardware'], 'cia402_file': values['cia402_file'],
            'simulator_file': values['simulator_file'],
            'platform_file': control_values['platform_file'],
            'control_file': control_values['control_file'],
            'guards_file': control_values['guards_file'],
            'executor': control_values['executor'],
            'initial_position': control_values['initial_position'],
            'feedback': self.with_feedback, **{key: feedback_values[key] for key in (
                'design_file', 'imu_file', 'enabled', 'tare_time_s', 'tare_skip_s',
                'anchor_frequency', 'complement_frequency', 'angular_filter_frequency',
                'transition_time_s')},
            'drive_file': driver_values['drive_file'],
            'enable_on_start': driver_values['enable_on_start'],
            'rt_priority': 0 if self.lockstep else values['rt_priority'], 'cpus': cpus,
            'lock_memory': values['lock_memory'],
            'bridge_timeout_s': values['bridge_timeout_s'],
            'hardware_command_timeout_s': values['hardware_command_timeout_s'],
            'reference_hold_s': values['reference_hold_s'],
            'lockstep_timeout_s': values['lockstep_timeout_s'],
            'decimation': int(round(decimation)), 'record_streams': values['record_streams'],
            'true_state_decimation': values['true_state_decimation']}
        self.setup_text = ''
        self.rejections = Rejections(self.feedback if self.with_feedback else self.control)
        self._publishers()
        self._services()
        self.exchange = ex.Exchange()
        self.exchange.header[ex.H_BRIDGE_PID] = os.getpid()
        self.pending_references = {}
        self.request_lock = threading.Lock()
        self.process = None
        self.thread = None
        self.thread_stop = threading.Event()
        self.streams = StreamPublisher(self)

    def _node(self, name, specs):
        node = Node(name)
        self.nodes.append(node)
        try:
            self.values = declare_parameters(node, specs)
        except ParameterError as error:
            raise ParameterError(f'{name}: {error}') from error
        return node

    # -- ROS interface -----------------------------------------------------------------------

    def _publishers(self):
        control, feedback, driver, host = self.control, self.feedback, self.driver, self.host
        lockstep = self.lockstep
        self.joint_publisher = host.create_publisher(JointState, interface.JOINT_STATES,
                                                     interface.sensor_qos(lockstep))
        self.imu_publisher = host.create_publisher(Imu, interface.IMU,
                                                   interface.sensor_qos(lockstep))
        self.true_state_publisher = host.create_publisher(Odometry, interface.TRUE_STATE,
                                                          interface.CONTROL_QOS)
        self.clock_publisher = (host.create_publisher(Clock, '/clock', 10) if lockstep
                                else None)
        self.torque_command_publisher = control.create_publisher(
            JointState, interface.TORQUE_COMMAND, interface.CONTROL_QOS)
        self.state_publisher = control.create_publisher(Odometry, interface.STATE,
                                                        interface.CONTROL_QOS)
        self.command_publisher = feedback.create_publisher(AccelStamped, interface.ACCEL_COMMAND,
                                                           interface.CONTROL_QOS)
        self.measured_publisher = feedback.create_publisher(
            AccelStamped, interface.MEASURED_ACCEL, interface.RECORD_QOS)
        self.reference_publisher = feedback.create_publisher(
            AccelStamped, interface.FEEDBACK_REFERENCE, interface.RECORD_QOS)
        self.motor_torque_publisher = driver.create_publisher(
            JointState, interface.MOTOR_TORQUES, interface.CONTROL_QOS)
        self.brake_publisher = driver.create_publisher(Bool, interface.BRAKE,
                                                       interface.LATCHED_QOS)
        self.diagnostics_publisher = host.create_publisher(DiagnosticArray,
                                                           interface.DIAGNOSTICS, 10)
        subscribe = self.rejections.subscribe
        subscribe(PoseStamped, interface.REFERENCE_POSE, self._part(0, _pose_and_quaternion),
                  interface.CONTROL_QOS)
        subscribe(TwistStamped, interface.REFERENCE_TWIST, self._part(
            1, conversions.twist_vector), interface.CONTROL_QOS)
        subscribe(AccelStamped, interface.REFERENCE_ACCEL, self._part(
            2, conversions.accel_vector), interface.CONTROL_QOS)

    def _part(self, which, convert):
        """A reference subscription: store its part; a stamp with all three goes to the loop."""
        def callback(message):
            value = convert(message)
            stamp = conversions.stamp_ns(message.header.stamp)
            parts = self.pending_references.setdefault(stamp, [None, None, None])
            parts[which] = value
            if all(part is not None for part in parts):
                del self.pending_references[stamp]
                (position, quaternion), twist, acceleration = parts
                newest = self.exchange.newest_reference_stamp()
                if newest is not None and stamp <= newest:
                    raise conversions.MessageRejected('reference stamp not newer than the '
                                                      'last sample')
                self.exchange.write_reference(stamp, position, quaternion, twist, acceleration)
                for old in [key for key in self.pending_references if key < stamp]:
                    del self.pending_references[old]
            elif len(self.pending_references) > 64:
                del self.pending_references[min(self.pending_references)]
        return callback

    def _services(self):
        requests = ((self.driver, SetBool, '~/enable', lambda data: (
                        ex.REQUEST_ENABLE if data else ex.REQUEST_DISABLE)),
                    (self.driver, Trigger, '~/emergency_stop',
                     lambda data: ex.REQUEST_EMERGENCY_STOP),
                    (self.driver, Trigger, '~/reset', lambda data: ex.REQUEST_RESET),
                    (self.feedback, SetBool, '~/set_enabled', lambda data: (
                        ex.REQUEST_FEEDBACK_ON if data else ex.REQUEST_FEEDBACK_OFF)))
        for node, kind, name, request_kind in requests:
            node.create_service(kind, name, self._service(node, name, request_kind))

    def _service(self, node, name, request_kind):
        def callback(request, response):
            kind = request_kind(getattr(request, 'data', None))
            response.success, response.message = self.request(kind)
            node.get_logger().info(f'{name}: {response.message}')
            return response
        return callback

    def request(self, kind):
        """Post a service request to the loop, wait for its answer (bounded)."""
        with self.request_lock:
            sequence = self.exchange.post_request(kind)
            deadline = time.monotonic() + REQUEST_TIMEOUT
            while time.monotonic() < deadline:
                answer = self.exchange.acknowledgement(sequence)
                if answer is not None:
                    return answer
                time.sleep(0.0002)
            return False, f'the loop did not answer within {REQUEST_TIMEOUT:g} s'

    def publish_diagnostics(self, statuses):
        """Publish the statuses (called by the stream publisher, once a second)."""
        stamp = self.host.get_clock().now().nanoseconds
        self.diagnostics_publisher.publish(StreamPublisher.message(statuses, stamp))

    # -- the loop ----------------------------------------------------------------------------

    def start(self, stop):
        """Start the loop (process or thread) and the streams; wait until it runs."""
        header = self.exchange.header
        settings = json.dumps(self.settings)
        if self.settings['arrangement'] == 'process':
            # The loop's stderr is this process's: it still reaches the log when the ROS
            # side has died and the loop is stopping the platform on its own.
            self.process = subprocess.Popen(
                [sys.executable, '-m', 'platform_loop.process', '--exchange',
                 self.exchange.name, '--settings', settings], preexec_fn=_die_with_parent)
        else:
            from platform_loop import process as loop_process
            self.thread = threading.Thread(
                target=lambda: loop_process.run_in_thread(self.settings, self.exchange,
                                                          self.thread_stop),
                name='loop', daemon=True)
            self.thread.start()
        deadline = time.monotonic() + START_TIMEOUT
        while int(header[ex.H_LOOP_STATE]) == ex.LOOP_STARTING:
            if stop.is_set() or time.monotonic() > deadline or not self.loop_alive():
                break
            time.sleep(0.01)
        state = int(header[ex.H_LOOP_STATE])
        if state != ex.LOOP_RUNNING:
            raise RuntimeError(f'the loop did not start (state {state}): see its output')
        self.setup_text = self.exchange.read_status()[1][4]
        self.streams.start()
        self.host.get_logger().info(
            f'loop host: {self.settings["mode"]} at {self.settings["rate_hz"]:g} Hz in a '
            f'{self.settings["arrangement"]}; {self.setup_text or "default scheduling"}')

    def loop_alive(self):
        """Whether the loop (process or thread) is still running."""
        if self.process is not None:
            return self.process.poll() is None
        return self.thread is not None and self.thread.is_alive()

    def close(self):
        """Stop the loop (it stops the platform first), the streams, and the exchange."""
        self.exchange.header[ex.H_STOP] = 1
        self.thread_stop.set()
        if self.process is not None:
            try:
                self.process.wait(30.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5.0)
        if self.thread is not None:
            self.thread.join(30.0)
        try:
            self.streams.stop()
        finally:
            self.exchange.close()


def _pose_and_quaternion(message):
    """``(position, unit quaternion x y z w)`` of a checked ``PoseStamped``."""
    position, _ = conversions.pose_arrays(message)
    orientation = message.pose.orientation
    quaternion = np.array([orientation.x, orientation.y, orientation.z, orientation.w])
    return position, quaternion / np.linalg.norm(quaternion)


def _die_with_parent():
    """In the loop process: SIGTERM when the ROS side dies, however it dies."""
    import ctypes
    try:
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def main(args=None):
    """Console script ``loop_host``."""
    argv = sys.argv if args is None else args
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: stop.set())
    host = None
    executor = None
    code = 0
    try:
        try:
            host = LoopHost()
        except (ParameterError, ConfigError, ValueError, OSError) as error:
            print(f'loop_host: {str(error).splitlines()[0]}', file=sys.stderr)
            return 2
        executor = EventsExecutor()
        for node in host.nodes:
            executor.add_node(node)
        try:
            host.start(stop)
        except RuntimeError as error:
            print(f'loop_host: {error}', file=sys.stderr)
            code = 1
            return code
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
            if not host.loop_alive():
                print('loop_host: the loop exited', file=sys.stderr)
                code = 1
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if host is not None:
            host.close()
            for node in host.nodes:
                if executor is not None:
                    executor.remove_node(node)
                node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    raise SystemExit(main())
