"""Samples keyed by their stamp: lockstep waits for an exact stamp, real time takes the latest."""

import bisect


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
