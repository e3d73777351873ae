"""X-Plane 11 and 12 ``DATA`` output: the g-load, angular-velocity and attitude records."""

import struct

import numpy as np

from parallel_platform.driving.motion import STANDARD_GRAVITY, VehicleMotion
from parallel_platform.driving.packets import apply_signs, finite, PacketError

#: Data Output rows read: index -> the row's name on X-Plane's Data Output screen.
G_LOAD, ANGULAR_VELOCITIES, ATTITUDE = 4, 16, 17
ROW_NAMES = {G_LOAD: 'Mach, VVI, g-load', ANGULAR_VELOCITIES: 'Angular velocities',
             ATTITUDE: 'Pitch, roll, & headings'}
#: Rows the cue needs; the attitude row is read when present (diagnostics only).
REQUIRED_ROWS = (G_LOAD, ANGULAR_VELOCITIES)
PROLOGUE = 5                    # b'DATA' and one byte
RECORD = struct.Struct('<i8f')  # 36 bytes: the row index and its eight values


def read_records(data):
    """The records of an X-Plane ``DATA`` datagram: ``{index: eight floats}``.

    Raises
    ------
    PacketError
        ``foreign`` unless it starts with ``DATA``; ``truncated`` if cut
        inside the prologue or a record; ``malformed`` if an index repeats.
    """
    if len(data) >= 4 and bytes(data[:4]) != b'DATA':
        raise PacketError('foreign', f'X-Plane: {bytes(data[:4])!r} is not a DATA packet')
    if len(data) < PROLOGUE:
        raise PacketError('truncated', f'X-Plane: {len(data)} bytes, the prologue needs 5')
    if (len(data) - PROLOGUE) % RECORD.size:
        raise PacketError('truncated', f'X-Plane: {len(data)} bytes is not 5 + 36 n (a record '
                          'cut short)')
    records = {}
    for offset in range(PROLOGUE, len(data), RECORD.size):
        index, *values = RECORD.unpack_from(data, offset)
        if index in records:
            raise PacketError('malformed', f'X-Plane: row {index} twice in one packet')
        records[index] = values
    return records


def enable_hint(rows):
    """How to have X-Plane send ``rows``: one line naming each row and where to tick it."""
    names = ', '.join(f'{row} ({ROW_NAMES[row]})' for row in rows)
    return (f'X-Plane: rows {names} missing: tick their "Network via UDP" box in '
            'Settings > Data Output, and send to this address and port')


class XPlaneDataDecoder:
    """X-Plane 12 ``DATA`` output (Settings > Data Output > Network via UDP).

    Source: X-Plane's UDP documentation (``Instructions/`` of the
    installation): ``b'DATA'``, one byte, then one 36-byte record
    per ticked row of the Data Output screen, an int32 row index and eight
    float32 values, little-endian; unused values read -999. The rows and
    their values as X-Plane 11 and 12 differ, from ArduPilot's X-Plane
    SITL backend (``libraries/SITL/SIM_XPlane.cpp``, which tells the two
    versions apart by ``sim/version/xplane_internal_version``):

    * row 4 "Mach, VVI, g-load": values 4, 5, 6 the normal, axial and side
      load factor [g], gravity included (1 g in level flight), positive up,
      forward and to the right (both versions);
    * row 16 "Angular velocities": X-Plane 12 P, Q, R [deg/s]; X-Plane 11
      Q, P, R [rad/s] (:class:`XPlane11DataDecoder`); P roll right wing
      down, Q pitch nose up, R yaw nose right;
    * row 17 "Pitch, roll, & headings": pitch, roll, true heading [deg].

    Conversion to the vehicle frame (x forward, y left, z up): specific
    force ``g0 [axial, -side, normal]``, angular velocity ``[P, -Q, -R]``.
    From the layout only; not confirmed on a live X-Plane. A packet
    without rows 4 and 16 raises ``incomplete``, naming the missing rows
    and how to enable them; other rows are ignored.
    """

    name = 'xplane'
    version = 12
    default_port = 49000

    def __init__(self, signs=(1, 1, 1, 1, 1, 1), gravity=STANDARD_GRAVITY):
        self.signs = np.asarray(signs, dtype=float)
        self.gravity = gravity
        self.attitude = None
        self.rows_seen = ()

    def reset(self):
        """Stateless but for the last attitude; present for a uniform decoder interface."""
        self.attitude = None

    def diagnostics(self):
        """The rows of the last packet and its attitude (pitch, roll, heading [deg])."""
        values = {'xplane_version': self.version,
                  'xplane_rows': ' '.join(str(row) for row in self.rows_seen)}
        if self.attitude is not None:
            values.update(zip(('pitch_deg', 'roll_deg', 'heading_deg'), self.attitude))
        else:
            values['attitude'] = f'row {ATTITUDE} ({ROW_NAMES[ATTITUDE]}) not sent'
        return values

    def angular_velocity(self, values):
        """``(P, Q, R)`` [rad/s] from row 16's values (X-Plane 12: P, Q, R in deg/s)."""
        return np.radians(values[0:3])

    def decode(self, data):
        """Decode one datagram into a :class:`VehicleMotion`, or raise PacketError."""
        records = read_records(data)
        self.rows_seen = tuple(sorted(records))
        missing = [row for row in REQUIRED_ROWS if row not in records]
        if missing:
            raise PacketError('incomplete', enable_hint(missing))
        normal, axial, side = finite(records[G_LOAD][4:7], 'X-Plane g-load')
        roll_rate, pitch_rate, yaw_rate = finite(
            self.angular_velocity(records[ANGULAR_VELOCITIES]), 'X-Plane angular velocity')
        if ATTITUDE in records:
            self.attitude = tuple(float(value) for value in finite(records[ATTITUDE][0:3],
                                                                   'X-Plane attitude'))
        else:
            self.attitude = None
        motion = VehicleMotion(self.gravity * np.array([axial, -side, normal]),
                               np.array([roll_rate, -pitch_rate, -yaw_rate]))
        return apply_signs(motion, self.signs)


class XPlane11DataDecoder(XPlaneDataDecoder):
    """X-Plane 11 ``DATA`` output: as :class:`XPlaneDataDecoder` but row 16 is Q, P, R
    [rad/s]."""

    name = 'xplane11'
    version = 11

    def angular_velocity(self, values):
        """``(P, Q, R)`` [rad/s] from row 16's values (X-Plane 11: Q, P, R in rad/s)."""
        return np.array([values[1], values[0], values[2]], dtype=float)
