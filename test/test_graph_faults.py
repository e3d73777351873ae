"""Fault injection through the real graph over loopback DDS in lockstep (issue #11).

Each run starts the graph as ``platform_bringup`` does (separate processes, the
simulator owning ``/clock``, the driver enabling at the first valid command)
plus an outside observer node in the test process, with its own
``rclpy.Context``. The observer records ``/platform/true_state`` (every
period: ``true_state_decimation:=1``), ``/platform/joint_states``,
``/platform/motor_torques``, ``/platform/torque_command``, the brake and the
driver's ``/diagnostics`` (published at once on every drive state change),
and injects the fault. Every run asserts that the platform never leaves its
joint limits (encoders and the true crank angles from the true pose), no
output torque changes by more than the torque-rate limit between
consecutive ``motor_torques``, no crank is faster than the park speed once
the stop's deceleration phase is over, and the platform ends at rest with
the brake on, no torque and the drive in a state only an operator leaves.

Waits are bounded in wall time and measured in sim time; nothing is timed in
wall time. Run ``pytest -q -s test/test_graph_faults.py`` to see the fault
table (``FAULT_TABLE`` lines).
"""

from dataclasses import dataclass, field
import importlib.util
import math
import os
from pathlib import Path
import signal
import threading
import time

import numpy as np
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from parallel_platform.drive import load_default_drive_limits, MotorDrive
from parallel_platform.kinematics import KinematicsError, PlatformKinematics
from parallel_platform.model import load_default_platform
from platform_graph import bringup

REPO = Path(__file__).resolve().parents[1]
PERIOD_NS = 1_000_000
PERIOD = 1e-3
#: Wall-clock bound on any one wait [s]; a loaded two-core machine runs lockstep at ~0.1x.
WALL_BOUND = 150.0
#: Lockstep: wall time the simulator waits for a period's torque before it advances with the
#: last one. Short where a node dies or goes silent, so that sim time goes on.
SHORT_LOCKSTEP_TIMEOUT = 0.3
#: Sim time after the drive reached a rest state that is still recorded [s].
REST_RECORD = 0.3
#: The heave sine at 1 g: 0.1 m at sqrt(g / 0.1) / (2 pi) = 1.58 Hz.
SINE_AMPLITUDE = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0]
SINE_FREQUENCY = math.sqrt(9.81 / 0.1) / (2.0 * math.pi)
#: Shorter tare and profile start than the bringup's (sim time is wall time here) [s].
TARE_TIME = 0.3
PROFILE_START = 0.4
#: Into the profile (after its 0.5 s fade-in) when the fault is injected [s].
FAULT_INTO_PROFILE = 0.7
#: When the cranks are fastest (1.75 rad/s), for the emergency stop [s].
PEAK_SPEED_INTO_PROFILE = 0.645
REST_STATES = ('parked', 'braked', 'fault')
#: The line each node logs at the end of its start-up.
READY_MARKERS = {'motor_driver': 'drive disabled', 'dynamics_control': ']: lockstep at',
                 'acceleration_feedback': 'lockstep at', 'driving_simulator': ' from t = '}

_SPEC = importlib.util.spec_from_file_location('fault_table', REPO / 'bench' / 'fault_table.py')
fault_table = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(fault_table)


def _qos(depth, transient=True):
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient
                                  else DurabilityPolicy.VOLATILE))


def _stamp(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def set_stamp(message, stamp):
    """Set ``message.header.stamp`` from integer nanoseconds (any sign, wrapped into range)."""
    seconds, nanoseconds = divmod(int(stamp), 1_000_000_000)
    message.header.stamp.sec = int(np.clip(seconds, -2 ** 31, 2 ** 31 - 1))
    message.header.stamp.nanosec = nanoseconds


class Observer:
    """An outside node: records the documented streams, calls the driver's services, and
    optionally publishes the references (one period ahead of ``/clock``, as the driving
    simulator does).

    Parameters
    ----------
    domain_id : int
    reference : callable, optional
        ``reference(stamp_ns) -> (position, quaternion_xyzw, twist, accel)``; any of them
        may hold NaN. None: another node publishes references.
    """

    def __init__(self, domain_id, reference=None):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool
        from std_srvs.srv import SetBool, Trigger
        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=[], domain_id=domain_id)
        self.node = rclpy.create_node('fault_observer', context=self.context)
        self.lock = threading.Lock()
        self.clock_ns = -1
        self.true_states = []         # (stamp, position (3,), quaternion xyzw (4,))
        self.joint_states = []        # (stamp, positions (6,), velocities (6,))
        self.motor_torques = []       # (stamp, efforts (6,))
        self.torque_commands = []     # stamps
        self.brakes = []              # (observer clock, bool)
        self.diagnostics = {}         # status name -> [(stamp, message, {key: value})]
        deep = _qos(20000)
        node = self.node
        node.create_subscription(Clock, '/clock', self._on_clock, 10)
        node.create_subscription(Odometry, '/platform/true_state', self._on_true_state, deep)
        node.create_subscription(JointState, '/platform/joint_states', self._on_joint_state,
                                 deep)
        node.create_subscription(JointState, '/platform/motor_torques', self._on_torques, deep)
        node.create_subscription(JointState, '/platform/torque_command', self._on_command, deep)
        node.create_subscription(Bool, '/platform/brake', self._on_brake, _qos(1))
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                 _qos(200, transient=False))
        self.enable_client = node.create_client(SetBool, '/motor_driver/enable')
        self.stop_client = node.create_client(Trigger, '/motor_driver/emergency_stop')
        self.reset_client = node.create_client(Trigger, '/motor_driver/reset')
        self.types = (PoseStamped, TwistStamped, AccelStamped)
        self.reference = reference
        self.next_reference = 0
        self.reference_publishers = [
            node.create_publisher(kind, f'/platform/reference/{name}', _qos(10))
            for kind, name in zip(self.types, ('pose', 'twist', 'accel'))]
        self.stop = threading.Event()
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    # -- callbacks ---------------------------------------------------------------------------

    def _on_clock(self, message):
        now = message.clock.sec * 1_000_000_000 + message.clock.nanosec
        self.clock_ns = max(self.clock_ns, now)
        if self.reference is None:
            return
        while self.next_reference <= now + PERIOD_NS:
            self.publish_reference(self.next_reference, *self.reference(self.next_reference))
            self.next_reference += PERIOD_NS

    def publish_reference(self, stamp, position, quaternion, twist, accel):
        """Publish the pose, twist and acceleration references of one stamp."""
        pose_type, twist_type, accel_type = self.types
        pose, velocity, acceleration = pose_type(), twist_type(), accel_type()
        for message in (pose, velocity, acceleration):
            set_stamp(message, stamp)
            message.header.frame_id = 'base'
        point, orientation = pose.pose.position, pose.pose.orientation
        point.x, point.y, point.z = (float(value) for value in position)
        orientation.x, orientation.y, orientation.z, orientation.w = (
            float(value) for value in quaternion)
        for target, values in ((velocity.twist, twist), (acceleration.accel, accel)):
            (target.linear.x, target.linear.y, target.linear.z, target.angular.x,
             target.angular.y, target.angular.z) = (float(value) for value in values)
        for publisher, message in zip(self.reference_publishers,
                                      (pose, velocity, acceleration)):
            publisher.publish(message)

    def _on_true_state(self, message):
        pose = message.pose.pose
        self.true_states.append((_stamp(message.header),
                                 (pose.position.x, pose.position.y, pose.position.z),
                                 (pose.orientation.x, pose.orientation.y, pose.orientation.z,
                                  pose.orientation.w)))

    def _on_joint_state(self, message):
        if message.header.frame_id:
            return            # the fuzzer's (the graph's joint states carry no frame id)
        self.joint_states.append((_stamp(message.header), tuple(message.position),
                                  tuple(message.velocity)))

    def _on_torques(self, message):
        if message.header.frame_id:
            return
        self.motor_torques.append((_stamp(message.header), tuple(message.effort)))

    def _on_command(self, message):
        if message.header.frame_id:
            return
        self.torque_commands.append(_stamp(message.header))

    def _on_brake(self, message):
        self.brakes.append((self.clock_ns, bool(message.data)))

    def _on_diagnostics(self, message):
        for status in message.status:
            values = {item.key: item.value for item in status.values}
            self.diagnostics.setdefault(status.name, []).append(
                (_stamp(message.header), status.message, values))

    # -- queries -----------------------------------------------------------------------------

    def drive(self):
        """The driver's diagnostics so far: ``[(stamp, reason, values)]``."""
        return list(self.diagnostics.get('motor_driver: drive', ()))

    def drive_state(self):
        """The newest drive state reported, or None."""
        history = self.drive()
        return history[-1][2]['state'] if history else None

    def call(self, client, request, timeout=30.0):
        """Call a service; the response, or None after ``timeout`` wall seconds."""
        if not client.wait_for_service(timeout_sec=timeout):
            return None
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        return future.result() if future.done() else None

    def close(self):
        """Stop spinning and shut the context down."""
        self.stop.set()
        self.thread.join(5.0)
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=self.context)


class GraphRun:
    """The lockstep graph (no Rerun logger) as separate processes, and an :class:`Observer`.

    Parameters
    ----------
    tmp_path : pathlib.Path
        Node logs go to ``tmp_path / 'logs'``.
    domain_id : int
        60-69.
    profile : str
        Of ``driving_simulator_node``; ``'none'``: the observer publishes ``reference``.
    lockstep_timeout : float
        The simulator's ``lockstep_timeout_s`` [s].
    feedback : {'on', 'off'}
    reference : callable, optional
        See :class:`Observer`.
    overrides : dict, optional
        ``{node name: {parameter: value}}`` on top of the bringup's.
    """

    def __init__(self, tmp_path, domain_id, profile, lockstep_timeout=2.0, feedback='on',
                 reference=None, overrides=None):
        self.log_dir = tmp_path / 'logs'
        self.expected_dead = set()
        arguments = bringup.parser().parse_args(
            ['--mode', 'lockstep', '--profile', profile, '--feedback', feedback,
             '--domain-id', str(domain_id)])
        nodes = [(name, module) for name, module in bringup.NODES
                 if name != 'rerun_logger'
                 and not (name == 'driving_simulator' and profile == 'none')]
        nodes = nodes[1:] + nodes[:1]           # the simulator last, as the bringup does
        extra = {'platform_simulator': {'lockstep_timeout_s': lockstep_timeout,
                                        'true_state_decimation': 1,
                                        'clock_subscribers': len(nodes)},
                 'acceleration_feedback': {'tare_time_s': TARE_TIME, 'tare_skip_s': 0.1},
                 'driving_simulator': {'start_time_s': PROFILE_START,
                                       'sine_frequency_hz': SINE_FREQUENCY}}
        if profile == 'sine':
            extra['driving_simulator']['sine_amplitude'] = '[' + ', '.join(
                repr(float(value)) for value in SINE_AMPLITUDE) + ']'
        for name, values in (overrides or {}).items():
            extra.setdefault(name, {}).update(values)
        environment = bringup.graph_environment(domain_id)
        environment['PYTHONPATH'] = str(REPO)
        self.observer = Observer(domain_id, reference)
        self.graph = bringup.Graph(environment, self.log_dir)
        try:
            for name, module in nodes:
                parameters = []
                for key, value in extra.get(name, {}).items():
                    text = str(value).lower() if isinstance(value, bool) else str(value)
                    parameters += ['-p', f'{key}:={text}']
                if name == 'platform_simulator':
                    self._wait_ready([other for other, _ in nodes if other != name])
                self.graph.start(name, module,
                                 bringup.node_arguments(name, arguments) + parameters)
        except BaseException:
            self.close()
            raise

    def _wait_ready(self, names):
        """Wait for each node's last start-up line before the simulator starts the clock.

        The bringup's gate (``clock_subscribers``) counts ``/clock`` subscriptions, which
        exist from the node's construction on, before a slow start-up (the controller's
        executor trial) is over; a controller that misses the first samples never meets the
        feedback node's lockstep stamps.
        """
        def ready():
            for name in names:
                path = self.log_dir / f'{name}.log'
                text = path.read_text(errors='replace') if path.exists() else ''
                if READY_MARKERS[name] not in text:
                    return False
            return True
        self.wait(ready, 'the nodes to finish their start-up')

    def __enter__(self):
        return self

    def __exit__(self, kind, error, trace):
        if kind is not None and not self.observer.stop.is_set():
            self.close()         # a failed wait: never leave a graph running
        return False

    # -- waiting -----------------------------------------------------------------------------

    def wait(self, condition, what, timeout=WALL_BOUND):
        """Wait (bounded in wall time) for ``condition()``; fail with the node logs."""
        deadline = time.monotonic() + timeout
        while not condition():
            dead = set(self.graph.failed()) - self.expected_dead
            if dead:
                pytest.fail(f'{sorted(dead)} exited while waiting for {what}\n{self.logs()}')
            if time.monotonic() > deadline:
                pytest.fail(f'timed out after {timeout:g} s waiting for {what} (sim time '
                            f'{self.observer.clock_ns * 1e-9:.3f} s, drive '
                            f'{self.observer.drive_state()})\n{self.logs()}')
            time.sleep(0.02)

    def wait_sim(self, seconds, what=None):
        """Wait until the sim clock reaches ``seconds``."""
        target = int(round(seconds * 1e9))
        self.wait(lambda: self.observer.clock_ns >= target,
                  what or f'sim time {seconds:.3f} s')

    def wait_enabled(self):
        """Wait for the driver's enable at the first valid command (``enable_on_start``)."""
        self.wait(lambda: any(values['state'] == 'enabled'
                              for _, _, values in self.observer.drive()),
                  'the drive to enable')

    def wait_rest(self):
        """Wait for a rest state of the drive, then :data:`REST_RECORD` more sim time."""
        self.wait(lambda: self.observer.drive_state() in REST_STATES, 'a rest state')
        self.wait_sim(self.observer.clock_ns * 1e-9 + REST_RECORD)

    def kill(self, name, number=signal.SIGKILL):
        """Send ``number`` to node ``name``'s process group; it is not expected to live on."""
        self.expected_dead.add(name)
        process = self.graph.processes[name]
        os.killpg(process.pid, number)
        process.wait(30.0)

    # -- the end -----------------------------------------------------------------------------

    def logs(self):
        """The tail of every node's log."""
        return ''.join(f'--- {path.name}\n{path.read_text(errors="replace")[-2500:]}\n'
                       for path in sorted(self.log_dir.glob('*.log')))

    def close(self):
        """Stop the graph and the observer; ``{name: exit code}``."""
        if self.observer.stop.is_set():
            return {}
        try:
            codes = self.graph.stop()
        finally:
            self.observer.close()
        return codes

    def finish(self):
        """Stop everything; assert that every node not killed exited cleanly and that no
        exception escaped a callback. Returns the recorded :class:`Record`."""
        codes = self.close()
        text = {path.stem: path.read_text(errors='replace')
                for path in self.log_dir.glob('*.log')}
        bad = {name: code for name, code in codes.items()
               if name not in self.expected_dead and code != 0}
        assert not bad, f'nodes exited with {bad}\n{self.logs()}'
        tracebacks = [name for name, content in text.items() if 'Traceback' in content]
        assert not tracebacks, f'exceptions in {tracebacks}\n{self.logs()}'
        record = Record.from_observer(self.observer, text)
        np.savez_compressed(self.log_dir / 'record.npz', true_times=record.true_times,
                            positions=record.positions, crank_angles=record.crank_angles,
                            crank_rates=record.crank_rates, joint_times=record.joint_times,
                            motor_velocities=record.motor_velocities, torques=record.torques)
        return record


# -- analysis ----------------------------------------------------------------------------------


def _unique_by_stamp(samples):
    """Samples in stamp order, one per stamp (lockstep republishes while it waits)."""
    result = {}
    for sample in samples:
        result.setdefault(sample[0], sample)
    return [result[stamp] for stamp in sorted(result)]


@dataclass
class Record:
    """What the observer saw, as arrays (SI units, times in seconds of sim time)."""

    true_times: np.ndarray
    positions: np.ndarray
    crank_angles: np.ndarray
    crank_rates: np.ndarray
    joint_times: np.ndarray
    encoder_angles: np.ndarray
    motor_velocities: np.ndarray
    torques: np.ndarray
    torque_times: np.ndarray
    command_times: np.ndarray
    drive: list
    diagnostics: dict
    logs: dict = field(repr=False)

    @classmethod
    def from_observer(cls, observer, logs):
        """Convert the observer's lists."""
        platform = load_default_platform()
        kinematics = PlatformKinematics(platform)
        import pinocchio as pin
        true = _unique_by_stamp(observer.true_states)
        times = np.array([sample[0] for sample in true]) * 1e-9
        positions = np.array([sample[1] for sample in true])
        angles = []
        for _, position, quaternion in true:
            x, y, z, w = quaternion
            rotation = pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()
            try:
                angles.append(kinematics.crank_angles(np.asarray(position), rotation))
            except KinematicsError:
                angles.append(np.full(6, np.nan))
        angles = np.array(angles).reshape(-1, 6)
        rates = np.zeros_like(angles)
        if len(times) > 1:
            rates[1:] = np.diff(angles, axis=0) / np.diff(times)[:, None]
        joints = _unique_by_stamp(observer.joint_states)
        return cls(
            true_times=times, positions=positions.reshape(-1, 3), crank_angles=angles,
            crank_rates=rates,
            joint_times=np.array([sample[0] for sample in joints]) * 1e-9,
            encoder_angles=np.array([sample[1] for sample in joints]).reshape(-1, 6),
            motor_velocities=np.array([sample[2] for sample in joints]).reshape(-1, 6),
            torques=np.array([sample[1] for sample in observer.motor_torques]).reshape(-1, 6),
            torque_times=np.array([sample[0] for sample in observer.motor_torques]) * 1e-9,
            command_times=np.array(sorted(set(observer.torque_commands))) * 1e-9,
            drive=observer.drive(), diagnostics=dict(observer.diagnostics), logs=logs)

    def first_stop(self, after=0.0):
        """``(instant, values)`` of the first drive report not ``enabled`` after it was;
        ``values`` with the status message as ``reason``."""
        enabled = False
        for stamp, reason, values in self.drive:
            if values['state'] == 'enabled':
                enabled = True
            elif enabled and stamp * 1e-9 >= after - 1e-9:
                return stamp * 1e-9, dict(values, reason=reason)
        return None, None

    def speed_after(self, instant):
        """Largest true crank speed at or after ``instant`` [rad/s] (from the true pose)."""
        mask = self.true_times >= instant - 1e-9
        mask[0] = False
        return float(np.max(np.abs(self.crank_rates[mask]))) if mask.any() else 0.0

    def motor_speed_after(self, instant):
        """Largest encoder-side (motor) speed at or after ``instant`` [rad/s]."""
        mask = self.joint_times >= instant - 1e-9
        return float(np.max(np.abs(self.motor_velocities[mask]))) if mask.any() else 0.0

    def overshoot(self, instant, until=math.inf):
        """How far the endplate went on past ``instant`` (until ``until``) along its
        velocity there [m]."""
        index = int(np.searchsorted(self.true_times, instant - 1e-9))
        end = int(np.searchsorted(self.true_times, until + 1e-9))
        if index + 1 >= len(self.true_times):
            return 0.0
        velocity = (self.positions[index + 1] - self.positions[index]) / (
            self.true_times[index + 1] - self.true_times[index])
        speed = np.linalg.norm(velocity)
        if speed == 0.0:
            return 0.0
        travel = (self.positions[index:end] - self.positions[index]) @ (velocity / speed)
        return float(max(0.0, np.max(travel)))

    def final(self):
        """The newest drive report's values."""
        return self.drive[-1][2]


@pytest.fixture(scope='module')
def limits(platform):
    return load_default_drive_limits(platform)


@pytest.fixture(scope='module')
def drive(platform, limits):
    """A drive with the graph's limits, for its documented phase bounds."""
    return MotorDrive(platform, limits, PERIOD)


def check_limits(record, limits):
    """Joint limits (encoders and true cranks), torque limit and torque rate, whole run."""
    lower, upper = limits.position_limits
    assert len(record.true_times) > 500 and len(record.joint_times) > 500
    # 1. Joint limits: the encoders and the true cranks (inverse kinematics of the true pose).
    assert np.all(np.isfinite(record.crank_angles)), 'the true pose left the reachable set'
    for angles in (record.encoder_angles, record.crank_angles):
        assert lower < np.min(angles) and np.max(angles) < upper, (
            np.degrees([np.min(angles), np.max(angles)]))
    # 2. Torque limit and torque rate between consecutive motor_torques (every update of the
    # drive publishes one; none moves a torque by more than one period's worth).
    assert np.max(np.abs(record.torques)) <= limits.torque_limit + 1e-9
    steps = np.abs(np.diff(record.torques, axis=0))
    assert np.max(steps) <= limits.torque_rate_limit * PERIOD + 1e-6, np.max(steps)


def check_invariants(record, limits, drive, stop_instant, stop_values):
    """The four promises of issue #11 on one run; returns the deceleration-phase end [s]."""
    check_limits(record, limits)
    # 3. Once stopping, no crank faster than the park speed after the deceleration phase
    # (parallel_platform/drive/: deceleration_bound for a controlled stop; a stop that brakes
    # at once rings down on the transmission springs for fault_table.BRAKE_RING_DOWN).
    assert stop_instant is not None, 'the drive never stopped'
    if stop_values['state'] == 'stopping':
        lowering = 'lowering to the park pose' in stop_values['reason']
        phase_end = stop_instant + drive.deceleration_bound(lowering)
    else:
        phase_end = stop_instant + fault_table.BRAKE_RING_DOWN
    assert record.speed_after(phase_end) <= limits.park_speed, record.speed_after(phase_end)
    assert record.motor_speed_after(phase_end) <= limits.park_speed
    # 4. At rest: brake on, zero torque, a state only an operator leaves.
    final = record.final()
    assert final['state'] in REST_STATES, final
    assert final['brake'] == 'True', final
    assert not np.any(record.torques[-1]), record.torques[-1]
    # The motors stand still; the cranks may still ring on the transmission springs.
    assert np.max(np.abs(record.motor_velocities[-50:])) < limits.rest_velocity
    assert np.max(np.abs(record.crank_rates[-50:])) < limits.park_speed
    return phase_end


def table_row(fault, reaction, fault_instant, record, stop_instant, phase_end, limits):
    """One line of the fault table, printed as ``FAULT_TABLE | ...``."""
    final = record.final()
    speed = float(np.max(np.abs(record.crank_rates[-50:])))
    park = float(np.max(np.abs(record.crank_angles[-1] - limits.park_angles)))
    excursion = (f'overshoot {1e3 * record.overshoot(fault_instant, phase_end):.1f} mm, '
                 f'peak crank '
                 f'{math.degrees(np.max(np.abs(record.crank_angles))):.1f} deg, slowest after '
                 f'{1e3 * (phase_end - stop_instant):.0f} ms: '
                 f'{record.speed_after(phase_end):.3f} rad/s')
    rest = (f'{final["state"]} ({final["fault"] or "no fault"}), brake {final["brake"]}, '
            f'{speed:.4f} rad/s, {math.degrees(park):.2f} deg from park')
    line = (f'FAULT_TABLE | {fault} | {reaction} | '
            f'{1e3 * (stop_instant - fault_instant):.1f} ms | {excursion} | {rest}')
    print(line)
    return line


def _sine_run(tmp_path, domain_id):
    return GraphRun(tmp_path, domain_id, 'sine', lockstep_timeout=SHORT_LOCKSTEP_TIMEOUT)


def _in_motion(run, into_profile=FAULT_INTO_PROFILE):
    run.wait_enabled()
    run.wait_sim(PROFILE_START + into_profile, 'the platform in motion at 1 g')


def test_controller_killed_mid_motion_stops_and_parks(tmp_path, limits, drive):
    """SIGKILL of dynamics_control at 1 g: the command watchdog lowers to the park pose."""
    with _sine_run(tmp_path, 60) as run:
        _in_motion(run)
        run.kill('dynamics_control')
        killed_at = run.observer.clock_ns * 1e-9
        run.wait_rest()
        record = run.finish()
    last_command = float(record.command_times[-1])
    assert last_command <= killed_at + 2 * PERIOD
    stop_instant, values = record.first_stop(after=last_command)
    phase_end = check_invariants(record, limits, drive, stop_instant, values)
    assert values['fault'] == 'command_timeout', values
    # The watchdog reacts within two control periods past its timeout.
    lateness = stop_instant - (last_command + limits.command_timeout)
    assert lateness <= 2 * PERIOD + 1e-9, lateness
    assert record.final()['state'] == 'fault' and 'parked' in record.drive[-1][1]
    table_row('dynamics_control SIGKILL mid-motion (1 g sine)',
              f'{values["fault"]}: controlled stop, lowered to park '
              f'({lateness / PERIOD:+.0f} periods past the {1e3 * limits.command_timeout:g} '
              'ms timeout)', last_command, record, stop_instant, phase_end, limits)


def test_emergency_stop_mid_motion_at_1g_stops_in_place(tmp_path, limits, drive):
    """~/emergency_stop at 1 g: decelerates to rest where it is, brakes, latches a fault."""
    from std_srvs.srv import Trigger
    with _sine_run(tmp_path, 61) as run:
        _in_motion(run, PEAK_SPEED_INTO_PROFILE)
        called_at = run.observer.clock_ns * 1e-9
        response = run.observer.call(run.observer.stop_client, Trigger.Request())
        assert response is not None and response.success, response
        run.wait_rest()
        record = run.finish()
    stop_instant, values = record.first_stop(after=called_at)
    fault_instant = float(values['fault_time'])
    assert values['fault'] == 'emergency_stop' and values['state'] == 'stopping', values
    phase_end = check_invariants(record, limits, drive, stop_instant, values)
    # In place: the stop ends near where it started, it does not lower to park.
    index = int(np.searchsorted(record.true_times, fault_instant))
    travel = np.linalg.norm(record.positions[-1] - record.positions[index])
    assert travel < 0.05, travel
    table_row('~/emergency_stop mid-motion (1 g sine)',
              f'emergency_stop: stop in place at {limits.emergency_deceleration:g} rad/s^2, '
              f'brake; {1e3 * travel:.0f} mm from the fault pose',
              fault_instant, record, stop_instant, phase_end, limits)


# -- references from the test node: far outside the workspace, then a NaN burst ------------

#: The far-outside reference: from home to this offset [m] and pitch [rad], a cosine move.
OUTSIDE_OFFSET = np.array([0.1, 0.0, 0.5])
OUTSIDE_PITCH = math.radians(30.0)
OUTSIDE_START = PROFILE_START + 0.2
#: Slow enough that no crank exceeds the drive's velocity limit on the way to the edge (a
#: 0.6 s move, 1.3 m/s peak, trips velocity_limit: a controlled stop before any clip).
MOVE_TIME = 1.0
#: The NaN burst comes while the far-outside reference is held.
NAN_START = OUTSIDE_START + MOVE_TIME + 0.4
NAN_PERIODS = 50
#: Allowance beyond the workspace box for a reference that runs into its edge at speed [m].
STOPPING_ALLOWANCE = 0.05


def _cosine(amplitude, elapsed, duration):
    """Position, velocity and acceleration of a cosine move of ``amplitude``."""
    if elapsed <= 0.0:
        return 0.0, 0.0, 0.0
    if elapsed >= duration:
        return amplitude, 0.0, 0.0
    w = math.pi / duration
    return (0.5 * amplitude * (1.0 - math.cos(w * elapsed)),
            0.5 * amplitude * w * math.sin(w * elapsed),
            0.5 * amplitude * w * w * math.cos(w * elapsed))


def outside_then_nan_reference(home):
    """``reference(stamp)``: rest, out far beyond the workspace and held, NaN amid it."""
    def reference(stamp):
        t = stamp * 1e-9
        if NAN_START <= t < NAN_START + NAN_PERIODS * PERIOD - 1e-12:
            nan = np.full(6, np.nan)
            return nan[:3], nan[:4], nan, nan
        scale, rate, acceleration = _cosine(1.0, t - OUTSIDE_START, MOVE_TIME)
        position = home + scale * OUTSIDE_OFFSET
        angle = scale * OUTSIDE_PITCH
        quaternion = (0.0, math.sin(0.5 * angle), 0.0, math.cos(0.5 * angle))
        twist = np.concatenate([rate * OUTSIDE_OFFSET, [0.0, rate * OUTSIDE_PITCH, 0.0]])
        accel = np.concatenate([acceleration * OUTSIDE_OFFSET,
                                [0.0, acceleration * OUTSIDE_PITCH, 0.0]])
        return position, quaternion, twist, accel
    return reference


@pytest.fixture(scope='module')
def outside_then_nan(tmp_path_factory, platform):
    """One graph for two faults: a reference far outside the workspace (clipped, followed to
    the edge and held there), then a burst of NaN references (the stop).

    The compensator is off (it passes the reference through): on, it winds up against the
    clip (the measured acceleration never follows its command), the controller's integrated
    pose swings metres outside, the clipped pose jumps about the box and the drive's
    velocity limit stops the platform before the NaN burst (a finding for the feedback
    node, measured once: crank speeds to 3.5 rad/s, a velocity_limit stop 0.35 s after the
    reference came to rest outside).
    """
    tmp_path = tmp_path_factory.mktemp('outside_then_nan')
    with GraphRun(tmp_path, 62, 'none', lockstep_timeout=SHORT_LOCKSTEP_TIMEOUT,
                  feedback='off',
                  reference=outside_then_nan_reference(platform.home_position)) as run:
        run.wait_enabled()
        run.wait_sim(NAN_START, 'the far-outside reference')
        run.wait_rest()
        record = run.finish()
    return record, _controller_count(record.diagnostics, 'clipped_references')


def _offset_before_nan(record, platform):
    """True endplate offsets from home between the outside move and the NaN burst [m]."""
    window = (record.true_times >= OUTSIDE_START) & (record.true_times < NAN_START)
    return record.positions[window] - platform.home_position


def _controller_count(diagnostics, key):
    history = diagnostics.get('dynamics_control: loop', ())
    return max((int(values.get(key, 0)) for _, _, values in history), default=0)


def test_reference_far_outside_is_clipped_and_the_platform_stays_in_the_workspace(
        outside_then_nan, platform, limits):
    record, clipped_before_nan = outside_then_nan
    assert clipped_before_nan > 100, clipped_before_nan
    offset = _offset_before_nan(record, platform)
    # The platform runs into the box's edge at the reference's speed (0.7 m/s) and the clip
    # holds the edge with zero twist: it overshoots by the controller's stopping distance
    # (see the strict xfail below). Bounded here so that it cannot grow.
    assert np.max(np.abs(offset)) < platform.workspace_translation + STOPPING_ALLOWANCE, (
        np.max(np.abs(offset), axis=0))
    lower, upper = limits.position_limits
    assert np.max(np.abs(record.crank_angles)) < upper
    stop_instant, values = record.first_stop()
    assert stop_instant is None or stop_instant >= NAN_START, (stop_instant, values)
    print(f'FAULT_TABLE | reference 0.5 m up, 30 deg pitch (far outside) | guard clipped '
          f'{clipped_before_nan} references to the workspace edge, drive stays enabled | '
          f'within the first 1 s diagnostics period | peak offset from home '
          f'{1e3 * np.max(np.abs(offset)):.0f} mm (box {1e3 * platform.workspace_translation:g}'
          f' mm) | enabled (then the NaN burst below) |')


@pytest.mark.xfail(strict=True, reason='WorkspaceGuard.clip_reference clips the pose only '
                   'and zeroes the twist at the edge, so a reference running out at speed '
                   'overshoots the box by the stopping distance (guards.py, not this file)')
def test_a_reference_running_out_at_speed_stops_at_the_workspace_edge(outside_then_nan,
                                                                      platform):
    offset = _offset_before_nan(outside_then_nan[0], platform)
    assert np.max(np.abs(offset)) < platform.workspace_translation + 0.005


def test_nan_reference_burst_stops_the_platform_at_rest(outside_then_nan, limits, drive):
    record, _ = outside_then_nan
    stop_instant, values = record.first_stop(after=NAN_START)
    phase_end = check_invariants(record, limits, drive, stop_instant, values)
    assert values['fault'] == 'command_timeout', values
    last_command = float(record.command_times[record.command_times < stop_instant][-1])
    lateness = stop_instant - (last_command + limits.command_timeout)
    assert lateness <= 2 * PERIOD + 1e-9, lateness
    table_row(f'{NAN_PERIODS} NaN references (pose, twist, accel)',
              f'the feedback node rejects them and no command follows; {values["fault"]}: '
              f'controlled stop, lowered to park ({lateness / PERIOD:+.0f} periods past the '
              'timeout)', NAN_START, record, stop_instant, phase_end, limits)


def test_a_node_clock_that_steps_back_brakes_the_drive(platform, limits):
    """The driver node feeds the drive its own clock (ROS time: the system clock in real
    time). After a step back, every reading is older than the last and refused; the last one
    must then not count as fresh, else the limits are watched on a frozen reading. ROS-free:
    a graph cannot step a node's clock back."""
    drive = MotorDrive(platform, limits, PERIOD)
    home = PlatformKinematics(platform).crank_angles(platform.home_position, np.eye(3))
    start = 100.0
    for step in range(200):
        now = start + step * PERIOD
        drive.joint_state(home, np.zeros(6), now)
        drive.command(np.zeros(6), now)
        if step == 150:
            assert drive.enable(now)[0]
        drive.update(now)
    assert drive.state.value == 'enabled'
    # The clock steps back 10 s; the readings that follow are beyond the hard limit.
    now = start - 10.0
    assert not drive.joint_state(home + 1.5, np.zeros(6), now)
    drive.command(np.zeros(6), now)
    output = drive.update(now)
    assert output.state.value == 'fault' and output.fault == 'joint_state_stale', output
    assert 'clock stepped back' in output.reason
