"""hinf_design's --from-bag route: a rosbag2 bag of an identification record against the same
record as a log file."""

import numpy as np
import pytest
from rosbags.typesys import get_typestore, Stores

from hinf_accel import identification, mseq
from hinf_accel.synthetic import SyntheticPlatform
from hinf_accel import bags
from platform_apps import hinf_design as cli

PERIOD_NS = 1_000_000
SAMPLES = 1500


def _accel_message(typestore, stamp, values):
    types = typestore.types
    header = types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=stamp // 1_000_000_000,
                                                   nanosec=stamp % 1_000_000_000),
        frame_id='base')
    vector = types['geometry_msgs/msg/Vector3']
    accel = types['geometry_msgs/msg/Accel'](linear=vector(*values[:3]),
                                             angular=vector(*values[3:]))
    message = types['geometry_msgs/msg/AccelStamped'](header=header, accel=accel)
    return typestore.serialize_cdr(message, 'geometry_msgs/msg/AccelStamped')


@pytest.fixture(scope='module')
def record():
    """Heave, then roll, excited alone (an axis column as `save_log` writes it)."""
    reference = np.zeros((2 * SAMPLES, 6))
    reference[:SAMPLES, 2] = mseq.excitation(SAMPLES, 2.0, 4, order=8)
    reference[SAMPLES:, 3] = mseq.excitation(SAMPLES, 4.0, 4, order=8)
    measured = SyntheticPlatform().run(reference)
    axis = np.repeat([2, 3], SAMPLES)
    return reference, measured, axis


@pytest.fixture(scope='module')
def bag(record, tmp_path_factory):
    """The record as the graph publishes it: the command stamped t_k, the measurement the
    compensator had for it (row k) stamped t_k-1."""
    reference, measured, _ = record
    path = tmp_path_factory.mktemp('bag') / 'identification'
    writer = bags.BagWriter(path)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    for topic in (bags.COMMAND_TOPIC, bags.MEASURED_TOPIC):
        writer.add_topic(topic, 'geometry_msgs/msg/AccelStamped')
    for k in range(len(reference)):
        stamp = (k + 1) * PERIOD_NS
        writer.write(bags.MEASURED_TOPIC, stamp, _accel_message(typestore, stamp - PERIOD_NS,
                                                                measured[k]))
        writer.write(bags.COMMAND_TOPIC, stamp, _accel_message(typestore, stamp, reference[k]))
    writer.close()
    return path


def test_bag_gives_the_log_record(record, bag):
    reference, measured, axis = record
    log = bags.identification_log(bag)
    assert log.dt == pytest.approx(1e-3, rel=1e-12)
    np.testing.assert_array_equal(log.reference, reference)
    np.testing.assert_array_equal(log.measured, measured)
    np.testing.assert_array_equal(log.axis[(reference != 0.0).sum(axis=1) == 1],
                                  axis[(reference != 0.0).sum(axis=1) == 1])
    for index in (2, 3):
        from_bag = identification.identify_third_order(*log.record(index), log.dt)
        rows = axis == index
        direct = identification.identify_third_order(reference[rows, index],
                                                     measured[rows, index], 1e-3)
        assert from_bag.parameters == direct.parameters


def test_a_bag_without_the_topics_is_refused_in_one_line(tmp_path, capsys):
    path = tmp_path / 'empty'
    writer = bags.BagWriter(path)
    writer.add_topic(bags.COMMAND_TOPIC, 'geometry_msgs/msg/AccelStamped')
    writer.close()
    assert cli.main(['--from-bag', str(path), '--no-plots', '--quiet',
                     '--config', str(tmp_path / 'design.yaml'), '--out', str(tmp_path)]) == 2
    error = capsys.readouterr().err.strip()
    assert error.count('\n') == 0 and bags.MEASURED_TOPIC in error
    assert cli.main(['iterate', '--from-bag', str(path)]) == 2
