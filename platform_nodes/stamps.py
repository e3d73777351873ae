"""Samples keyed by their stamp: lockstep waits for them by stamp, real time takes the latest."""

import bisect

from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped

from parallel_platform.control import DesiredState
from parallel_platform.reference_sampling import ReferenceSamples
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


class ReferenceStreams:
    """The three user reference streams (pose, twist, acceleration) joined into samples.

    A stamp becomes a sample of `samples` (`parallel_platform.reference_sampling.
    ReferenceSamples`) once all three of its messages are in; a stamp with a
    rejected part never does, and the sample before it is carried on instead.

    Parameters
    ----------
    capacity : int
        Messages kept per stream, and samples kept.
    """

    def __init__(self, capacity=64):
        self.pose = StampedBuffer(capacity)
        self.twist = StampedBuffer(capacity)
        self.accel = StampedBuffer(capacity)
        self.samples = ReferenceSamples(capacity)

    def joined(self, stamp):
        """Join the three parts of ``stamp`` [ns] into a sample, if all are in."""
        parts = [buffer.get(stamp) for buffer in (self.pose, self.twist, self.accel)]
        if all(part is not None for part in parts):
            (position, rotation), twist, acceleration = parts
            self.samples.add(stamp, DesiredState(position, rotation, twist, acceleration))

    def ready(self, stamp):
        """Lockstep: every stream holds a message stamped at or after ``stamp`` [ns]."""
        return all((buffer.newest_stamp() or -1) >= stamp
                   for buffer in (self.pose, self.twist, self.accel))

    def at(self, stamp, lockstep=False):
        """The reference at ``stamp`` [ns] (`ReferenceSamples.at`); None while there is none.

        In lockstep also None until :meth:`ready`, so that the answer never depends on
        when the messages arrived.
        """
        if lockstep and not self.ready(stamp):
            return None
        return self.samples.at(stamp)

    @property
    def held(self):
        """References answered past the extrapolation limit (held at rest)."""
        return self.samples.held

    def subscribe(self, subscribe, then):
        """Subscribe the three topics (control QoS) into this object.

        Parameters
        ----------
        subscribe : callable
            ``subscribe(message_type, topic, callback, qos)``, e.g.
            `platform_nodes.runtime.Rejections.subscribe`.
        then : callable
            Called without arguments after each stored message.
        """
        for message_type, topic, buffer, convert in (
                (PoseStamped, interface.REFERENCE_POSE, self.pose, conversions.pose_arrays),
                (TwistStamped, interface.REFERENCE_TWIST, self.twist, conversions.twist_vector),
                (AccelStamped, interface.REFERENCE_ACCEL, self.accel, conversions.accel_vector)):
            subscribe(message_type, topic, self._storing(buffer, convert, then),
                      interface.CONTROL_QOS)

    def _storing(self, buffer, convert, then):
        def callback(message):
            stamp = conversions.stamp_ns(message.header.stamp)
            buffer.add(stamp, convert(message))
            self.joined(stamp)
            then()
        return callback
