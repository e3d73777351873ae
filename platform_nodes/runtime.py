"""What every node shares: parameters with descriptors, rate-limited rejections, the spin."""

import dataclasses
from dataclasses import dataclass
import os
import signal
import sys
import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from parallel_platform.config import ConfigError
from parallel_platform.control_config import load_default_dynamic_control_config
from platform_nodes.conversions import MessageRejected, time_msg

#: Diagnostic levels.
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


RCLError = rclpy_implementation.RCLError


class ParameterError(ValueError):
    """A parameter value outside what the node accepts; the text names it and the range."""


@dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter.

    Attributes
    ----------
    name : str
    default : bool, int, float, str, list, or callable
        Also fixes the type; a callable is called when the parameter is
        declared (e.g. `control_rate_hz`: a default read from a file).
    description : str
        With the unit.
    bounds : tuple of float, optional
        Inclusive ``(low, high)`` for numbers (and each element of a list).
    choices : tuple of str, optional
        For strings.
    read_only : bool
        Whether it can change after start-up.
    length : int, optional
        Required length of a list.
    """

    name: str
    default: object
    description: str
    bounds: tuple = None
    choices: tuple = None
    read_only: bool = True
    length: int = None

    def allowed(self):
        """The allowed values, in words."""
        if self.choices:
            return 'one of ' + ', '.join(repr(choice) for choice in self.choices)
        if self.bounds:
            return f'in [{self.bounds[0]:g}, {self.bounds[1]:g}]'
        return f'of type {type(self.default).__name__}'

    def descriptor(self):
        """The ``ParameterDescriptor`` that ``ros2 param describe`` shows."""
        descriptor = ParameterDescriptor(description=self.description,
                                         read_only=self.read_only,
                                         additional_constraints=self.allowed())
        if self.bounds and not isinstance(self.default, bool):
            if isinstance(self.default, int):
                descriptor.integer_range = [IntegerRange(
                    from_value=int(self.bounds[0]), to_value=int(self.bounds[1]), step=0)]
            elif isinstance(self.default, float):
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(self.bounds[0]), to_value=float(self.bounds[1]),
                    step=0.0)]
        return descriptor

    def check(self, value):
        """Raise `ParameterError` unless ``value`` is allowed."""
        def fail(why):
            raise ParameterError(f"parameter '{self.name}': {why} (allowed: {self.allowed()})")
        if self.choices and value not in self.choices:
            fail(f'{value!r} is not allowed')
        values = list(value) if isinstance(value, (list, tuple)) else [value]
        if self.length is not None and len(values) != self.length:
            fail(f'{len(values)} values given, {self.length} expected')
        if self.bounds:
            for item in values:
                if not (self.bounds[0] <= item <= self.bounds[1]):
                    fail(f'{item!r} is out of range')


def control_rate_hz():
    """The control rate of ``config/dynamic_control.yaml`` [Hz]: every loop node's default.

    The rate is declared once, there; the nodes' ``rate_hz`` and the
    bringup's ``--rate-hz`` default to it, and the bringup passes its own to
    every node.
    """
    return float(load_default_dynamic_control_config().rate)


def declare_parameters(node, specs):
    """Declare and validate ``specs`` on ``node``; return ``{name: value}``.

    Raises
    ------
    ParameterError
        Naming the first bad parameter and its allowed values; a value of the
        wrong type (e.g. ``-p rate_hz:=fast``) is reported the same way.
    """
    values = {}
    for spec in specs:
        if callable(spec.default):
            spec = dataclasses.replace(spec, default=spec.default())
        try:
            parameter = node.declare_parameter(spec.name, spec.default, spec.descriptor())
        except ParameterException as error:
            raise ParameterError(f"parameter '{spec.name}': {_first_line(error)} "
                                 f'(allowed: {spec.allowed()})') from error
        value = parameter.value
        if isinstance(spec.default, float) and isinstance(value, int):
            value = float(value)
        if type(value) is not type(spec.default) and not (
                isinstance(spec.default, list) and isinstance(value, (list, tuple))):
            raise ParameterError(f"parameter '{spec.name}': {value!r} has the wrong type "
                                 f'(allowed: {spec.allowed()})')
        spec.check(value)
        values[spec.name] = list(value) if isinstance(spec.default, list) else value
    return values


def _first_line(error):
    return str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__


def sim_time_parameter(node):
    """Whether the node runs on ``/clock`` (lockstep); ``use_sim_time`` is declared by rclpy."""
    return bool(node.get_parameter('use_sim_time').value)


class Rejections:
    """Counts rejected messages per topic and warns at most once a second per topic."""

    def __init__(self, node, period=1.0):
        self.node = node
        self.period = period
        self.counts = {}

    def reject(self, topic, error):
        """Count a rejected message and log a throttled warning naming the reason."""
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self.node.get_logger().warning(
            f'rejected a message on {topic}: {error} ({self.counts[topic]} so far)',
            throttle_duration_sec=self.period)

    def total(self):
        """All rejections so far."""
        return sum(self.counts.values())

    def subscribe(self, message_type, topic, handler, qos):
        """A subscription of the node whose callback is ``guarded`` by these counts."""
        return self.node.create_subscription(message_type, topic,
                                             guarded(self, topic, handler), qos)


def guarded(rejections, topic, handler):
    """A subscription callback that rejects bad messages instead of raising.

    `MessageRejected` and `ValueError` from ``handler`` are counted and warned
    about (rate-limited); the node keeps running.
    """
    def callback(message):
        try:
            handler(message)
        except (MessageRejected, ValueError, TypeError, IndexError) as error:
            rejections.reject(topic, error)
    return callback


def diagnostic_array(stamp, statuses):
    """A ``DiagnosticArray`` from ``[(name, level, message, {key: value})]``."""
    array = DiagnosticArray()
    array.header.stamp = time_msg(stamp)
    for name, level, message, values in statuses:
        status = DiagnosticStatus(level=level, name=name, message=message,
                                  hardware_id='parallel_platform')
        status.values = [KeyValue(key=str(key), value=_format(value))
                         for key, value in values.items()]
        array.status.append(status)
    return array


def _format(value):
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


def make_executor(kind='events'):
    """``'events'``: rclpy's EventsExecutor (lowest latency); ``'single'``: SingleThreaded."""
    return EventsExecutor() if kind == 'events' else SingleThreadedExecutor()


class _Stop:
    """SIGINT/SIGTERM set a flag; the spin loop sees it within its wake-up period."""

    def __init__(self):
        self.event = threading.Event()

    def install(self):
        for number in (signal.SIGINT, signal.SIGTERM):
            signal.signal(number, lambda *_: self.event.set())


#: Environment variable with a SCHED_FIFO priority (1-99) for a node's process, set by
#: ``platform_bringup --rt-priority`` for the nodes of the control loop.
RT_PRIORITY_VARIABLE = 'PARALLEL_PLATFORM_RT_PRIORITY'


def _real_time_scheduling(name):
    """Run this process under SCHED_FIFO when asked to, before rclpy starts its threads.

    Set before ``rclpy.init`` so that the DDS threads inherit the policy; a
    refusal (no privilege) is reported and the node runs on normally.
    """
    text = os.environ.get(RT_PRIORITY_VARIABLE, '')
    if not text:
        return
    try:
        priority = int(text)
        if not 1 <= priority <= 99:
            raise ValueError(text)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (ValueError, OSError) as error:
        print(f'{name}: {RT_PRIORITY_VARIABLE}={text!r} not applied ({error}); running with the '
              'default scheduler', file=sys.stderr)


def run_node(node_class, args=None, executor_kind='events'):
    """Create, spin and tear down one node; the ``main`` of every console script.

    The shutdown order is the one that avoids callbacks racing a dead context:
    stop on a signal (rclpy's own handler is not installed), leave the spin
    loop, let the node release its timers, pools and threads (``close``),
    destroy the node, shut the executor down, then the context.

    Returns
    -------
    int
        0, or 2 when the node refused its parameters or configuration (the one-line
        reason is printed on stderr).
    """
    argv = sys.argv if args is None else args
    _real_time_scheduling(node_class.__name__)
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as error:
        print(f'{node_class.__name__}: invalid --ros-args: {_first_line(error)}', file=sys.stderr)
        return 2
    stop = _Stop()
    stop.install()
    node = None
    executor = None
    try:
        try:
            node = node_class()
        except (ParameterError, ConfigError, ValueError, OSError) as error:
            print(f'{node_class.__name__}: {_first_line(error)}', file=sys.stderr)
            return 2
        executor = make_executor(executor_kind)
        executor.add_node(node)
        spin = getattr(node, 'spin', None)
        if spin is not None:
            spin(executor, stop.event)
        else:
            while not stop.event.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown()
    return 0


def parameter_overrides(**values):
    """``Parameter`` objects for ``Node(parameter_overrides=...)`` in tests."""
    return [Parameter(name, value=value) for name, value in values.items()]
