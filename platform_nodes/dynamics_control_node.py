"""Resolved-acceleration dynamic control (seed eq. 3) with the virtual-cut inverse dynamics."""

import dataclasses
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState

from parallel_platform.config import default_config_dir
from parallel_platform.control import DesiredState
from parallel_platform.control_config import load_dynamic_control_config
from parallel_platform.guards import (ForwardKinematicsHold, is_from_future, is_stale,
                                      load_guard_config, WorkspaceGuard)
from parallel_platform.leg_executors import build_dynamic_controller, LEG_EXECUTORS
from parallel_platform.loop_statistics import LoopStatistics
from parallel_platform.model import load_platform
from parallel_platform.reference import ReferenceIntegrator, ReferenceIntegratorConfig
from platform_loop.stages import ControlStage
from platform_nodes import conversions, interface
from platform_nodes.runtime import (control_rate_hz, declare_parameters, diagnostic_array, ERROR,
                                    OK, ParameterError, ParameterSpec,
                                    Rejections, run_node, sim_time_parameter, WARN)
from platform_nodes.stamps import buffering, ReferenceStreams, StampedBuffer

PARAMETERS = (
    ParameterSpec('rate_hz', control_rate_hz, 'control rate, the rate of the joint states [Hz]',
                  bounds=(50.0, 2000.0)),
    ParameterSpec('platform_file', '', 'platform YAML; empty: config/platform.yaml'),
    ParameterSpec('control_file', '', 'gains YAML; empty: config/dynamic_control.yaml'),
    ParameterSpec('executor', 'auto', 'leg executor of the inverse dynamics; auto: the '
                  'fastest of serial, fused and pool by a short timed trial at start-up',
                  choices=LEG_EXECUTORS),
    ParameterSpec('acceleration_source', 'feedback', 'feedback: integrate '
                  f'{interface.ACCEL_COMMAND} into the pose and twist reference; reference: '
                  'follow the reference pose, twist and acceleration directly',
                  choices=('feedback', 'reference')),
    ParameterSpec('anchor_frequency', 0.0, 'feedback source: pull of the integrated pose '
                  'towards the reference pose [rad/s]; 0 when the feedback node anchors '
                  'outside its loop', bounds=(0.0, 10.0)),
    ParameterSpec('guards_file', '', 'reference and state guards YAML; empty: '
                  'config/guards.yaml'),
    ParameterSpec('initial_position', [0.0], 'endplate position at rest at start, the '
                  'forward-kinematics guess [m]; [0.0]: home', bounds=(-5.0, 5.0)),
)


class DynamicsControlNode(Node):
    """One control cycle per encoder sample: forward kinematics, eq. 3, virtual-cut torques.

    Each ``/platform/joint_states`` sample is answered by one
    ``/platform/torque_command`` stamped like it (so the simulator measures
    the sample-to-torque latency) and one ``/platform/state``. The
    acceleration input of the cycle is the sample with the same stamp: in
    lockstep the cycle waits for it; in real time it takes the newest one
    and counts a late input when it is older than the encoder sample.
    """

    def __init__(self):
        super().__init__('dynamics_control')
        self.parameters = values = declare_parameters(self, PARAMETERS)
        self.lockstep = sim_time_parameter(self)
        config_dir = default_config_dir()
        self.platform = load_platform(values['platform_file'] or config_dir / 'platform.yaml')
        config = load_dynamic_control_config(values['control_file']
                                             or config_dir / 'dynamic_control.yaml')
        self.config = config = dataclasses.replace(config, rate=values['rate_hz'])
        self.period = config.period
        position = values['initial_position']
        if position == [0.0]:
            position = self.platform.home_position
        elif len(position) != 3:
            raise ParameterError("parameter 'initial_position': 3 values expected")
        self.initial_position = np.asarray(position, dtype=float)
        # A pool's workers come from multiprocessing's forkserver, a fresh single-threaded
        # process (fork + exec), never forked from this one with its DDS threads.
        self.controller = build_dynamic_controller(self.platform, config, values['executor'])
        executor = self.controller.inverse_dynamics.executor
        self.executor_name = getattr(executor, 'name', values['executor'])
        selection = getattr(executor, 'selection', None)
        if selection:
            trial = ', '.join(f'{name} {median:.0f} us' for name, median
                              in selection['trial_median_us'].items())
            self.get_logger().info(f'executor auto: {self.executor_name} (trial medians: '
                                   f'{trial})')
        self.integrator = ReferenceIntegrator(
            ReferenceIntegratorConfig(config.period, values['anchor_frequency']),
            self.initial_position)
        guard_config = load_guard_config(values['guards_file'] or config_dir / 'guards.yaml')
        self.guard_config = guard_config
        self.stage = ControlStage(
            self.controller, WorkspaceGuard(self.platform, guard_config),
            ForwardKinematicsHold(guard_config.forward_kinematics_hold_cycles), self.platform,
            self.initial_position)
        self.follow_feedback = values['acceleration_source'] == 'feedback'
        self.names = interface.ACTUATOR_JOINT_NAMES
        self.rejections = Rejections(self)
        self.statistics = LoopStatistics(self.period)
        self.joint_states = StampedBuffer(16)
        self.accel_commands = StampedBuffer(64)
        self.references = ReferenceStreams(64)
        self.last_cycle_stamp = None
        self.late_inputs = 0
        self.stale_joint_states = 0

        self.torque_publisher = self.create_publisher(JointState, interface.TORQUE_COMMAND,
                                                      interface.CONTROL_QOS)
        self.state_publisher = self.create_publisher(Odometry, interface.STATE,
                                                     interface.CONTROL_QOS)
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray,
                                                           interface.DIAGNOSTICS, 10)
        subscribe = self.rejections.subscribe
        subscribe(JointState, interface.JOINT_STATES, self._on_joint_state,
                  interface.sensor_qos(self.lockstep))
        subscribe(AccelStamped, interface.ACCEL_COMMAND,
                  buffering(self.accel_commands, conversions.accel_vector,
                            self._run_ready_cycles), interface.CONTROL_QOS)
        self.references.subscribe(subscribe, self._run_ready_cycles)
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(
            f'{"lockstep" if self.lockstep else "real time"} at {config.rate:g} Hz, executor '
            f'{self.executor_name}, following '
            f'{interface.ACCEL_COMMAND if self.follow_feedback else "the reference"}')

    # -- inputs ------------------------------------------------------------------------------

    def _on_joint_state(self, message):
        angles = conversions.joint_vector(message, 'position', self.names)
        stamp = conversions.stamp_ns(message.header.stamp)
        if not self.lockstep:
            # Real time: the hop from the sample's stamp to this callback (the latency
            # statistic of this node; the cycle's own time is its execution time).
            age = (time.time_ns() - stamp) * 1e-9
            self.statistics.latency.add(age)
            if is_stale(0.0, age, self.guard_config.joint_state_max_age):
                self.stale_joint_states += 1
                raise conversions.MessageRejected(f'joint state {age * 1e3:.1f} ms old')
            if is_from_future(0.0, age, self.guard_config.future_tolerance):
                raise conversions.MessageRejected(f'joint state {-age * 1e3:.1f} ms ahead')
        if self.last_cycle_stamp is not None and stamp <= self.last_cycle_stamp:
            return      # a repeat of an answered sample (lockstep republishes while waiting)
        self.joint_states.add(stamp, angles)
        self._run_ready_cycles()

    # -- the cycle ---------------------------------------------------------------------------

    def _input(self, stamp):
        """The cycle's acceleration input ``(value, on_time)``; value None: wait for it."""
        if self.follow_feedback:
            exact = self.accel_commands.get(stamp)
            if exact is not None or self.lockstep:
                return exact, True
            latest = self.accel_commands.at_or_before(stamp)
            return (np.zeros(6) if latest is None else latest), False
        # The reference between its samples (lockstep: once they cover the stamp).
        reference = self.references.at(stamp, self.lockstep)
        return reference, self.lockstep or reference is not None

    def _run_ready_cycles(self):
        while True:
            latest = self.joint_states.latest()
            if latest is None:
                return
            # The oldest unanswered sample: lockstep answers every one in order.
            pending = [stamp for stamp in self.joint_states.stamps
                       if self.last_cycle_stamp is None or stamp > self.last_cycle_stamp]
            if not pending:
                return
            stamp = pending[0] if self.lockstep else pending[-1]
            value, on_time = self._input(stamp)
            if value is None and self.lockstep:
                return
            self._cycle(stamp, self.joint_states.get(stamp), value, on_time)

    def _desired(self, value):
        if self.follow_feedback:
            anchor = None
            if self.integrator.config.anchor_frequency > 0.0:
                anchor = self.references.samples.at(self.last_cycle_stamp)
            return self.integrator.step(value, anchor)
        if value is None:
            return DesiredState(self.initial_position, np.eye(3))
        return value

    def _cycle(self, stamp, angles, value, on_time):
        tic = time.perf_counter()
        self.last_cycle_stamp = stamp
        if not on_time:
            self.late_inputs += 1
        stage = self.stage
        counts = dict(stage.counters)
        output, _ = stage.step(angles, self._desired(value))
        if stage.counters['clipped_references'] > counts['clipped_references']:
            self.get_logger().warning(stage.last_error, throttle_duration_sec=1.0)
        if stage.counters['kinematics_failures'] > counts['kinematics_failures']:
            self.get_logger().error(stage.last_error, throttle_duration_sec=1.0)
        if output is None:
            return          # no torque: the motor driver's watchdog stops the platform
        self.torque_publisher.publish(conversions.joint_state_msg(
            stamp, self.names, effort=output.actuator_torques))
        self.state_publisher.publish(conversions.odometry_msg(
            stamp, interface.BASE_FRAME, interface.ENDPLATE_FRAME, output.position,
            output.rotation, output.twist))
        execution = time.perf_counter() - tic
        self.statistics.cycle(tic, execution, missed=execution > self.period)

    def _publish_diagnostics(self):
        values = self.statistics.values()
        counters = self.stage.counters
        values.update({'executor': self.executor_name, 'late_inputs': self.late_inputs,
                       **counters, 'stale_joint_states': self.stale_joint_states,
                       'rejected_messages': self.rejections.total()})
        status = getattr(self.controller.inverse_dynamics.executor, 'status', None)
        if status is not None:
            values.update({f'executor_{key}': value for key, value in status().items()})
        level = ERROR if counters['kinematics_failures'] else (
            WARN if counters['rejected_references'] or counters['clipped_references']
            or self.statistics.miss_fraction > 0.005 else OK)
        message = self.stage.last_error or 'running'
        stamp = self.get_clock().now().nanoseconds
        self.diagnostics_publisher.publish(diagnostic_array(
            stamp, [('dynamics_control: loop', level, message, values)]))

    def close(self):
        """Stop the leg executor (pool workers)."""
        self.controller.inverse_dynamics.close()


def main(args=None):
    """Console script ``dynamics_control_node``."""
    return run_node(DynamicsControlNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
