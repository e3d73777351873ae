"""The Rerun logger over real loopback DDS: a valid .rrd with the documented entities."""

import os
from pathlib import Path
import re
import signal
import socket
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
import rerun_cli
from sensor_msgs.msg import Imu, JointState

from hinf_accel.two_dof import desired_acceleration
from parallel_platform.kinematics import PlatformKinematics
from parallel_platform.model import load_default_platform
from platform_nodes import conversions, interface
from platform_nodes.rerun_logger_node import AXES, RerunLoggerNode
from platform_nodes.runtime import diagnostic_array, OK, parameter_overrides

#: This file's own DDS domain (the suite's other tests use other ids).
DOMAIN_ID = 83
#: Bounds on every wait [s]: generous, a loaded 2-core CI machine imports slowly.
START_TIMEOUT = 90.0
STOP_TIMEOUT = 120.0     # s; a loaded two-core machine was seen to need more than 30
#: The ``rerun`` CLI that ships in the rerun-sdk wheel (``.venv/bin/rerun`` runs this binary).
RERUN = Path(rerun_cli.__file__).parent / 'rerun'
CONFIG = Path(__file__).resolve().parents[1] / 'config'
TOPICS = (interface.REFERENCE_ACCEL, interface.ACCEL_COMMAND, interface.MEASURED_ACCEL,
          interface.IMU, interface.JOINT_STATES, interface.TORQUE_COMMAND,
          interface.MOTOR_TORQUES, interface.STATE, interface.TRUE_STATE)


def _environment():
    environment = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                       ROS_DOMAIN_ID=str(DOMAIN_ID), PYTHONUNBUFFERED='1')
    environment.pop('ROS_STATIC_PEERS', None)
    return environment


def _logger_command(*parameters, params_file=None):
    command = [sys.executable, '-m', 'platform_nodes.rerun_logger_node', '--ros-args']
    if params_file is not None:
        command += ['--params-file', str(params_file)]
    for parameter in parameters:
        command += ['-p', parameter]
    return command


def _rerun(*arguments):
    """The wheel's ``rerun`` CLI (bounded); ``CI`` keeps its analytics off."""
    return subprocess.run([str(RERUN), *arguments], capture_output=True, text=True,
                          timeout=120, env=dict(os.environ, CI='1'))


def _topic_key(topic):
    return 'received_' + topic.strip('/').replace('/', '_')


class _Feeder:
    """A test node publishing one sample of every documented stream per round."""

    def __init__(self, context):
        self.node = rclpy.create_node('rerun_logger_feeder', context=context)
        qos = interface.CONTROL_QOS
        self.publishers = {topic: self.node.create_publisher(kind, topic, qos) for topic, kind in (
            (interface.REFERENCE_ACCEL, AccelStamped), (interface.ACCEL_COMMAND, AccelStamped),
            (interface.MEASURED_ACCEL, AccelStamped), (interface.IMU, Imu),
            (interface.JOINT_STATES, JointState), (interface.TORQUE_COMMAND, JointState),
            (interface.MOTOR_TORQUES, JointState), (interface.STATE, Odometry),
            (interface.TRUE_STATE, Odometry))}
        self.diagnostics = self.node.create_publisher(DiagnosticArray, interface.DIAGNOSTICS,
                                                      10)
        self.logger_status = None
        self.node.create_subscription(DiagnosticArray, interface.DIAGNOSTICS,
                                      self._on_diagnostics, 10)
        self.platform = load_default_platform()
        self.kinematics = PlatformKinematics(self.platform)
        self.names = interface.ACTUATOR_JOINT_NAMES

    def _on_diagnostics(self, message):
        for status in message.status:
            if status.name.startswith('rerun_logger'):
                self.logger_status = {pair.key: pair.value for pair in status.values}

    def publish_round(self, k):
        """Publish sample ``k`` (1 ms apart) of every stream: a slow heave and roll."""
        stamp = 1_000_000_000 + k * 1_000_000
        t = k * 1e-3
        accel = np.array([0.0, 0.0, 0.5 * np.sin(5.0 * t), 0.1 * np.cos(5.0 * t), 0.0, 0.0])
        position = self.platform.home_position + [0.0, 0.0, -0.02 * np.sin(5.0 * t)]
        angle = 0.02 * np.sin(5.0 * t)
        rotation = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(angle), -np.sin(angle)],
                             [0.0, np.sin(angle), np.cos(angle)]])
        angles = self.kinematics.crank_angles(position, rotation)
        base, endplate = interface.BASE_FRAME, interface.ENDPLATE_FRAME
        publish = {topic: publisher.publish for topic, publisher in self.publishers.items()}
        publish[interface.REFERENCE_ACCEL](conversions.accel_msg(stamp, base, accel))
        publish[interface.ACCEL_COMMAND](conversions.accel_msg(stamp, base, 1.1 * accel))
        publish[interface.MEASURED_ACCEL](conversions.accel_msg(stamp, base, 0.9 * accel))
        publish[interface.IMU](conversions.imu_msg(stamp, interface.IMU_FRAME,
                                                   [0.0, 0.0, 9.81 + accel[2]], accel[3:]))
        publish[interface.JOINT_STATES](conversions.joint_state_msg(
            stamp, self.names, position=angles, velocity=np.zeros(6)))
        publish[interface.TORQUE_COMMAND](conversions.joint_state_msg(
            stamp, self.names, effort=np.full(6, 400.0)))
        publish[interface.MOTOR_TORQUES](conversions.joint_state_msg(
            stamp, self.names, effort=np.full(6, 399.0)))
        for topic in (interface.STATE, interface.TRUE_STATE):
            publish[topic](conversions.odometry_msg(stamp, base, endplate, position, rotation,
                                                    np.zeros(6)))
        if k % 10 == 0:
            self.diagnostics.publish(diagnostic_array(stamp, [(
                'dynamics_control: loop', OK, 'running',
                {'rate_hz': 1000.0, 'execution_ms_p50': 0.35, 'deadline_miss_fraction': 0.0,
                 'latency_ms_p99': 1.2, 'executor': 'serial'})]))

    def all_matched(self):
        return all(publisher.get_subscription_count() > 0
                   for publisher in self.publishers.values())

    def logger_has_everything(self):
        status = self.logger_status
        return status is not None and all(
            int(status.get(_topic_key(topic), '0')) > 0 for topic in
            TOPICS + (interface.DIAGNOSTICS,)) and int(status.get('logged_rows', '0')) > 0


@pytest.fixture
def ros_context():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


def _stop(process):
    """SIGINT, bounded wait, then kill; the return code."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=STOP_TIMEOUT)
            pytest.fail('the logger did not stop within its bound after SIGINT')
    return process.returncode


def _entity_columns(rrd):
    """``{entity path: set of 'Archetype:component'}`` from ``rerun rrd print``."""
    printed = _rerun('rrd', 'print', str(rrd))
    assert printed.returncode == 0, printed.stderr[-2000:]
    columns = {}
    for path, names in re.findall(r' - (/\S+) - data columns: \[([^\]]*)\]', printed.stdout):
        columns.setdefault(path, set()).update(names.split())
    return columns


def _feed_logger(ros_context, log_path, *parameters, params_file=None):
    """Run the logger on a synthetic stream until it reports every topic, stop it; its log."""
    log = open(log_path, 'w')
    process = subprocess.Popen(_logger_command(*parameters, params_file=params_file),
                               env=_environment(), stdout=log, stderr=subprocess.STDOUT)
    feeder = _Feeder(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(feeder.node)
    try:
        deadline = time.monotonic() + START_TIMEOUT
        while not feeder.all_matched():
            assert process.poll() is None, log_path.read_text()
            assert time.monotonic() < deadline, 'the logger never subscribed'
            executor.spin_once(timeout_sec=0.05)
        k = 0
        # Until the logger says (on /diagnostics) that it received every stream; at least 50
        # rounds so that decimation and the G_D filter run on a few samples.
        while k < 50 or not feeder.logger_has_everything():
            assert process.poll() is None, log_path.read_text()
            assert time.monotonic() < deadline, f'logger status: {feeder.logger_status}'
            feeder.publish_round(k)
            k += 1
            executor.spin_once(timeout_sec=0.01)
    finally:
        code = _stop(process)
        log.close()
        executor.shutdown(timeout_sec=1.0)
        feeder.node.destroy_node()
    output = log_path.read_text()
    assert code == 0, output
    assert 'rows logged' in output
    return output


def test_rrd_from_a_synthetic_stream_verifies_and_holds_the_entities(tmp_path, ros_context):
    rrd = tmp_path / 'out' / 'run.rrd'
    _feed_logger(ros_context, tmp_path / 'logger.log', f'rrd_path:={rrd}',
                 f'blueprint_path:={tmp_path / "run.rbl"}', 'decimation:=2',
                 'flush_period_s:=0.05', params_file=CONFIG / 'rerun_logger_node.yaml')
    verified = _rerun('rrd', 'verify', str(rrd))
    assert verified.returncode == 0, verified.stdout + verified.stderr
    columns = _entity_columns(rrd)
    paths = set(columns)
    expected = {'/world', '/world/platform/base', '/world/platform/endplate',
                '/world/platform/true_endplate', '/plots/joints/angle',
                '/plots/joints/velocity', '/plots/torque/command', '/plots/torque/motor',
                '/plots/imu/specific_force', '/timing/dynamics_control_loop/rate_hz',
                '/timing/dynamics_control_loop/execution_ms_p50',
                '/timing/dynamics_control_loop/latency_ms_p99'}
    expected |= {f'/world/platform/leg_{index}/{part}' for index in range(6)
                 for part in ('crank', 'rod')}
    expected |= {f'/plots/accel/{axis}/{leaf}' for axis in AXES
                 for leaf in ('reference', 'desired', 'command', 'measured')}
    assert expected <= paths, sorted(expected - paths)
    # The live parts are really logged (a static value would shadow them).
    for index in range(6):
        for part in ('crank', 'rod'):
            assert 'LineStrips3D:strips' in columns[f'/world/platform/leg_{index}/{part}']
    assert 'Transform3D:translation' in columns['/world/platform/endplate']
    assert 'Scalars:scalars' in columns['/plots/accel/heave/desired']
    verbose = _rerun('rrd', 'print', '-vv', '--entity', '/plots/accel/heave/measured', str(rrd))
    assert 'index_name: ros_time' in verbose.stdout
    assert '/viewport' in paths, 'no blueprint in the recording'
    assert (tmp_path / 'run.rbl').stat().st_size > 0


@pytest.mark.parametrize('url', ['rerun+http://10.1.2.3:9876/proxy',
                                 'rerun+http://example.com:9876/proxy'])
def test_non_loopback_connect_is_refused_with_one_line_and_exit_2(url):
    _assert_refused(_logger_command(f'connect:={url}'), 'connect')


@pytest.mark.parametrize('parameter, name', [('design_file:=/nonexistent/design.yaml',
                                              'design_file'),
                                             ('decimation:=0', 'decimation')])
def test_bad_parameters_are_refused_with_one_line_and_exit_2(tmp_path, parameter, name):
    _assert_refused(_logger_command(f'rrd_path:={tmp_path / "x.rrd"}', parameter), name)


def _assert_refused(command, name):
    result = subprocess.run(command, env=_environment(), capture_output=True, text=True,
                            timeout=START_TIMEOUT)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"RerunLoggerNode: parameter '{name}':"), lines[0]


def test_g_d_reference_matches_the_offline_zero_order_hold_filter(tmp_path):
    """Online G_D, also across lost samples, equals ``step_test.desired_acceleration``."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    node = RerunLoggerNode(context=context, parameter_overrides=parameter_overrides(
        rrd_path=str(tmp_path / 'filter.rrd')))
    try:
        dt = 1e-3
        count = 400
        rng = np.random.default_rng(8)
        reference = np.repeat(rng.normal(size=(count // 20, 6)), 20, axis=0)
        expected = desired_acceleration(reference, dt, node.bandwidths)
        kept = np.ones(count, dtype=bool)
        kept[[37, 38, 39, 150, 301]] = False        # lost samples: the input is held
        held = reference.copy()
        for index in np.flatnonzero(~kept):
            held[index] = held[index - 1]
        expected_held = desired_acceleration(held, dt, node.bandwidths)
        outputs = [node._filter(1_000_000 * k, reference[k]) for k in range(count)]
        np.testing.assert_allclose(np.array(outputs), expected, rtol=0, atol=1e-12)
        node._gd_state[:] = 0.0
        node._gd_stamp = None
        outputs = [node._filter(1_000_000 * k, reference[k]) for k in np.flatnonzero(kept)]
        np.testing.assert_allclose(np.array(outputs), expected_held[kept], rtol=0, atol=1e-12)
        assert node._filter(1_000_000 * (count - 1), reference[-1]) is None   # a repeat
        # After a gap of seconds the filter restarts at the held input's steady state (unit
        # DC gain): the output is that input.
        after_gap = node._filter(1_000_000 * (count - 1) + 5_000_000_000, np.zeros(6))
        np.testing.assert_allclose(after_gap, reference[-1], rtol=0, atol=1e-9)
    finally:
        node.close()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _free_port():
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def test_connect_streams_to_a_loopback_grpc_server(tmp_path, ros_context):
    """``connect`` to a Rerun gRPC server on 127.0.0.1 (the CLI saving what it receives)."""
    port = _free_port()
    received = tmp_path / 'received.rrd'
    server_log = open(tmp_path / 'server.log', 'w')
    server = subprocess.Popen([str(RERUN), '--bind', '127.0.0.1', '--port', str(port),
                               '--save', str(received)], env=dict(os.environ, CI='1'),
                              stdout=server_log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + START_TIMEOUT
        while not _listening(port):
            assert server.poll() is None, (tmp_path / 'server.log').read_text()
            assert time.monotonic() < deadline, 'the Rerun server never listened'
            time.sleep(0.1)
        _feed_logger(ros_context, tmp_path / 'logger.log',
                     f'connect:=rerun+http://127.0.0.1:{port}/proxy', 'decimation:=1',
                     'flush_period_s:=0.05')
    finally:
        _stop(server)
        server_log.close()
    paths = set(_entity_columns(received))
    assert {'/world/platform/endplate', '/world/platform/leg_0/crank',
            '/plots/accel/heave/desired', '/plots/accel/heave/measured'} <= paths, sorted(paths)


def _listening(port):
    try:
        with socket.create_connection(('127.0.0.1', port), timeout=0.2):
            return True
    except OSError:
        return False
