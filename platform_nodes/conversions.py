"""Messages to numpy arrays and back, with the checks every callback applies."""

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
import pinocchio as pin
from sensor_msgs.msg import Imu, JointState

NANOSECONDS = 1_000_000_000


class MessageRejected(ValueError):
    """A message that must not be acted upon; the text says why."""


def stamp_ns(stamp):
    """A ``builtin_interfaces/Time`` as integer nanoseconds (exact, no float rounding)."""
    return stamp.sec * NANOSECONDS + stamp.nanosec


def time_msg(nanoseconds):
    """Integer nanoseconds as a ``builtin_interfaces/Time``."""
    nanoseconds = int(nanoseconds)
    return Time(sec=nanoseconds // NANOSECONDS, nanosec=nanoseconds % NANOSECONDS)


#: Largest magnitude any field of a message may have (SI units: m, rad, N m, m/s^2, ...);
#: finite but absurd values would overflow the filters downstream.
MAGNITUDE_LIMIT = 1e6


def _finite(values, what):
    array = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(array)):
        raise MessageRejected(f'{what} is not finite')
    if array.size and np.max(np.abs(array)) > MAGNITUDE_LIMIT:
        raise MessageRejected(f'{what} exceeds {MAGNITUDE_LIMIT:g} in magnitude')
    return array


def _vector3(vector):
    return np.array([vector.x, vector.y, vector.z], dtype=float)


def joint_vector(message, field, names):
    """One field of a ``JointState`` in the order of ``names``.

    Raises
    ------
    MessageRejected
        Unknown or missing joint names, a field of the wrong length, NaN or Inf.
    """
    values = getattr(message, field)
    if list(message.name) != list(names):
        if sorted(message.name) != sorted(names):
            raise MessageRejected(f'joint names {list(message.name)} are not {list(names)}')
        order = [list(message.name).index(name) for name in names]
    else:
        order = None
    if len(values) != len(names):
        raise MessageRejected(f'{field} has {len(values)} values for {len(names)} joints')
    array = _finite(values, field)
    return array if order is None else array[order]


def joint_state_msg(stamp, names, position=(), velocity=(), effort=()):
    """A ``JointState`` with the given fields (each of length ``len(names)`` or empty)."""
    message = JointState()
    message.header.stamp = time_msg(stamp)
    message.name = list(names)
    message.position = [float(value) for value in position]
    message.velocity = [float(value) for value in velocity]
    message.effort = [float(value) for value in effort]
    return message


def imu_msg(stamp, frame_id, specific_force, angular_velocity):
    """A ``sensor_msgs/Imu`` with specific force [m/s^2] and rate [rad/s], sensor frame.

    The orientation is not estimated: ``orientation_covariance[0] = -1`` as REP 145 asks.
    """
    message = Imu()
    message.header.stamp = time_msg(stamp)
    message.header.frame_id = frame_id
    message.orientation_covariance[0] = -1.0
    (message.linear_acceleration.x, message.linear_acceleration.y,
     message.linear_acceleration.z) = (float(value) for value in specific_force)
    (message.angular_velocity.x, message.angular_velocity.y,
     message.angular_velocity.z) = (float(value) for value in angular_velocity)
    return message


def imu_vectors(message):
    """``(specific_force, angular_velocity)`` of an ``Imu``, sensor frame, checked finite."""
    return (_finite(_vector3(message.linear_acceleration), 'linear_acceleration'),
            _finite(_vector3(message.angular_velocity), 'angular_velocity'))


def _set_six(pair, values):
    """Write ``[linear, angular]`` into a message's two ``Vector3`` fields."""
    linear, angular = pair
    linear.x, linear.y, linear.z, angular.x, angular.y, angular.z = (
        float(value) for value in values)


def _six(pair, what):
    """``[linear, angular]`` of a message's two ``Vector3`` fields, checked."""
    linear, angular = pair
    return _finite(np.concatenate([_vector3(linear), _vector3(angular)]), what)


def accel_msg(stamp, frame_id, acceleration):
    """An ``AccelStamped`` of ``[dv/dt, dw/dt]`` [m/s^2, rad/s^2]."""
    message = AccelStamped()
    message.header.stamp = time_msg(stamp)
    message.header.frame_id = frame_id
    _set_six((message.accel.linear, message.accel.angular), acceleration)
    return message


def accel_vector(message):
    """The six accelerations of an ``AccelStamped``, checked finite."""
    return _six((message.accel.linear, message.accel.angular), 'accel')


def twist_msg(stamp, frame_id, twist):
    """A ``TwistStamped`` of ``[v, w]`` [m/s, rad/s]."""
    message = TwistStamped()
    message.header.stamp = time_msg(stamp)
    message.header.frame_id = frame_id
    _set_six((message.twist.linear, message.twist.angular), twist)
    return message


def twist_vector(message):
    """The six velocities of a ``TwistStamped``, checked finite."""
    return _six((message.twist.linear, message.twist.angular), 'twist')


def _set_pose(pose, position, rotation):
    pose.position.x, pose.position.y, pose.position.z = (float(value) for value in position)
    # Column-major: eigenpy 3.13 leaks the row-major copy it makes for Quaternion(Matrix3),
    # about 80 bytes a call (37 MiB in ten minutes of a 1 kHz pose stream).
    x, y, z, w = pin.Quaternion(np.asfortranarray(rotation, dtype=float)).coeffs()
    pose.orientation.x, pose.orientation.y = float(x), float(y)
    pose.orientation.z, pose.orientation.w = float(z), float(w)


def _pose(pose):
    position = _finite(_vector3(pose.position), 'position')
    quaternion = _finite([pose.orientation.x, pose.orientation.y, pose.orientation.z,
                          pose.orientation.w], 'orientation')
    norm = math.sqrt(float(quaternion @ quaternion))
    if abs(norm - 1.0) > 1e-3:
        raise MessageRejected(f'orientation quaternion has norm {norm:.6g}, not 1')
    x, y, z, w = quaternion / norm
    return position, pin.Quaternion(w, x, y, z).toRotationMatrix()


def pose_msg(stamp, frame_id, position, rotation):
    """A ``PoseStamped`` from a position [m] and a rotation matrix."""
    message = PoseStamped()
    message.header.stamp = time_msg(stamp)
    message.header.frame_id = frame_id
    _set_pose(message.pose, position, rotation)
    return message


def pose_arrays(message):
    """``(position, rotation)`` of a ``PoseStamped``; the quaternion must be unit (1e-3)."""
    return _pose(message.pose)


def odometry_msg(stamp, frame_id, child_frame_id, position, rotation, twist):
    """A ``nav_msgs/Odometry`` of the endplate: pose in ``frame_id``, twist in its axes too.

    The twist is in base-frame axes (README conventions), not in ``child_frame_id`` as
    REP 105 would have it; the README's interface table says so.
    """
    message = Odometry()
    message.header.stamp = time_msg(stamp)
    message.header.frame_id = frame_id
    message.child_frame_id = child_frame_id
    _set_pose(message.pose.pose, position, rotation)
    _set_six((message.twist.twist.linear, message.twist.twist.angular), twist)
    return message


def odometry_arrays(message):
    """``(position, rotation, twist)`` of an ``Odometry``, checked."""
    position, rotation = _pose(message.pose.pose)
    return position, rotation, _six((message.twist.twist.linear, message.twist.twist.angular),
                                    'twist')
