"""Samples keyed by their stamp: lockstep waits for an exact stamp, real time takes the latest."""

import bisect

from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped

from platform_nodes import conversions, interface


class StampedBuffer:
    """The last ``capacity`` samples of one stream, ordered by stamp [ns].

    Examples
    --------
    >>> buffer = StampedBuffer(capacity=3)
    >>> for stamp in (10, 20, 30, 40):
    ...     buffer.add(stamp, f'sample {stamp}')
    >>> buffer.get(20) is None, buffer.get(30), buffer.at_or_before(35)
    (True, 'sample 30', 'sample 30')
    """

    def __init__(self, capacity=64):
        self.capacity = capacity
        self.stamps = []
        self.values = []

    def add(self, stamp, value):
        """Insert a sample (a repeated stamp replaces the earlier one)."""
        index = bisect.bisect_left(self.stamps, stamp)
        if index < len(self.stamps) and self.stamps[index] == stamp:
            self.values[index] = value
            return
        self.stamps.insert(index, stamp)
        self.values.insert(index, value)
        if len(self.stamps) > self.capacity:
            del self.stamps[0], self.values[0]

    def get(self, stamp):
        """The sample with exactly this stamp, or None."""
        index = bisect.bisect_left(self.stamps, stamp)
        if index < len(self.stamps) and self.stamps[index] == stamp:
            return self.values[index]
        return None

    def at_or_before(self, stamp):
        """The newest sample not after ``stamp``, or None."""
        index = bisect.bisect_right(self.stamps, stamp)
        return self.values[index - 1] if index else None

    def latest(self):
        """``(stamp, value)`` of the newest sample, or None."""
        return (self.stamps[-1], self.values[-1]) if self.stamps else None

    def newest_stamp(self):
        """The newest stamp, or None."""
        return self.stamps[-1] if self.stamps else None


def buffering(buffer, convert, then):
    """A subscription callback: ``convert(message)`` into ``buffer`` under its header stamp.

    Parameters
    ----------
    buffer : StampedBuffer
    convert : callable
        Message to the stored value (a `platform_nodes.conversions` function:
        it raises `MessageRejected` on a bad message, and nothing is stored).
    then : callable
        Called without arguments after each stored sample.
    """
    def callback(message):
        buffer.add(conversions.stamp_ns(message.header.stamp), convert(message))
        then()
    return callback


def subscribe_references(subscribe, pose, twist, accel, then):
    """Subscribe the user reference streams (pose, twist, acceleration) into their buffers.

    Parameters
    ----------
    subscribe : callable
        ``subscribe(message_type, topic, callback, qos)``, e.g.
        `platform_nodes.runtime.Rejections.subscribe`.
    pose, twist, accel : StampedBuffer
        For `interface.REFERENCE_POSE`, `REFERENCE_TWIST`, `REFERENCE_ACCEL` (control QoS).
    then : callable
        Called after each stored sample.
    """
    for message_type, topic, buffer, convert in (
            (PoseStamped, interface.REFERENCE_POSE, pose, conversions.pose_arrays),
            (TwistStamped, interface.REFERENCE_TWIST, twist, conversions.twist_vector),
            (AccelStamped, interface.REFERENCE_ACCEL, accel, conversions.accel_vector)):
        subscribe(message_type, topic, buffering(buffer, convert, then), interface.CONTROL_QOS)
