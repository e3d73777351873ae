"""``platform_bringup``: the graph as separate processes on loopback DDS, and its summary."""

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

from parallel_platform.config import ConfigError, default_config_dir
from parallel_platform.model import HEAVE
from platform_nodes.runtime import control_rate_hz, RT_PRIORITY_VARIABLE

#: The graph, in start order: (node name, module, needs the design file).
NODES = (
    ('platform_simulator', 'platform_nodes.platform_simulator_node'),
    ('motor_driver', 'platform_nodes.motor_driver_node'),
    ('dynamics_control', 'platform_nodes.dynamics_control_node'),
    ('acceleration_feedback', 'platform_nodes.acceleration_feedback_node'),
    ('driving_simulator', 'platform_nodes.driving_simulator_node'),
    ('rerun_logger', 'platform_nodes.rerun_logger_node'),
)
#: The loop-host arrangement: the loop's three nodes and the hardware in one process.
LOOP_HOST_NODES = (
    ('loop_host', 'platform_nodes.loop_host'),
    ('driving_simulator', 'platform_nodes.driving_simulator_node'),
    ('rerun_logger', 'platform_nodes.rerun_logger_node'),
)
#: The nodes of the control loop (real-time scheduling with --rt-priority).
LOOP_NODES = ('platform_simulator', 'motor_driver', 'dynamics_control', 'acceleration_feedback')
#: The loop host's nodes: each takes its overrides with its name as prefix.
LOOP_HOST_MEMBERS = ('loop_host', 'dynamics_control', 'acceleration_feedback', 'motor_driver')
#: Default DDS domain of a bringup (its own, away from the default 0).
DEFAULT_DOMAIN_ID = 42
#: Profile time at which the reference starts moving in lockstep: the accelerometer tare
#: (acceleration_feedback tare_time_s) is over by then.
LOCKSTEP_PROFILE_START = 1.0
#: After a switch of the compensator, the fade and the transient are left out of a phase [s].
SWITCH_SETTLE = 0.5


def _default_rate():
    """The control rate of ``config/dynamic_control.yaml``, or None if it cannot be read."""
    try:
        return control_rate_hz()
    except ConfigError:
        return None     # main() reports the file's error


def parser():
    """The command line."""
    result = argparse.ArgumentParser(
        prog='platform_bringup', description='Start the motion-platform graph (simulated '
        'platform, motor driver, dynamic control, acceleration feedback, reference '
        'publisher, Rerun logger) as separate processes on loopback DDS and summarise the run.')
    result.add_argument('--arrangement', choices=('loop_host', 'nodes'), default='loop_host',
                        help='loop_host (default): the control loop\'s nodes and the hardware '
                        'in one process, their 1 kHz loop in a real-time process with '
                        'in-memory hand-offs; nodes: one process per node over DDS (what a '
                        'multi-host set-up uses; does not hold 1 kHz on two cores)')
    result.add_argument('--loop-process', choices=('process', 'thread'), default='process',
                        help='loop_host: the real-time loop in its own process (default) or '
                        'in a thread beside the executor')
    result.add_argument('--hardware', choices=('simulated', 'cia402'), default='simulated',
                        help='loop_host: the loop\'s hardware: the simulated platform, or CiA 402 '
                        'drives over CANopen (config/cia402.yaml; simulated drives on a virtual '
                        'bus by default; needs --rate-hz 250 or less)')
    result.add_argument('--mode', choices=('realtime', 'lockstep'), default='realtime',
                        help='realtime: wall clock, nobody waits (default); lockstep: the '
                        'simulator owns /clock and waits for each period\'s torque')
    result.add_argument('--profile', default='seed_steps', type=_profile,
                        help='what driving_simulator_node plays: a built-in profile (hold, '
                        'seed_steps, sine); scenario:<name or file> (config/scenarios/: '
                        'accelerate, brake, lane_change, slalom, kerb_strike), udp:<decoder> '
                        '(game telemetry: f1, xplane, xplane11, forza, outsim, beamng) or '
                        'vehicle_imu:<topic> (sensor_msgs/Imu), these three through the '
                        'washout; none: start no '
                        'reference publisher (another node drives)')
    result.add_argument('--driving-param', action='append', default=[], metavar='NAME:=VALUE',
                        help='another parameter of driving_simulator_node, e.g. '
                        'cueing_preset:=race_car, telemetry_port:=0, '
                        'telemetry_replay_file:=game.pcap (repeatable)')
    result.add_argument('--duration', type=float, default=10.0,
                        help='seconds per phase (sim time in lockstep, wall time in realtime)')
    result.add_argument('--feedback', choices=('on', 'off', 'both', 'none'), default='both',
                        help='both: the profile runs with the compensator on, then it is '
                        'switched off at run time for a second phase; none: no feedback node '
                        '(the controller follows the reference directly; for a rate without '
                        'a design; no G_D error is measured)')
    result.add_argument('--rate-hz', type=float, default=_default_rate(),
                        help='control rate [Hz] (default: config/dynamic_control.yaml)')
    result.add_argument('--executor', default='auto',
                        help='leg executor of dynamics_control (see its parameter)')
    result.add_argument('--design-file', default='',
                        help='design YAML for the feedback node (made for --rate-hz)')
    result.add_argument('--rrd', default='', help='write the Rerun recording to this file')
    result.add_argument('--spawn', action='store_true', help='open a live Rerun viewer')
    result.add_argument('--summary-json', default='', help='write the summary here')
    result.add_argument('--record-npz', default='',
                        help='write the recorded reference (per command stamp) and measured '
                        'acceleration (per IMU stamp) here')
    result.add_argument('--bag', default='', help='record every topic to this new rosbag2 (MCAP)')
    result.add_argument('--domain-id', type=int, default=None,
                        help=f'ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or {DEFAULT_DOMAIN_ID})')
    result.add_argument('--rt-priority', type=int, default=None,
                        help='SCHED_FIFO priority (1-99; 0: off) of the real-time loop '
                        '(loop_host, real time; default 80, where the machine allows it) or '
                        'of the control loop\'s nodes (nodes; default off); needs the '
                        'privilege, and is what a real platform computer does')
    result.add_argument('--log-dir', default='', help='write each node\'s output here')
    result.add_argument('--timeout', type=float, default=600.0,
                        help='wall-clock bound on the whole run [s]')
    return result


def graph_environment(domain_id):
    """The environment of every process of the graph: loopback discovery, its own domain."""
    environment = dict(os.environ)
    environment['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    environment.pop('ROS_STATIC_PEERS', None)
    if domain_id is None:
        domain_id = int(environment.get('ROS_DOMAIN_ID', DEFAULT_DOMAIN_ID))
    environment['ROS_DOMAIN_ID'] = str(domain_id)
    environment['PYTHONUNBUFFERED'] = '1'
    return environment


def loop_host_arguments(arguments):
    """``--ros-args`` of the loop host: the parameter file, then each member's overrides."""
    lockstep = arguments.mode == 'lockstep'
    overrides = {'rate_hz': arguments.rate_hz}
    if lockstep:
        overrides['use_sim_time'] = True
    overrides.update({
        'loop_host:mode': arguments.mode, 'loop_host:arrangement': arguments.loop_process,
        # Lockstep (tests): the state streams at about 250 Hz (a divisor of the rate), the
        # record streams at every period as always.
        **({'loop_host:publish_rate_hz': arguments.rate_hz / max(1, round(
            arguments.rate_hz / 250.0))} if lockstep else {}),
        'loop_host:rt_priority': (80 if arguments.rt_priority is None
                                  else arguments.rt_priority) if not lockstep else 0,
        'motor_driver:enable_on_start': lockstep,
        'dynamics_control:executor': arguments.executor,
        'dynamics_control:acceleration_source': ('reference' if arguments.feedback == 'none'
                                                 else 'feedback'),
        'acceleration_feedback:enabled': arguments.feedback != 'off'})
    if arguments.design_file:
        overrides['acceleration_feedback:design_file'] = arguments.design_file
    if arguments.hardware != 'simulated':
        overrides['loop_host:hardware'] = arguments.hardware
    if not lockstep and arguments.rate_hz % 100.0:     # e.g. 250 Hz: streams at 125 Hz
        overrides['loop_host:publish_rate_hz'] = arguments.rate_hz / max(
            1, round(arguments.rate_hz / 100.0))
    result = ['--ros-args', '--params-file', str(default_config_dir() / 'nodes.yaml')]
    for key, value in overrides.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        result += ['-p', f'{key}:={text}']
    return result


def node_arguments(name, arguments):
    """``--ros-args`` of one node: the parameter file, then the run's overrides."""
    if name == 'loop_host':
        return loop_host_arguments(arguments)
    lockstep = arguments.mode == 'lockstep'
    overrides = {'rate_hz': arguments.rate_hz}
    if lockstep and name != 'platform_simulator':
        overrides['use_sim_time'] = True
    if name == 'platform_simulator':
        overrides['mode'] = arguments.mode
    elif name == 'motor_driver':
        overrides['enable_on_start'] = lockstep
    elif name == 'dynamics_control':
        overrides['executor'] = arguments.executor
        overrides['acceleration_source'] = ('reference' if arguments.feedback == 'none'
                                            else 'feedback')
    elif name == 'acceleration_feedback':
        overrides['enabled'] = arguments.feedback != 'off'
        if arguments.design_file:
            overrides['design_file'] = arguments.design_file
    elif name == 'driving_simulator':
        overrides.update(_source_overrides(arguments.profile))
        overrides['start_time_s'] = LOCKSTEP_PROFILE_START if lockstep else 0.5
    elif name == 'rerun_logger':
        if arguments.rrd:
            overrides['rrd_path'] = str(Path(arguments.rrd).resolve())
        overrides['spawn'] = bool(arguments.spawn)
    result = ['--ros-args', '--params-file', str(default_config_dir() / 'nodes.yaml')]
    own_file = default_config_dir() / f'{name}_node.yaml'
    if own_file.is_file():
        result += ['--params-file', str(own_file)]
    for key, value in overrides.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        result += ['-p', f'{key}:={text}']
    if name == 'driving_simulator':
        for item in arguments.driving_param:
            result += ['-p', item]
    return result


#: ``--profile`` forms: the built-in profiles, and source prefixes with their parameter.
PROFILE_CHOICES = ('none', 'hold', 'seed_steps', 'sine')
SOURCE_PREFIXES = {'scenario': 'scenario', 'udp': 'telemetry', 'vehicle_imu': 'vehicle_imu_topic'}


def _profile(text):
    """Check a ``--profile`` value: a built-in profile or ``<source>:<what>``."""
    kind, _, what = text.partition(':')
    if text in PROFILE_CHOICES or (kind in SOURCE_PREFIXES and what):
        return text
    raise argparse.ArgumentTypeError(
        f'{text!r}: expected one of {", ".join(PROFILE_CHOICES)} or scenario:<name or file>, '
        'udp:<decoder>, vehicle_imu:<topic>')


def _source_overrides(profile):
    """The driving simulator's source parameters for a ``--profile`` value."""
    kind, _, what = profile.partition(':')
    if kind in SOURCE_PREFIXES:
        return {'source': kind, SOURCE_PREFIXES[kind]: what}
    return {'source': 'profile', 'profile': profile}


class Graph:
    """The child processes; stopped in reverse order, each within a bounded time."""

    def __init__(self, environment, log_dir=None, rt_priority=None):
        self.environment = environment
        self.rt_priority = rt_priority
        self.log_dir = Path(log_dir) if log_dir else None
        self.processes = {}
        self.adopted = {}
        self.logs = {}

    def start(self, name, module, arguments):
        """Start one node process."""
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            output = open(self.log_dir / f'{name}.log', 'w', encoding='utf-8')
        else:
            output = subprocess.DEVNULL
        self.logs[name] = output
        environment = dict(self.environment)
        if name == 'rerun_logger':
            # Rerun's usage analytics would be the one address off loopback: off on "CI".
            environment['CI'] = '1'
        if self.rt_priority and name in LOOP_NODES:
            environment[RT_PRIORITY_VARIABLE] = str(self.rt_priority)
        self.processes[name] = subprocess.Popen(
            [sys.executable, '-m', module, *arguments], env=environment,
            preexec_fn=_die_with_parent,
            stdout=output, stderr=subprocess.STDOUT if self.log_dir else None,
            start_new_session=True)

    def adopt_descendants(self, name):
        """Measure the processes started by ``name`` too (the loop host's loop process)."""
        from platform_graph.summary import descendant_pids
        for index, pid in enumerate(descendant_pids(self.processes[name].pid)):
            self.adopted[f'{name}.{_command_name(pid) or index}'] = _Adopted(pid)

    def measured(self):
        """``{name: process}`` of every process whose CPU and memory the summary reports."""
        return {**self.processes, **self.adopted}

    def failed(self):
        """Names of the processes that have exited."""
        return [name for name, process in self.processes.items() if process.poll() is not None]

    def stop(self, timeout=30.0):
        """SIGINT each process, newest first; SIGKILL what is still running after ``timeout``.

        The loop host first stops the platform under control (lowering it to the park pose
        in real time), which takes seconds: hence the long bound.

        Returns
        -------
        dict
            ``{name: exit code}``.
        """
        codes = {}
        for name in reversed(list(self.processes)):
            process = self.processes[name]
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
                try:
                    process.wait(timeout)
                except subprocess.TimeoutExpired:
                    os.killpg(process.pid, signal.SIGKILL)
                    process.wait(5.0)
            codes[name] = process.returncode
        for output in self.logs.values():
            if output is not subprocess.DEVNULL:
                output.close()
        return codes


class _Adopted:
    """A process the graph did not start but measures (``pid``, ``poll()`` like Popen)."""

    def __init__(self, pid):
        self.pid = pid

    def poll(self):
        return None if os.path.exists(f'/proc/{self.pid}') else 0


def _command_name(pid):
    """The module a Python child runs (``-m module``), or its command name."""
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as stream:
            words = stream.read().split(b'\0')
    except OSError:
        return ''
    if b'-m' in words:
        module = words[words.index(b'-m') + 1].decode()
        return 'loop' if module == 'platform_loop.process' else module.rsplit('.', 1)[-1]
    if b'-c' in words and b'resource_tracker' in b' '.join(words):
        return 'resource_tracker'
    return words[0].decode().rsplit('/', 1)[-1] if words and words[0] else ''


def _die_with_parent():
    """In the child: SIGTERM when the bringup dies, however it dies (Linux PR_SET_PDEATHSIG)."""
    import ctypes
    try:
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def _terminate_on_sigterm():
    """A SIGTERM to the bringup stops the graph as an interrupt does (through ``finally``)."""
    def handler(number, frame):
        raise KeyboardInterrupt(f'signal {number}')
    signal.signal(signal.SIGTERM, handler)


def _wait(condition, timeout, graph, what):
    deadline = time.monotonic() + timeout
    while not condition():
        if graph.failed():
            raise RuntimeError(f'{", ".join(graph.failed())} exited while waiting for {what}')
        if time.monotonic() > deadline:
            raise RuntimeError(f'timed out after {timeout:g} s waiting for {what}')
        time.sleep(0.05)


def run(arguments):
    """Start the graph, run the phases, stop it; return the summary (dict)."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    from hinf_accel.design_file import design_path_for_rate, load_design
    from platform_graph import summary
    from platform_graph.monitor import GraphMonitor

    environment = graph_environment(arguments.domain_id)
    os.environ.update({key: environment[key] for key in
                       ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
    os.environ.pop('ROS_STATIC_PEERS', None)
    lockstep = arguments.mode == 'lockstep'
    with_feedback = arguments.feedback != 'none'
    bandwidth = 100.0
    if with_feedback:      # the rate's own design unless one is named
        arguments.design_file = (arguments.design_file
                                 or str(design_path_for_rate(arguments.rate_hz)))
        heave_stages = load_design(arguments.design_file).axes[HEAVE]
        if heave_stages:
            bandwidth = float(heave_stages[-1].raw['desired_bandwidth'])
    period = 1.0 / arguments.rate_hz
    loop_host = arguments.arrangement == 'loop_host'
    nodes = [(name, module) for name, module in (LOOP_HOST_NODES if loop_host else NODES)
             if not (name == 'driving_simulator' and arguments.profile == 'none')
             and not (name == 'rerun_logger' and not (arguments.rrd or arguments.spawn))
             and not (name == 'acceleration_feedback' and not with_feedback)]
    ready = ('acceleration_feedback: compensator' if with_feedback
             else 'dynamics_control: loop')

    context = rclpy.Context()
    rclpy.init(context=context, args=[])
    monitor = GraphMonitor(lockstep, context, arguments.bag)
    executor = EventsExecutor(context=context)
    executor.add_node(monitor)
    stop_spin = threading.Event()

    def spin():
        while not stop_spin.is_set():
            executor.spin_once(timeout_sec=0.05)
    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()

    graph = Graph(environment, arguments.log_dir or None, arguments.rt_priority)
    cpu_start = {}
    codes = {}
    try:
        deferred = None
        if lockstep and not loop_host:
            # The simulator starts last and ticks once every other node listens to /clock.
            nodes = nodes[1:] + nodes[:1]
        for name, module in nodes:
            if name == 'driving_simulator' and not lockstep:
                deferred = (name, module)       # started once the platform is enabled
                continue
            extra = []
            if name == 'platform_simulator' and lockstep:
                extra = _lockstep_gates([other for other, _ in nodes], bool(arguments.bag))
            graph.start(name, module, node_arguments(name, arguments) + extra)
        _wait(lambda: monitor.diagnostic(ready) is not None, 120.0, graph,
              'the graph to come up')
        if not lockstep:
            _enable(monitor, graph)
            if with_feedback:
                _wait(lambda: monitor.diagnostic(ready)[2].get('tared') == 'True', 60.0,
                      graph, 'the accelerometer tare')
            if deferred:
                graph.start(*deferred, node_arguments(deferred[0], arguments))
                if with_feedback:
                    _wait(lambda: bool(monitor.snapshot()[0]), 60.0, graph,
                          'the first reference')
        if loop_host:
            graph.adopt_descendants('loop_host')
        rss_start = {}
        for name, process in graph.measured().items():
            cpu_start[name] = summary.cpu_seconds(process.pid)
            rss_start[name] = summary.resident_mb(process.pid)
        wall_start = time.monotonic()
        profile_start = (int(LOCKSTEP_PROFILE_START * 1e9) if lockstep
                         else monitor.now_ns() + int(0.5e9))
        _wait(lambda: monitor.now_ns() >= profile_start, 60.0, graph, 'the profile start')
        phases = ['on', 'off'] if arguments.feedback == 'both' else [arguments.feedback]
        windows = []
        start = profile_start
        deadline = time.monotonic() + arguments.timeout
        for index, phase in enumerate(phases):
            if index:
                ok, message = monitor.call(monitor.feedback_client, phase == 'on', 10.0)
                if not ok:
                    raise RuntimeError(f'switching the compensator {phase}: {message}')
                start = monitor.now_ns() + int(SWITCH_SETTLE * 1e9)
            stop = start + int(arguments.duration * 1e9)
            windows.append(summary.PhaseWindow(phase, start, stop))
            _wait(lambda: monitor.now_ns() >= stop, max(1.0, deadline - time.monotonic()),
                  graph, f'the end of the feedback-{phase} phase')
        wall = time.monotonic() - wall_start
        cpu = {name: (summary.cpu_seconds(process.pid) - cpu_start[name]) / wall
               for name, process in graph.measured().items() if process.poll() is None}
        rss = {name: {'start': rss_start[name], 'end': summary.resident_mb(process.pid)}
               for name, process in graph.measured().items()
               if process.poll() is None and name in rss_start}
        time.sleep(0.3)       # the last samples in flight
        reference, measured = monitor.snapshot()
        errors = summary.rms_errors(reference, measured, period, bandwidth, windows)
        if arguments.record_npz:
            summary.save_record(arguments.record_npz, reference, measured, windows)
        simulator = monitor.diagnostic('loop_host: loop' if loop_host
                                       else 'platform_simulator: loop')
        controller = monitor.diagnostic('dynamics_control: loop')
        result = {
            'arrangement': arguments.arrangement, 'loop_process': arguments.loop_process,
            'mode': arguments.mode, 'rate_hz': arguments.rate_hz,
            'duration_s': arguments.duration, 'profile': arguments.profile,
            'wall_time_s': wall,
            'deadline_miss_fraction': _number(simulator, 'deadline_miss_fraction'),
            'latency_ms': {'p50': _number(simulator, 'latency_ms_p50'),
                           'p99': _number(simulator, 'latency_ms_p99'),
                           'max': _number(simulator, 'latency_ms_max')},
            'controller': {key: _number(controller, key) for key in (
                'rate_hz', 'execution_ms_p50', 'execution_ms_p99', 'deadline_miss_fraction',
                'late_inputs')},
            # Where the sample-to-torque time goes (real time): each figure counts from the
            # encoder sample's stamp.
            'hops_ms': {
                'sample_to_controller': _percentiles(controller, 'latency_ms'),
                'controller_cycle': _percentiles(controller, 'execution_ms'),
                'sample_to_driver': _percentiles(monitor.diagnostic('motor_driver: drive'),
                                                 'command_latency_ms'),
                'sample_to_applied': _percentiles(simulator, 'latency_ms'),
                **({'reference_to_torque': _percentiles(simulator, 'reference_to_torque_ms')}
                   if loop_host else {})},
            'rms_error_feedback': errors.get('on', float('nan')),
            'rms_error_off': errors.get('off', float('nan')),
            'cpu_cores': cpu, 'cpu_cores_total': sum(cpu.values()),
            'resident_mb': rss,
            # driving_simulator's source: kind, packets accepted and dropped, live, washout.
            'source': dict((monitor.diagnostic('driving_simulator: source') or (0, '', {}))[2]),
        }
        if 'on' in errors and 'off' in errors:
            result['rms_ratio'] = errors['off'] / errors['on']
        return result
    finally:
        codes = graph.stop()
        stop_spin.set()
        spinner.join(2.0)
        executor.remove_node(monitor)
        monitor.destroy_node()
        executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=context)
        bad = {name: code for name, code in codes.items() if code not in (0, None)}
        if bad:
            raise RuntimeError(f'nodes exited with {bad}')


def _lockstep_gates(names, recording=False):
    """The simulator's start gates: every node has subscribed, i.e. finished its start-up.

    Each node subscribes to its inputs at the end of its construction (the controller after its
    executor trial, which can take seconds), so subscription counts say when the graph is ready;
    ``/clock`` counts one per node on sim time, the monitor's and the reference publisher's own;
    a monitor `recording` a bag adds one to each.
    """
    on_clock = [name for name in names if name != 'platform_simulator']
    clock = len(on_clock) + 1 + int('driving_simulator' in names) + recording
    joint_states = recording + sum(name in names for name in ('dynamics_control', 'motor_driver',
                                                              'rerun_logger'))
    imu = recording + sum(name in names for name in ('acceleration_feedback', 'rerun_logger'))
    return ['-p', f'clock_subscribers:={clock}', '-p', f'joint_state_subscribers:={joint_states}',
            '-p', f'imu_subscribers:={imu}']


def _enable(monitor, graph):
    deadline = time.monotonic() + 30.0
    message = ''
    while time.monotonic() < deadline:
        ok, message = monitor.call(monitor.enable_client, True, 5.0)
        if ok:
            return
        if graph.failed():
            break
        time.sleep(0.2)
    raise RuntimeError(f'the motor driver did not enable: {message}')


def _number(diagnostic, key):
    if diagnostic is None or key not in diagnostic[2]:
        return float('nan')
    try:
        return float(diagnostic[2][key])
    except ValueError:
        return float('nan')


def _percentiles(diagnostic, prefix):
    return {'p50': _number(diagnostic, f'{prefix}_p50'),
            'p99': _number(diagnostic, f'{prefix}_p99')}


def format_summary(result):
    """The summary as a few lines of text."""
    lines = [f"{result['arrangement']}, mode {result['mode']}, {result['rate_hz']:g} Hz, "
             f"profile {result['profile']}, "
             f"{result['duration_s']:g} s per phase ({result['wall_time_s']:.1f} s wall)",
             f"heave RMS error against G_D: feedback on {result['rms_error_feedback']:.3f}, "
             f"off {result['rms_error_off']:.3f} m/s^2"
             + (f" ({result['rms_ratio']:.1f}x)" if 'rms_ratio' in result else ''),
             f"deadline misses {result['deadline_miss_fraction'] * 100:.2f} %, sample-to-torque "
             f"latency p50 {result['latency_ms']['p50']:.2f} ms, p99 "
             f"{result['latency_ms']['p99']:.2f} ms",
             f"controller: {result['controller']['rate_hz']:.0f} Hz, cycle p50 "
             f"{result['controller']['execution_ms_p50']:.3f} ms, p99 "
             f"{result['controller']['execution_ms_p99']:.3f} ms",
             'where the time goes (p50 / p99 ms from the sample stamp): ' + ', '.join(
                 f"{name.replace('_', ' ')} {value['p50']:.2f} / {value['p99']:.2f}"
                 for name, value in result['hops_ms'].items()),
             f"CPU cores {result['cpu_cores_total']:.2f}: " + ', '.join(
                 f'{name} {value:.2f}' for name, value in result['cpu_cores'].items())]
    return '\n'.join(lines)


def main(argv=None):
    """Console script ``platform_bringup``."""
    arguments = parser().parse_args(argv)
    _terminate_on_sigterm()
    if arguments.duration <= 0.0:
        parser().error('--duration must be > 0')
    if arguments.rate_hz is None:
        try:
            arguments.rate_hz = control_rate_hz()
        except ConfigError as error:
            print(f'platform_bringup: {error}', file=sys.stderr)
            return 2
    try:
        result = run(arguments)
    except (RuntimeError, ValueError) as error:     # ValueError: e.g. a bag that exists
        print(f'platform_bringup: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('platform_bringup: interrupted; the graph was stopped', file=sys.stderr)
        return 130
    print(format_summary(result))
    if arguments.summary_json:
        Path(arguments.summary_json).parent.mkdir(parents=True, exist_ok=True)
        Path(arguments.summary_json).write_text(json.dumps(result, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
