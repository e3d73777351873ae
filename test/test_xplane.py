"""X-Plane DATA output against packets built from the published layout; receiver, replay."""

import math
import socket
import struct
import time

import numpy as np
import pytest

from parallel_platform.driving.motion import STANDARD_GRAVITY as G
from parallel_platform.driving.packets import PacketError
from parallel_platform.driving.pcap import write_pcap
from parallel_platform.driving.sources import make_source, SourceSettings
from parallel_platform.driving.telemetry import make_decoder, TelemetryReceiver
from parallel_platform.driving.xplane import XPlane11DataDecoder, XPlaneDataDecoder
from platform_graph.bringup import node_arguments, parser

UNUSED = -999.0          # what X-Plane writes into a row's unused values


def xplane_packet(rows, marker=b'*'):
    """X-Plane ``DATA`` byte for byte: b'DATA', one byte, per row an int32 and eight float32."""
    packet = b'DATA' + marker
    for index, values in rows.items():
        values = list(values) + [UNUSED] * (8 - len(values))
        packet += struct.pack('<i8f', index, *values)
    return packet


def flight_rows(normal=1.0, axial=0.0, side=0.0, pqr_deg=(0.0, 0.0, 0.0), version=12,
                attitude=(2.0, -5.0, 270.0)):
    """Rows 3 (speeds, ignored), 4, 16 and 17 as X-Plane ``version`` sends them."""
    p, q, r = pqr_deg
    rates = [p, q, r] if version == 12 else [math.radians(q), math.radians(p), math.radians(r)]
    return {3: [120.0, 121.0, 125.0, 118.0, UNUSED, 139.0, 143.0, 136.0],
            4: [0.18, UNUSED, 350.0, UNUSED, normal, axial, side, UNUSED],
            16: rates + [UNUSED] * 5,
            17: [attitude[0], attitude[1], attitude[2], attitude[2] + 3.0]}


@pytest.mark.parametrize('decoder, version', [(XPlaneDataDecoder(), 12),
                                              (XPlane11DataDecoder(), 11)])
def test_layout_and_conversion_of_both_versions(decoder, version):
    # a climbing right turn: nose up and right, right wing going down, pushed into the seat
    packet = xplane_packet(flight_rows(normal=1.3, axial=0.1, side=0.05,
                                       pqr_deg=(4.0, 2.0, 6.0), version=version))
    motion = decoder.decode(packet)
    np.testing.assert_allclose(motion.specific_force, G * np.array([0.1, -0.05, 1.3]),
                               rtol=1e-6)
    # P right wing down = +x (roll right-handed about forward); Q nose up = -y (y left);
    # R nose right = -z (clockwise from above)
    np.testing.assert_allclose(motion.angular_velocity, np.radians([4.0, -2.0, -6.0]),
                               rtol=1e-6)
    assert decoder.diagnostics()['pitch_deg'] == 2.0
    assert decoder.diagnostics()['heading_deg'] == 270.0


def test_level_flight_and_the_parked_aircraft_feel_one_g_up():
    motion = XPlaneDataDecoder().decode(xplane_packet(flight_rows()))
    np.testing.assert_allclose(motion.specific_force, [0.0, 0.0, G], rtol=1e-6)
    np.testing.assert_array_equal(motion.angular_velocity, np.zeros(3))


def test_rows_in_any_order_unknown_rows_ignored_attitude_optional():
    rows = flight_rows(normal=0.8)
    shuffled = {20: [47.0, 8.5, 1500.0, 30.0], 16: rows[16], 4: rows[4]}
    decoder = XPlaneDataDecoder()
    motion = decoder.decode(xplane_packet(shuffled, marker=b'@'))
    assert motion.specific_force[2] == pytest.approx(0.8 * G)
    assert 'not sent' in decoder.diagnostics()['attitude']
    assert decoder.diagnostics()['xplane_rows'] == '4 16 20'


@pytest.mark.parametrize('packet, kind, words', [
    (b'DATA', 'truncated', '5'),
    (xplane_packet(flight_rows())[:-1], 'truncated', 'cut short'),
    (xplane_packet(flight_rows())[:40], 'truncated', 'cut short'),
    (b'RREF,' + bytes(8), 'foreign', 'RREF'),
    (b'BNG1' + bytes(84), 'foreign', 'BNG1'),
    (xplane_packet(flight_rows()) + struct.pack('<i8f', 4, *[0.0] * 8), 'malformed', 'twice'),
    (xplane_packet({**flight_rows(), 4: [0.1, 0, 0, 0, math.nan, 0, 0, 0]}), 'malformed',
     'g-load'),
    (xplane_packet({**flight_rows(), 16: [math.inf, 0, 0]}), 'malformed', 'angular'),
    (xplane_packet({17: [1.0, 2.0, 3.0, 4.0]}), 'incomplete', '4 (Mach, VVI, g-load), 16'),
    (xplane_packet({4: flight_rows()[4]}), 'incomplete', '16 (Angular velocities)'),
    (b'DATA*', 'incomplete', 'Network via UDP'),
])
def test_bad_packets_say_what_is_wrong(packet, kind, words):
    with pytest.raises(PacketError) as error:
        XPlaneDataDecoder().decode(packet)
    assert error.value.kind == kind and words in str(error.value), str(error.value)


def test_receiver_says_which_rows_are_missing_and_how_to_enable_them():
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with TelemetryReceiver(make_decoder('xplane'), port=0, fade_time=0.5,
                           stale_after=0.2) as receiver:
        assert receiver.decoder.default_port == 49000
        target = ('127.0.0.1', receiver.port)
        sender.sendto(xplane_packet({17: [1.0, 2.0, 3.0, 4.0], 20: [1.0, 2.0, 3.0]}), target)
        deadline = time.monotonic() + 5.0
        motion = receiver.poll(0.0)
        while receiver.received < 1 and time.monotonic() < deadline:
            time.sleep(0.002)
            motion = receiver.poll(0.0)
        live, message, values = receiver.status(0.0)
        assert not live and receiver.counters['incomplete'] == 1
        assert 'rows 4 (Mach, VVI, g-load), 16 (Angular velocities) missing' in message
        assert 'Settings > Data Output' in message and 'Network via UDP' in message
        np.testing.assert_array_equal(motion.specific_force, [0.0, 0.0, G])
        assert values['xplane_rows'] == '17 20'
    sender.close()


def test_replayed_xplane_stream_drives_the_washout(tmp_path, platform):
    """A 20 Hz X-Plane 12 stream of a sustained 0.2 g right skid through the replay source:
    counted, live, and sway cued to the right (specific force -y)."""
    capture = [(0.05 * index, xplane_packet(flight_rows(side=0.2))) for index in range(20)]
    path = tmp_path / 'xplane.pcap'
    write_pcap(path, capture, port=49000)
    source = make_source(SourceSettings(source='udp', telemetry='xplane',
                                        telemetry_replay_file=str(path)), platform, 1000.0)
    references = [source.reference(index * 1e-3) for index in range(1000)]
    live, message, values = source.status(0.999)
    source.close()
    assert live and 'xplane telemetry' in message and values['packets_accepted'] == 20
    assert values['incomplete'] == 0 and values['xplane_version'] == 12
    assert source.last_motion.specific_force[1] == pytest.approx(-0.2 * G)
    assert min(reference.acceleration[1] for reference in references) < -0.05


def test_bringup_profile_udp_xplane_selects_the_decoder():
    arguments = parser().parse_args(['--profile', 'udp:xplane'])
    text = ' '.join(node_arguments('driving_simulator', arguments))
    assert 'source:=udp' in text and 'telemetry:=xplane' in text
