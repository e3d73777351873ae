"""Reference sources without ROS: profile, scenario, UDP (live and replayed), IMU topic."""

import math
import socket
import struct
import time

import numpy as np
import pytest

from parallel_platform.driving.cueing import ClassicalWashout
from parallel_platform.driving.cueing_config import load_cueing_config
from parallel_platform.driving.motion import neutral_motion, STANDARD_GRAVITY, VehicleMotion
from parallel_platform.driving.pcap import read_pcap, write_pcap
from parallel_platform.driving.profiles import make_profile
from parallel_platform.driving.scenarios import load_built_in
from parallel_platform.driving.sources import make_source, SourceError, SourceSettings
from test_telemetry import beamng_packet, outsim_packet

RATE = 1000.0
PERIOD = 1.0 / RATE


def beamng_for(specific_force, angular_velocity):
    """The BeamNG MotionSim packet a game sends for this vehicle motion (decoder inverted)."""
    f_x, f_y, f_z = specific_force
    return beamng_packet(acceleration=(-f_y, f_x, f_z - STANDARD_GRAVITY),
                         rates=tuple(angular_velocity))


def scenario_capture(name, duration, packet_period=0.01):
    """A built-in scenario as the BeamNG stream a game would send: ``(time, payload)``."""
    scenario = load_built_in(name)
    times, force, rate = scenario.resample(packet_period, duration)
    return [(float(t), beamng_for(f, w)) for t, f, w in zip(times, force, rate)]


def _run(source, count, start=-0.01):
    """The references of ``count`` periods from ``start`` [s], one call each."""
    return [source.reference(start + index * PERIOD) for index in range(count)]


def _assert_consistent(references, platform, washout):
    """Integrating each period's acceleration (held) gives the next pose and twist; in the
    workspace with the preset's crank margin."""
    for now, after in zip(references[:-1], references[1:]):
        np.testing.assert_allclose(after.twist[:3], now.twist[:3]
                                   + now.acceleration[:3] * PERIOD, atol=1e-12)
        np.testing.assert_allclose(after.position, now.position + now.twist[:3] * PERIOD
                                   + 0.5 * now.acceleration[:3] * PERIOD ** 2, atol=1e-12)
        np.testing.assert_allclose(after.twist[3:], now.twist[3:]
                                   + now.acceleration[3:] * PERIOD, atol=2e-7)
    positions = np.array([reference.position for reference in references])
    assert np.all(np.abs(positions - platform.home_position) <= washout.bounds[:3] + 1e-12)
    assert washout.smallest_crank_margin >= washout.config.workspace.crank_angle_margin


def test_profile_source_is_the_built_in_profile(platform):
    source = make_source(SourceSettings(profile='seed_steps'), platform, RATE)
    profile = make_profile('seed_steps', platform.home_position, RATE)
    before = source.reference(-0.5)
    np.testing.assert_array_equal(before.position, profile.start_state().position)
    for index in (0, 1, 999, 2500, 4321):
        np.testing.assert_array_equal(source.reference(index * PERIOD).acceleration,
                                      profile.state(index).acceleration)
    assert source.status(0.0)[0]


def test_scenario_source_steps_the_washout_once_per_period(platform):
    source = make_source(SourceSettings(source='scenario', scenario='brake'), platform, RATE)
    count = 4000
    references = _run(source, count)
    assert source.washout.steps == count
    # The same washout by hand: neutral before the start, then the scenario at each period.
    scenario = load_built_in('brake')
    washout = ClassicalWashout(platform, load_cueing_config(preset='road_car'), PERIOD)
    for index, reference in enumerate(references):
        t = -0.01 + index * PERIOD
        motion = neutral_motion(washout.gravity) if t < 0.0 else scenario.sample(t)
        np.testing.assert_array_equal(washout.step_motion(motion).acceleration,
                                      reference.acceleration)
    np.testing.assert_array_equal(references[0].position, platform.home_position)
    _assert_consistent(references, platform, source.washout)
    # Braking pitches the platform nose down (tilt coordination: -8 m/s^2 asks for more
    # than the preset's 6 deg, reached at 3 deg/s).
    pitch = np.degrees(np.arcsin([reference.rotation[0, 2] for reference in references]))
    assert 4.0 < np.max(pitch) < math.degrees(source.washout.bounds[4])
    ok, _, values = source.status(count * PERIOD)
    assert ok and values['source'] == 'scenario' and values['washout_steps'] == count


def _send_until_received(source, sender, packet, now):
    """Send one datagram and poll at ``now`` until the receiver has it (bounded)."""
    receiver = source.motion.receiver
    expected = receiver.received + 1
    sender.sendto(packet, (receiver.address, receiver.port))
    deadline = time.monotonic() + 5.0
    while receiver.received < expected and time.monotonic() < deadline:
        time.sleep(0.001)
        receiver.poll(now)
    assert receiver.received == expected


def test_udp_source_fades_to_neutral_when_the_stream_stops(platform):
    source = make_source(SourceSettings(source='udp', telemetry='beamng', telemetry_port=0,
                                        telemetry_fade_time_s=0.5,
                                        telemetry_stale_after_s=0.2), platform, RATE)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        braking = beamng_for((-3.0, 1.0, STANDARD_GRAVITY), (0.0, 0.0, 0.1))
        references, motions = [], []
        for index in range(3000):
            t = index * PERIOD
            if index < 1000 and index % 10 == 0:       # 100 Hz for 1 s, then silence
                _send_until_received(source, sender, braking, t)
            references.append(source.reference(t))
            motions.append(source.last_motion.specific_force)
            if index == 999:
                live, _, values = source.status(t)
                assert live and values['packets_accepted'] == 100
                assert values['packets_dropped'] == 0 and values['weight'] == 1.0
        _send_until_received(source, sender, b'BNG1' + bytes(10), 3.0)     # truncated
        _send_until_received(source, sender, outsim_packet(), 3.0)         # foreign
    finally:
        sender.close()
    assert source.washout.steps == 3000
    motions = np.array(motions)
    np.testing.assert_allclose(motions[999], [-3.0, 1.0, STANDARD_GRAVITY], rtol=1e-6)
    # Stale 0.2 s after the last packet, then a linear fade over 0.5 s: never a jump.
    assert np.max(np.abs(np.diff(motions[:, 0]))) <= 3.0 * PERIOD / 0.5 + 1e-9
    np.testing.assert_allclose(motions[-1], [0.0, 0.0, platform_gravity(platform)])
    _assert_consistent(references, platform, source.washout)
    live, _, values = source.status(3.0)
    assert not live and values['weight'] == 0.0
    source.reference(3.0)
    assert source.status(3.0)[2]['packets_dropped'] == 2
    source.close()
    # 2 s after the fade the washout has brought the platform most of the way home.
    assert np.linalg.norm(references[-1].position - platform.home_position) < 0.02


def platform_gravity(platform):
    return float(np.linalg.norm(platform.gravity))


def test_udp_replay_is_deterministic_and_counts_bad_datagrams(tmp_path, platform):
    capture = scenario_capture('slalom', 1.0)
    bad = [(0.105, beamng_packet()[:50]), (0.205, beamng_packet(magic=b'XXXX')),
           (0.305, outsim_packet())]
    path = tmp_path / 'slalom.pcap'
    write_pcap(path, sorted(capture + bad, key=lambda item: item[0]), port=4444)
    runs = []
    for _ in range(2):
        source = make_source(SourceSettings(source='udp', telemetry='beamng',
                                            telemetry_replay_file=str(path)), platform, RATE)
        assert source.motion.receiver.port != 4444           # a free port, not the game's
        references = _run(source, 1500)
        ok, _, values = source.status(1.499)
        source.close()
        runs.append(np.array([reference.acceleration for reference in references]))
        assert values['packets_accepted'] == len(capture) and values['packets_dropped'] == 3
        assert values['replay_sent'] == len(capture) + 3 and values['replay_unconfirmed'] == 0
        assert source.washout.steps == 1500
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.max(np.abs(runs[0][:, 1])) > 0.01              # sway is cued


def test_replay_feeds_each_period_the_datagrams_due_by_then(tmp_path, platform):
    """Period k sees exactly the packets with capture time <= t_k, faded in from rest."""
    lateral = [(0.01 * index, beamng_for((0.0, 0.1 * index, STANDARD_GRAVITY), (0, 0, 0)))
               for index in range(20)]
    path = tmp_path / 'ramp.pcap'
    write_pcap(path, lateral, port=4444)
    source = make_source(SourceSettings(source='udp', telemetry='beamng',
                                        telemetry_replay_file=str(path),
                                        telemetry_fade_time_s=0.05), platform, RATE)
    seen = []
    for index in range(150):
        source.reference(index * PERIOD)
        seen.append(source.last_motion.specific_force[1])
    source.close()
    weight = np.clip(np.arange(150) * PERIOD / 0.05, 0.0, 1.0)
    latest = 0.1 * np.minimum(np.arange(150) // 10, 19)
    np.testing.assert_allclose(seen[:150], (weight * latest)[:150], atol=1e-6)


def test_read_pcap_of_a_loopback_ethernet_capture(tmp_path):
    """As ``tcpdump -i lo -w`` writes it: nanosecond magic, Ethernet frames, other traffic."""
    def frame(port, payload, ethertype=0x0800, protocol=17):
        udp = struct.pack('>HHHH', 40000, port, 8 + len(payload), 0) + payload
        ip = struct.pack('>BBHHHBBH4s4s', 0x45, 0, 20 + len(udp), 1, 0x4000, 64, protocol, 0,
                         bytes([127, 0, 0, 1]), bytes([127, 0, 0, 1]))
        return bytes(12) + struct.pack('>H', ethertype) + ip + udp
    frames = [(10.0, frame(4444, b'first')), (10.25, frame(20777, b'other port')),
              (10.5, frame(4444, b'tcp', protocol=6)), (10.75, frame(4444, b'arp', 0x0806)),
              (11.0, frame(4444, b'second'))]
    data = struct.pack('<IHHiIII', 0xA1B23C4D, 2, 4, 0, 0, 65535, 1)
    for stamp, payload in frames:
        seconds = int(stamp)
        data += struct.pack('<4I', seconds, int(round((stamp - seconds) * 1e9)), len(payload),
                            len(payload)) + payload
    path = tmp_path / 'lo.pcap'
    path.write_bytes(data)
    assert read_pcap(path, 4444) == [(0.0, b'first'), (1.0, b'second')]
    assert [payload for _, payload in read_pcap(path)] == [b'first', b'other port',
                                                           b'second']
    path.write_bytes(data[:-3])
    with pytest.raises(ValueError, match='cut inside a record'):
        read_pcap(path)
    path.write_bytes(b'\x0a\x0d\x0d\x0a' + bytes(40))
    with pytest.raises(ValueError, match='not a pcap'):
        read_pcap(path)


def test_vehicle_imu_source_fades_in_and_out(platform):
    source = make_source(SourceSettings(source='vehicle_imu', telemetry_fade_time_s=0.2,
                                        telemetry_stale_after_s=0.05), platform, RATE)
    topic = source.motion
    braking = VehicleMotion(np.array([-2.0, 0.0, 9.81]), np.zeros(3))
    forces = []
    for index in range(1000):
        t = index * PERIOD
        if index < 400 and index % 5 == 0:
            topic.update(braking, t)
        source.reference(t)
        forces.append(source.last_motion.specific_force[0])
    topic.reject()
    forces = np.array(forces)
    assert forces[0] == 0.0 and forces[399] == pytest.approx(-2.0)
    assert np.max(np.abs(np.diff(forces))) <= 2.0 * PERIOD / 0.2 + 1e-12
    assert forces[-1] == 0.0
    live, _, values = source.status(1.0)
    assert not live and values['packets_accepted'] == 80 and values['packets_dropped'] == 1
    assert source.washout.steps == 1000


@pytest.mark.parametrize('settings, setting', [
    (SourceSettings(source='udp', telemetry_address='192.168.1.10'), 'telemetry_address'),
    (SourceSettings(source='udp', telemetry_address='0.0.0.0'), 'telemetry_address'),
    (SourceSettings(source='udp', telemetry_address='localhost'), 'telemetry_address'),
    (SourceSettings(source='udp', telemetry='nascar'), 'telemetry'),
    (SourceSettings(source='udp', telemetry_replay_file='/nonexistent.pcap'),
     'telemetry_replay_file'),
    (SourceSettings(source='scenario', scenario='no_such_scenario'), 'scenario'),
    (SourceSettings(source='scenario', cueing_preset='bus'), 'cueing_preset'),
    (SourceSettings(source='scenario', cueing_file='/nonexistent.yaml'), 'cueing_file'),
    (SourceSettings(source='teleport'), 'source'),
])
def test_bad_settings_name_the_setting(settings, setting, platform):
    with pytest.raises(SourceError) as error:
        make_source(settings, platform, RATE)
    assert error.value.setting == setting
