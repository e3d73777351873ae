"""The loop host as a user meets it: one-line parameter errors, a ROS side that dies
mid-motion ending in the controlled stop, and a clean shutdown (no process, no segment)."""

import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import SetBool
import yaml

REPO = Path(__file__).resolve().parents[1]
HOME_Z = float(yaml.safe_load((REPO / 'config' / 'platform.yaml').read_text())
               ['platform']['home_position'][2])


def _environment(domain_id):
    environment = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                       ROS_DOMAIN_ID=str(domain_id), PYTHONPATH=str(REPO))
    environment.pop('ROS_STATIC_PEERS', None)
    return environment


def _loop_host(domain_id, log, *parameters):
    command = [sys.executable, '-m', 'platform_nodes.loop_host', '--ros-args', '--params-file',
               str(REPO / 'config' / 'nodes.yaml'), '-p', 'dynamics_control:executor:=fused']
    for parameter in parameters:
        command += ['-p', parameter]
    return subprocess.Popen(command, env=_environment(domain_id), stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)


def _loops(parent):
    """``[(pid, shared-memory segment)]`` of the loop processes started by ``parent``."""
    from platform_graph.summary import descendant_pids
    found = []
    for pid in descendant_pids(parent):
        try:
            words = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        if b'platform_loop.process' in words:
            found.append((pid, words[words.index(b'--exchange') + 1].decode()))
    return found


def _wait_gone(pid, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not os.path.exists(f'/proc/{pid}'):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize('parameter, named', [
    ('loop_host:publish_rate_hz:=300.0', "'publish_rate_hz'"),
    ('loop_host:arrangement:=fibre', "'arrangement'"),
    ('motor_driver:rate_hz:=500.0', "'rate_hz'"),
    ('dynamics_control:executor:=gpu', "'executor'"),
])
def test_a_bad_parameter_stops_the_loop_host_with_one_line(tmp_path, parameter, named):
    log_path = tmp_path / 'loop_host.log'
    with open(log_path, 'w') as log:
        process = _loop_host(61, log, parameter)
        code = process.wait(120)
    text = log_path.read_text()
    assert code == 2, text
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1 and named in lines[0] and 'Traceback' not in text, text


class _Operator:
    """An outside node: references on the documented topics, the enable service."""

    def __init__(self, domain_id):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=[], domain_id=domain_id)
        self.node = rclpy.create_node('operator', context=self.context)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.publishers = [self.node.create_publisher(kind, f'/platform/reference/{name}', qos)
                           for kind, name in ((PoseStamped, 'pose'), (TwistStamped, 'twist'),
                                              (AccelStamped, 'accel'))]
        self.enable = self.node.create_client(SetBool, '/motor_driver/enable')
        self.diagnostics = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      10)
        self.heave_velocity = 0.0
        self.height = 0.0
        self.stop = threading.Event()
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.node.create_timer(0.01, self._publish)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def _on_diagnostics(self, message):
        for status in message.status:
            self.diagnostics[status.name] = {item.key: item.value for item in status.values}

    def _publish(self):
        stamp = self.node.get_clock().now().nanoseconds
        self.height += 0.01 * self.heave_velocity
        pose, twist, accel = PoseStamped(), TwistStamped(), AccelStamped()
        for message in (pose, twist, accel):
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp, 10 ** 9)
            message.header.frame_id = 'base'
        pose.pose.position.z = HOME_Z + self.height
        pose.pose.orientation.w = 1.0
        twist.twist.linear.z = self.heave_velocity
        for publisher, message in zip(self.publishers, (pose, twist, accel)):
            publisher.publish(message)

    def call_enable(self, timeout):
        deadline = time.monotonic() + timeout
        message = 'no answer'
        while time.monotonic() < deadline:
            if self.enable.wait_for_service(timeout_sec=1.0):
                done = threading.Event()
                future = self.enable.call_async(SetBool.Request(data=True))
                future.add_done_callback(lambda _: done.set())
                if done.wait(5.0):
                    response = future.result()
                    if response is None:
                        message = f'no response ({future.exception()!r})'
                    elif response.success:
                        return True, response.message
                    else:
                        message = response.message
            time.sleep(0.2)
        return False, message

    def close(self):
        self.stop.set()
        self.thread.join(5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _enabled_and_moving(domain_id, log):
    # The drives' own watchdog is the stall test's (test_loop_runner); here, on a machine
    # that may be loaded, it must not pre-empt the stop that this test is about.
    host = _loop_host(domain_id, log, 'loop_host:mode:=realtime',
                      'loop_host:hardware_command_timeout_s:=0.5')
    operator = _Operator(domain_id)
    try:
        ok, message = operator.call_enable(90.0)
        assert ok, message
        operator.heave_velocity = 0.02            # 2 cm/s up: the platform is moving
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and float(operator.diagnostics.get(
                'loop_host: loop', {}).get('cycles', 0)) < 500:
            time.sleep(0.1)
        time.sleep(0.5)
        loops = _loops(host.pid)
        assert len(loops) == 1
        pid, segment = loops[0]
        assert os.path.exists(f'/dev/shm/{segment}')
        return host, operator, pid, segment
    except BaseException:
        operator.close()
        host.kill()
        raise


def test_the_ros_side_killed_mid_motion_ends_in_the_controlled_stop(tmp_path):
    log_path = tmp_path / 'loop_host.log'
    with open(log_path, 'w') as log:
        host, operator, loop, segment = _enabled_and_moving(62, log)
        try:
            os.kill(host.pid, signal.SIGKILL)
            host.wait(10)
            # On its own now: it lowers the platform to the park pose, then exits.
            assert _wait_gone(loop, 60.0), log_path.read_text()
        finally:
            operator.close()
    text = log_path.read_text()
    exits = [line for line in text.splitlines() if line.startswith('loop: exited')]
    assert len(exits) == 1, text
    assert 'parked' in exits[0] and ('ROS side' in exits[0] or 'shutdown' in exits[0]), text
    assert not os.path.exists(f'/dev/shm/{segment}'), text


def test_a_signal_stops_the_loop_host_cleanly(tmp_path):
    log_path = tmp_path / 'loop_host.log'
    with open(log_path, 'w') as log:
        host, operator, loop, segment = _enabled_and_moving(63, log)
        try:
            host.send_signal(signal.SIGINT)
            code = host.wait(60)
        finally:
            operator.close()
    text = log_path.read_text()
    assert code == 0, text
    assert not os.path.exists(f'/proc/{loop}'), text
    exits = [line for line in text.splitlines() if line.startswith('loop: exited')]
    assert len(exits) == 1 and 'parked' in exits[0], text
    assert 'Traceback' not in text, text
    assert not os.path.exists(f'/dev/shm/{segment}'), text
