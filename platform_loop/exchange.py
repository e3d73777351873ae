"""Shared-memory hand-offs between the real-time loop and the ROS side, and their layout.

One segment holds: a header of counters and flags; a latest-value slot for the reference
(written by the ROS side, read by the loop at the start of a period: realtime_tools'
``RealtimeBuffer`` idea, as a seqlock); one request slot for services (enable, stops,
reset, the compensator switch) with its acknowledgement; a status block the loop rewrites
every few periods; and a ring of one record per period, which the ROS side publishes from
(``RealtimePublisher``'s idea: the loop never publishes). Single writer per field; a
seqlock (odd while writing) lets a reader retry a torn copy.
"""

from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory

import numpy as np

MAGIC = 0x5050_4C48      # 'PPLH'
VERSION = 1

#: Header slots (int64).
(H_MAGIC, H_VERSION, H_LOOP_PID, H_ORIGIN_NS, H_PERIOD_NS, H_RING_COUNT, H_HEARTBEAT_NS,
 H_STOP, H_LOOP_STATE, H_REFERENCE_SEQ, H_REQUEST_SEQ, H_ACK_SEQ, H_ACK_OK,
 H_STATUS_SEQ, H_REFERENCE_COUNT, H_WAITING_FOR_NS, H_BRIDGE_PID, H_RING_READ,
 H_INJECT_STALL_US) = range(19)
HEADER_SLOTS = 32

#: Loop states (header H_LOOP_STATE).
LOOP_STARTING, LOOP_RUNNING, LOOP_STOPPING, LOOP_EXITED, LOOP_FAILED = range(5)

#: Requests (the request slot's kind).
REQUEST_ENABLE, REQUEST_DISABLE, REQUEST_EMERGENCY_STOP, REQUEST_RESET, REQUEST_FEEDBACK_ON, \
    REQUEST_FEEDBACK_OFF = range(1, 7)

#: The reference slots: the newest samples (stamps [ns] as int64; position, quaternion
#: x y z w, twist, acceleration as float64), so the loop can take the newest one at or
#: before its instant even when the publisher runs ahead.
REFERENCE_FLOATS = 3 + 4 + 6 + 6
REFERENCE_SLOTS = 32

#: One record per period, float64 columns.
RECORD_FIELDS = (
    ('period', 1), ('angles', 6), ('velocities', 6), ('imu_fresh', 1), ('imu_force', 3),
    ('imu_rate', 3), ('imu_time', 1), ('measured', 6), ('feedback_reference', 6),
    ('accel_command', 6), ('torque_command', 6), ('motor_torques', 6), ('brake', 1),
    ('drive_state', 1), ('fk_position', 3), ('fk_rotation', 9), ('fk_twist', 6),
    ('true_valid', 1), ('true_position', 3), ('true_rotation', 9), ('true_twist', 6),
    ('wake_late', 1),
    ('execution', 1), ('latency', 1), ('skipped', 1), ('reference_age', 1),
    ('reference_stamp', 1),
    ('hardware_fault', 1))
RECORD_SLICES = {}
_offset = 0
for _name, _width in RECORD_FIELDS:
    RECORD_SLICES[_name] = slice(_offset, _offset + _width)
    _offset += _width
RECORD_WIDTH = _offset
RING_LENGTH = 8192

STATUS_FLOATS = 96
#: Status texts: drive reason, drive fault, controller error, stop reason, real-time set-up.
STATUS_TEXTS = 5
TEXT_BYTES = 512

#: The drive states by number in records (DriveState order of values).
DRIVE_STATES = ('disabled', 'enabled', 'stopping', 'parked', 'braked', 'fault')


@dataclass
class Segment:
    """Views of the shared segment's parts (numpy arrays on its buffer)."""

    header: np.ndarray
    reference_stamp: np.ndarray
    reference: np.ndarray
    request: np.ndarray
    ack_text: np.ndarray
    status: np.ndarray
    status_text: np.ndarray
    ring: np.ndarray


def _layout():
    parts = [('header', np.int64, (HEADER_SLOTS,)),
             ('reference_stamp', np.int64, (REFERENCE_SLOTS,)),
             ('reference', np.float64, (REFERENCE_SLOTS, REFERENCE_FLOATS)),
             ('request', np.int64, (4,)),
             ('ack_text', np.uint8, (TEXT_BYTES,)), ('status', np.float64, (STATUS_FLOATS,)),
             ('status_text', np.uint8, (STATUS_TEXTS, TEXT_BYTES)),
             ('ring', np.float64, (RING_LENGTH, RECORD_WIDTH))]
    offsets, total = {}, 0
    for name, dtype, shape in parts:
        total = (total + 63) // 64 * 64
        offsets[name] = (total, dtype, shape)
        total += int(np.prod(shape)) * np.dtype(dtype).itemsize
    return offsets, total


_OFFSETS, SEGMENT_BYTES = _layout()


class Exchange:
    """The shared segment, created by the ROS side or attached to by the loop.

    Parameters
    ----------
    name : str, optional
        Attach to this segment; create a new one when omitted.
    """

    def __init__(self, name=None):
        self.owner = name is None
        self.memory = shared_memory.SharedMemory(name=name, create=self.owner,
                                                 size=SEGMENT_BYTES)
        if not self.owner:
            # Attached, not owned: Python 3.11's tracker would unlink it when this process
            # exits, under the owner's feet.
            try:
                resource_tracker.unregister(self.memory._name, 'shared_memory')
            except (AttributeError, KeyError, ValueError):
                pass
        views = {}
        for part, (offset, dtype, shape) in _OFFSETS.items():
            views[part] = np.ndarray(shape, dtype=dtype, buffer=self.memory.buf, offset=offset)
        self.segment = Segment(**views)
        self.header = self.segment.header
        if self.owner:
            self.memory.buf[:SEGMENT_BYTES] = bytes(SEGMENT_BYTES)
            self.header[H_MAGIC] = MAGIC
            self.header[H_VERSION] = VERSION
        elif self.header[H_MAGIC] != MAGIC or self.header[H_VERSION] != VERSION:
            raise ValueError(f'shared memory {name!r} is not a loop-host exchange')

    @property
    def name(self):
        """The segment's name (what the loop process attaches to)."""
        return self.memory.name

    def close(self, unlink=None):
        """Drop the views and close; the owner (or ``unlink=True``) also removes the segment."""
        self.segment = None
        self.header = None
        self.memory.close()
        if self.owner if unlink is None else unlink:
            try:
                self.memory.unlink()
            except FileNotFoundError:
                pass

    # -- the reference slot (ROS side writes, loop reads) ------------------------------------

    def write_reference(self, stamp_ns, position, quaternion, twist, acceleration):
        """Add the newest reference sample to the slots (seqlock)."""
        header, segment = self.header, self.segment
        slot = int(header[H_REFERENCE_COUNT]) % REFERENCE_SLOTS
        header[H_REFERENCE_SEQ] += 1
        segment.reference_stamp[slot] = stamp_ns
        values = segment.reference[slot]
        values[0:3] = position
        values[3:7] = quaternion
        values[7:13] = twist
        values[13:19] = acceleration
        header[H_REFERENCE_COUNT] += 1
        header[H_REFERENCE_SEQ] += 1

    def read_reference(self, at_ns=None):
        """``(count, stamp_ns, values)``: the newest sample, or the newest at or before ``at_ns``.

        ``count`` is the number of samples written so far (0: none yet, then the rest is
        meaningless); when every stored sample is newer than ``at_ns`` the oldest is given.
        """
        header, segment = self.header, self.segment
        while True:
            before = int(header[H_REFERENCE_SEQ])
            if before % 2:
                continue
            count = int(header[H_REFERENCE_COUNT])
            stamps = segment.reference_stamp.copy()
            values = segment.reference.copy()
            if int(header[H_REFERENCE_SEQ]) == before:
                break
        if count == 0:
            return 0, 0, values[0]
        stored = min(count, REFERENCE_SLOTS)
        order = (count - stored + np.arange(stored)) % REFERENCE_SLOTS   # oldest first
        chosen = order[-1]
        if at_ns is not None:
            eligible = order[stamps[order] <= at_ns]
            chosen = eligible[-1] if eligible.size else order[0]
        return count, int(stamps[chosen]), values[chosen]

    def newest_reference_stamp(self):
        """Stamp [ns] of the newest sample (None before the first)."""
        count = int(self.header[H_REFERENCE_COUNT])
        if count == 0:
            return None
        return int(self.segment.reference_stamp[(count - 1) % REFERENCE_SLOTS])

    # -- requests (ROS side writes one at a time, loop acknowledges) -------------------------

    def post_request(self, kind):
        """Post a request; its sequence number, to wait for with :meth:`acknowledgement`."""
        request = self.segment.request
        request[1] = kind
        sequence = int(request[0]) + 1
        request[0] = sequence
        return sequence

    def pending_request(self, last_seen):
        """``(sequence, kind)`` of a request newer than ``last_seen``, or None."""
        request = self.segment.request
        sequence = int(request[0])
        if sequence == last_seen:
            return None
        return sequence, int(request[1])

    def acknowledge(self, sequence, ok, message):
        """The loop's answer to request ``sequence``."""
        encoded = message.encode('utf-8', 'replace')[:TEXT_BYTES - 1]
        text = self.segment.ack_text
        text[:] = 0
        text[:len(encoded)] = np.frombuffer(encoded, dtype=np.uint8)
        self.header[H_ACK_OK] = int(bool(ok))
        self.header[H_ACK_SEQ] = sequence

    def acknowledgement(self, sequence):
        """``(ok, message)`` once request ``sequence`` is answered, else None."""
        if int(self.header[H_ACK_SEQ]) != sequence:
            return None
        return bool(self.header[H_ACK_OK]), _text(self.segment.ack_text)

    # -- status (loop writes, ROS side reads) ------------------------------------------------

    def write_status(self, values, texts):
        """Rewrite the status block: ``values`` (floats) and up to `STATUS_TEXTS` ``texts``."""
        header, segment = self.header, self.segment
        header[H_STATUS_SEQ] += 1
        segment.status[:len(values)] = values
        for index, text in enumerate(texts):
            encoded = text.encode('utf-8', 'replace')[:TEXT_BYTES - 1]
            row = segment.status_text[index]
            row[:] = 0
            row[:len(encoded)] = np.frombuffer(encoded, dtype=np.uint8)
        header[H_STATUS_SEQ] += 1

    def read_status(self):
        """``(values, texts)`` of the status block (a consistent copy)."""
        header, segment = self.header, self.segment
        while True:
            before = int(header[H_STATUS_SEQ])
            if before % 2:
                continue
            values = segment.status.copy()
            texts = [_text(row) for row in segment.status_text]
            if int(header[H_STATUS_SEQ]) == before:
                return values, texts

    # -- the ring of period records (loop writes, ROS side reads) ----------------------------

    def append_record(self, record):
        """Write one period's record and publish it by advancing the count."""
        count = int(self.header[H_RING_COUNT])
        self.segment.ring[count % RING_LENGTH] = record
        self.header[H_RING_COUNT] = count + 1

    def records_since(self, seen):
        """``(records, count, lost)``: the records after the first ``seen``, oldest first."""
        count = int(self.header[H_RING_COUNT])
        lost = max(0, count - seen - (RING_LENGTH - 16))
        first = seen + lost
        if first >= count:
            return np.empty((0, RECORD_WIDTH)), count, lost
        indices = np.arange(first, count) % RING_LENGTH
        return self.segment.ring[indices].copy(), count, lost


def _text(row):
    raw = bytes(row)
    return raw.split(b'\0', 1)[0].decode('utf-8', 'replace')
