"""Fuzz every subscribed topic of the lockstep graph: no node dies, nothing escapes, limits hold.

While the platform follows the 1 g heave sine, the test node publishes a few
thousand malformed and random messages (seeded) on every topic a node
subscribes to: NaN and Inf, huge numbers, wrong lengths, unknown, missing,
repeated and misordered joint names, zero and non-unit quaternions, stamps
far in the future and the past, and random finite values on the streams
where a node must clip or refuse them (references, the acceleration
command, the IMU, the controller's state). Not fuzzed: ``/clock`` (the
simulator owns the time line in lockstep; another publisher is another
clock, not a bad message) and ``/platform/brake`` (every Bool is a valid
brake command). ``/platform/motor_torques`` gets only malformed messages:
the simulator is the amplifier, and any well-formed torque on its bus is
applied, as on a real one.
"""

import math
import time

import numpy as np

from parallel_platform.drive import load_default_drive_limits
from parallel_platform.model import load_default_platform
from test_graph_faults import (check_limits, GraphRun, PERIOD_NS, PROFILE_START,
                               REST_STATES, set_stamp, SHORT_LOCKSTEP_TIMEOUT)

#: Bounds of the fuzz burst: messages, and wall time [s].
FUZZ_MESSAGES = 4000
FUZZ_WALL = 20.0
#: Pause between two messages [s] (about 300 a second: the graph keeps running meanwhile).
FUZZ_PAUSE = 0.003
NAMES = [f'actuator_{index}' for index in range(6)]
#: Nodes whose diagnostics count rejected messages, and the topics they subscribe to.
COUNTING_NODES = ('motor_driver: drive', 'dynamics_control: loop',
                  'acceleration_feedback: compensator', 'platform_simulator: loop')


class Fuzzer:
    """Builds and publishes one random bad message at a time (seeded).

    Parameters
    ----------
    node : rclpy.node.Node
    clock : callable
        The current sim time [ns] as the observer sees it.
    seed : int
    """

    def __init__(self, node, clock, seed=11):
        from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import Imu, JointState
        from test_graph_faults import _qos
        self.rng = np.random.default_rng(seed)
        self.clock = clock
        self.joint_state_type = JointState
        qos = _qos(10)
        self.topics = {
            '/platform/joint_states': (JointState, self._joint_state),
            '/platform/torque_command': (JointState, self._joint_state),
            '/platform/motor_torques': (JointState, self._malformed_joint_state),
            '/platform/reference/pose': (PoseStamped, self._pose),
            '/platform/reference/twist': (TwistStamped, self._twist),
            '/platform/reference/accel': (AccelStamped, self._accel),
            '/platform/accel_command': (AccelStamped, self._accel),
            '/platform/imu': (Imu, self._imu),
            '/platform/state': (Odometry, self._odometry),
        }
        self.publishers = {topic: node.create_publisher(kind, topic, qos)
                           for topic, (kind, _) in self.topics.items()}
        self.counts = dict.fromkeys(self.topics, 0)

    # -- values ------------------------------------------------------------------------------

    def _stamp(self):
        now = self.clock()
        choice = self.rng.integers(6)
        if choice == 0:
            return now + int(self.rng.integers(1, 10 ** 6)) * 10 ** 9       # far future
        if choice == 1:
            return int(self.rng.integers(0, max(1, now)))                     # the past
        if choice == 2:
            return -int(self.rng.integers(1, 10 ** 9)) * 10 ** 9              # before 1970
        if choice == 3:
            return now + PERIOD_NS * int(self.rng.integers(1, 50))           # a little ahead
        return now                                                            # current

    def _bad_numbers(self, length):
        values = self.rng.normal(0.0, 1.0, length)
        if length:
            index = self.rng.integers(length)
            values[index] = self.rng.choice([np.nan, np.inf, -np.inf, 1e308, -1e308])
        return values

    def _numbers(self, length, scale):
        """Bad numbers half of the time, else random finite ones of ``scale``."""
        if self.rng.random() < 0.5:
            return self._bad_numbers(length)
        return self.rng.normal(0.0, scale, length)

    def _header(self, message, frame='base'):
        set_stamp(message, self._stamp())
        message.header.frame_id = str(self.rng.choice([frame, '', 'world', 'imu', 'x' * 300]))
        if isinstance(message, self.joint_state_type):
            # Never empty: the observer tells the graph's joint-state messages by their empty
            # frame id (no node checks it on JointState).
            message.header.frame_id = str(self.rng.choice(['fuzz', 'base', 'x' * 300]))

    # -- messages ----------------------------------------------------------------------------

    def _names(self, malformed):
        choice = self.rng.integers(5 if malformed else 6)
        if choice == 0:
            return NAMES[:int(self.rng.integers(0, 6))]                        # missing
        if choice == 1:
            return NAMES[:5] + ['actuator_9']                                  # unknown
        if choice == 2:
            return NAMES[:5] + ['actuator_0']                                  # repeated
        if choice == 3:
            return NAMES + ['actuator_6']                                      # too many
        if choice == 4:
            return [''] * 6
        return list(self.rng.permutation(NAMES))                               # misordered

    def _joint_state(self, message, malformed=False):
        kind = self.rng.integers(3)
        self._header(message)
        if kind == 0:                                   # bad names, plausible values
            message.name = self._names(malformed)
            length = 6
        elif kind == 1:                                 # wrong lengths
            message.name = list(NAMES)
            length = int(self.rng.choice([0, 1, 5, 7, 12]))
        else:                                           # NaN / Inf in one field
            message.name = list(NAMES)
            length = 6
        values = [self.rng.uniform(-0.3, 0.3, length), self.rng.normal(0.0, 0.5, length),
                  self.rng.normal(0.0, 100.0, length)]
        if kind == 2 or malformed:
            field = self.rng.integers(3)
            values[field] = self._bad_numbers(length)
            if malformed and kind != 1:
                values = [self._bad_numbers(length) for _ in range(3)]
        message.position, message.velocity, message.effort = (
            [float(value) for value in array] for array in values)
        return message

    def _malformed_joint_state(self, message):
        return self._joint_state(message, malformed=True)

    def _set_vector3(self, target, values):
        target.x, target.y, target.z = (float(value) for value in values)

    def _quaternion(self, target):
        choice = self.rng.integers(5)
        if choice == 0:
            values = np.zeros(4)
        elif choice == 1:
            values = self.rng.normal(0.0, 1.0, 4) * 2.0 + 0.1
        elif choice == 2:
            values = self._bad_numbers(4)
        else:
            values = self.rng.normal(0.0, 1.0, 4)
            values /= np.linalg.norm(values)
        target.x, target.y, target.z, target.w = (float(value) for value in values)

    def _pose(self, message):
        self._header(message)
        self._set_vector3(message.pose.position,
                          np.array([0.0, 0.0, 0.834]) + self._numbers(3, 0.5))
        self._quaternion(message.pose.orientation)
        return message

    def _twist(self, message):
        self._header(message)
        values = self._numbers(6, 5.0)
        self._set_vector3(message.twist.linear, values[:3])
        self._set_vector3(message.twist.angular, values[3:])
        return message

    def _accel(self, message):
        self._header(message)
        values = self._numbers(6, 30.0)
        self._set_vector3(message.accel.linear, values[:3])
        self._set_vector3(message.accel.angular, values[3:])
        return message

    def _imu(self, message):
        self._header(message, 'imu')
        values = self._numbers(6, 30.0)
        self._set_vector3(message.linear_acceleration, values[:3])
        self._set_vector3(message.angular_velocity, values[3:])
        self._quaternion(message.orientation)
        return message

    def _odometry(self, message):
        self._header(message)
        message.child_frame_id = str(self.rng.choice(['endplate', '', 'imu']))
        self._set_vector3(message.pose.pose.position,
                          np.array([0.0, 0.0, 0.834]) + self._numbers(3, 0.3))
        self._quaternion(message.pose.pose.orientation)
        values = self._numbers(6, 2.0)
        self._set_vector3(message.twist.twist.linear, values[:3])
        self._set_vector3(message.twist.twist.angular, values[3:])
        return message

    def publish_one(self):
        """Publish one random message on a random topic."""
        topics = list(self.topics)
        topic = topics[int(self.rng.integers(len(topics)))]
        kind, build = self.topics[topic]
        self.publishers[topic].publish(build(kind()))
        self.counts[topic] += 1


def _rejections(observer, name):
    history = observer.diagnostics.get(name, ())
    return max((int(values.get('rejected_messages', 0)) for _, _, values in history),
               default=0)


def test_fuzzed_topics_kill_no_node_and_the_platform_stays_within_limits(tmp_path):
    platform = load_default_platform()
    limits = load_default_drive_limits(platform)
    with GraphRun(tmp_path, 64, 'sine', lockstep_timeout=SHORT_LOCKSTEP_TIMEOUT) as run:
        observer = run.observer
        run.wait_enabled()
        run.wait_sim(PROFILE_START + 0.6, 'the platform in motion at 1 g')
        fuzzer = Fuzzer(observer.node, lambda: max(0, observer.clock_ns))
        started = time.monotonic()
        fuzz_start = observer.clock_ns
        sent = 0
        while sent < FUZZ_MESSAGES and time.monotonic() - started < FUZZ_WALL:
            fuzzer.publish_one()
            sent += 1
            time.sleep(FUZZ_PAUSE)
        fuzz_end = observer.clock_ns
        assert not run.graph.failed(), run.logs()
        # Every counting node saw some of them (its diagnostics come once a sim second).
        run.wait(lambda: all(_rejections(observer, name) > 0 for name in COUNTING_NODES),
                 'every node to count rejected messages')
        run.wait_sim(observer.clock_ns * 1e-9 + 0.3, 'the graph still running after the fuzz')
        assert not run.graph.failed(), run.logs()
        rejected = {name: _rejections(observer, name) for name in COUNTING_NODES}
        state = observer.drive_state()
        if state not in ('enabled',) + REST_STATES:
            run.wait_rest()
        record = run.finish()                  # exit codes 0, no 'Traceback' in any log
    check_limits(record, limits)
    final = record.final()
    print(f'FUZZ | {sent} messages in {time.monotonic() - started:.1f} s wall over '
          f'{(fuzz_end - fuzz_start) * 1e-9:.3f} s of sim time: {fuzzer.counts} | rejected '
          f'{rejected} | drive {final["state"]} ({final["fault"] or "no fault"}): '
          f'{record.drive[-1][1]} | peak crank '
          f'{math.degrees(np.max(np.abs(record.crank_angles))):.1f} deg')
    assert sent >= 1000
    if final['state'] != 'enabled':
        assert final['state'] in REST_STATES and final['brake'] == 'True', final
