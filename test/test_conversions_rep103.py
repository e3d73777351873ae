"""Message conversions against the message definitions and REP 103, not against their inverse.

Every message here is built by hand, field by field, the way an outside ROS node that knows only
the message definitions would build it (quaternion ``x, y, z, w`` with ``w`` the scalar part,
Hamilton convention, the rotation taking endplate axes to base axes); every expected value is
written out from that definition. A round trip cannot do this: a mistake made the same way on
both sides (the component order of a quaternion, a joint permutation that is its own inverse)
cancels in it.
"""

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from sensor_msgs.msg import Imu, JointState

from platform_nodes import conversions, interface

NAMES = interface.ACTUATOR_JOINT_NAMES
HALF = math.sqrt(0.5)


def _matrix_of(x, y, z, w):
    """Rotation matrix of the unit quaternion ``w + x i + y j + z k`` (Hamilton), written out."""
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)]])


def _pose(x, y, z, w, position=(0.1, -0.2, 0.8)):
    message = PoseStamped()
    message.header.frame_id = 'base'
    message.pose.position.x, message.pose.position.y, message.pose.position.z = position
    message.pose.orientation.x, message.pose.orientation.y = x, y
    message.pose.orientation.z, message.pose.orientation.w = z, w
    return message


def _components(orientation):
    return np.array([orientation.x, orientation.y, orientation.z, orientation.w])


def _same_rotation(quaternion, expected):
    """``q`` and ``-q`` are the same rotation: compare with the sign of ``w`` made positive."""
    quaternion, expected = np.asarray(quaternion), np.asarray(expected, dtype=float)
    np.testing.assert_allclose(quaternion * math.copysign(1.0, quaternion[3]),
                               expected * math.copysign(1.0, expected[3]), atol=1e-12)


# A 30 deg turn about the unit axis (2, -3, 6) / 7: every component non-zero.
AXIS = np.array([2.0, -3.0, 6.0]) / 7.0
GENERAL = (*(AXIS * math.sin(math.radians(15.0))), math.cos(math.radians(15.0)))

# (quaternion x, y, z, w as a ROS node writes it, the rotation it is, endplate -> base)
KNOWN_ROTATIONS = [
    ((0.0, 0.0, 0.0, 1.0), np.eye(3)),
    # 90 deg yaw: the endplate's x axis points along base y, its y axis along base -x.
    ((0.0, 0.0, HALF, HALF), np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])),
    # 90 deg roll: endplate y along base z.
    ((HALF, 0.0, 0.0, HALF), np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])),
    # 30 deg pitch (nose down with x forward, z up): endplate x tips towards base -z.
    ((0.0, math.sin(math.radians(15.0)), 0.0, math.cos(math.radians(15.0))),
     np.array([[math.cos(math.radians(30.0)), 0.0, math.sin(math.radians(30.0))],
               [0.0, 1.0, 0.0],
               [-math.sin(math.radians(30.0)), 0.0, math.cos(math.radians(30.0))]])),
    (GENERAL, _matrix_of(*GENERAL)),
]


@pytest.mark.parametrize('quaternion, rotation', KNOWN_ROTATIONS)
def test_a_hand_built_pose_reads_as_the_rotation_it_is(quaternion, rotation):
    np.testing.assert_allclose(_matrix_of(*quaternion), rotation, atol=1e-12)  # the formula
    position, read = conversions.pose_arrays(_pose(*quaternion))
    np.testing.assert_allclose(read, rotation, atol=1e-12)
    np.testing.assert_array_equal(position, [0.1, -0.2, 0.8])
    # q and -q are one rotation; a node may send either.
    _, negated = conversions.pose_arrays(_pose(*(-np.array(quaternion))))
    np.testing.assert_allclose(negated, rotation, atol=1e-12)


def test_a_general_rotation_reads_as_the_turn_about_its_axis():
    """Rodrigues' formula for 30 deg about (2, -3, 6)/7, independent of the quaternion one."""
    angle = math.radians(30.0)
    cross = np.array([[0.0, -AXIS[2], AXIS[1]], [AXIS[2], 0.0, -AXIS[0]],
                      [-AXIS[1], AXIS[0], 0.0]])
    rodrigues = np.eye(3) + math.sin(angle) * cross + (1.0 - math.cos(angle)) * cross @ cross
    _, read = conversions.pose_arrays(_pose(*GENERAL))
    np.testing.assert_allclose(read, rodrigues, atol=1e-12)
    np.testing.assert_allclose(read @ AXIS, AXIS, atol=1e-12)  # the axis stays put


@pytest.mark.parametrize('quaternion, rotation', KNOWN_ROTATIONS)
def test_pose_msg_writes_the_components_of_a_known_rotation(quaternion, rotation):
    message = conversions.pose_msg(7, 'base', [0.1, -0.2, 0.8], rotation)
    _same_rotation(_components(message.pose.orientation), quaternion)
    position = message.pose.position
    assert (position.x, position.y, position.z) == (0.1, -0.2, 0.8)
    assert message.header.frame_id == 'base'
    assert (message.header.stamp.sec, message.header.stamp.nanosec) == (0, 7)


def test_odometry_is_read_and_written_by_the_definitions():
    rotation = KNOWN_ROTATIONS[1][1]                  # 90 deg yaw
    twist = [0.1, 0.2, 0.3, -0.4, -0.5, -0.6]
    message = conversions.odometry_msg(3_000_000_005, 'base', 'endplate', [1.0, 2.0, 3.0],
                                       rotation, twist)
    _same_rotation(_components(message.pose.pose.orientation), (0.0, 0.0, HALF, HALF))
    linear, angular = message.twist.twist.linear, message.twist.twist.angular
    assert [linear.x, linear.y, linear.z, angular.x, angular.y, angular.z] == twist
    assert (message.header.stamp.sec, message.header.stamp.nanosec) == (3, 5)
    assert (message.header.frame_id, message.child_frame_id) == ('base', 'endplate')

    outside = Odometry()
    outside.pose.pose.position.x, outside.pose.pose.position.z = 0.5, 0.9
    outside.pose.pose.orientation.x, outside.pose.pose.orientation.w = HALF, HALF   # 90 deg roll
    outside.twist.twist.linear.y, outside.twist.twist.angular.z = 0.7, -0.3
    position, read, read_twist = conversions.odometry_arrays(outside)
    np.testing.assert_array_equal(position, [0.5, 0.0, 0.9])
    np.testing.assert_allclose(read, KNOWN_ROTATIONS[2][1], atol=1e-12)
    np.testing.assert_array_equal(read_twist, [0.0, 0.7, 0.0, 0.0, 0.0, -0.3])


def test_six_vectors_follow_the_field_order_linear_then_angular():
    accel = AccelStamped()
    accel.accel.linear.x, accel.accel.linear.y, accel.accel.linear.z = 1.0, 2.0, 3.0
    accel.accel.angular.x, accel.accel.angular.y, accel.accel.angular.z = 4.0, 5.0, 6.0
    np.testing.assert_array_equal(conversions.accel_vector(accel), [1, 2, 3, 4, 5, 6])
    twist = TwistStamped()
    twist.twist.linear.z, twist.twist.angular.x = -1.0, 0.25
    np.testing.assert_array_equal(conversions.twist_vector(twist), [0, 0, -1, 0.25, 0, 0])
    written = conversions.accel_msg(0, 'base', [1, 2, 3, 4, 5, 6]).accel
    assert [written.linear.x, written.linear.y, written.linear.z, written.angular.x,
            written.angular.y, written.angular.z] == [1, 2, 3, 4, 5, 6]
    written = conversions.twist_msg(0, 'base', [6, 5, 4, 3, 2, 1]).twist
    assert [written.linear.x, written.linear.y, written.linear.z, written.angular.x,
            written.angular.y, written.angular.z] == [6, 5, 4, 3, 2, 1]


def test_imu_fields_are_specific_force_and_rate_in_their_order():
    message = Imu()
    message.linear_acceleration.x, message.linear_acceleration.y = 0.1, -0.2
    message.linear_acceleration.z = 9.81
    message.angular_velocity.x, message.angular_velocity.z = 0.5, -0.7
    force, rate = conversions.imu_vectors(message)
    np.testing.assert_array_equal(force, [0.1, -0.2, 9.81])
    np.testing.assert_array_equal(rate, [0.5, 0.0, -0.7])
    written = conversions.imu_msg(12, 'imu', [1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
    assert [written.linear_acceleration.x, written.linear_acceleration.y,
            written.linear_acceleration.z] == [1.0, 2.0, 3.0]
    assert [written.angular_velocity.x, written.angular_velocity.y,
            written.angular_velocity.z] == [4.0, 5.0, 6.0]
    # REP 145: no orientation estimate is flagged by -1 in the first covariance element.
    assert written.orientation_covariance[0] == -1.0
    assert written.header.frame_id == 'imu'


def test_stamps_by_the_time_definition():
    assert conversions.stamp_ns(Time(sec=3, nanosec=5)) == 3_000_000_005
    written = conversions.time_msg(2_999_999_999)
    assert (written.sec, written.nanosec) == (2, 999_999_999)


# -- joint order by name ---------------------------------------------------------------------

# Permutations that are not their own inverse (a 3-cycle, a 6-cycle), and one that is.
PERMUTATIONS = [(1, 2, 0, 3, 4, 5), (5, 0, 1, 2, 3, 4), (3, 4, 5, 0, 1, 2)]


@pytest.mark.parametrize('permutation', PERMUTATIONS)
@pytest.mark.parametrize('field', ['position', 'velocity', 'effort'])
def test_each_value_goes_to_the_joint_its_name_says(permutation, field):
    """Message slot ``k`` names ``actuator_p[k]`` and holds that joint's value: ``10 p[k]``."""
    message = JointState()
    message.name = [NAMES[index] for index in permutation]
    setattr(message, field, [10.0 * index for index in permutation])
    np.testing.assert_array_equal(conversions.joint_vector(message, field, NAMES),
                                  10.0 * np.arange(6))


def test_joint_state_msg_pairs_each_name_with_its_value():
    message = conversions.joint_state_msg(0, NAMES, position=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
                                          effort=[-1.0, -2.0, -3.0, -4.0, -5.0, -6.0])
    assert list(message.name) == list(NAMES)
    assert list(message.position) == [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
    assert list(message.effort) == [-1.0, -2.0, -3.0, -4.0, -5.0, -6.0]
    assert list(message.velocity) == []
