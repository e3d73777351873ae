"""Game telemetry over UDP: published motion packets decoded; a loopback receiver that fades."""

import ipaddress
import math
import socket
import struct

import numpy as np

from parallel_platform.driving.f1 import F1MotionDecoder
from parallel_platform.driving.forza import ForzaDataOutDecoder
from parallel_platform.driving.motion import neutral_motion, STANDARD_GRAVITY, VehicleMotion
from parallel_platform.driving.packets import (apply_signs, finite, PACKET_ERROR_KINDS,
                                               PacketError)
from parallel_platform.driving.xplane import XPlane11DataDecoder, XPlaneDataDecoder

#: Largest datagram read [bytes]; every supported packet is far smaller.
MAX_DATAGRAM = 2048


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
        floats = finite(fields[1:13], 'OutSim')
        angular_velocity, (heading, pitch, roll) = floats[0:3], floats[3:6]
        acceleration = floats[6:9]
        rotation = _rotation_z(heading) @ _rotation_x(pitch) @ _rotation_y(roll)
        to_vehicle = self._car_to_vehicle @ rotation.T
        specific_force = to_vehicle @ (acceleration + np.array([0.0, 0.0, self.gravity]))
        return apply_signs(VehicleMotion(specific_force, to_vehicle @ angular_velocity),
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
        floats = finite(self.layout.unpack_from(data, 0)[1:], 'BeamNG')
        acc_x, acc_y, acc_z = floats[6:9]
        specific_force = np.array([acc_y, -acc_x, acc_z + self.gravity])
        return apply_signs(VehicleMotion(specific_force, floats[15:18].copy()), self.signs)


#: Decoders by protocol name (``udp:<name>`` of the bringup, parameter ``telemetry``).
DECODERS = {decoder.name: decoder
            for decoder in (F1MotionDecoder, XPlaneDataDecoder, XPlane11DataDecoder,
                            ForzaDataOutDecoder, OutSimDecoder, BeamNGMotionSimDecoder)}
#: Re-exported for the decoders' users.
__all__ = ['DECODERS', 'make_decoder', 'PacketError', 'TelemetryReceiver'] + [
    decoder.__name__ for decoder in DECODERS.values()]


def make_decoder(name, **options):
    """A decoder by name, one of :data:`DECODERS`."""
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
    ``accepted`` (valid, whether or not they carried a cue of their own),
    one per :data:`PACKET_ERROR_KINDS` (``truncated``, ``malformed``,
    ``foreign``, ``no_player_car``, ``incomplete``); :attr:`dropped` is the
    sum of those. A stream of valid packets that cannot be cued (spectating,
    rows not enabled) is not live, so it fades to neutral, and
    :meth:`status` says why.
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
        self.received = self.accepted = 0
        self._errors = dict.fromkeys(PACKET_ERROR_KINDS, 0)
        self._last_unusable = None      # (time, message) of the last no-player/incomplete one
        self._latest = self.neutral
        self._last_valid_time = None
        self._last_poll_time = None
        self.weight = 0.0

    @property
    def dropped(self):
        """Datagrams dropped, of every kind of :data:`PACKET_ERROR_KINDS` together."""
        return sum(self._errors.values())

    @property
    def counters(self):
        """All counters as a dict."""
        return {'received': self.received, 'accepted': self.accepted, **self._errors,
                'dropped': self.dropped}

    def status(self, now):
        """``(live, message, values)`` at ``now``: why a stream is not live, and the decoder's
        own diagnostics (e.g. where the F1 rates come from)."""
        live = self.live(now)
        if live:
            message = 'live'
        elif self._last_unusable is not None and now - self._last_unusable[0] <= \
                self.stale_after:
            message = 'not live: ' + self._last_unusable[1]
        else:
            message = 'not live'
        diagnostics = getattr(self.decoder, 'diagnostics', None)
        return live, message, dict(diagnostics() if diagnostics else {})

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
                self._errors[error.kind] += 1
                if error.kind in ('no_player_car', 'incomplete'):
                    self._last_unusable = (now, str(error))
                continue
            except struct.error:
                self._errors['malformed'] += 1
                continue
            self.accepted += 1
            if motion is not None:      # None: valid, but no cue of its own (F1 Motion Ex)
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
