"""The graph's streams in Rerun: a live 3D platform, per-axis accelerations, torques, timing."""

import ipaddress
from pathlib import Path
import re
import socket
import subprocess
import time
from urllib.parse import urlsplit

import control
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message
import rerun as rr
import rerun.blueprint as rrb
from sensor_msgs.msg import Imu, JointState

from hinf_accel import two_dof
from hinf_accel.design_file import load_design
from parallel_platform.config import default_config_dir
from parallel_platform.kinematics import PlatformKinematics
from parallel_platform.loop_statistics import SampleWindow
from parallel_platform.model import load_platform
from platform_nodes import conversions, interface
from platform_nodes.runtime import (control_rate_hz, declare_parameters, diagnostic_array, guarded,
                                    OK, ParameterError, ParameterSpec, Rejections,
                                    run_node, sim_time_parameter, WARN)

#: Axis names of a 6-vector (README conventions), also the plot entity names.
AXES = ('surge', 'sway', 'heave', 'roll', 'pitch', 'yaw')
#: The timeline every sample is logged on: the message header stamp.
TIMELINE = 'ros_time'
#: Accelerations plotted per axis: entity leaf name and the series label.
ACCEL_SERIES = (('reference', 'reference'), ('desired', 'G_D reference'),
                ('command', 'accel command'), ('measured', 'measured (IMU)'))
#: Diagnostic keys that describe loop timing (plotted under ``timing/``).
TIMING_KEY = re.compile(r'(rate|period|interval|execution|latency|deadline|miss|cycle|'
                        r'callback|flush)', re.IGNORECASE)
#: A gap in the reference stream longer than this many periods restarts the G_D filter at
#: the steady state of the held input instead of stepping through it.
MAX_FILTER_GAP = 1000

PARAMETERS = (
    ParameterSpec('rrd_path', '', '.rrd file to write (parent directories are created); '
                  'empty: none'),
    ParameterSpec('spawn', False, 'start a Rerun viewer bound to 127.0.0.1:viewer_port (or '
                  'reuse one already listening there) and stream to it; the viewer stays '
                  'open after the node stops'),
    ParameterSpec('connect', '', 'gRPC URL of a running viewer, loopback addresses only, '
                  'e.g. rerun+http://127.0.0.1:9876/proxy; empty: none'),
    ParameterSpec('viewer_port', 9876, 'TCP port of the spawned viewer on 127.0.0.1',
                  bounds=(1024, 65535)),
    ParameterSpec('blueprint_path', '', 'also save the blueprint as an .rbl file; empty: '
                  'only inside the recording'),
    ParameterSpec('decimation', 10, 'log every N-th sample of each control-rate stream',
                  bounds=(1, 10000)),
    ParameterSpec('flush_period_s', 0.25, 'steady-clock period of sending the buffered '
                  'plot samples and diagnostics to Rerun as columns [s]', bounds=(0.005, 5.0)),
    ParameterSpec('scene_rate_hz', 20.0, 'steady-clock rate of logging the newest 3D scene '
                  '(FK endplate, cranks, rods) [Hz]', bounds=(0.2, 200.0)),
    ParameterSpec('rate_hz', control_rate_hz, 'sample rate of the reference acceleration, the G_D '
                  'filter sampling [Hz]', bounds=(50.0, 2000.0)),
    ParameterSpec('design_file', '', 'acceleration-feedback design whose G_D bandwidths are '
                  'plotted; empty: config/acceleration_feedback.yaml, or 100 rad/s on every '
                  'axis if that file does not exist'),
    ParameterSpec('platform_file', '', 'platform YAML; empty: config/platform.yaml'),
    ParameterSpec('application_id', 'parallel_platform', 'Rerun application id'),
)


def _check_loopback_url(url):
    """Raise `ParameterError` unless ``url`` is a Rerun gRPC URL on a loopback IP literal."""
    def fail(why):
        raise ParameterError(f"parameter 'connect': {why} (allowed: a rerun+http:// URL on "
                             'a loopback address, e.g. rerun+http://127.0.0.1:9876/proxy)')
    parts = urlsplit(url)
    if parts.scheme not in ('rerun', 'rerun+http', 'rerun+https'):
        fail(f'{url!r} is not a Rerun gRPC URL')
    try:
        host = ipaddress.ip_address(parts.hostname or '')
    except ValueError:
        fail(f'host {parts.hostname!r} of {url!r} is not an IP address')
    if not host.is_loopback:
        fail(f'host {parts.hostname} is not a loopback address')


def _port_open(port, timeout=0.2):
    """Whether something accepts TCP connections on ``127.0.0.1:port``."""
    try:
        with socket.create_connection(('127.0.0.1', port), timeout=timeout):
            return True
    except OSError:
        return False


def _desired_filters(bandwidths, period):
    """``G_D`` per axis discretised by zero-order hold, stacked for six axes.

    Parameters
    ----------
    bandwidths : sequence of float
        ``G_D`` bandwidth per axis [rad/s].
    period : float
        Sampling period [s].

    Returns
    -------
    tuple of ndarray
        ``A`` (6, 2, 2), ``B`` (6, 2), ``C`` (6, 2), ``D`` (6,); one step is
        ``y = C x + D u``, ``x <- A x + B u`` (as ``control.forced_response``).
    """
    a, b, c, d = [], [], [], []
    for bandwidth in bandwidths:
        system = control.c2d(control.ss(two_dof.desired_response(bandwidth)), period,
                             method='zoh')
        a.append(np.asarray(system.A, dtype=float))
        b.append(np.asarray(system.B, dtype=float).ravel())
        c.append(np.asarray(system.C, dtype=float).ravel())
        d.append(float(np.asarray(system.D).ravel()[0]))
    return np.array(a), np.array(b), np.array(c), np.array(d)


def _level(value):
    """A ``DiagnosticStatus`` level (``bytes`` in rclpy) as an int."""
    return value[0] if isinstance(value, (bytes, bytearray)) else int(value)


def _entity_name(text):
    """``text`` as one entity-path part: letters, digits and underscores."""
    return re.sub(r'[^A-Za-z0-9_]+', '_', text).strip('_') or 'unnamed'


class RerunLoggerNode(Node):
    """Subscribes to the documented topics and logs them to Rerun on the ``ros_time`` timeline.

    Every callback only converts its message (`platform_nodes.conversions`)
    and appends a row to a buffer, every ``decimation``-th sample of a stream;
    steady-clock timers send the buffers as columns (``flush_period_s``) and
    the newest 3D scene (``scene_rate_hz``), so the 3D view follows live.
    The reference acceleration is filtered by ``G_D`` on every sample (the
    filter must see all of them), so that the G_D reference is plotted next
    to the measured acceleration exactly as ``platform_apps.step_test`` computes it.

    Entity paths (base frame ``world/platform``, z up, m; accelerations in
    base-frame axes, m/s^2 and rad/s^2):

    - ``world/platform/base``: actuator pivots and their circle (static);
    - ``world/platform/endplate``: the forward-kinematics endplate pose from
      ``/platform/state`` (``Transform3D``) and its outline in the endplate frame;
    - ``world/platform/true_endplate``: the simulator's true pose, if published;
    - ``world/platform/leg_<i>/crank``, ``world/platform/leg_<i>/rod``: actuator
      pivot to crank tip (universal joint), crank tip to spherical joint;
    - ``plots/accel/<axis>/{reference,desired,command,measured}``;
    - ``plots/joints/{angle,velocity}``, ``plots/torque/{command,motor}``,
      ``plots/imu/{specific_force,angular_velocity}``: one series per actuator or axis;
    - ``timing/<status>/<key>`` and ``diagnostics/<status>/<key>``: numeric
      ``/diagnostics`` values (timing-like keys under ``timing``), ``diagnostics/log``.
    """

    def __init__(self, **node_options):
        super().__init__('rerun_logger', **node_options)
        self.parameters = values = declare_parameters(self, PARAMETERS)
        self.lockstep = sim_time_parameter(self)
        if values['connect']:
            _check_loopback_url(values['connect'])
        if not (values['rrd_path'] or values['spawn'] or values['connect']):
            raise ParameterError("parameter 'rrd_path': nothing to log to (allowed: set "
                                 'rrd_path, spawn or connect)')
        config_dir = default_config_dir()
        self.platform = load_platform(values['platform_file'] or config_dir / 'platform.yaml')
        self.kinematics = PlatformKinematics(self.platform)
        self.bandwidths = self._bandwidths(values['design_file'], config_dir)
        self.period_ns = int(round(1e9 / values['rate_hz']))
        self._gd = _desired_filters(self.bandwidths, self.period_ns * 1e-9)
        self._gd_state = np.zeros((6, 2))
        self._gd_input = None
        self._gd_stamp = None
        self.decimation = values['decimation']
        self.names = interface.ACTUATOR_JOINT_NAMES

        self.recording = rr.RecordingStream(values['application_id'])
        self.blueprint = self._make_blueprint()
        if values['blueprint_path']:
            Path(values['blueprint_path']).parent.mkdir(parents=True, exist_ok=True)
            self.blueprint.save(values['application_id'], values['blueprint_path'])
        self.viewer = None
        self.recording.set_sinks(*self._sinks(values), default_blueprint=self.blueprint)
        self._log_static()

        # Buffers: entity path -> ([stamp_ns], [row]); the newest scene inputs.
        self.buffers = {}
        self._accel_paths = {leaf: [f'plots/accel/{axis}/{leaf}' for axis in AXES]
                             for leaf, _ in ACCEL_SERIES}
        self.counts = {}
        self.latest_angles = None
        self.scene = None
        self.true_pose = None
        self.diagnostics = []
        self.logged_rows = 0
        self.callback_cost = SampleWindow(20_000)
        self.flush_cost = SampleWindow(2_000)
        self.scene_cost = SampleWindow(2_000)
        self.rejections = Rejections(self)
        self._closed = False

        sensor = interface.sensor_qos(self.lockstep)
        self._subscribe(AccelStamped, interface.REFERENCE_ACCEL, self._on_reference_accel,
                        sensor, every_sample=True)
        self._subscribe(AccelStamped, interface.ACCEL_COMMAND,
                        self._accel_handler(interface.ACCEL_COMMAND, 'command'), sensor)
        self._subscribe(AccelStamped, interface.MEASURED_ACCEL,
                        self._accel_handler(interface.MEASURED_ACCEL, 'measured'), sensor)
        self._subscribe(Imu, interface.IMU, self._on_imu, sensor)
        self._subscribe(JointState, interface.JOINT_STATES, self._on_joint_states, sensor)
        self._subscribe(JointState, interface.TORQUE_COMMAND,
                        self._torque_handler(interface.TORQUE_COMMAND, 'plots/torque/command'),
                        sensor)
        self._subscribe(JointState, interface.MOTOR_TORQUES,
                        self._torque_handler(interface.MOTOR_TORQUES, 'plots/torque/motor'),
                        sensor)
        self._subscribe(Odometry, interface.STATE, self._on_state, sensor)
        self._subscribe(Odometry, interface.TRUE_STATE, self._on_true_state, sensor)
        self._subscribe(DiagnosticArray, interface.DIAGNOSTICS, self._on_diagnostics, 50,
                        every_sample=True)
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray,
                                                           interface.DIAGNOSTICS, 10)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(values['flush_period_s'], self._flush, clock=steady)
        self.create_timer(1.0 / values['scene_rate_hz'], self._log_scene, clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        sinks = [name for name, on in (('rrd ' + values['rrd_path'], values['rrd_path']),
                                       ('viewer', values['spawn']),
                                       (values['connect'], values['connect'])) if on]
        self.get_logger().info(
            f'logging to {", ".join(sinks)}; every {self.decimation}. sample, G_D '
            f'bandwidths {", ".join(f"{value:.3g}" for value in self.bandwidths)} rad/s')

    # -- set-up ------------------------------------------------------------------------------

    def _bandwidths(self, design_file, config_dir):
        """``G_D`` bandwidth per axis [rad/s] from the design file's outermost stages."""
        path = Path(design_file) if design_file else config_dir / 'acceleration_feedback.yaml'
        if not design_file and not path.exists():
            self.get_logger().warning(f'{path} not found: G_D at 100 rad/s on every axis')
            return [two_dof.DESIRED_BANDWIDTH] * 6
        if not path.exists():
            raise ParameterError(f"parameter 'design_file': {path} does not exist")
        try:
            design = load_design(path)
        except ValueError as error:
            raise ParameterError(f"parameter 'design_file': {path}: {error}") from error
        return [float(chain[-1].raw.get('desired_bandwidth', two_dof.DESIRED_BANDWIDTH))
                if chain else two_dof.DESIRED_BANDWIDTH for chain in design.axes]

    def _sinks(self, values):
        sinks = []
        if values['rrd_path']:
            path = Path(values['rrd_path'])
            path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(path)))
        if values['spawn']:
            port = values['viewer_port']
            if not _port_open(port):
                self.viewer = self._spawn_viewer(port)
            sinks.append(rr.GrpcSink(f'rerun+http://127.0.0.1:{port}/proxy'))
        if values['connect']:
            sinks.append(rr.GrpcSink(values['connect']))
        return sinks

    def _spawn_viewer(self, port):
        """Start the wheel's ``rerun`` viewer bound to loopback; wait (bounded) until it listens.

        ``rr.spawn`` would bind the viewer to every interface (``0.0.0.0``).
        """
        import rerun_cli
        executable = Path(rerun_cli.__file__).parent / 'rerun'
        process = subprocess.Popen([str(executable), '--bind', '127.0.0.1', '--port', str(port)],
                                   stdin=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and process.poll() is None:
            if _port_open(port):
                return process
            time.sleep(0.1)
        if process.poll() is not None:
            raise OSError(f'the Rerun viewer exited with code {process.returncode}')
        self.get_logger().warning(f'the Rerun viewer is not listening on port {port} yet')
        return process

    def _make_blueprint(self):
        """The layout the viewer opens on: 3D platform, per-axis accelerations, joints, timing."""
        accel_views = [rrb.TimeSeriesView(name=f'{axis} acceleration',
                                          origin=f'plots/accel/{axis}') for axis in AXES]
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(
                    rrb.Spatial3DView(name='platform (FK state, base frame)', origin='world'),
                    rrb.Tabs(rrb.TimeSeriesView(name='joint angles [rad]',
                                                origin='plots/joints/angle'),
                             rrb.TimeSeriesView(name='joint velocities [rad/s]',
                                                origin='plots/joints/velocity'),
                             rrb.TimeSeriesView(name='IMU', origin='plots/imu')),
                    row_shares=[3, 2]),
                rrb.Vertical(
                    rrb.Grid(*accel_views, grid_columns=3),
                    rrb.Horizontal(
                        rrb.Tabs(rrb.TimeSeriesView(name='torque command [N m]',
                                                    origin='plots/torque/command'),
                                 rrb.TimeSeriesView(name='motor torques [N m]',
                                                    origin='plots/torque/motor')),
                        rrb.Tabs(rrb.TimeSeriesView(name='loop timing', origin='timing'),
                                 rrb.TimeSeriesView(name='diagnostics', origin='diagnostics'),
                                 rrb.TextLogView(name='diagnostic messages',
                                                 origin='diagnostics/log'))),
                    row_shares=[3, 2]),
                column_shares=[2, 3]),
            collapse_panels=False)

    def _log_static(self):
        """Frames, the base, the endplate outline and the series names (static)."""
        rec = self.recording
        rec.log('world', rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        pivots = self.kinematics.pivots
        rec.log('world/platform/base', rr.Points3D(pivots, radii=0.03,
                                                   labels=list(self.names)), static=True)
        rec.log('world/platform/base', rr.LineStrips3D([np.vstack([pivots, pivots[:1]])],
                                                       radii=0.01, colors=[120, 120, 120]),
                static=True)
        joints = self.kinematics.endplate_joints
        for path, colour in (('world/platform/endplate', [40, 120, 220]),
                             ('world/platform/true_endplate', [60, 200, 90])):
            rec.log(path, rr.LineStrips3D([np.vstack([joints, joints[:1]])], radii=0.012,
                                          colors=[colour]), static=True)
        rec.log('world/platform/endplate/axes',
                rr.Arrows3D(vectors=0.3 * np.eye(3),
                            colors=[[255, 0, 0], [0, 255, 0], [0, 0, 255]]), static=True)
        for index in range(len(self.names)):
            for part, colour in (('crank', [230, 150, 30]), ('rod', [180, 180, 180])):
                # Only the style is static: static strips would shadow the live ones.
                rec.log(f'world/platform/leg_{index}/{part}',
                        rr.LineStrips3D.from_fields(radii=0.015, colors=[colour]), static=True)
        for axis in AXES:
            for leaf, label in ACCEL_SERIES:
                rec.log(f'plots/accel/{axis}/{leaf}', rr.SeriesLines(names=label), static=True)
        for path in ('plots/joints/angle', 'plots/joints/velocity', 'plots/torque/command',
                     'plots/torque/motor'):
            rec.log(path, rr.SeriesLines(names=list(self.names)), static=True)
        for path, labels in (('plots/imu/specific_force', ('x', 'y', 'z')),
                             ('plots/imu/angular_velocity', ('x', 'y', 'z'))):
            rec.log(path, rr.SeriesLines(names=list(labels)), static=True)

    def _subscribe(self, message_type, topic, handler, qos, every_sample=False):
        """Subscribe ``handler(message, keep)``; ``keep`` on every ``decimation``-th sample.

        Unless the handler needs ``every_sample``, the subscription is raw and
        only the kept samples are deserialised: the other ones cost a counter.
        """
        self.counts[topic] = 0
        raw = not every_sample and self.decimation > 1

        def timed(message):
            start = time.perf_counter_ns()
            count = self.counts[topic]
            self.counts[topic] = count + 1
            keep = count % self.decimation == 0
            try:
                if raw:
                    if keep:
                        handler(deserialize_message(message, message_type), True)
                else:
                    handler(message, keep)
            finally:
                self.callback_cost.add((time.perf_counter_ns() - start) * 1e-3)
        self.create_subscription(message_type, topic, guarded(self.rejections, topic, timed),
                                 qos, raw=raw)

    # -- callbacks (cheap: convert, append) --------------------------------------------------

    def _append(self, path, stamp, row):
        stamps, rows = self.buffers.setdefault(path, ([], []))
        stamps.append(stamp)
        rows.append(row)

    def _on_reference_accel(self, message, keep):
        stamp = conversions.stamp_ns(message.header.stamp)
        value = conversions.accel_vector(message)
        desired = self._filter(stamp, value)
        if desired is not None and keep:
            for axis, (reference, filtered) in enumerate(zip(self._accel_paths['reference'],
                                                             self._accel_paths['desired'])):
                self._append(reference, stamp, value[axis])
                self._append(filtered, stamp, desired[axis])

    def _filter(self, stamp, value):
        """One ``G_D`` step per reference period up to ``stamp``; None for a repeated stamp."""
        a, b, c, d = self._gd
        if self._gd_stamp is not None:
            steps = int(round((stamp - self._gd_stamp) / self.period_ns))
            if steps <= 0:
                return None
            held = self._gd_input
            if steps > MAX_FILTER_GAP:
                # Steady state of the held input: x = (I - A)^-1 B u.
                self._gd_state = np.linalg.solve(np.eye(2)[None] - a,
                                                 (b * held[:, None])[:, :, None])[:, :, 0]
            else:
                for _ in range(steps - 1):          # missing samples: input held (ZOH)
                    self._gd_state = np.einsum('aij,aj->ai', a, self._gd_state) + b * held[
                        :, None]
        output = np.einsum('ai,ai->a', c, self._gd_state) + d * value
        self._gd_state = np.einsum('aij,aj->ai', a, self._gd_state) + b * value[:, None]
        self._gd_input = value
        self._gd_stamp = stamp
        return output

    def _accel_handler(self, topic, leaf):
        paths = self._accel_paths[leaf]

        def handler(message, keep):
            if keep:
                value = conversions.accel_vector(message)
                stamp = conversions.stamp_ns(message.header.stamp)
                for axis, path in enumerate(paths):
                    self._append(path, stamp, value[axis])
        return handler

    def _on_imu(self, message, keep):
        if keep:
            force, rate = conversions.imu_vectors(message)
            stamp = conversions.stamp_ns(message.header.stamp)
            self._append('plots/imu/specific_force', stamp, force)
            self._append('plots/imu/angular_velocity', stamp, rate)

    def _on_joint_states(self, message, keep):
        if keep:
            angles = conversions.joint_vector(message, 'position', self.names)
            self.latest_angles = angles
            stamp = conversions.stamp_ns(message.header.stamp)
            self._append('plots/joints/angle', stamp, angles)
            if len(message.velocity):
                self._append('plots/joints/velocity', stamp,
                             conversions.joint_vector(message, 'velocity', self.names))

    def _torque_handler(self, topic, path):
        def handler(message, keep):
            if keep:
                self._append(path, conversions.stamp_ns(message.header.stamp),
                             conversions.joint_vector(message, 'effort', self.names))
        return handler

    def _on_state(self, message, keep):
        if keep:
            position, rotation, _ = conversions.odometry_arrays(message)
            self.scene = (conversions.stamp_ns(message.header.stamp), position, rotation)

    def _on_true_state(self, message, keep):
        if keep:
            position, rotation, _ = conversions.odometry_arrays(message)
            self.true_pose = (conversions.stamp_ns(message.header.stamp), position, rotation)

    def _on_diagnostics(self, message, keep):
        stamp = conversions.stamp_ns(message.header.stamp)
        for status in message.status:
            values = {}
            for pair in status.values:
                try:
                    number = float(pair.value)
                except ValueError:
                    continue
                if np.isfinite(number):
                    values[pair.key] = number
            self.diagnostics.append((stamp, status.name, _level(status.level), status.message,
                                     values))

    # -- sending to Rerun (timer) ------------------------------------------------------------

    def _flush(self):
        """Send the buffered rows as columns and the diagnostics."""
        if self._closed:
            return
        start = time.perf_counter_ns()
        rec = self.recording
        buffers, self.buffers = self.buffers, {}
        for path, (stamps, rows) in buffers.items():
            times = np.asarray(stamps, dtype=np.int64).astype('datetime64[ns]')
            rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, timestamp=times)],
                             columns=rr.Scalars.columns(scalars=np.asarray(rows, dtype=float)))
            self.logged_rows += len(stamps)
        diagnostics, self.diagnostics = self.diagnostics, []
        for stamp, name, level, text, values in diagnostics:
            rec.set_time(TIMELINE, timestamp=np.datetime64(stamp, 'ns'))
            part = _entity_name(name)
            for key, value in values.items():
                root = 'timing' if TIMING_KEY.search(key) else 'diagnostics'
                rec.log(f'{root}/{part}/{_entity_name(key)}', rr.Scalars(value))
            rec.log(f'diagnostics/{part}/level', rr.Scalars(float(level)))
            if level != _level(OK):
                rec.log('diagnostics/log', rr.TextLog(
                    f'{name}: {text}', level='WARN' if level == _level(WARN) else 'ERROR'))
        self.flush_cost.add((time.perf_counter_ns() - start) * 1e-6)

    def _log_scene(self):
        """Log the newest FK endplate pose, cranks and rods (and the true pose) once."""
        if self._closed:
            return
        start = time.perf_counter_ns()
        self._scene()
        self.scene_cost.add((time.perf_counter_ns() - start) * 1e-6)

    def _scene(self):
        rec = self.recording
        if self.true_pose is not None:
            stamp, position, rotation = self.true_pose
            self.true_pose = None
            rec.set_time(TIMELINE, timestamp=np.datetime64(stamp, 'ns'))
            rec.log('world/platform/true_endplate',
                    rr.Transform3D(translation=position, mat3x3=rotation))
        if self.scene is None:
            return
        stamp, position, rotation = self.scene
        self.scene = None
        rec.set_time(TIMELINE, timestamp=np.datetime64(stamp, 'ns'))
        rec.log('world/platform/endplate', rr.Transform3D(translation=position, mat3x3=rotation))
        spherical = self.kinematics.joint_centres(position, rotation)
        angles = (self.latest_angles if self.latest_angles is not None
                  else self.kinematics.crank_angles(position, rotation))
        tips = self.kinematics.universal_joint_centres(angles)
        pivots = self.kinematics.pivots
        for index in range(len(pivots)):
            rec.log(f'world/platform/leg_{index}/crank',
                    rr.LineStrips3D([np.stack([pivots[index], tips[index]])]))
            rec.log(f'world/platform/leg_{index}/rod',
                    rr.LineStrips3D([np.stack([tips[index], spherical[index]])]))

    def _publish_diagnostics(self):
        callback = self.callback_cost.summary()
        flush = self.flush_cost.summary()
        scene = self.scene_cost.summary()
        values = {'callback_us_p50': callback['p50'], 'callback_us_p99': callback['p99'],
                  'callback_us_max': callback['max'], 'flush_ms_p50': flush['p50'],
                  'flush_ms_p99': flush['p99'], 'scene_ms_p50': scene['p50'],
                  'scene_ms_p99': scene['p99'], 'logged_rows': self.logged_rows,
                  'rejected_messages': self.rejections.total()}
        values.update({f'received_{topic.strip("/").replace("/", "_")}': count
                       for topic, count in self.counts.items()})
        level = WARN if self.rejections.total() else OK
        self.diagnostics_publisher.publish(diagnostic_array(
            self.get_clock().now().nanoseconds,
            [('rerun_logger: logging', level, 'logging', values)]))

    def close(self):
        """Send what is buffered and close the sinks (writes the .rrd footer)."""
        if self._closed:
            return
        self._flush()
        self._log_scene()
        self._closed = True
        callback = self.callback_cost.summary()
        flush = self.flush_cost.summary()
        scene = self.scene_cost.summary()
        self.get_logger().info(
            f'{self.logged_rows} rows logged; callback {callback["p50"]:.1f} us median, '
            f'{callback["p99"]:.1f} us p99 ({self.callback_cost.count} callbacks); flush '
            f'{flush["p50"]:.2f} ms median, {flush["p99"]:.2f} ms p99; scene '
            f'{scene["p50"]:.2f} ms median, {scene["p99"]:.2f} ms p99')
        self.recording.flush(timeout_sec=10.0)
        self.recording.disconnect()


def main(args=None):
    """Console script ``rerun_logger_node``."""
    return run_node(RerunLoggerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
