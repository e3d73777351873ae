"""The whole graph over loopback DDS in lockstep: the seed's steps, and an outside driver."""

import json
import os
from pathlib import Path
import subprocess
import sys
import threading

import numpy as np
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
import yaml

from hinf_accel.design_file import load_design
from hinf_accel.platform_plant import SimulatedPlatformPlant
from parallel_platform.driving.profiles import make_profile
from parallel_platform.model import load_default_platform
from parallel_platform.reference_sampling import hold_between
from platform_nodes.driving_simulator_node import reference_rate

REPO = Path(__file__).resolve().parents[1]
#: Every bringup of this module in turn, on the tester's own domain (make test: 77).
DOMAIN_ID = int(os.environ.get('ROS_DOMAIN_ID', '77'))
BRINGUP_TIMEOUT = 900          # s of wall time; a loaded 2-core machine runs at ~0.1x
PERIOD_NS = 1_000_000
#: The driving simulator's sample rate (its default), and control periods per sample.
REFERENCE_RATE = reference_rate(1000.0)
STEPS = int(round(1000.0 / REFERENCE_RATE))


def _environment(domain_id):
    environment = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                       ROS_DOMAIN_ID=str(domain_id), PYTHONPATH=str(REPO))
    environment.pop('ROS_STATIC_PEERS', None)
    return environment


def _bringup(tmp_path, domain_id, *arguments):
    summary = tmp_path / 'summary.json'
    rrd = tmp_path / 'run.rrd'
    record = tmp_path / 'record.npz'
    process = subprocess.run(
        [sys.executable, '-m', 'platform_graph.bringup', '--mode', 'lockstep',
         '--domain-id', str(domain_id), '--summary-json', str(summary),
         '--record-npz', str(record), '--log-dir', str(tmp_path / 'logs'),
         '--timeout', str(BRINGUP_TIMEOUT - 100), *arguments],
        env=_environment(domain_id), capture_output=True, text=True, timeout=BRINGUP_TIMEOUT)
    logs = ''.join(f'--- {path.name}\n{path.read_text()[-3000:]}'
                   for path in sorted((tmp_path / 'logs').glob('*.log')))
    assert process.returncode == 0, process.stdout + process.stderr + logs
    return json.loads(summary.read_text()), np.load(record), logs, rrd


@pytest.fixture(scope='module')
def seed_steps(tmp_path_factory):
    """Seed steps, 2 s with the compensator on, then 2 s with it switched off at run time."""
    folder = tmp_path_factory.mktemp('seed_steps')
    return _bringup(folder, DOMAIN_ID, '--profile', 'seed_steps', '--duration', '2',
                    '--feedback', 'both', '--rrd', str(folder / 'run.rrd'))


def test_feedback_reduces_the_heave_error_at_least_five_times(seed_steps):
    summary, _, _, _ = seed_steps
    assert summary['mode'] == 'lockstep'
    # Offline Figure 10 on the same design: 1.904 -> 0.100 m/s^2 (19.1x; 0.116 before #18).
    assert summary['rms_error_feedback'] < 0.15, summary
    assert summary['rms_error_off'] > 1.0, summary
    assert summary['rms_error_off'] >= 5.0 * summary['rms_error_feedback'], summary
    assert summary['arrangement'] == 'loop_host'
    assert set(summary['cpu_cores']) >= {'loop_host', 'loop_host.loop', 'driving_simulator'}


def test_imu_through_ros_matches_the_offline_runner(seed_steps):
    """The same reference and design offline: what the graph measured differs by far less
    than the accelerometer noise (0.02 m/s^2 per sample)."""
    _, record, _, _ = seed_steps
    platform = load_default_platform()
    # The graph's reference comes at the driving simulator's rate and its consumers carry
    # each sample on to their 1 kHz stamps (reference_sampling.reference_at): the offline
    # runner gets the same 1 kHz reference through hold_between.
    profile = make_profile('seed_steps', platform.home_position, REFERENCE_RATE)
    count = 1900                      # the feedback-on phase: the profile's first 1.9 s
    samples = [profile.state(index) for index in range(count // STEPS + 1)]
    reference = np.array([state.acceleration for state in
                          hold_between(samples, 1.0 / REFERENCE_RATE, STEPS)[:count]])
    offline = SimulatedPlatformPlant().run_record(
        reference, compensator=load_design(REPO / 'config' / 'acceleration_feedback.yaml')
        .compensator())
    start = 1_000_000_000             # the profile starts at 1 s of sim time (after the tare)
    graph_reference = dict(zip(record['reference_stamps'].tolist(), record['reference']))
    graph_measured = dict(zip(record['measured_stamps'].tolist(), record['measured']))
    np.testing.assert_array_equal(
        np.array([graph_reference[start + index * PERIOD_NS] for index in range(count)]),
        reference)
    # offline.measured[k] is the sample of record period k - 1.
    through_ros = np.array([graph_measured[start + (index - 1) * PERIOD_NS]
                            for index in range(1, count)])
    difference = through_ros - offline.measured[1:count]
    rms = np.sqrt(np.mean(difference ** 2, axis=0))
    assert np.sqrt(np.mean(offline.measured[1:count, 2] ** 2)) > 1.0
    assert np.all(rms[:3] < 0.01), rms
    assert np.all(rms[3:] < 0.02), rms
    assert np.max(np.abs(difference[:, 2])) < 0.05


# -- an outside driver ----------------------------------------------------------------------

class _OutsideDriver:
    """A reference publisher that knows only the documented topics and message types.

    It joins late and publishes at its own rate (README, "The reference rate" and "Two clock
    modes"): a sample every 20 ms from 0.4 s of sim time on, at each /clock tick up to the
    first one at or after the consumers' next stamp (the tick + 1 ms), each with the mean
    acceleration of its period, which the consumers hold to the next sample.
    """

    SAMPLE_PERIOD_NS = 20_000_000
    JOIN_NS = 400_000_000

    def __init__(self, domain_id, heave, turn, axis):
        from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=[], domain_id=domain_id)
        self.node = rclpy.create_node('outside_driver', context=self.context)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.types = (PoseStamped, TwistStamped, AccelStamped)
        self.publishers = [self.node.create_publisher(kind, f'/platform/reference/{name}', qos)
                           for kind, name in zip(self.types, ('pose', 'twist', 'accel'))]
        self.heave, self.turn, self.axis = heave, turn, np.asarray(axis, dtype=float)
        self.next_stamp = self.JOIN_NS
        self.newest_stamp = None
        self.states = []
        self.node.create_subscription(Clock, '/clock', self._on_clock, 10)
        self.node.create_subscription(Odometry, '/platform/state', self._on_state, qos)
        self.home_z = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        executor.add_node(self.node)
        while not self.stop.is_set():
            executor.spin_once(timeout_sec=0.05)
        executor.remove_node(self.node)
        executor.shutdown(timeout_sec=1.0)

    @staticmethod
    def _shape(stamp):
        """At rest until 1.2 s, a cosine move from 0 to 1 over 1 s, then at rest: value and
        its first two time derivatives."""
        t = (stamp * 1e-9 - 1.2)
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        if t >= 1.0:
            return 1.0, 0.0, 0.0
        w = np.pi
        return 0.5 * (1.0 - np.cos(w * t)), 0.5 * w * np.sin(w * t), 0.5 * w * w * np.cos(w * t)

    def _on_state(self, message):
        position, orientation = message.pose.pose.position, message.pose.pose.orientation
        stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        self.states.append((stamp, position.x, position.y, position.z, orientation.x,
                            orientation.y, orientation.z, orientation.w))

    def _on_clock(self, message):
        now = message.clock.sec * 1_000_000_000 + message.clock.nanosec
        while self.newest_stamp is None or self.newest_stamp < now + PERIOD_NS:
            self._publish(self.next_stamp)
            self.newest_stamp = self.next_stamp
            self.next_stamp += self.SAMPLE_PERIOD_NS

    def _publish(self, stamp):
        pose_type, twist_type, accel_type = self.types
        value, rate, _ = self._shape(stamp)
        # The mean acceleration of the sample's period: held to the next sample, it reaches
        # that sample's twist.
        second = (self._shape(stamp + self.SAMPLE_PERIOD_NS)[1] - rate) \
            / (self.SAMPLE_PERIOD_NS * 1e-9)
        pose, twist, accel = pose_type(), twist_type(), accel_type()
        for message in (pose, twist, accel):
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp,
                                                                            1_000_000_000)
            message.header.frame_id = 'base'
        pose.pose.position.z = self.home_z + self.heave * value
        twist.twist.linear.z = self.heave * rate
        accel.accel.linear.z = self.heave * second
        # A turn by `turn * value` about the fixed base axis: the unit quaternion
        # (axis sin(angle/2), cos(angle/2)) of REP 103, the rate and its derivative along it.
        half = 0.5 * self.turn * value
        orientation = pose.pose.orientation
        orientation.x, orientation.y, orientation.z = self.axis * np.sin(half)
        orientation.w = np.cos(half)
        twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z = (
            self.axis * self.turn * rate)
        accel.accel.angular.x, accel.accel.angular.y, accel.accel.angular.z = (
            self.axis * self.turn * second)
        for publisher, message in zip(self.publishers, (pose, twist, accel)):
            publisher.publish(message)

    def close(self):
        self.stop.set()
        self.thread.join(5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def test_an_outside_node_drives_the_platform_through_the_documented_topics(tmp_path):
    """The driver reads the home height from the YAML and knows nothing else of the package:
    it writes its pose by the message definitions (REP 103 quaternion, x y z w) and reads the
    platform's forward-kinematics pose the same way, so a component order or a rotation
    direction that the package got wrong on both sides shows here."""
    document = yaml.safe_load((REPO / 'config' / 'platform.yaml').read_text())
    axis = np.array([1.0, -2.0, 2.0]) / 3.0          # roll, pitch and yaw together
    driver = _OutsideDriver(DOMAIN_ID, heave=0.03, turn=np.radians(2.0), axis=axis)
    driver.home_z = float(document['platform']['home_position'][2])
    try:
        # Compensator off: the pose through the plain graph (test_graph_feedback_pose.py
        # drives a rise with the compensator on).
        summary, record, logs, _ = _bringup(tmp_path, DOMAIN_ID, '--profile', 'none',
                                            '--duration', '2', '--feedback', 'off')
    finally:
        driver.close()
    states = np.array(driver.states)
    assert len(states), logs
    late = states[states[:, 0] > 2.6e9]
    assert len(late) > 100, logs
    # 3 cm up and at rest again: the FK height within 1 mm of the target, no sideways drift.
    np.testing.assert_allclose(late[:, 3], driver.home_z + 0.03, atol=1e-3)
    assert np.max(np.abs(late[:, 1:3])) < 1e-3
    # Turned by 2 deg about the axis: the quaternion (axis sin 1 deg, cos 1 deg), either sign.
    quaternions = late[:, 4:8] * np.sign(late[:, 7:8])
    expected = np.concatenate([axis * np.sin(np.radians(1.0)), [np.cos(np.radians(1.0))]])
    np.testing.assert_allclose(quaternions, np.tile(expected, (len(late), 1)), atol=5e-4)
    assert summary['rms_error_off'] < 0.2, summary


def test_the_bringup_recording_verifies_and_holds_the_documented_entities(seed_steps):
    """``rerun rrd verify`` on the bringup's own recording, then its entity paths."""
    import re
    _, _, logs, rrd = seed_steps
    rerun = Path(sys.executable).parent / 'rerun'
    environment = dict(os.environ, CI='1')     # the CLI's usage analytics stay off
    verified = subprocess.run([str(rerun), 'rrd', 'verify', str(rrd)], capture_output=True,
                              text=True, timeout=120, env=environment)
    assert verified.returncode == 0, verified.stdout + verified.stderr + logs
    printed = subprocess.run([str(rerun), 'rrd', 'print', str(rrd)], capture_output=True,
                             text=True, timeout=120, env=environment)
    assert printed.returncode == 0, printed.stderr[-2000:]
    paths = set(re.findall(r' - (/\S+) - data columns', printed.stdout))
    expected = {'/world/platform/endplate', '/world/platform/base',
                '/world/platform/leg_0/crank', '/world/platform/leg_5/rod',
                '/plots/accel/heave/measured', '/plots/accel/heave/desired',
                '/plots/accel/heave/reference'}
    assert expected <= paths, sorted(expected - paths)
