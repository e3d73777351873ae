"""Telemetry decoders against packets built from the published layouts; loopback receiver."""

import math
import socket
import struct
import time

import numpy as np
import pytest

from parallel_platform.driving.motion import STANDARD_GRAVITY as G
from parallel_platform.driving.telemetry import (BeamNGMotionSimDecoder, F1MotionDecoder,
                                                 make_decoder, OutSimDecoder, PacketError,
                                                 TelemetryReceiver)


def f1_motion_packet(player=3, g_forces=(0.5, -1.0, 0.0), angles=(0.0, 0.0, 0.0),
                     session_time=10.0, packet_format=2024, packet_id=0):
    """F1 23/24 motion packet byte for byte: 29-byte header, 22 cars of 60 bytes, LE."""
    packet = bytearray(1349)
    struct.pack_into('<H', packet, 0, packet_format)      # m_packetFormat
    packet[2] = 24                                        # m_gameYear
    packet[3], packet[4], packet[5] = 1, 2, 1             # major, minor, packet version
    packet[6] = packet_id                                 # m_packetId
    struct.pack_into('<Q', packet, 7, 0x1234567890ABCDEF)  # m_sessionUID
    struct.pack_into('<f', packet, 15, session_time)      # m_sessionTime
    struct.pack_into('<I', packet, 19, 1000)              # m_frameIdentifier
    struct.pack_into('<I', packet, 23, 1000)              # m_overallFrameIdentifier
    packet[27] = player                                   # m_playerCarIndex
    packet[28] = 255                                      # m_secondaryPlayerCarIndex
    for car in range(22):
        base = 29 + 60 * car
        struct.pack_into('<3f', packet, base, 100.0 + car, 2.0, -50.0)     # position
        struct.pack_into('<3f', packet, base + 12, 30.0, 0.0, 1.0)         # velocity
        struct.pack_into('<3h', packet, base + 24, 32767, 0, 0)            # forward dir
        struct.pack_into('<3h', packet, base + 30, 0, 0, 32767)            # right dir
        forces = g_forces if car == player else (9.0, 9.0, 9.0)            # other cars differ
        struct.pack_into('<3f', packet, base + 36, *forces)                # lat, long, vert
        struct.pack_into('<3f', packet, base + 48, *angles)                # yaw, pitch, roll
    return bytes(packet)


def outsim_packet(heading=0.0, pitch=0.0, roll=0.0, angular_velocity=(0.0, 0.0, 0.0),
                  acceleration=(0.0, 0.0, 0.0), identifier=None):
    """LFS OutSimPack byte for byte (InSim.txt): 64 bytes, 68 with the ID, LE."""
    packet = bytearray(64 if identifier is None else 68)
    struct.pack_into('<I', packet, 0, 123456)                    # Time [ms]
    struct.pack_into('<3f', packet, 4, *angular_velocity)        # AngVel
    struct.pack_into('<f', packet, 16, heading)                  # Heading
    struct.pack_into('<f', packet, 20, pitch)                    # Pitch
    struct.pack_into('<f', packet, 24, roll)                     # Roll
    struct.pack_into('<3f', packet, 28, *acceleration)           # Accel
    struct.pack_into('<3f', packet, 40, 20.0, 0.0, 0.0)          # Vel
    struct.pack_into('<3i', packet, 52, 65536 * 10, -65536, 0)   # Pos, 1 m = 65536
    if identifier is not None:
        struct.pack_into('<i', packet, 64, identifier)           # ID
    return bytes(packet)


def beamng_packet(acceleration=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), magic=b'BNG1'):
    """BeamNG MotionSim packet byte for byte: 'BNG1' and 21 LE floats, 88 bytes."""
    packet = bytearray(88)
    packet[0:4] = magic
    struct.pack_into('<3f', packet, 4, 1.0, 2.0, 3.0)            # pos
    struct.pack_into('<3f', packet, 16, 0.0, 20.0, 0.0)          # vel
    struct.pack_into('<3f', packet, 28, *acceleration)           # acc, gravity not included
    struct.pack_into('<3f', packet, 40, 0.0, 0.0, 1.0)           # up vector
    struct.pack_into('<3f', packet, 52, 0.01, 0.02, 0.3)         # roll/pitch/yaw pos
    struct.pack_into('<3f', packet, 64, *rates)                  # roll/pitch/yaw vel
    struct.pack_into('<3f', packet, 76, 0.0, 0.0, 0.0)           # roll/pitch/yaw acc
    return bytes(packet)


def test_f1_motion_packet_layout_and_conversion():
    # lateral positive to the left, gravity added along the car's up (level here: +1 g)
    decoder = F1MotionDecoder()
    motion = decoder.decode(f1_motion_packet(player=3, g_forces=(0.5, -1.0, 0.0)))
    np.testing.assert_allclose(motion.specific_force, G * np.array([-1.0, 0.5, 1.0]),
                               rtol=1e-6)
    assert decoder.rates_from == 'angle differences'
    np.testing.assert_array_equal(motion.angular_velocity, np.zeros(3))
    # rates from successive angles over the session time (yaw, pitch, roll in the packet)
    motion = decoder.decode(f1_motion_packet(angles=(0.01, -0.004, 0.002), session_time=10.05))
    np.testing.assert_allclose(motion.angular_velocity, [0.04, -0.08, 0.2], rtol=1e-4)


@pytest.mark.parametrize('packet, kind', [
    (f1_motion_packet()[:1348], 'truncated'),
    (f1_motion_packet()[:20], 'truncated'),
    (f1_motion_packet() + b'\0', 'malformed'),
    (f1_motion_packet(player=22), 'malformed'),
    (f1_motion_packet(g_forces=(math.nan, 0.0, 1.0)), 'malformed'),
    (f1_motion_packet(packet_id=6), 'foreign'),
    (f1_motion_packet(packet_format=2017), 'foreign'),
    (f1_motion_packet(player=255), 'no_player_car'),
])
def test_f1_bad_packets(packet, kind):
    with pytest.raises(PacketError) as error:
        F1MotionDecoder().decode(packet)
    assert error.value.kind == kind


def test_outsim_layout_and_world_to_vehicle_frame():
    # Heading +90 deg (anticlockwise from above): the car's forward axis is world -X.
    packet = outsim_packet(heading=math.pi / 2, acceleration=(-3.0, 0.0, 0.0),
                           angular_velocity=(0.0, 0.0, 0.4))
    motion = OutSimDecoder().decode(packet)
    np.testing.assert_allclose(motion.specific_force, [3.0, 0.0, G], atol=1e-6)
    np.testing.assert_allclose(motion.angular_velocity, [0.0, 0.0, 0.4], atol=1e-7)
    # Roll about the car's forward axis (Y) tilts gravity into the vehicle's lateral axis.
    motion = OutSimDecoder().decode(outsim_packet(roll=0.1, identifier=7))
    np.testing.assert_allclose(motion.specific_force, [0.0, G * math.sin(0.1),
                                                       G * math.cos(0.1)], atol=1e-6)


@pytest.mark.parametrize('packet, kind', [
    (outsim_packet()[:63], 'truncated'),
    (outsim_packet() + b'\0' * 6, 'malformed'),
    (outsim_packet(acceleration=(math.inf, 0.0, 0.0)), 'malformed'),
    (b'LFST' + bytes(276), 'foreign'),
])
def test_outsim_bad_packets(packet, kind):
    with pytest.raises(PacketError) as error:
        OutSimDecoder().decode(packet)
    assert error.value.kind == kind


def test_beamng_layout_and_conversion():
    motion = BeamNGMotionSimDecoder().decode(beamng_packet((1.0, 2.0, 0.5), (0.1, -0.2, 0.3)))
    np.testing.assert_allclose(motion.specific_force, [2.0, -1.0, 0.5 + G], rtol=1e-6)
    np.testing.assert_allclose(motion.angular_velocity, [0.1, -0.2, 0.3], rtol=1e-6)


@pytest.mark.parametrize('packet, kind', [
    (beamng_packet()[:87], 'truncated'),
    (beamng_packet() + b'\0' * 4, 'malformed'),
    (beamng_packet(acceleration=(math.nan, 0.0, 0.0)), 'malformed'),
    (beamng_packet(magic=b'BNG2'), 'foreign'),
])
def test_beamng_bad_packets(packet, kind):
    with pytest.raises(PacketError) as error:
        BeamNGMotionSimDecoder().decode(packet)
    assert error.value.kind == kind


@pytest.mark.parametrize('address', ['0.0.0.0', '192.168.1.10', '::', 'localhost-ish'])
def test_receiver_refuses_non_loopback_addresses(address):
    with pytest.raises(ValueError):
        TelemetryReceiver(OutSimDecoder(), address=address, port=0)


def _poll_until(receiver, count, now, deadline_seconds=5.0):
    """Poll at a fixed synthetic time until ``count`` datagrams arrived (bounded wait)."""
    deadline = time.monotonic() + deadline_seconds
    motion = receiver.poll(now)
    while receiver.received < count and time.monotonic() < deadline:
        time.sleep(0.005)
        motion = receiver.poll(now)
    return motion


def test_receiver_over_loopback_counts_drops_and_fades():
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with TelemetryReceiver(make_decoder('beamng'), port=0, fade_time=0.5,
                           stale_after=0.2) as receiver:
        assert receiver.address == '127.0.0.1' and receiver.port != 0
        target = ('127.0.0.1', receiver.port)
        good = beamng_packet((0.0, 4.0, 0.0), (0.0, 0.0, 0.5))
        for datagram in (good, good[:40], good + b'xx', beamng_packet(magic=b'XXXX'),
                         outsim_packet(), good):
            sender.sendto(datagram, target)
        now = 0.0
        _poll_until(receiver, 6, now)
        assert receiver.counters == {'received': 6, 'accepted': 2, 'truncated': 1,
                                     'malformed': 1, 'foreign': 2, 'no_player_car': 0,
                                     'incomplete': 0, 'dropped': 4}
        # fade in from neutral, at most 1 / fade_time of the difference per second
        outputs = []
        for _ in range(60):
            now += 0.01
            sender.sendto(good, target)
            outputs.append(_poll_until(receiver, receiver.received + 1, now).specific_force)
        assert receiver.weight == pytest.approx(1.0)
        np.testing.assert_allclose(outputs[-1], [4.0, 0.0, G], rtol=1e-6)
        # the stream stops: stale after 0.2 s, then a linear fade to neutral over 0.5 s
        for _ in range(100):
            now += 0.01
            outputs.append(receiver.poll(now).specific_force)
        steps = np.abs(np.diff(np.array(outputs)[:, 0]))
        assert np.max(steps) <= 4.0 * 0.01 / 0.5 + 1e-9      # never a jump
        np.testing.assert_allclose(outputs[-1], [0.0, 0.0, G])
        assert receiver.weight == 0.0
    sender.close()
