"""The F1 decoder on packets recorded from the games: the fields, and the conventions by physics.

The recordings and a third-party library's decodes of them (the oracle) are in
``../shared/telemetry/f1`` beside the repository (see its README and licence).
"""

import hashlib
import json
import math
from pathlib import Path
import socket
import struct

import numpy as np
import pytest

from parallel_platform.driving.f1 import (F1MotionDecoder, local_to_vehicle, read_motion,
                                          read_motion_ex)
from parallel_platform.driving.motion import STANDARD_GRAVITY as G
from parallel_platform.driving.packets import PacketError
from parallel_platform.driving.telemetry import TelemetryReceiver

RECORDINGS = Path(__file__).resolve().parents[1].parent / 'shared' / 'telemetry' / 'f1'
pytestmark = pytest.mark.skipif(not (RECORDINGS / 'parsed_oracle.json').is_file(),
                                reason=f'the shared F1 recordings are not at {RECORDINGS}')
#: Byte offset of m_playerCarIndex in the header, by packet format (the published layouts:
#: 2018 no game version bytes, 2019-22 two of them, 2023 on also the game year and the
#: overall frame identifier).
PLAYER_OFFSET = {2018: 20, 2019: 22, 2020: 22, 2021: 22, 2022: 22, 2023: 27, 2024: 27,
                 2025: 27}


def _oracle():
    if not (RECORDINGS / 'parsed_oracle.json').is_file():
        return []
    return json.loads((RECORDINGS / 'parsed_oracle.json').read_text())


ORACLE = _oracle()
MOTION = [entry for entry in ORACLE if entry['parsed']['m_header']['m_packetId'] == 0]
MOTION_EX = [entry for entry in ORACLE if entry['parsed']['m_header']['m_packetId'] == 13]


def _packet(entry):
    return (RECORDINGS / entry['file']).read_bytes()


def _with_player(data, index):
    """The recorded packet with ``m_playerCarIndex`` set to ``index`` (to decode another car)."""
    packet = bytearray(data)
    packet[PLAYER_OFFSET[struct.unpack_from('<H', data)[0]]] = index
    return bytes(packet)


def _unit(car, name):
    return np.array([car[f'm_world{name}Dir{axis}'] for axis in 'XYZ']) / 32767.0


def _gravity_share(car):
    """The world's up direction in the car's axes (x forward, y left, z up), from its own
    forward and right directions: what the decoder must add to the g-forces."""
    forward, right = _unit(car, 'Forward'), _unit(car, 'Right')
    left = -right
    up = np.cross(forward, left)
    return np.array([forward[1], left[1], up[1]])


def _speed(car):
    return float(np.linalg.norm([car[f'm_worldVelocity{axis}'] for axis in 'XYZ']))


def _same(decoded, oracle, where):
    """Field by field: the decoded float32 and integers equal the oracle's exactly."""
    for name, value in decoded.items():
        expected = oracle['m_' + name]
        if name == 'sessionUID':
            assert str(value) == expected, where
        elif isinstance(value, list):
            np.testing.assert_array_equal(np.float32(value), np.float32(expected), where + name)
        else:
            assert np.float32(value) == np.float32(expected), (where, name, value, expected)


@pytest.mark.parametrize('entry', ORACLE, ids=[entry['file'] for entry in ORACLE])
def test_every_recorded_packet_decodes_to_the_oracle(entry):
    data = _packet(entry)
    assert hashlib.sha1(data).hexdigest() == entry['sha1']
    parsed = entry['parsed']
    if parsed['m_header']['m_packetId'] == 0:
        packet = read_motion(data)
        assert len(packet['cars']) == len(parsed['m_carMotionData'])
        for index, (car, oracle) in enumerate(zip(packet['cars'], parsed['m_carMotionData'])):
            _same(car, oracle, f'car {index} ')
        if packet['player'] is not None:
            _same(packet['player'], parsed, 'player ')
        else:
            assert 'm_localVelocityX' not in parsed
    else:
        packet = read_motion_ex(data)
        _same({name: value for name, value in packet.items() if name != 'header'}, parsed, '')
        assert set('m_' + name for name in packet) - {'m_header'} == set(parsed) - {'m_header'}
    _same(packet['header'], parsed['m_header'], 'header ')
    assert set('m_' + name for name in packet['header']) == set(parsed['m_header'])


@pytest.mark.parametrize('entry', MOTION, ids=[entry['file'] for entry in MOTION])
def test_every_car_of_every_motion_packet_converts_from_the_oracle_fields(entry):
    """Each car decoded as the player: ``g0 ([long, lat, vert] + up)`` and, up to F1 22, the
    packet's angular velocity (local x left, y up, z forward)."""
    parsed = entry['parsed']
    for index, car in enumerate(parsed['m_carMotionData']):
        if not np.any(_unit(car, 'Forward')):
            continue                                  # an empty slot (fewer cars)
        motion = F1MotionDecoder().decode(_with_player(_packet(entry), index))
        expected = G * (np.array([car['m_gForceLongitudinal'], car['m_gForceLateral'],
                                  car['m_gForceVertical']]) + _gravity_share(car))
        np.testing.assert_allclose(motion.specific_force, expected, rtol=1e-6, atol=1e-9)
        if index == parsed['m_header']['m_playerCarIndex'] and 'm_angularVelocityX' in parsed:
            np.testing.assert_allclose(motion.angular_velocity, local_to_vehicle(
                *[parsed[f'm_angularVelocity{axis}'] for axis in 'XYZ']), rtol=1e-6)


def _all_cars():
    """(packet entry, car index, car) of every car in the recordings, empty slots left out."""
    return [(entry, index, car) for entry in MOTION
            for index, car in enumerate(entry['parsed']['m_carMotionData'])
            if np.any(_unit(car, 'Forward'))]


def test_at_rest_the_specific_force_is_one_g_up():
    """Cars standing on the grid (F1 2020, 2021, 2024) read 0 g: with gravity added they feel
    1 g along the up direction of their own axes, so very nearly +g up."""
    standing = [(entry, index) for entry, index, car in _all_cars() if _speed(car) == 0.0]
    assert len(standing) >= 30
    for entry, index in standing:
        force = F1MotionDecoder().decode(_with_player(_packet(entry), index)).specific_force
        assert np.linalg.norm(force) == pytest.approx(G, rel=1e-3)
        assert force[2] > 0.999 * G and np.all(np.abs(force[:2]) < 0.02 * G), (entry['file'],
                                                                               index, force)


def test_moving_cars_feel_about_one_g_up():
    """At speed the vertical g-force scatters about 0 (kerbs, crests, aero): the decoded
    vertical specific force scatters about +1 g, not about 0."""
    vertical = [F1MotionDecoder().decode(_with_player(_packet(entry), index)).specific_force[2]
                for entry, index, car in _all_cars() if _speed(car) > 10.0]
    assert len(vertical) >= 100
    assert 0.95 * G < np.median(vertical) < 1.05 * G


def _kinematic_lateral(motion, car):
    """The decoded lateral specific force less gravity's share: the lateral acceleration."""
    return motion.specific_force[1] - G * _gravity_share(car)[1]


def test_lateral_sign_by_yaw_rate_times_speed():
    """The player's own yaw rate (F1 2018-22) times its speed is the lateral acceleration
    towards the inside of the turn: the decoded lateral acceleration agrees in sign and size."""
    cases = 0
    for entry in MOTION:
        parsed = entry['parsed']
        if 'm_angularVelocityY' not in parsed:
            continue
        player = parsed['m_header']['m_playerCarIndex']
        motion = F1MotionDecoder().decode(_packet(entry))
        centripetal = motion.angular_velocity[2] * parsed['m_localVelocityZ']
        if abs(centripetal) < 0.1 * G:
            continue
        cases += 1
        lateral = _kinematic_lateral(motion, parsed['m_carMotionData'][player])
        assert lateral == pytest.approx(centripetal, rel=0.12), entry['file']
    assert cases == 3        # F1 2018, 2019 and 2022 corner; the 2020 and 2021 players stand


def test_lateral_sign_by_the_path_of_the_car_ahead():
    """For each cornering car (|lateral| > 0.3 g) and a car 8-40 m ahead on the same line
    (within 6 m sideways), the path's curvature from where the car ahead is and from how its
    heading turned (both geometric, from positions and direction vectors only) must agree;
    then ``v^2 curvature`` is the lateral acceleration: its sign is the decoded one in every
    case, turns to the left and to the right."""
    up = np.array([0.0, 1.0, 0.0])
    signs = []
    for entry in MOTION:
        cars = entry['parsed']['m_carMotionData']
        for index, car in enumerate(cars):
            motion = F1MotionDecoder().decode(_with_player(_packet(entry), index)) \
                if np.any(_unit(car, 'Forward')) else None
            if motion is None or _speed(car) < 15.0 or \
                    abs(_kinematic_lateral(motion, car)) < 0.3 * G:
                continue
            forward, left = _unit(car, 'Forward'), -_unit(car, 'Right')
            position = np.array([car[f'm_worldPosition{axis}'] for axis in 'XYZ'])
            for other in cars:
                if other is car or _speed(other) < 15.0:
                    continue
                offset = np.array([other[f'm_worldPosition{axis}'] for axis in 'XYZ']) - \
                    position
                along, sideways = offset @ forward, offset @ left
                if not 8.0 < along < 40.0 or abs(sideways) > 6.0:
                    continue
                turned = math.atan2(np.cross(forward, _unit(other, 'Forward')) @ up,
                                    forward @ _unit(other, 'Forward'))
                by_position = 2.0 * sideways / (along ** 2 + sideways ** 2)
                by_heading = turned / along
                if by_position * by_heading <= 0.0 or \
                        max(abs(by_position), abs(by_heading)) > \
                        1.6 * min(abs(by_position), abs(by_heading)):
                    continue                      # not on the same arc
                lateral = _speed(car) ** 2 * (by_position + by_heading) / 2.0
                if abs(lateral) < 0.5 * G:
                    continue
                signs.append((np.sign(lateral), np.sign(_kinematic_lateral(motion, car))))
    signs = np.array(signs)
    assert len(signs) >= 20 and {-1.0, 1.0} <= set(signs[:, 0])
    np.testing.assert_array_equal(signs[:, 0], signs[:, 1])


def test_recorded_angles_are_right_handed_about_the_vehicle_axes():
    """What the angle-difference fallback assumes: yaw anticlockwise from above, roll right
    side down, and (F1 2022 on) pitch nose down, from the cars' own direction vectors (to
    0.01 rad: the single-axis formulas ignore the Euler coupling, 0.003 rad on the car on a
    kerb of F1 2020 at 0.11 rad roll)."""
    for entry, index, car in _all_cars():
        forward, right = _unit(car, 'Forward'), _unit(car, 'Right')
        assert np.cross(forward, right)[1] < -0.99       # forward x right is down: right-handed
        assert car['m_yaw'] == pytest.approx(math.atan2(forward[0], forward[2]), abs=1e-2)
        assert car['m_roll'] == pytest.approx(-math.asin(right[1]), abs=1e-2)
        if entry['parsed']['m_header']['m_packetFormat'] >= 2022:
            assert car['m_pitch'] == pytest.approx(-math.asin(forward[1]), abs=1e-2)


def test_motion_ex_frames_are_the_local_axes_by_newton():
    """F1 23 Motion Ex: the tyres' lateral forces (along local x, left) sum to the mass times
    the yaw rate (about local y, up) times the speed (local z): an F1 car's mass comes out."""
    for entry in MOTION_EX:
        parsed = entry['parsed']
        centripetal = parsed['m_angularVelocityY'] * parsed['m_localVelocityZ']
        if abs(centripetal) < 1.0:
            continue                                  # standing (F1 24, spectating F1 25)
        mass = sum(parsed['m_wheelLatForce']) / centripetal
        assert 700.0 < mass < 1100.0, (entry['file'], mass)


def _same_session(motion_ex, motion, session_time):
    """A recorded Motion Ex packet moved into the recorded motion packet's session."""
    packet = bytearray(motion_ex)
    packet[7:15] = motion[7:15]
    struct.pack_into('<f', packet, 15, session_time)
    return bytes(packet)


def _entry(name):
    return next(entry for entry in ORACLE if entry['file'] == name)


def test_motion_ex_rates_are_used_when_present_and_angles_are_the_fallback():
    motion = _packet(_entry('f1_2023_motion.bin'))
    ex_entry = _entry('f1_2023_motionEx.bin')
    time = struct.unpack_from('<f', motion, 15)[0]
    ex = _same_session(_packet(ex_entry), motion, time)
    ex_rates = local_to_vehicle(*[ex_entry['parsed'][f'm_angularVelocity{axis}']
                                  for axis in 'XYZ'])
    assert np.all(np.abs(ex_rates) > 0.02)
    decoder = F1MotionDecoder()
    assert decoder.decode(ex) is None                 # nothing to cue before a motion packet
    cue = decoder.decode(motion)                      # Motion Ex first: its rates
    assert decoder.rates_from == 'motion ex'
    np.testing.assert_allclose(cue.angular_velocity, ex_rates, rtol=1e-6)
    decoder = F1MotionDecoder()
    force = decoder.decode(motion).specific_force     # motion first: angles, no previous
    assert decoder.rates_from == 'angle differences'
    np.testing.assert_array_equal(decoder.decode(motion).angular_velocity, np.zeros(3))
    cue = decoder.decode(ex)                          # then its Motion Ex: the cue again
    np.testing.assert_allclose(cue.angular_velocity, ex_rates, rtol=1e-6)
    np.testing.assert_array_equal(cue.specific_force, force)
    # the same session's Motion Ex 69 s older (F1 24 as recorded) is not used
    decoder = F1MotionDecoder()
    decoder.decode(_packet(_entry('f1_2024_motionEx.bin')))
    decoder.decode(_packet(_entry('f1_2024_motion.bin')))
    assert decoder.rates_from == 'angle differences'


def test_spectating_is_no_player_car_and_fades_to_neutral():
    """F1 25 as recorded (playerCarIndex 255): counted as no player car, never malformed; a
    stream that turns to spectating fades to neutral and the status says why."""
    spectating = _packet(_entry('f1_2025_motion.bin'))
    for name in ('f1_2025_motion.bin', 'f1_2025_motionEx.bin'):
        with pytest.raises(PacketError) as error:
            F1MotionDecoder().decode(_packet(_entry(name)))
        assert error.value.kind == 'no_player_car'
    driving = _with_player(spectating, 4)             # the same frame following car 4
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with TelemetryReceiver(F1MotionDecoder(), port=0, fade_time=0.5,
                           stale_after=0.2) as receiver:
        target, now = ('127.0.0.1', receiver.port), 0.0
        for step in range(160):
            now = step * 0.01
            sender.sendto(driving if step < 60 else spectating, target)
            motion = _poll(receiver, step + 1, now)
            if step == 59:
                assert receiver.weight == pytest.approx(1.0)
                live, message, _ = receiver.status(now)
                assert live and message == 'live'
        assert receiver.weight == 0.0
        np.testing.assert_array_equal(motion.specific_force, [0.0, 0.0, G])
        live, message, _ = receiver.status(now)
        assert not live and 'no player car' in message, message
        counters = receiver.counters
        assert counters['accepted'] == 60 and counters['no_player_car'] == 100
        assert counters['malformed'] == counters['truncated'] == counters['foreign'] == 0
    sender.close()


def _poll(receiver, count, now, deadline_seconds=5.0):
    """Poll at a fixed time until ``count`` datagrams have arrived (a bounded wait)."""
    import time as wall

    deadline = wall.monotonic() + deadline_seconds
    motion = receiver.poll(now)
    while receiver.received < count and wall.monotonic() < deadline:
        wall.sleep(0.002)
        motion = receiver.poll(now)
    assert receiver.received >= count
    return motion


def test_replayed_f1_stream_diagnostics_name_the_rates_and_the_spectator(tmp_path, platform):
    """Through the driving simulator's replay source: recorded F1 23 motion and Motion Ex at
    20 Hz (one session, the Motion Ex moved into it) are live with the Motion Ex rates; then
    the recorded spectator packets of F1 25: not live, 'no player car', faded to neutral."""
    from parallel_platform.driving.pcap import write_pcap
    from parallel_platform.driving.sources import make_source, SourceSettings

    motion = bytearray(_packet(_entry('f1_2023_motion.bin')))
    ex = _packet(_entry('f1_2023_motionEx.bin'))
    start = struct.unpack_from('<f', motion, 15)[0]
    capture = []
    for index in range(20):
        time = start + 0.05 * index
        struct.pack_into('<f', motion, 15, time)
        capture += [(0.05 * index, bytes(motion)),
                    (0.05 * index + 0.001, _same_session(ex, motion, time))]
    spectating = _packet(_entry('f1_2025_motion.bin'))
    capture += [(1.0 + 0.05 * index, spectating) for index in range(30)]
    path = tmp_path / 'f1.pcap'
    write_pcap(path, capture, port=20777)
    source = make_source(SourceSettings(source='udp', telemetry='f1',
                                        telemetry_replay_file=str(path)), platform, 1000.0)
    for index in range(1000):
        source.reference(index * 1e-3)
    live, message, values = source.status(0.999)
    assert live and values['rates_from'] == 'motion ex' and values['packets_accepted'] == 40
    for index in range(1000, 2500):
        source.reference(index * 1e-3)
    live, message, values = source.status(2.499)
    source.close()
    assert not live and 'no player car' in message, message
    assert values['no_player_car'] == 30 and values['malformed'] == 0
    assert values['weight'] == 0.0
    np.testing.assert_array_equal(source.last_motion.specific_force,
                                  source.washout.gravity * np.array([0.0, 0.0, 1.0]))
