"""Codemasters/EA F1 telemetry: the Motion packet (F1 2018-25) and Motion Ex (F1 23-25)."""

import struct

import numpy as np

from parallel_platform.driving.motion import STANDARD_GRAVITY, VehicleMotion
from parallel_platform.driving.packets import apply_signs, finite, PacketError

#: Packet ids read (the header's ``m_packetId``).
MOTION, MOTION_EX = 0, 13
#: ``m_playerCarIndex`` when the game has no player car (spectating).
NO_PLAYER = 255
#: Header layouts by packet format: struct, field names, cars in the motion packet, and
#: whether the motion packet ends with the player car's extra data (up to F1 22).
_HEADERS = {
    2018: ('<HBBQfIB', ('packetFormat', 'packetVersion', 'packetId', 'sessionUID',
                        'sessionTime', 'frameIdentifier', 'playerCarIndex'), 20, True),
    2019: ('<HBBBBQfIB', ('packetFormat', 'gameMajorVersion', 'gameMinorVersion',
                          'packetVersion', 'packetId', 'sessionUID', 'sessionTime',
                          'frameIdentifier', 'playerCarIndex'), 20, True),
    2020: ('<HBBBBQfIBB', ('packetFormat', 'gameMajorVersion', 'gameMinorVersion',
                           'packetVersion', 'packetId', 'sessionUID', 'sessionTime',
                           'frameIdentifier', 'playerCarIndex', 'secondaryPlayerCarIndex'),
           22, True),
    2023: ('<HBBBBBQfIIBB', ('packetFormat', 'gameYear', 'gameMajorVersion',
                             'gameMinorVersion', 'packetVersion', 'packetId', 'sessionUID',
                             'sessionTime', 'frameIdentifier', 'overallFrameIdentifier',
                             'playerCarIndex', 'secondaryPlayerCarIndex'), 22, False),
}
_HEADER_OF_FORMAT = {2018: 2018, 2019: 2019, 2020: 2020, 2021: 2020, 2022: 2020,
                     2023: 2023, 2024: 2023, 2025: 2023}
#: Packet formats read.
PACKET_FORMATS = tuple(_HEADER_OF_FORMAT)
#: ``CarMotionData`` (60 bytes): its fields in order.
_CAR = struct.Struct('<6f6h6f')
_CAR_FIELDS = ('worldPositionX', 'worldPositionY', 'worldPositionZ', 'worldVelocityX',
               'worldVelocityY', 'worldVelocityZ', 'worldForwardDirX', 'worldForwardDirY',
               'worldForwardDirZ', 'worldRightDirX', 'worldRightDirY', 'worldRightDirZ',
               'gForceLateral', 'gForceLongitudinal', 'gForceVertical', 'yaw', 'pitch', 'roll')
_WHEELS = ('suspensionPosition', 'suspensionVelocity', 'suspensionAcceleration', 'wheelSpeed')
_BODY = ('localVelocityX', 'localVelocityY', 'localVelocityZ', 'angularVelocityX',
         'angularVelocityY', 'angularVelocityZ', 'angularAccelerationX', 'angularAccelerationY',
         'angularAccelerationZ', 'frontWheelsAngle')
#: The motion packet's player-car tail up to F1 22: (name, count) of float fields.
_TAIL = [(name, 4) for name in _WHEELS + ('wheelSlip',)] + [(name, 1) for name in _BODY]
#: Motion Ex (F1 23-25), after the header: (name, count) of float fields, by packet format.
_MOTION_EX_23 = ([(name, 4) for name in _WHEELS + ('wheelSlipRatio', 'wheelSlipAngle',
                                                   'wheelLatForce', 'wheelLongForce')]
                 + [('heightOfCOGAboveGround', 1)] + [(name, 1) for name in _BODY]
                 + [('wheelVertForce', 4)])
_MOTION_EX_24 = _MOTION_EX_23 + [(name, 1) for name in (
    'frontAeroHeight', 'rearAeroHeight', 'frontRollAngle', 'rearRollAngle', 'chassisYaw')]
_MOTION_EX_25 = _MOTION_EX_24 + [('chassisPitch', 1), ('wheelCamber', 4),
                                 ('wheelCamberGain', 4)]
_MOTION_EX = {2023: _MOTION_EX_23, 2024: _MOTION_EX_24, 2025: _MOTION_EX_25}


def _floats(fields, data, offset):
    """The float fields ``[(name, count)]`` at ``offset``: a dict, arrays as lists."""
    values = struct.unpack_from(f'<{sum(count for _, count in fields)}f', data, offset)
    result, index = {}, 0
    for name, count in fields:
        result[name] = values[index] if count == 1 else list(values[index:index + count])
        index += count
    return result


def _size(fields):
    return 4 * sum(count for _, count in fields)


def read_header(data):
    """The ``PacketHeader`` of an F1 datagram as a dict of its fields (spec names).

    Raises
    ------
    PacketError
        ``truncated`` if shorter than its header, ``foreign`` for another packet format.
    """
    if len(data) < 2:
        raise PacketError('truncated', f'F1: {len(data)} bytes, no packet format')
    packet_format = struct.unpack_from('<H', data, 0)[0]
    if packet_format not in _HEADER_OF_FORMAT:
        raise PacketError('foreign', f'F1: packet format {packet_format} not supported '
                          f'(have {PACKET_FORMATS[0]}-{PACKET_FORMATS[-1]})')
    layout, names, _, _ = _HEADERS[_HEADER_OF_FORMAT[packet_format]]
    size = struct.calcsize(layout)
    if len(data) < size:
        raise PacketError('truncated', f'F1 {packet_format}: {len(data)} bytes, header needs '
                          f'{size}')
    return dict(zip(names, struct.unpack_from(layout, data, 0)))


def _exact_size(data, expected, what):
    if len(data) < expected:
        raise PacketError('truncated', f'{what}: {len(data)} bytes, expected {expected}')
    if len(data) > expected:
        raise PacketError('malformed', f'{what}: {len(data)} bytes, expected {expected}')


def read_motion(data):
    """Every field of a Motion packet (id 0): ``{'header', 'cars', 'player'}``.

    ``cars`` lists one dict per car (``CarMotionData``, spec names);
    ``player`` is the player car's extra data of F1 2018-22 (None later).
    """
    header = read_header(data)
    layout, _, cars, tail = _HEADERS[_HEADER_OF_FORMAT[header['packetFormat']]]
    offset = struct.calcsize(layout)
    _exact_size(data, offset + cars * _CAR.size + (_size(_TAIL) if tail else 0),
                f'F1 {header["packetFormat"]} motion')
    car_list = [dict(zip(_CAR_FIELDS, _CAR.unpack_from(data, offset + car * _CAR.size)))
                for car in range(cars)]
    player = _floats(_TAIL, data, offset + cars * _CAR.size) if tail else None
    return {'header': header, 'cars': car_list, 'player': player}


def read_motion_ex(data):
    """Every field of a Motion Ex packet (id 13, F1 23-25): the header and the spec's fields."""
    header = read_header(data)
    fields = _MOTION_EX.get(header['packetFormat'])
    if fields is None:
        raise PacketError('foreign', f'F1 {header["packetFormat"]}: no Motion Ex packet '
                          'before 2023')
    offset = struct.calcsize(_HEADERS[2023][0])
    _exact_size(data, offset + _size(fields), f'F1 {header["packetFormat"]} motion ex')
    return {'header': header, **_floats(fields, data, offset)}


def local_to_vehicle(x, y, z):
    """A vector of the car's local axes (x left, y up, z forward: right-handed) in the vehicle
    frame (x forward, y left, z up)."""
    return np.array([z, x, y], dtype=float)


class F1MotionDecoder:
    """Codemasters/EA F1 telemetry (UDP port 20777): Motion (id 0) and Motion Ex (id 13).

    Source: the EA/Codemasters "F1 23 UDP Specification" (F1 24 and 25 add
    Motion Ex fields at the end; F1 2018-22 in their own specifications),
    all little-endian and packed, as transcribed in e.g. github.com/
    racehub-io/f1-telemetry-client; checked field by field against that
    library's decodes of packets recorded from the games
    (``../shared/telemetry/f1``). The header is 21 (2018), 23 (2019), 24
    (2020-22) or 29 bytes (2023-25); then ``CarMotionData[20 or 22]`` of 60
    bytes::

        0  float worldPosition[3] [m]     12 float worldVelocity[3] [m/s]
        24 int16 worldForwardDir[3]       30 int16 worldRightDir[3]  (/32767)
        36 float gForceLateral            40 float gForceLongitudinal
        44 float gForceVertical  [g]      48 float yaw, pitch, roll [rad]

    up to F1 22 followed by the player car's extra data (wheel data, local
    and angular velocity); from F1 23 that data is the Motion Ex packet.

    What the recordings show (``../shared/telemetry/f1``, and tests in
    ``test/test_f1_recordings.py``): the world is right-handed with Y up
    (``forward x right = -Y`` in every packet); the car's local axes are x
    left, y up, z forward (``localVelocityX = -worldVelocity . rightDir``,
    F1 2018, 2019, 2022); the g-forces are the kinematic acceleration without
    gravity: ``gForceVertical`` reads 0 at speed on level track (the median
    of the moving cars of F1 2018-25) and every g-force reads 0.000 at rest
    on the grid (F1 2020, 2021, 2024), so gravity must be added; positive
    ``gForceLateral`` is towards the LEFT: the player's yaw rate times speed
    (F1 2018: +1.20 g against +1.10, 2019: +2.04 against +2.18, 2022: +0.20
    against +0.18) and the path curvature from cars following on the same
    line (F1 2018, 2019, 2022, 2024, 2025) agree with it. ``yaw`` is
    ``atan2(forwardX, forwardZ)`` (anticlockwise from above), ``roll`` is
    ``-asin(rightY)`` (right side down) and, from F1 2022 on, ``pitch`` is
    ``-asin(forwardY)`` (nose down), all right-handed about the vehicle
    axes.

    Conversion: specific force ``g0 ([longitudinal, lateral, vertical] +
    up)``, ``up`` the world's up direction in the car's axes from its own
    forward and right directions (``[forwardY, -rightY, ...]``, +1 g up on
    level ground); with ``vertical_includes_gravity=True`` (not what the
    games send) nothing is added. Rates: the packet's angular velocity up
    to F1 22; from F1 23 the Motion Ex angular velocity of the same session
    within ``motion_ex_max_age`` of session time, else (Motion Ex off or
    lost) the differences of successive angles over ``m_sessionTime``
    (Euler rates as body rates), zero after a gap of more than 0.5 s or a
    time reversal. A Motion Ex packet that arrives after its motion packet
    gives the cue again with its rates; :attr:`rates_from` says which rates
    the last cue had. ``playerCarIndex = 255`` (spectating) raises
    ``no_player_car``.
    """

    name = 'f1'
    default_port = 20777
    packet_formats = PACKET_FORMATS

    def __init__(self, signs=(1, 1, 1, 1, 1, 1), vertical_includes_gravity=False,
                 gravity=STANDARD_GRAVITY, motion_ex_max_age=0.1):
        self.signs = np.asarray(signs, dtype=float)
        self.vertical_includes_gravity = vertical_includes_gravity
        self.gravity = gravity
        self.motion_ex_max_age = float(motion_ex_max_age)
        self.rates_from = None
        self.reset()

    def reset(self):
        """Forget the previous angles, force and Motion Ex rates (the next rate is zero)."""
        self._previous = None
        self._force = None
        self._motion_ex = None

    def diagnostics(self):
        """Values for the diagnostics: where the rates of the last cue came from."""
        return {'rates_from': self.rates_from or 'none yet'}

    def decode(self, data):
        """Decode one datagram into a :class:`VehicleMotion`, None, or raise PacketError.

        None: a valid Motion Ex packet before any motion packet of its time.
        """
        header = read_header(data)
        if header['packetId'] == MOTION:
            return self._motion(data)
        if header['packetId'] == MOTION_EX:
            return self._motion_ex_packet(data)
        raise PacketError('foreign', f'F1: packet id {header["packetId"]} is neither motion '
                          'nor motion ex')

    @staticmethod
    def _player(header, cars):
        player = header['playerCarIndex']
        if player == NO_PLAYER:
            raise PacketError('no_player_car', 'F1: no player car (playerCarIndex 255: the '
                              'game is spectating)')
        if player >= cars:
            raise PacketError('malformed', f'F1: player car index {player} out of range '
                              f'0-{cars - 1}')
        return player

    def _motion(self, data):
        packet = read_motion(data)
        header = packet['header']
        car = packet['cars'][self._player(header, len(packet['cars']))]
        lateral, longitudinal, vertical = finite(
            [car['gForceLateral'], car['gForceLongitudinal'], car['gForceVertical']],
            'F1 g-force')
        angles = finite([car['roll'], car['pitch'], car['yaw']], 'F1 angles')
        session_time = float(finite(header['sessionTime'], 'F1 session time'))
        force = np.array([longitudinal, lateral, vertical])
        if not self.vertical_includes_gravity:
            forward = np.array([car[f'worldForwardDir{axis}'] for axis in 'XYZ']) / 32767.0
            right = np.array([car[f'worldRightDir{axis}'] for axis in 'XYZ']) / 32767.0
            force += np.array([forward[1], -right[1], np.cross(right, forward)[1]])
        self._force = (header['sessionUID'], session_time, self.gravity * force)
        if packet['player'] is not None:
            tail = packet['player']
            rates = local_to_vehicle(*finite([tail['angularVelocityX'], tail['angularVelocityY'],
                                              tail['angularVelocityZ']], 'F1 angular velocity'))
            self.rates_from = 'motion packet'
        else:
            rates = self._current_motion_ex(header['sessionUID'], session_time)
            self.rates_from = 'motion ex'
            if rates is None:
                rates = self._angle_rates(session_time, angles)
                self.rates_from = 'angle differences'
        self._previous = (session_time, angles)
        return apply_signs(VehicleMotion(self._force[2].copy(), rates), self.signs)

    def _angle_rates(self, session_time, angles):
        if self._previous is None:
            return np.zeros(3)
        previous_time, previous_angles = self._previous
        elapsed = session_time - previous_time
        if not 0.0 < elapsed <= 0.5:
            return np.zeros(3)
        return np.angle(np.exp(1j * (angles - previous_angles))) / elapsed

    def _current_motion_ex(self, session, session_time):
        if self._motion_ex is None:
            return None
        ex_session, ex_time, rates = self._motion_ex
        if ex_session != session or abs(session_time - ex_time) > self.motion_ex_max_age:
            return None
        return rates.copy()

    def _motion_ex_packet(self, data):
        packet = read_motion_ex(data)
        header = packet['header']
        self._player(header, 22)
        rates = local_to_vehicle(*finite([packet['angularVelocityX'],
                                          packet['angularVelocityY'],
                                          packet['angularVelocityZ']], 'F1 angular velocity'))
        session_time = float(finite(header['sessionTime'], 'F1 session time'))
        self._motion_ex = (header['sessionUID'], session_time, rates)
        if self._force is None:
            return None
        session, force_time, force = self._force
        if session != header['sessionUID'] or abs(session_time - force_time) > \
                self.motion_ex_max_age:
            return None
        self.rates_from = 'motion ex'
        return apply_signs(VehicleMotion(force.copy(), rates.copy()), self.signs)
