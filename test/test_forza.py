"""Forza Data Out against packets built from Turn 10's published layout (Sled and Dash)."""

import math
import struct

import numpy as np
import pytest

from parallel_platform.driving.forza import ForzaDataOutDecoder
from parallel_platform.driving.motion import STANDARD_GRAVITY as G
from parallel_platform.driving.packets import PacketError
from parallel_platform.driving.telemetry import make_decoder


def forza_packet(acceleration=(0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0),
                 is_race_on=1, size=232):
    """A Sled (232 bytes) or Dash datagram byte for byte: the Sled fields, then zeros."""
    packet = bytearray(size)
    struct.pack_into('<iI', packet, 0, is_race_on, 123456)                 # IsRaceOn, time
    struct.pack_into('<3f', packet, 8, 8000.0, 900.0, 4500.0)              # engine speeds
    struct.pack_into('<3f', packet, 20, *acceleration)                     # X right, Y up, Z fwd
    struct.pack_into('<3f', packet, 32, 0.5, 0.0, 30.0)                    # velocity
    struct.pack_into('<3f', packet, 44, *angular_velocity)                 # X pitch, Y yaw, Z roll
    struct.pack_into('<3f', packet, 56, 1.2, 0.01, -0.02)                  # yaw, pitch, roll
    struct.pack_into('<5i', packet, 212, 1234, 5, 800, 1, 8)               # car ordinal, ..., cyls
    if size >= 311:
        struct.pack_into('<4f', packet, 244, 30.0, 150000.0, 300.0, 80.0)  # speed, power, ...
    return bytes(packet)


@pytest.mark.parametrize('size', [232, 311, 324, 331])
def test_sled_fields_of_every_format_in_the_vehicle_frame(size):
    # braking (acceleration backwards, -Z) in a left turn (centripetal to the left, -X)
    motion = ForzaDataOutDecoder().decode(forza_packet(acceleration=(-6.0, 0.5, -8.0),
                                                       size=size))
    np.testing.assert_allclose(motion.specific_force, [-8.0, 6.0, 0.5 + G], rtol=1e-6)


def test_rates_of_the_left_handed_local_axes():
    """Direct3D's rule about X right, Y up, Z forward: +Y yaws to the right, +X pitches nose
    down, +Z rolls left side down; in the vehicle frame (right-handed) [-Z, X, -Y]."""
    motion = ForzaDataOutDecoder().decode(forza_packet(angular_velocity=(0.1, 0.4, -0.2)))
    np.testing.assert_allclose(motion.angular_velocity, [0.2, 0.1, -0.4], rtol=1e-6)


def test_gravity_option_and_signs():
    decoder = make_decoder('forza', acceleration_includes_gravity=True,
                           signs=(1, -1, 1, 1, 1, -1))
    motion = decoder.decode(forza_packet(acceleration=(1.0, G, 2.0),
                                         angular_velocity=(0.0, 0.3, 0.0)))
    np.testing.assert_allclose(motion.specific_force, [2.0, 1.0, G], rtol=1e-6)
    np.testing.assert_allclose(motion.angular_velocity, [0.0, 0.0, 0.3], rtol=1e-6)
    assert decoder.diagnostics()['forza_format'] == 'Sled'


@pytest.mark.parametrize('packet, kind', [
    (forza_packet()[:231], 'truncated'),
    (forza_packet(size=240), 'malformed'),
    (forza_packet(acceleration=(math.nan, 0.0, 0.0)), 'malformed'),
    (forza_packet(angular_velocity=(0.0, math.inf, 0.0), size=324), 'malformed'),
    (forza_packet(is_race_on=0, size=331), 'no_player_car'),
])
def test_bad_packets(packet, kind):
    with pytest.raises(PacketError) as error:
        ForzaDataOutDecoder().decode(packet)
    assert error.value.kind == kind
