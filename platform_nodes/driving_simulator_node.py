"""The reference publisher: a built-in profile, or vehicle motion through the washout."""

import math

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu

from parallel_platform.config import default_config_dir
from parallel_platform.driving.motion import VehicleMotion
from parallel_platform.driving.profiles import PROFILES
from parallel_platform.driving.sources import (make_source, SourceError, SourceSettings,
                                               SOURCES, TELEMETRY_DECODERS)
from parallel_platform.model import load_platform
from platform_nodes import conversions, interface
from platform_nodes.runtime import (control_rate_hz, declare_parameters, diagnostic_array, OK,
                                    ParameterError, ParameterSpec, Rejections,
                                    run_node, sim_time_parameter, WARN)

PARAMETERS = (
    ParameterSpec('rate_hz', control_rate_hz, 'the control rate [Hz]: the consumers\' period, '
                  'which lockstep samples run ahead of', bounds=(1.0, 2000.0)),
    ParameterSpec('reference_rate_hz', 0.0, 'reference samples per second, and the '
                  'washout\'s step (telemetry is read at each sample); must divide rate_hz '
                  'into whole periods; 0: rate_hz over the smallest whole number that brings '
                  'it to 250 Hz or below [Hz]', bounds=(0.0, 2000.0)),
    ParameterSpec('source', 'profile', 'where the references come from: profile (built-in), '
                  'scenario (file through the washout), udp (game telemetry through the '
                  'washout), vehicle_imu (sensor_msgs/Imu topic through the washout)',
                  choices=SOURCES),
    ParameterSpec('profile', 'seed_steps', 'source profile: built-in reference profile',
                  choices=PROFILES),
    ParameterSpec('start_time_s', 1.0, 'the source starts this long after the first clock '
                  'tick (lockstep: sim time 0); before it, the start pose at rest [s]',
                  bounds=(0.0, 3600.0)),
    ParameterSpec('sine_amplitude', [0.0, 0.0, 0.05, 0.0, 0.0, 0.0], 'sine profile: '
                  'amplitude per axis [m, m, m, rad, rad, rad]', bounds=(-0.3, 0.3), length=6),
    ParameterSpec('sine_frequency_hz', 0.5, 'sine profile: frequency [Hz]',
                  bounds=(0.01, 20.0)),
    ParameterSpec('scenario', 'brake', 'source scenario: a built-in scenario name '
                  '(config/scenarios/) or a scenario file (.yaml, .csv); vehicle frame'),
    ParameterSpec('telemetry', 'beamng', 'source udp: game telemetry decoder',
                  choices=TELEMETRY_DECODERS),
    ParameterSpec('telemetry_address', '127.0.0.1', 'source udp: address to listen on '
                  '(loopback unless telemetry_allow_non_loopback)'),
    ParameterSpec('telemetry_port', -1, 'source udp: UDP port; -1 the decoder\'s default '
                  '(f1 20777, beamng 4444, outsim 4123), 0 any free port; with a replay file: '
                  'the capture\'s destination port played (0: every port)',
                  bounds=(-1, 65535)),
    ParameterSpec('telemetry_fade_time_s', 0.5, 'sources udp and vehicle_imu: a stream that '
                  'starts or stops fades in or out over this time [s]', bounds=(0.01, 10.0)),
    ParameterSpec('telemetry_stale_after_s', 0.2, 'sources udp and vehicle_imu: without a '
                  'valid sample for this long the stream counts as stopped [s]',
                  bounds=(0.005, 10.0)),
    ParameterSpec('telemetry_allow_non_loopback', False, 'source udp: allow a non-loopback '
                  'telemetry_address (listening on a network interface)'),
    ParameterSpec('telemetry_replay_file', '', 'source udp: play this pcap capture of the '
                  'game\'s stream through a loopback socket in the node\'s time (deterministic '
                  'in lockstep) instead of listening to a game; empty: live'),
    ParameterSpec('vehicle_imu_topic', '/vehicle/imu', 'source vehicle_imu: sensor_msgs/Imu '
                  'of the vehicle (linear_acceleration = specific force [m/s^2], '
                  'angular_velocity [rad/s], vehicle frame x forward, y left, z up)'),
    ParameterSpec('cueing_preset', 'road_car', 'washout preset of the cueing file'),
    ParameterSpec('cueing_file', '', 'cueing YAML; empty: config/cueing.yaml'),
    ParameterSpec('platform_file', '', 'platform YAML (its home pose centres the references); '
                  'empty: config/platform.yaml'),
)
#: The parameters that are source settings (the fields of SourceSettings).
_SETTINGS = tuple(SourceSettings.__dataclass_fields__)
#: Highest reference rate chosen by default [Hz]: the seed steps' edges (0.1 s apart at the
#: finest) on samples, the washout's 80 rad/s smoothing warped under 1 % by its Tustin step,
#: a quarter of the messages of 1 kHz.
DEFAULT_REFERENCE_RATE = 250.0


def reference_rate(control_rate, requested=0.0):
    """The reference rate [Hz]: ``requested``, or by default the control rate over the
    smallest whole number that brings it to `DEFAULT_REFERENCE_RATE` or below.

    Raises
    ------
    ParameterError
        If ``requested`` does not divide ``control_rate`` into whole periods.
    """
    if requested == 0.0:
        return control_rate / math.ceil(control_rate / DEFAULT_REFERENCE_RATE - 1e-9)
    steps = control_rate / requested
    if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
        raise ParameterError(
            f"parameter 'reference_rate_hz': {requested:g} Hz does not divide the control rate "
            f'{control_rate:g} Hz into whole periods (allowed: 0, or {control_rate:g} / n Hz for '
            'a whole n)')
    return requested


class DrivingSimulatorNode(Node):
    """Publishes mutually consistent pose, twist and acceleration references.

    The three carry the same stamp, a point of the node's sample grid (every
    ``1 / reference_rate_hz`` from its time origin), and the consumers carry a
    sample on to their own stamps with
    `parallel_platform.reference_sampling.reference_at`, the law by which the
    source integrates its acceleration, so a source that holds its
    acceleration over a grid period reaches them exactly. The source
    (``parallel_platform.driving.sources``) is asked once per grid point, in
    order: a washout steps by elapsed time, catching up on every grid point a
    late wake-up missed, so that an overloaded node never runs slower than the
    clock.

    In lockstep each ``/clock`` tick ``t_k`` publishes every grid sample up to
    the first one at or after ``t_k + 1 / rate_hz``, so that the consumers'
    next stamp is always covered (`platform_nodes.stamps.ReferenceStreams`).
    In real time the node sleeps to each grid point on the wall clock and
    publishes the newest sample. Telemetry (``udp``, ``vehicle_imu``) is read
    at each grid point and published on the grid too, not as it arrives: the
    washout goes on stepping between datagrams, and a sample held until the
    next datagram would let the consumers' held acceleration part from the
    washout's (their integrated twist would drift from the reference's).
    ``/diagnostics`` carries ``driving_simulator: source`` at 1 Hz: the source,
    packets accepted and dropped, whether the stream is live, samples published.
    """

    def __init__(self):
        super().__init__('driving_simulator')
        self.source = None
        self.parameters = values = declare_parameters(self, PARAMETERS)
        self.lockstep = sim_time_parameter(self)
        config_dir = default_config_dir()
        platform = load_platform(values['platform_file'] or config_dir / 'platform.yaml')
        self.rate = rate = reference_rate(values['rate_hz'], values['reference_rate_hz'])
        self.period_ns = int(round(1e9 / rate))
        self.control_period_ns = int(round(1e9 / values['rate_hz']))
        settings = SourceSettings(**{name: values[name] for name in _SETTINGS})
        try:
            self.source = make_source(settings, platform, rate)
        except SourceError as error:
            spec = next(spec for spec in PARAMETERS if spec.name == error.setting)
            raise ParameterError(f"parameter '{error.setting}': {error.reason.splitlines()[0]} "
                                 f'(allowed: {spec.allowed()})') from error
        self.start_ns = int(round(values['start_time_s'] * 1e9))
        self.origin_ns = None
        self.next_stamp = None
        self.published = 0
        self.rejections = Rejections(self)
        qos = interface.CONTROL_QOS
        self.pose_publisher = self.create_publisher(PoseStamped, interface.REFERENCE_POSE, qos)
        self.twist_publisher = self.create_publisher(TwistStamped, interface.REFERENCE_TWIST,
                                                     qos)
        self.accel_publisher = self.create_publisher(AccelStamped, interface.REFERENCE_ACCEL,
                                                     qos)
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray,
                                                           interface.DIAGNOSTICS, 10)
        if values['source'] == 'vehicle_imu':
            # Best effort takes a bridge's reliable and sensor-data publishers alike.
            self.create_subscription(Imu, values['vehicle_imu_topic'], self._on_vehicle_imu,
                                     interface.SENSOR_QOS)
        if self.lockstep:
            self.create_subscription(Clock, '/clock', self._on_clock, 10)
        self.create_timer(1.0, self._publish_diagnostics)
        what = {'profile': f'profile {values["profile"]}',
                'scenario': f'scenario {values["scenario"]}',
                'udp': f'{values["telemetry"]} telemetry'
                + (f' replayed from {values["telemetry_replay_file"]}'
                   if values['telemetry_replay_file'] else ''),
                'vehicle_imu': f'vehicle IMU on {values["vehicle_imu_topic"]}'}[values['source']]
        if values['source'] != 'profile':
            what += f' through the {values["cueing_preset"]} washout'
        self.get_logger().info(f'{what} on a {rate:g} Hz grid from t = '
                               f'{values["start_time_s"]:g} s')

    def source_time(self, stamp):
        """Seconds of the source's time line at ``stamp`` [ns] (negative before its start)."""
        return (stamp - (self.origin_ns or 0) - self.start_ns) * 1e-9

    def publish(self, stamp, desired):
        """Publish the references of ``desired`` under ``stamp`` [ns]."""
        frame = interface.BASE_FRAME
        self.pose_publisher.publish(conversions.pose_msg(stamp, frame, desired.position,
                                                         desired.rotation))
        self.twist_publisher.publish(conversions.twist_msg(stamp, frame, desired.twist))
        self.accel_publisher.publish(conversions.accel_msg(stamp, frame, desired.acceleration))
        self.published += 1

    def advance(self, until, publish_every):
        """Ask the source for every grid point up to ``until`` [ns]; publish the newest.

        Parameters
        ----------
        until : int
            Grid points at or before it are due [ns].
        publish_every : bool
            Publish every due sample (lockstep) rather than the newest only (real time:
            the points a late wake-up missed step the source but are past).
        """
        newest = None
        while self.next_stamp <= until:
            stamp = self.next_stamp
            newest = stamp, self.source.reference(self.source_time(stamp))
            self.next_stamp += self.period_ns
            if publish_every:
                self.publish(*newest)
        if newest is not None and not publish_every:
            self.publish(*newest)

    def _on_clock(self, message):
        now = conversions.stamp_ns(message.clock)
        if self.origin_ns is None:
            self.origin_ns = 0
            self.next_stamp = 0
        # Every sample up to the first one at or after the consumers' next stamp.
        self.advance(now + self.control_period_ns + self.period_ns - 1, publish_every=True)

    def spin(self, executor, stop):
        """Serve the executor; in real time publish on the grid, sleeping to each point."""
        while not stop.is_set():
            if self.lockstep:
                executor.spin_once(timeout_sec=0.1)
                continue
            now = self.get_clock().now().nanoseconds
            if self.origin_ns is None:
                self.origin_ns = self.next_stamp = now
            if now >= self.next_stamp:
                self.advance(now, publish_every=False)
            executor.spin_once(timeout_sec=max(
                0.0, (self.next_stamp - self.get_clock().now().nanoseconds) * 1e-9))

    def _on_vehicle_imu(self, message):
        topic = self.parameters['vehicle_imu_topic']
        try:
            specific_force, angular_velocity = conversions.imu_vectors(message)
        except conversions.MessageRejected as error:
            self.source.motion.reject()
            self.rejections.reject(topic, error)
            return
        now = self.get_clock().now().nanoseconds
        if self.origin_ns is None:
            return                      # before the first tick there is no time line yet
        self.source.motion.update(VehicleMotion(specific_force, angular_velocity),
                                  self.source_time(now))

    def _publish_diagnostics(self):
        now = self.get_clock().now().nanoseconds
        ok, message, values = self.source.status(self.source_time(now))
        values['rejected_messages'] = self.rejections.total()
        values['samples_published'] = self.published
        values['reference_rate_hz'] = self.rate
        self.diagnostics_publisher.publish(diagnostic_array(
            now, [('driving_simulator: source', OK if ok else WARN, message, values)]))

    def close(self):
        """Close the source's sockets."""
        if self.source is not None:
            self.source.close()


def main(args=None):
    """Console script ``driving_simulator_node``."""
    return run_node(DrivingSimulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
