"""Motion cueing through the whole lockstep graph: a scenario and a replayed UDP stream."""

import bisect
import json
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from parallel_platform.driving.motion import STANDARD_GRAVITY
from parallel_platform.driving.pcap import write_pcap
from parallel_platform.driving.scenarios import load_built_in
from parallel_platform.driving.sources import make_source, SourceSettings
from parallel_platform.model import load_default_platform
from parallel_platform.reference_sampling import hold_between
from platform_apps.cueing_quality import agreement, SIGNAL_FLOOR
from platform_nodes.driving_simulator_node import reference_rate
from test_driving_sources import scenario_capture
from test_telemetry import beamng_packet, outsim_packet

REPO = Path(__file__).resolve().parents[1]
#: Every bringup of this module in turn, on the tester's own domain (make test: 77).
DOMAIN_ID = int(os.environ.get('ROS_DOMAIN_ID', '77'))
BRINGUP_TIMEOUT = 600          # s of wall time; a loaded 2-core machine runs at ~0.1x
PERIOD_NS = 1_000_000
#: The driving simulator's sample rate (its default): the washout's step.
REFERENCE_RATE = reference_rate(1000.0)
STEPS = int(round(1000.0 / REFERENCE_RATE))
START_NS = 1_000_000_000       # the source starts at 1 s of sim time (after the tare)
SURGE, SWAY = 0, 1
#: Platform-vs-vehicle specific-force correlation of the same chain without ROS (road_car,
#: feedback on, cueing_quality's offline plant, its true orientation):
#: ``python -m platform_apps.cueing_quality --scenarios brake --max-duration 8
#: --axes`` prints surge 0.571 (0.582 before the complementary measurement of #18).
BRAKE_SURGE_OFFLINE = 0.571
#: The slalom's first 4 s as the BeamNG stream of :func:`scenario_capture` (100 Hz, held),
#: through the replay source and ``cueing_quality.run_chain`` against the scenario itself:
#: sway 0.782 (``--scenarios slalom --max-duration 4``, linear at 1 kHz, prints 0.780; before
#: #18 0.786 and 0.783).
SLALOM_UDP_SWAY_OFFLINE = 0.782
#: The graph is the offline chain within the accelerometer noise (``test_graph.py``: 0.003
#: m/s^2 RMS against 0.02 of noise, on signals of about 1 m/s^2) and the orientation is the
#: FK one of ``/platform/state`` (offline: the true one; they differ by the transmission's
#: flex), so the correlations may differ by a few thousandths; 0.02 leaves room for that and
#: still fails a cue lost or delayed in the loop (a source that skips or repeats a period
#: fails the exact reference check first). With the reference's orientation instead of the
#: platform's, the brake surge reads 0.605: the compensator lets the pose drift from the
#: reference (pulled back at 0.5 rad/s) and the tilt shows it.
CORRELATION_TOLERANCE = 0.02


def _environment(domain_id):
    environment = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                       ROS_DOMAIN_ID=str(domain_id), PYTHONPATH=str(REPO))
    environment.pop('ROS_STATIC_PEERS', None)
    return environment


class _StateRecorder:
    """Records the FK orientation of ``/platform/state`` per stamp, in the test process: the
    orientation the feedback node turned the IMU into the base frame with."""

    def __init__(self, domain_id):
        import threading

        from nav_msgs.msg import Odometry
        import rclpy

        from platform_nodes import interface
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=[], domain_id=domain_id)
        self.node = rclpy.create_node('state_recorder', context=self.context)
        self.rotations = {}
        self.node.create_subscription(Odometry, interface.STATE, self._on_state,
                                      interface.RECORD_QOS)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on_state(self, message):
        from platform_nodes import conversions
        _, rotation, _ = conversions.odometry_arrays(message)
        self.rotations[conversions.stamp_ns(message.header.stamp)] = rotation

    def _spin(self):
        executor = self.rclpy.executors.SingleThreadedExecutor(context=self.context)
        executor.add_node(self.node)
        while not self.stop.is_set():
            executor.spin_once(timeout_sec=0.05)
        executor.remove_node(self.node)
        executor.shutdown(timeout_sec=1.0)

    def close(self):
        self.stop.set()
        self.thread.join(5.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def _bringup(tmp_path, domain_id, *arguments):
    """Run the lockstep graph with the feedback on; the summary, the record, the FK rotations."""
    summary = tmp_path / 'summary.json'
    record = tmp_path / 'record.npz'
    recorder = _StateRecorder(domain_id)
    try:
        process = subprocess.run(
            [sys.executable, '-m', 'platform_graph.bringup', '--mode', 'lockstep',
             '--domain-id', str(domain_id), '--summary-json', str(summary),
             '--record-npz', str(record), '--log-dir', str(tmp_path / 'logs'),
             '--feedback', 'on', '--timeout', str(BRINGUP_TIMEOUT - 100), *arguments],
            env=_environment(domain_id), capture_output=True, text=True,
            timeout=BRINGUP_TIMEOUT)
    finally:
        recorder.close()
    logs = ''.join(f'--- {path.name}\n{path.read_text()[-3000:]}'
                   for path in sorted((tmp_path / 'logs').glob('*.log')))
    assert process.returncode == 0, process.stdout + process.stderr + logs
    return json.loads(summary.read_text()), np.load(record), recorder.rotations


def _cueing_record(record, rotations, settings, scenario):
    """The graph's record against the same source run without ROS, joined on the stamps.

    ``rotations`` are the platform's FK orientations by stamp; the measured acceleration
    becomes specific force as ``cueing_quality`` does it, ``R^T (a - g)``.

    Returns
    -------
    vehicle, platform : numpy.ndarray, shape (n, 3)
        Vehicle specific force less the 1 g of rest (vehicle frame) and the platform's,
        ``R^T (a - g)`` less the 1 g of rest (endplate frame), per stamp from the start.
    """
    platform_model = load_default_platform()
    source = make_source(settings, platform_model, REFERENCE_RATE)
    reference = dict(zip(record['reference_stamps'].tolist(), record['reference']))
    measured = dict(zip(record['measured_stamps'].tolist(), record['measured']))
    window_start, window_stop = (int(value) for value in record['windows'][0])
    assert window_start == START_NS
    stamps = [stamp for stamp in range(0, window_stop, PERIOD_NS)]
    # The node's samples, one per reference period, carried on to the 1 kHz stamps.
    samples = [source.reference((stamp - START_NS) * 1e-9)
               for stamp in range(0, window_stop, PERIOD_NS * STEPS)]
    expected = hold_between(samples, 1.0 / REFERENCE_RATE, STEPS)
    source.close()
    # The loop host publishes the state at about 250 Hz in lockstep: each stamp takes the FK
    # orientation of the newest state at or before it, at most 4 ms old (the cues tilt the
    # platform by far less than 0.1 deg in that time).
    state_stamps = sorted(rotations)
    newest_state = {stamp: state_stamps[position - 1] for stamp, position in
                    ((stamp, bisect.bisect_right(state_stamps, stamp)) for stamp in stamps)
                    if position and stamp - state_stamps[position - 1] <= 4 * PERIOD_NS}
    inside = [index for index, stamp in enumerate(stamps)
              if stamp >= window_start and stamp in measured and stamp in newest_state]
    assert len(inside) >= 0.99 * (window_stop - window_start) / PERIOD_NS
    # The node stepped its washout exactly once per reference period, in order: every command
    # of the window was computed from the very reference of the ROS-free source.
    np.testing.assert_array_equal(np.array([reference[stamps[index]] for index in inside]),
                                  np.array([expected[index].acceleration for index in inside]))
    gravity = platform_model.gravity
    rotation = np.array([rotations[newest_state[stamps[index]]] for index in inside])
    acceleration = np.array([measured[stamps[index]][:3] for index in inside])
    platform = np.einsum('nji,nj->ni', rotation, acceleration - gravity)
    platform[:, 2] -= np.linalg.norm(gravity)
    vehicle = np.array([scenario.sample((stamps[index] - START_NS) * 1e-9).specific_force
                        for index in inside]) - [0.0, 0.0, STANDARD_GRAVITY]
    return vehicle, platform


@pytest.fixture(scope='module')
def brake(tmp_path_factory):
    """The built-in brake scenario (6 s) and 2 s of rest after it, feedback on."""
    return _bringup(tmp_path_factory.mktemp('brake'), DOMAIN_ID, '--profile',
                    'scenario:brake', '--duration', '8')


def test_brake_scenario_surge_cue_through_the_graph(brake):
    summary, record, rotations = brake
    assert summary['source']['source'] == 'scenario'
    settings = SourceSettings(source='scenario', scenario='brake')
    vehicle, platform = _cueing_record(record, rotations, settings, load_built_in('brake'))
    surge = agreement(vehicle[:, SURGE], platform[:, SURGE], 1e-3, SIGNAL_FLOOR[SURGE])
    print(f'brake surge: correlation {surge["correlation"]:.3f} (offline '
          f'{BRAKE_SURGE_OFFLINE}), NAAD {surge["naad"]:.3f}, delay {surge["delay"]:.3f} s')
    assert surge['correlation'] == pytest.approx(BRAKE_SURGE_OFFLINE,
                                                 abs=CORRELATION_TOLERANCE)
    assert summary['rms_error_feedback'] < 0.15, summary


@pytest.fixture(scope='module')
def slalom_replay(tmp_path_factory):
    """The slalom's first 4 s recorded as a BeamNG stream with three bad datagrams, replayed."""
    folder = tmp_path_factory.mktemp('slalom_udp')
    capture = scenario_capture('slalom', 4.0)
    bad = [(0.105, beamng_packet()[:50]), (0.205, beamng_packet(magic=b'XXXX')),
           (0.305, outsim_packet())]
    path = folder / 'slalom_beamng.pcap'
    write_pcap(path, sorted(capture + bad, key=lambda item: item[0]), port=4444)
    summary, record, rotations = _bringup(folder, DOMAIN_ID, '--profile', 'udp:beamng',
                                          '--duration', '4', '--driving-param',
                                          f'telemetry_replay_file:={path}')
    return summary, record, rotations, path, len(capture)


def test_replayed_udp_stream_sway_cue_through_the_graph(slalom_replay):
    summary, record, rotations, path, packets = slalom_replay
    source = summary['source']
    assert source['source'] == 'udp' and source['telemetry'] == 'beamng', source
    assert source['packets_dropped'] == '3' and source['replay_unconfirmed'] == '0', source
    assert int(source['packets_accepted']) >= packets - 100, source
    settings = SourceSettings(source='udp', telemetry='beamng', telemetry_replay_file=str(path))
    vehicle, platform = _cueing_record(record, rotations, settings,
                                       load_built_in('slalom'))
    sway = agreement(vehicle[:, SWAY], platform[:, SWAY], 1e-3, SIGNAL_FLOOR[SWAY])
    print(f'slalom over UDP sway: correlation {sway["correlation"]:.3f} (offline '
          f'{SLALOM_UDP_SWAY_OFFLINE}), NAAD {sway["naad"]:.3f}, delay {sway["delay"]:.3f} s')
    assert sway['correlation'] == pytest.approx(SLALOM_UDP_SWAY_OFFLINE,
                                                abs=CORRELATION_TOLERANCE)


@pytest.mark.parametrize('arguments, named', [
    (['-p', 'source:=udp', '-p', 'telemetry_address:=192.168.1.10'], 'telemetry_address'),
    (['-p', 'source:=scenario', '-p', 'scenario:=no_such_file.yaml'], 'scenario'),
    (['-p', 'source:=udp', '-p', 'telemetry:=nascar'], 'telemetry'),
])
def test_bad_source_parameters_stop_the_node_with_one_line(arguments, named):
    process = subprocess.run(
        [sys.executable, '-m', 'platform_nodes.driving_simulator_node', '--ros-args',
         *arguments], env=_environment(DOMAIN_ID), capture_output=True, text=True,
        timeout=120)
    assert process.returncode == 2, process.stdout + process.stderr
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1 and f"parameter '{named}'" in lines[0], process.stderr


def test_vehicle_imu_topic_drives_the_washout_and_fades_when_it_stops():
    """The node alone in real time: an IMU topic of braking tilts the reference nose down;
    a NaN sample is counted; once the topic stops the diagnostics say it is not live."""
    import threading
    import time

    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped
    import rclpy
    from sensor_msgs.msg import Imu

    from platform_nodes import interface

    domain_id = DOMAIN_ID
    process = subprocess.Popen(
        [sys.executable, '-m', 'platform_nodes.driving_simulator_node', '--ros-args',
         '-p', 'source:=vehicle_imu', '-p', 'vehicle_imu_topic:=/test_vehicle/imu',
         '-p', 'start_time_s:=0.0', '-p', 'rate_hz:=200.0'],
        env=_environment(domain_id), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    context = rclpy.Context()
    rclpy.init(context=context, args=[], domain_id=domain_id)
    node = rclpy.create_node('vehicle_bridge', context=context)
    publisher = node.create_publisher(Imu, '/test_vehicle/imu', 10)
    pitch_rates, statuses = [], []
    lock = threading.Lock()

    def on_twist(message):
        with lock:
            pitch_rates.append(message.twist.angular.y)

    def on_diagnostics(message):
        with lock:
            statuses.extend({item.key: item.value for item in status.values}
                            for status in message.status
                            if status.name == 'driving_simulator: source')
    node.create_subscription(TwistStamped, interface.REFERENCE_TWIST, on_twist,
                             interface.CONTROL_QOS)
    node.create_subscription(DiagnosticArray, interface.DIAGNOSTICS, on_diagnostics, 10)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def spin_for(seconds, braking=None):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if braking is not None:
                message = Imu()
                message.linear_acceleration.x = braking
                message.linear_acceleration.z = 9.81
                publisher.publish(message)
            executor.spin_once(timeout_sec=0.01)
    try:
        deadline = time.monotonic() + 60.0
        while not pitch_rates and time.monotonic() < deadline and process.poll() is None:
            spin_for(0.1)
        assert pitch_rates, 'no reference from the node'
        spin_for(2.0, braking=-3.0)
        bad = Imu()
        bad.linear_acceleration.x = float('nan')
        publisher.publish(bad)
        spin_for(2.5)                      # stale after 0.2 s, faded out 0.5 s later
        with lock:
            rates, last = np.array(pitch_rates), dict(statuses[-1]) if statuses else {}
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        process.send_signal(2)
        output = process.communicate(timeout=20)[0]
    assert process.returncode == 0, output
    assert np.max(rates) > np.radians(2.0), output       # braking tilts nose down (pitch +)
    assert last.get('source') == 'vehicle_imu', (statuses, output)
    assert last['live'] == 'False' and last['packets_dropped'] == '1', last
    assert int(last['packets_accepted']) > 50, last
