"""Bad input to the nodes: one-line errors for bad parameters, files and designs; malformed
messages rejected with a rate-limited warning while the node runs on."""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from geometry_msgs.msg import AccelStamped
import numpy as np
import pytest
import rclpy
from sensor_msgs.msg import Imu, JointState
import yaml

from platform_nodes import conversions, interface
from platform_nodes.runtime import ParameterError, ParameterSpec
from platform_nodes.stamps import StampedBuffer

REPO = Path(__file__).resolve().parents[1]
NAMES = interface.ACTUATOR_JOINT_NAMES


def _environment(domain_id):
    environment = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                       ROS_DOMAIN_ID=str(domain_id), PYTHONPATH=str(REPO))
    environment.pop('ROS_STATIC_PEERS', None)
    return environment


# -- conversions (no ROS context needed) ----------------------------------------------------

def test_stamps_are_exact_integers():
    for nanoseconds in (0, 1, 999_999_999, 1_000_000_000, 1_797_320_477_009_381_082):
        assert conversions.stamp_ns(conversions.time_msg(nanoseconds)) == nanoseconds


def test_joint_vector_orders_by_name_and_rejects_bad_arrays():
    message = conversions.joint_state_msg(0, NAMES[::-1], position=np.arange(6.0))
    np.testing.assert_array_equal(conversions.joint_vector(message, 'position', NAMES),
                                  np.arange(6.0)[::-1])
    bad = [conversions.joint_state_msg(0, NAMES, position=np.arange(5.0)),
           conversions.joint_state_msg(0, NAMES, position=[0, 0, float('nan'), 0, 0, 0]),
           conversions.joint_state_msg(0, NAMES, position=[0, 0, float('inf'), 0, 0, 0]),
           conversions.joint_state_msg(0, NAMES, position=[0, 0, -1e308, 0, 0, 0]),
           conversions.joint_state_msg(0, list(NAMES[:5]) + ['elbow'], position=np.zeros(6)),
           conversions.joint_state_msg(0, NAMES[:5], position=np.zeros(5))]
    for message in bad:
        with pytest.raises(conversions.MessageRejected):
            conversions.joint_vector(message, 'position', NAMES)


def test_pose_round_trip_and_quaternion_check():
    import pinocchio as pin
    rotation = pin.exp3(np.array([0.1, -0.2, 0.3]))
    message = conversions.pose_msg(5, 'base', [0.1, 0.2, 0.8], rotation)
    position, back = conversions.pose_arrays(message)
    np.testing.assert_allclose(position, [0.1, 0.2, 0.8])
    np.testing.assert_allclose(back, rotation, atol=1e-12)
    message.pose.orientation.w = 3.0
    with pytest.raises(conversions.MessageRejected, match='norm'):
        conversions.pose_arrays(message)


def test_imu_and_accel_reject_non_finite_values():
    message = conversions.imu_msg(0, 'imu', [0.0, 0.0, 9.81], [0.0, 0.0, 0.0])
    force, rate = conversions.imu_vectors(message)
    np.testing.assert_array_equal(force, [0.0, 0.0, 9.81])
    message.angular_velocity.y = float('nan')
    with pytest.raises(conversions.MessageRejected):
        conversions.imu_vectors(message)
    accel = conversions.accel_msg(0, 'base', np.arange(6.0))
    np.testing.assert_array_equal(conversions.accel_vector(accel), np.arange(6.0))
    accel.accel.angular.z = float('-inf')
    with pytest.raises(conversions.MessageRejected):
        conversions.accel_vector(accel)


def test_parameter_spec_names_the_parameter_and_its_range():
    spec = ParameterSpec('rate_hz', 1000.0, 'control rate', bounds=(50.0, 2000.0))
    spec.check(50.0)
    with pytest.raises(ParameterError, match=r"'rate_hz'.*\[50, 2000\]"):
        spec.check(2000.5)
    choice = ParameterSpec('executor', 'serial', 'executor', choices=('serial', 'pool'))
    with pytest.raises(ParameterError, match="'executor'.*'serial', 'pool'"):
        choice.check('gpu')
    vector = ParameterSpec('amplitude', [0.0] * 6, 'per axis', bounds=(-1.0, 1.0), length=6)
    with pytest.raises(ParameterError, match='6 expected'):
        vector.check([0.0] * 5)


def test_every_loop_node_takes_the_control_rate_declared_once():
    """rate_hz defaults to config/dynamic_control.yaml's rate (read here with PyYAML alone)."""
    import importlib
    from platform_nodes.runtime import control_rate_hz, declare_parameters
    declared = yaml.safe_load((REPO / 'config' / 'dynamic_control.yaml').read_text())
    for module in ('platform_simulator_node', 'motor_driver_node', 'dynamics_control_node',
                   'acceleration_feedback_node', 'driving_simulator_node', 'rerun_logger_node'):
        specs = importlib.import_module(f'platform_nodes.{module}').PARAMETERS
        assert [spec.default for spec in specs if spec.name == 'rate_hz'] == [control_rate_hz]
    for name in ('nodes.yaml', 'rerun_logger_node.yaml'):
        for node, section in yaml.safe_load((REPO / 'config' / name).read_text()).items():
            assert 'rate_hz' not in section['ros__parameters'], f'{name}: {node} restates it'
    context = rclpy.Context()
    rclpy.init(context=context, args=[], domain_id=43)
    try:
        node = rclpy.create_node('rate_probe', context=context)
        spec = ParameterSpec('rate_hz', control_rate_hz, 'control rate', bounds=(50.0, 2000.0))
        values = declare_parameters(node, [spec])
        assert values['rate_hz'] == float(declared['dynamic_control']['rate'])
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_stamped_buffer_exact_and_latest():
    buffer = StampedBuffer(capacity=4)
    for stamp in (30, 10, 20, 40, 50):
        buffer.add(stamp, stamp * 2)
    assert buffer.stamps == [20, 30, 40, 50]
    assert buffer.get(30) == 60 and buffer.get(10) is None
    assert buffer.at_or_before(45) == 80 and buffer.at_or_before(5) is None
    assert buffer.latest() == (50, 100)


# -- start-up errors: one line, the parameter named, exit 2 ---------------------------------

def _start(module, *ros_arguments, domain_id=41):
    return subprocess.run([sys.executable, '-m', module, '--ros-args', *ros_arguments],
                          env=_environment(domain_id), capture_output=True, text=True,
                          timeout=120)


def _one_line_error(process, *fragments):
    assert process.returncode == 2, process.stdout + process.stderr
    lines = [line for line in process.stderr.splitlines()
             if line.strip() and not line.startswith('[ERROR] [') and 'rcl' not in line[:20]]
    assert len(lines) == 1, process.stderr
    assert 'Traceback' not in process.stderr, process.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


CONTROL = 'platform_nodes.dynamics_control_node'
FEEDBACK = 'platform_nodes.acceleration_feedback_node'


@pytest.mark.parametrize('arguments, fragments', [
    (('-p', 'rate_hz:=fast'), ("'rate_hz'", 'STRING', '[50, 2000]')),
    (('-p', 'rate_hz:=1e6'), ("'rate_hz'", 'out of range', '[50, 2000]')),
    (('-p', 'executor:=gpu'), ("'executor'", "'serial'")),
    (('-p', 'initial_position:=[0.0, 0.8]'), ("'initial_position'", '3 values')),
    (('-p', 'rate_hz'), ('invalid --ros-args', 'rate_hz')),
])
def test_a_bad_parameter_is_named_in_one_line(arguments, fragments):
    _one_line_error(_start(CONTROL, *arguments), *fragments)


def test_a_bad_yaml_value_is_named_in_one_line(tmp_path):
    parameters = tmp_path / 'bad.yaml'
    parameters.write_text(yaml.safe_dump({'dynamics_control': {'ros__parameters': {
        'acceleration_source': 'joystick'}}}))
    _one_line_error(_start(CONTROL, '--params-file', str(parameters)),
                    "'acceleration_source'", "'feedback', 'reference'")


def test_a_missing_design_file_is_named_in_one_line():
    _one_line_error(_start(FEEDBACK, '-p', 'design_file:=/nonexistent/design.yaml'),
                    "'design_file'", '/nonexistent/design.yaml')


def test_a_design_for_another_rate_is_refused(tmp_path):
    document = yaml.safe_load((REPO / 'config' / 'acceleration_feedback.yaml').read_text())
    design = tmp_path / 'design_500hz.yaml'
    document['dt'], document['control_rate_hz'] = 0.002, 500.0
    design.write_text(yaml.safe_dump(document))
    _one_line_error(_start(FEEDBACK, '-p', f'design_file:={design}'), "'rate_hz'",
                    '1000 Hz', '500 Hz')


def test_a_bad_platform_file_is_named_in_one_line(tmp_path):
    document = yaml.safe_load((REPO / 'config' / 'platform.yaml').read_text())
    document['platform']['home_position'] = [0.0, 0.0]
    platform = tmp_path / 'platform.yaml'
    platform.write_text(yaml.safe_dump(document))
    _one_line_error(_start(CONTROL, '-p', f'platform_file:={platform}'), 'home_position')


# -- malformed messages: rejected, counted, the node runs on --------------------------------

def test_malformed_messages_are_rejected_and_the_node_keeps_running():
    from diagnostic_msgs.msg import DiagnosticArray
    domain_id = 42
    process = subprocess.Popen([sys.executable, '-m', CONTROL], env=_environment(domain_id),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    context = rclpy.Context()
    rclpy.init(context=context, args=[], domain_id=domain_id)
    node = rclpy.create_node('fuzzer', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    diagnostics = []
    node.create_subscription(DiagnosticArray, interface.DIAGNOSTICS,
                             lambda message: diagnostics.extend(
                                 status for status in message.status
                                 if status.name == 'dynamics_control: loop'), 10)
    joints = node.create_publisher(JointState, interface.JOINT_STATES, interface.SENSOR_QOS)
    commands = node.create_publisher(AccelStamped, interface.ACCEL_COMMAND,
                                     interface.CONTROL_QOS)
    imu = node.create_publisher(Imu, interface.IMU, interface.SENSOR_QOS)
    rng = np.random.default_rng(11)
    try:
        deadline = time.monotonic() + 90.0
        while joints.get_subscription_count() < 1 or commands.get_subscription_count() < 1:
            executor.spin_once(timeout_sec=0.1)
            assert time.monotonic() < deadline, 'the node did not subscribe'
            assert process.poll() is None, process.communicate()
        sent = 0
        for index in range(300):
            values = rng.normal(size=6)
            values[rng.integers(6)] = (float('nan'), float('inf'))[index % 2]
            joints.publish(conversions.joint_state_msg(index, NAMES, position=values))
            joints.publish(conversions.joint_state_msg(index, NAMES, position=values[:4]))
            joints.publish(conversions.joint_state_msg(index, ['a', 'b', 'c', 'd', 'e', 'f'],
                                                       position=np.zeros(6)))
            accel = conversions.accel_msg(index, 'base', rng.normal(size=6))
            accel.accel.linear.x = float('nan')
            commands.publish(accel)
            imu.publish(Imu())
            sent += 4
            executor.spin_once(timeout_sec=0.0)
        counted, settled_since = 0, time.monotonic()
        deadline = time.monotonic() + 30.0
        # Until the count has not moved for 2.5 s (two diagnostics periods), within a bound.
        while time.monotonic() < deadline and (
                counted < 100 or time.monotonic() - settled_since < 2.5):
            executor.spin_once(timeout_sec=0.2)
            for status in diagnostics:
                values = {item.key: item.value for item in status.values}
                value = int(values.get('rejected_messages', 0))
                if value > counted:
                    counted, settled_since = value, time.monotonic()
            assert process.poll() is None, process.communicate()
        # Every stream here keeps the last samples only (a late sample is useless to a
        # control loop), so under load a burst overflows the node's queues: 263 of the 300
        # reliable ones were seen to arrive while another test suite loaded the machine.
        # Every one that arrived was rejected and counted, and none stopped the node.
        assert 100 <= counted <= sent, (counted, sent)
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=context)
        process.send_signal(signal.SIGINT)
        try:
            _, stderr = process.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            _, stderr = process.communicate()
    assert process.returncode == 0, stderr
    warnings = [line for line in stderr.splitlines() if 'rejected a message' in line]
    assert 1 <= len(warnings) <= 20, len(warnings)
    assert 'Traceback' not in stderr
