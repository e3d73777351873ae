"""The reference publisher at its own rate: counted in lockstep over sim time."""

import os
from pathlib import Path
import subprocess
import sys
import threading
import time

from geometry_msgs.msg import AccelStamped, PoseStamped
import numpy as np
import pytest
import rclpy
from rosgraph_msgs.msg import Clock

from parallel_platform.driving.profiles import make_profile
from parallel_platform.model import load_default_platform
from platform_nodes import conversions, interface
from platform_nodes.driving_simulator_node import reference_rate

REPO = Path(__file__).resolve().parents[1]
DOMAIN_ID = int(os.environ.get('ROS_DOMAIN_ID', '77'))
CONTROL_PERIOD_NS = 1_000_000


def _environment():
    environment = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                       ROS_DOMAIN_ID=str(DOMAIN_ID), PYTHONPATH=str(REPO))
    environment.pop('ROS_STATIC_PEERS', None)
    return environment


class _Clocked:
    """Drives the node's /clock from the test and records its references."""

    def __init__(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=[], domain_id=DOMAIN_ID)
        self.node = rclpy.create_node('reference_counter', context=self.context)
        self.clock = self.node.create_publisher(Clock, '/clock', 10)
        self.lock = threading.Lock()
        self.accel = {}
        self.poses = 0
        self.node.create_subscription(AccelStamped, interface.REFERENCE_ACCEL, self._on_accel,
                                      interface.CONTROL_QOS)
        self.node.create_subscription(PoseStamped, interface.REFERENCE_POSE, self._on_pose,
                                      interface.CONTROL_QOS)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_accel(self, message):
        with self.lock:
            self.accel[conversions.stamp_ns(message.header.stamp)] = \
                conversions.accel_vector(message)

    def _on_pose(self, message):
        with self.lock:
            self.poses += 1

    def newest(self):
        with self.lock:
            return max(self.accel, default=-1)

    def tick(self, now, wait_for, timeout=30.0):
        """Publish /clock ``now`` [ns] until a sample at or after ``wait_for`` has come."""
        deadline = time.monotonic() + timeout
        while self.newest() < wait_for:
            if time.monotonic() > deadline:
                raise AssertionError(f'no reference at or after {wait_for} ns after the tick '
                                     f'{now} ns')
            self.clock.publish(Clock(clock=conversions.time_msg(now)))
            self.executor.spin_once(timeout_sec=0.02)

    def close(self):
        self.executor.remove_node(self.node)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.mark.parametrize('reference_rate', [250.0, 100.0])
def test_lockstep_publishes_the_reference_rate_one_sample_ahead(reference_rate):
    """Each tick t_k covers the consumers' next stamp t_k + 1 ms with the first grid sample
    at or after it, and no more: from 0 to 0.5 s of sim time the node publishes one sample
    per reference period (plus the one ahead), every one the profile's sample."""
    period_ns = int(round(1e9 / reference_rate))
    process = subprocess.Popen(
        [sys.executable, '-m', 'platform_nodes.driving_simulator_node', '--ros-args',
         '-p', 'use_sim_time:=true', '-p', 'profile:=seed_steps', '-p', 'start_time_s:=0.0',
         '-p', 'rate_hz:=1000.0', '-p', f'reference_rate_hz:={reference_rate}'],
        env=_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    clocked = _Clocked()
    try:
        last_tick = 500 * CONTROL_PERIOD_NS
        for now in range(0, last_tick + 1, CONTROL_PERIOD_NS):
            clocked.tick(now, now + CONTROL_PERIOD_NS)
        # What a further wait could bring: nothing, every due sample came before the check.
        clocked.executor.spin_once(timeout_sec=0.5)
        with clocked.lock:
            accel = dict(clocked.accel)
            poses = clocked.poses
    finally:
        clocked.close()
        process.send_signal(2)
        output = process.communicate(timeout=20)[0]
    assert process.returncode == 0, output
    stamps = sorted(accel)
    expected = list(range(0, last_tick + CONTROL_PERIOD_NS + period_ns, period_ns))
    assert stamps == expected, output
    assert len(stamps) == 0.5 * reference_rate + 2      # 0 to 0.5 s, and the one ahead
    assert poses == len(stamps)
    profile = make_profile('seed_steps', load_default_platform().home_position,
                           reference_rate)
    np.testing.assert_array_equal(np.array([accel[stamp] for stamp in stamps]),
                                  [profile.state(index).acceleration
                                   for index in range(len(stamps))])


def test_the_default_reference_rate_divides_the_control_rate_to_250_hz_or_below():
    assert [reference_rate(rate) for rate in (1000.0, 500.0, 2000.0, 200.0, 300.0, 50.0)] == \
        [250.0, 250.0, 250.0, 200.0, 150.0, 50.0]
    assert reference_rate(1000.0, 100.0) == 100.0


def test_a_reference_rate_that_does_not_divide_the_control_rate_is_one_line():
    process = subprocess.run(
        [sys.executable, '-m', 'platform_nodes.driving_simulator_node', '--ros-args',
         '-p', 'rate_hz:=1000.0', '-p', 'reference_rate_hz:=300.0'],
        env=_environment(), capture_output=True, text=True, timeout=120)
    assert process.returncode == 2, process.stdout + process.stderr
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1 and "parameter 'reference_rate_hz'" in lines[0], process.stderr
