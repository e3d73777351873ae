"""The graph at the other control rates with their own designs, and the bringup's rosbag2
recording (--bag): the graph's topics, read back with their types, stamps and contents."""

import json
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
import yaml

from hinf_accel import bags

REPO = Path(__file__).resolve().parents[1]
BRINGUP_TIMEOUT = 600

#: Types as the README's interface table states them, in rosbag2's spelling.
EXPECTED_TYPES = {
    '/platform/reference/pose': 'geometry_msgs/msg/PoseStamped',
    '/platform/reference/twist': 'geometry_msgs/msg/TwistStamped',
    '/platform/reference/accel': 'geometry_msgs/msg/AccelStamped',
    '/platform/accel_command': 'geometry_msgs/msg/AccelStamped',
    '/platform/measured_accel': 'geometry_msgs/msg/AccelStamped',
    '/platform/feedback/reference': 'geometry_msgs/msg/AccelStamped',
    '/platform/imu': 'sensor_msgs/msg/Imu',
    '/platform/joint_states': 'sensor_msgs/msg/JointState',
    '/platform/torque_command': 'sensor_msgs/msg/JointState',
    '/platform/motor_torques': 'sensor_msgs/msg/JointState',
    '/platform/brake': 'std_msgs/msg/Bool',
    '/platform/state': 'nav_msgs/msg/Odometry',
    '/platform/true_state': 'nav_msgs/msg/Odometry',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    '/clock': 'rosgraph_msgs/msg/Clock',
}


def _bringup(folder, rate, *arguments):
    """Seed steps in lockstep at ``rate``, 2 s with the compensator on, 2 s off."""
    domain_id = os.environ.get('ROS_DOMAIN_ID', '77')       # the run's own (conftest)
    environment = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                       ROS_DOMAIN_ID=domain_id, PYTHONPATH=str(REPO))
    environment.pop('ROS_STATIC_PEERS', None)
    process = subprocess.run(
        [sys.executable, '-m', 'platform_graph.bringup', '--mode', 'lockstep',
         '--domain-id', domain_id, '--rate-hz', str(rate), '--profile', 'seed_steps',
         '--duration', '2', '--feedback', 'both', '--record-npz', str(folder / 'record.npz'),
         '--summary-json', str(folder / 'summary.json'), '--log-dir', str(folder / 'logs'),
         '--timeout', str(BRINGUP_TIMEOUT - 100), *arguments],
        env=environment, capture_output=True, text=True, timeout=BRINGUP_TIMEOUT)
    assert process.returncode == 0, process.stdout + process.stderr
    return json.loads((folder / 'summary.json').read_text())


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    folder = tmp_path_factory.mktemp('recorded')
    summary = _bringup(folder, 500, '--bag', str(folder / 'bag'))
    messages = list(bags.read_bag(folder / 'bag'))
    return folder, messages, np.load(folder / 'record.npz'), summary


def _check_feedback(summary, rate):
    # The loop refuses a design made for another rate: the compensator that works here is
    # the rate's own file, which the bringup picks (design_path_for_rate).
    assert summary['rate_hz'] == rate
    assert summary['rms_error_off'] > 1.0, summary
    assert summary['rms_error_off'] >= 5.0 * summary['rms_error_feedback'], summary


def test_the_graph_at_500_hz_runs_its_design(recorded):
    _check_feedback(recorded[3], 500)


def test_the_graph_at_250_hz_runs_its_design(tmp_path):
    _check_feedback(_bringup(tmp_path, 250), 250)


def test_the_bag_is_mcap_with_every_topic_and_its_type(recorded):
    folder, messages, _, _ = recorded
    metadata = yaml.safe_load((folder / 'bag' / 'metadata.yaml').read_text())
    information = metadata['rosbag2_bagfile_information']
    assert information['storage_identifier'] == 'mcap'
    files = information['relative_file_paths']
    assert len(files) == 1 and files[0].endswith('.mcap')
    with open(folder / 'bag' / files[0], 'rb') as stream:
        assert stream.read(8) == b'\x89MCAP0\r\n'      # the MCAP magic
    types = {topic: msgtype for topic, msgtype, _, _ in messages}
    assert types == EXPECTED_TYPES
    assert information['message_count'] == len(messages)
    listed = {entry['topic_metadata']['name']: entry['topic_metadata']['type']
              for entry in information['topics_with_message_count']}
    assert listed == EXPECTED_TYPES


def test_the_bag_holds_what_the_monitor_received(recorded):
    """Stamps and values against the bringup's own record of the same run (--record-npz)."""
    folder, _, record, summary = recorded
    period_ns = int(round(1e9 / summary['rate_hz']))
    for topic, stamps_key, values_key in (
            ('/platform/measured_accel', 'measured_stamps', 'measured'),
            ('/platform/feedback/reference', 'reference_stamps', 'reference')):
        stamps, values = bags.accel_series(folder / 'bag', topic)
        assert np.all(np.diff(stamps) == period_ns)
        index = {stamp: row for row, stamp in enumerate(stamps)}
        expected = record[stamps_key]
        assert len(expected) > 0.5 * summary['duration_s'] * summary['rate_hz']
        assert set(expected.tolist()) <= set(index)
        rows = [index[stamp] for stamp in expected]
        np.testing.assert_array_equal(values[rows], record[values_key])


def test_record_times_follow_the_clock(recorded):
    _, messages, _, _ = recorded
    record_times = np.array([timestamp for _, _, timestamp, _ in messages])
    assert np.all(np.diff(record_times) >= 0)
    stamps = [bags.stamp_ns(message.header) for topic, _, _, message in messages
              if topic == '/platform/measured_accel']
    assert record_times[0] <= stamps[0] and stamps[-1] <= record_times[-1] + 10**8
    joint_states = [message for topic, _, _, message in messages
                    if topic == '/platform/joint_states']
    assert all(list(message.name) == [f'actuator_{index}' for index in range(6)]
               for message in joint_states)
