"""Game telemetry over UDP: published motion packets decoded; a loopback receiver that fades."""

import ipaddress
import math
import socket
import struct

import numpy as np

from parallel_platform.driving.motion import neutral_motion, STANDARD_GRAVITY, VehicleMotion

#: Largest datagram read [bytes]; every supported packet is far smaller.
MAX_DATAGRAM = 2048


class PacketError(ValueError):
    """A datagram is not a usable motion packet; ``kind`` says why.

    ``kind`` is ``'truncated'`` (shorter than the published layout),
    ``'malformed'`` (right source, impossible content: wrong size,
    non-finite values, index out of range) or ``'foreign'`` (another
    protocol, version or packet type).
    """

    def __init__(self, kind, message):
        super().__init__(message)
        self.kind = kind


def _finite(values, name):
    values = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(values)):
        raise PacketError('malformed', f'{name}: non-finite value')
    return values


def _apply_signs(motion, signs):
    signs = np.asarray(signs, dtype=float)
    return VehicleMotion(motion.specific_force * signs[:3], motion.angular_velocity * signs[3:])


class F1MotionDecoder:
    """Codemasters/EA F1 23, F1 24 and F1 25 motion packet (packet id 0, UDP port 20777).

    Source: the EA/Codemasters "F1 23 UDP Specification" (and F1 24/25,
    unchanged for this packet), as transcribed in e.g.
    github.com/rayani1203/F1PitWall ``core/packetStructs.hpp``: all fields
    little-endian and packed.

    ``PacketHeader`` (29 bytes)::

        0  uint16 m_packetFormat (2023, 2024, 2025)   2  uint8 m_gameYear
        3  uint8  m_gameMajorVersion                  4  uint8 m_gameMinorVersion
        5  uint8  m_packetVersion                     6  uint8 m_packetId (0: motion)
        7  uint64 m_sessionUID                        15 float m_sessionTime [s]
        19 uint32 m_frameIdentifier                   23 uint32 m_overallFrameIdentifier
        27 uint8  m_playerCarIndex                    28 uint8 m_secondaryPlayerCarIndex

    then ``CarMotionData m_carMotionData[22]`` of 60 bytes each (1349 bytes
    in all)::

        0  float worldPosition[3] [m]     12 float worldVelocity[3] [m/s]
        24 int16 worldForwardDir[3]       30 int16 worldRightDir[3]  (/32767)
        36 float gForceLateral            40 float gForceLongitudinal
        44 float gForceVertical  [g]      48 float yaw, pitch, roll [rad]

    Conversion (the specification gives no sign conventions; these are
    assumptions to confirm on a live game, and ``signs`` flips any axis):
    specific force ``g0 * [longitudinal, -lateral, vertical]`` (lateral
    positive to the right, vertical the full 1 g at rest; with
    ``vertical_includes_gravity=False`` 1 g is added). This packet carries
    no angular velocity since F1 23 (it moved to the player-only Motion Ex
    packet), so the roll, pitch and yaw rates are the differences of
    successive angles over ``m_sessionTime`` (small-angle: Euler rates as
    body rates), zero after a gap of more than 0.5 s or a time reversal.
    """

    name = 'f1'
    default_port = 20777
    packet_formats = (2023, 2024, 2025)
    header = struct.Struct('<HBBBBBQfIIBB')
    car = struct.Struct('<6f6h6f')
    cars = 22
    size = 29 + 22 * 60

    def __init__(self, signs=(1, 1, 1, 1, 1, 1), vertical_includes_gravity=True,
                 gravity=STANDARD_GRAVITY):
        self.signs = np.asarray(signs, dtype=float)
        self.vertical_includes_gravity = vertical_includes_gravity
        self.gravity = gravity
        self._previous = None

    def reset(self):
        """Forget the previous angles (the next rate is zero)."""
        self._previous = None

    def decode(self, data):
        """Decode one datagram into a :class:`VehicleMotion` (player car), or raise PacketError."""
        if len(data) < self.header.size:
            raise PacketError('truncated', f'F1: {len(data)} bytes, header needs 29')
        (packet_format, _, _, _, _, packet_id, _, session_time, _, _, player,
         _) = self.header.unpack_from(data, 0)
        if packet_format not in self.packet_formats:
            raise PacketError('foreign', f'F1: packet format {packet_format} not supported')
        if packet_id != 0:
            raise PacketError('foreign', f'F1: packet id {packet_id} is not motion')
        if len(data) < self.size:
            raise PacketError('truncated', f'F1 motion: {len(data)} bytes, expected {self.size}')
        if len(data) > self.size:
            raise PacketError('malformed', f'F1 motion: {len(data)} bytes, expected {self.size}')
        if player >= self.cars:
            raise PacketError('malformed', f'F1: player car index {player} out of range')
        fields = self.car.unpack_from(data, self.header.size + player * self.car.size)
        lateral, longitudinal, vertical = _finite(fields[12:15], 'F1 g-force')
        yaw, pitch, roll = _finite(fields[15:18], 'F1 angles')
        session_time = float(_finite(session_time, 'F1 session time'))
        if not self.vertical_includes_gravity:
            vertical += 1.0
        specific_force = self.gravity * np.array([longitudinal, -lateral, vertical])
        angles = np.array([roll, pitch, yaw])
        rates = np.zeros(3)
        if self._previous is not None:
            previous_time, previous_angles = self._previous
            elapsed = session_time - previous_time
            if 0.0 < elapsed <= 0.5:
                rates = np.angle(np.exp(1j * (angles - previous_angles))) / elapsed
        self._previous = (session_time, angles)
        return _apply_signs(VehicleMotion(specific_force, rates), self.signs)


class OutSimDecoder:
    """Live for Speed OutSim, the classic ``OutSimPack`` (OutSim Opts 0; 64 or 68 bytes).

    Source: LFS ``docs/InSim.txt``, section "OutSim - motion simulator
    support" (en.lfsmanual.net/wiki/InSim.txt; also node-insim
    ``OutSimPack``, MIN_SIZE 64, MAX_SIZE 68). Little-endian::

        0  unsigned Time [ms]
        4  Vector   AngVel [rad/s]        (3 floats, world axes)
        16 float    Heading               anticlockwise from above (Z)
        20 float    Pitch                 anticlockwise from right (X)
        24 float    Roll                  anticlockwise from front (Y)
        28 Vector   Accel [m/s^2]         (world axes)
        40 Vector   Vel [m/s]             (world axes)
        52 Vec      Pos                   (3 ints, 1 m = 65536)
        64 int      ID                    (only if OutSim ID is set)

    World X and Y are on the ground, Z up; the car's own axes are X right,
    Y forward, Z up. Conversion: ``R = Rz(Heading) Rx(Pitch) Ry(Roll)``
    (car to world); specific force ``P R^T (Accel + [0, 0, g])`` (Accel
    read as the kinematic acceleration, without gravity) and angular
    velocity ``P R^T AngVel``, ``P`` taking car (right, forward, up) to
    vehicle (forward, left, up). ``OutSimPack2`` (Opts non-zero, 'LFST'
    header) is refused as foreign.
    """

    name = 'outsim'
    default_port = 4123     # LFS has no default ("OutSim Port 0" in cfg.txt): set both alike
    layout = struct.Struct('<I12f3i')
    size = 64
    size_with_id = 68
    _car_to_vehicle = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

    def __init__(self, signs=(1, 1, 1, 1, 1, 1), gravity=STANDARD_GRAVITY):
        self.signs = np.asarray(signs, dtype=float)
        self.gravity = gravity

    def reset(self):
        """Stateless; present for a uniform decoder interface."""

    def decode(self, data):
        """Decode one datagram into a :class:`VehicleMotion`, or raise PacketError."""
        if data[:4] == b'LFST':
            raise PacketError('foreign', 'OutSim: OutSimPack2 (LFST header) not supported')
        if len(data) < self.size:
            raise PacketError('truncated', f'OutSim: {len(data)} bytes, expected 64 or 68')
        if len(data) not in (self.size, self.size_with_id):
            raise PacketError('malformed', f'OutSim: {len(data)} bytes, expected 64 or 68')
        fields = self.layout.unpack_from(data, 0)
        floats = _finite(fields[1:13], 'OutSim')
        angular_velocity, (heading, pitch, roll) = floats[0:3], floats[3:6]
        acceleration = floats[6:9]
        rotation = _rotation_z(heading) @ _rotation_x(pitch) @ _rotation_y(roll)
        to_vehicle = self._car_to_vehicle @ rotation.T
        specific_force = to_vehicle @ (acceleration + np.array([0.0, 0.0, self.gravity]))
        return _apply_signs(VehicleMotion(specific_force, to_vehicle @ angular_velocity),
                            self.signs)


class BeamNGMotionSimDecoder:
    """BeamNG.drive MotionSim protocol (``BNG1``, 88 bytes, default UDP port 4444).

    Source: BeamNG documentation, "Protocols" (documentation.beamng.com/
    modding/protocols, the struct in ``lua/vehicle/protocols/motionSim.lua``).
    Little-endian, packed::

        0  char  format[4]                    "BNG1"
        4  float posX, posY, posZ             world position [m]
        16 float velX, velY, velZ             velocity [m/s]
        28 float accX, accY, accZ             acceleration, gravity not included [m/s^2]
        40 float upX, upY, upZ                vehicle up vector
        52 float rollPos, pitchPos, yawPos    [rad]
        64 float rollVel, pitchVel, yawVel    [rad/s]
        76 float rollAcc, pitchAcc, yawAcc    [rad/s^2]

    The acceleration comes from the vehicle's own (negated) sensor axes in
    ``protocols.lua``; the documentation names no axes, so this takes
    ``accY`` forward, ``accX`` to the right and ``accZ`` up, and the rates
    as roll, pitch, yaw about vehicle x, y, z (assumptions to confirm on a
    live game; ``signs`` flips any axis). Specific force:
    ``[accY, -accX, accZ + g]``.
    """

    name = 'beamng'
    default_port = 4444
    layout = struct.Struct('<4s21f')
    size = 88
    magic = b'BNG1'

    def __init__(self, signs=(1, 1, 1, 1, 1, 1), gravity=STANDARD_GRAVITY):
        self.signs = np.asarray(signs, dtype=float)
        self.gravity = gravity

    def reset(self):
        """Stateless; present for a uniform decoder interface."""

    def decode(self, data):
        """Decode one datagram into a :class:`VehicleMotion`, or raise PacketError."""
        if len(data) >= 4 and data[:4] != self.magic:
            raise PacketError('foreign', f'BeamNG: format {bytes(data[:4])!r} is not BNG1')
        if len(data) < self.size:
            raise PacketError('truncated', f'BeamNG: {len(data)} bytes, expected {self.size}')
        if len(data) > self.size:
            raise PacketError('malformed', f'BeamNG: {len(data)} bytes, expected {self.size}')
        floats = _finite(self.layout.unpack_from(data, 0)[1:], 'BeamNG')
        acc_x, acc_y, acc_z = floats[6:9]
        specific_force = np.array([acc_y, -acc_x, acc_z + self.gravity])
        return _apply_signs(VehicleMotion(specific_force, floats[15:18].copy()), self.signs)


DECODERS = {decoder.name: decoder
            for decoder in (F1MotionDecoder, OutSimDecoder, BeamNGMotionSimDecoder)}


def make_decoder(name, **options):
    """A decoder by name: ``f1``, ``outsim`` or ``beamng``."""
    if name not in DECODERS:
        raise ValueError(f'unknown telemetry protocol {name!r} (have {", ".join(DECODERS)})')
    return DECODERS[name](**options)


def _rotation_x(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rotation_y(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rotation_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class TelemetryReceiver:
    """Non-blocking UDP receiver of one game's telemetry, faded to neutral when the stream stops.

    Parameters
    ----------
    decoder : object
        One of :data:`DECODERS` (anything with ``decode(bytes)`` and ``reset()``).
    address : str
        Local address to bind; loopback (``127.0.0.1``) by default.
    port : int, optional
        Local port; the decoder's default port when omitted, 0 for any free port.
    fade_time : float
        Time to fade in from and out to neutral [s] (> 0).
    stale_after : float
        Without a valid packet for this long the stream counts as stopped [s].
    allow_non_loopback : bool
        Must be true to bind anything but a loopback address.
    max_packets_per_poll : int
        Datagrams read per :meth:`poll` at most (the rest wait for the next).

    Notes
    -----
    The socket is only ever read (``recvfrom``), never written. The output
    is ``neutral + weight (latest - neutral)``; ``weight`` moves towards 1
    while the stream is live and towards 0 once it is stale, by at most
    ``elapsed / fade_time`` per poll, so it is continuous whether the stream
    starts, stops or resumes. Counters: ``received`` (datagrams),
    ``accepted``, ``truncated``, ``malformed``, ``foreign``; :attr:`dropped`
    is the sum of the last three.
    """

    def __init__(self, decoder, address='127.0.0.1', port=None, fade_time=0.5,
                 stale_after=0.2, allow_non_loopback=False, max_packets_per_poll=64,
                 gravity=STANDARD_GRAVITY):
        try:
            parsed = ipaddress.ip_address(address)
        except ValueError as error:
            raise ValueError(f'telemetry address {address!r} is not an IP address') from error
        if not parsed.is_loopback and not allow_non_loopback:
            raise ValueError(f'refusing to bind telemetry to non-loopback address {address}: '
                             'set allow_non_loopback to listen on a network interface')
        if not fade_time > 0.0 or not stale_after > 0.0:
            raise ValueError('fade_time and stale_after must be > 0')
        self.decoder = decoder
        self.fade_time = float(fade_time)
        self.stale_after = float(stale_after)
        self.max_packets_per_poll = int(max_packets_per_poll)
        self.neutral = neutral_motion(gravity)
        family = socket.AF_INET6 if parsed.version == 6 else socket.AF_INET
        self._socket = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._socket.setblocking(False)
            self._socket.bind((address, decoder.default_port if port is None else int(port)))
        except OSError:
            self._socket.close()
            raise
        self.address, self.port = self._socket.getsockname()[:2]
        self.received = self.accepted = self.truncated = self.malformed = self.foreign = 0
        self._latest = self.neutral
        self._last_valid_time = None
        self._last_poll_time = None
        self.weight = 0.0

    @property
    def dropped(self):
        """Datagrams dropped: truncated, malformed and foreign together."""
        return self.truncated + self.malformed + self.foreign

    @property
    def counters(self):
        """All counters as a dict."""
        return {'received': self.received, 'accepted': self.accepted,
                'truncated': self.truncated, 'malformed': self.malformed,
                'foreign': self.foreign, 'dropped': self.dropped}

    def live(self, now):
        """Whether a valid packet arrived within ``stale_after`` of ``now``."""
        return (self._last_valid_time is not None
                and now - self._last_valid_time <= self.stale_after)

    def _drain(self, now):
        for _ in range(self.max_packets_per_poll):
            try:
                data, _ = self._socket.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            self.received += 1
            try:
                motion = self.decoder.decode(data)
            except PacketError as error:
                setattr(self, error.kind, getattr(self, error.kind) + 1)
                continue
            except struct.error:
                self.malformed += 1
                continue
            self.accepted += 1
            self._latest = motion
            self._last_valid_time = now

    def poll(self, now):
        """Read what has arrived and return the motion to cue at ``now``.

        Parameters
        ----------
        now : float
            Monotonic time [s] (e.g. ``time.monotonic()`` or the node's clock).

        Returns
        -------
        parallel_platform.driving.motion.VehicleMotion
            The latest decoded motion, blended with neutral by :attr:`weight`.
        """
        self._drain(now)
        elapsed = 0.0 if self._last_poll_time is None else max(0.0, now - self._last_poll_time)
        self._last_poll_time = now
        target = 1.0 if self.live(now) else 0.0
        step = elapsed / self.fade_time
        self.weight = float(np.clip(target, self.weight - step, self.weight + step))
        if self.weight == 0.0 and target == 0.0:
            self.decoder.reset()
        latest, neutral = self._latest, self.neutral
        return VehicleMotion(
            neutral.specific_force + self.weight * (latest.specific_force
                                                    - neutral.specific_force),
            neutral.angular_velocity + self.weight * (latest.angular_velocity
                                                      - neutral.angular_velocity))

    def close(self):
        """Close the socket."""
        self._socket.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
