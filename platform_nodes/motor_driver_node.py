"""The only node that commands the motors: limits, enable state, watchdog, controlled stop."""

import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from parallel_platform.config import default_config_dir
from parallel_platform.drive import DriveState, load_drive_limits, MotorDrive
from parallel_platform.loop_statistics import SampleWindow
from parallel_platform.model import load_platform
from platform_nodes import conversions, interface
from platform_nodes.runtime import (control_rate_hz, declare_parameters, diagnostic_array, ERROR,
                                    OK, ParameterSpec, Rejections, run_node,
                                    sim_time_parameter, WARN)

PARAMETERS = (
    ParameterSpec('rate_hz', control_rate_hz, 'control rate [Hz]', bounds=(50.0, 2000.0)),
    ParameterSpec('platform_file', '', 'platform YAML; empty: config/platform.yaml'),
    ParameterSpec('drive_file', '', 'limits YAML; empty: config/drive.yaml'),
    ParameterSpec('enable_on_start', False, 'enable at the first valid command after start-up '
                  '(lockstep tests); an operator calls ~/enable otherwise. Never re-enables '
                  'after a stop or fault'),
)

_LEVEL = {DriveState.ENABLED: OK, DriveState.DISABLED: OK, DriveState.PARKED: OK,
          DriveState.STOPPING: WARN, DriveState.BRAKED: WARN, DriveState.FAULT: ERROR}


class MotorDriverNode(Node):
    """`parallel_platform.drive.MotorDrive` between ``/platform/torque_command`` and the motors.

    Its back end here is the simulated platform behind ``/platform/motor_torques``
    and ``/platform/brake``; a real amplifier would replace the two publishers.
    One `MotorDrive.update` per control period: on each torque command (the
    output carries the command's stamp, so the simulator measures the whole
    sample-to-torque latency, and in lockstep each period's torque answers
    that period's command), or, once commands have stopped for longer than the
    watchdog timeout, on the node's own timer at the control rate.
    """

    def __init__(self):
        super().__init__('motor_driver')
        self.parameters = values = declare_parameters(self, PARAMETERS)
        self.lockstep = sim_time_parameter(self)
        config_dir = default_config_dir()
        self.platform = load_platform(values['platform_file'] or config_dir / 'platform.yaml')
        self.limits = load_drive_limits(values['drive_file'] or config_dir / 'drive.yaml',
                                        self.platform)
        self.period = 1.0 / values['rate_hz']
        self.drive = MotorDrive(self.platform, self.limits, self.period)
        self.drive.deferred_maintenance = True     # after the output is sent: see _update
        self.names = interface.ACTUATOR_JOINT_NAMES
        self.rejections = Rejections(self)
        self.command_latency = SampleWindow()
        self.enable_pending = values['enable_on_start']
        self.last_update = None
        self.last_command = None
        self.joint_stamp = None        # newest accepted stamps [ns]
        self.command_stamp = None
        self.brake = None
        self.output = None
        self.torque_publisher = self.create_publisher(JointState, interface.MOTOR_TORQUES,
                                                      interface.CONTROL_QOS)
        self.brake_publisher = self.create_publisher(Bool, interface.BRAKE,
                                                     interface.LATCHED_QOS)
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray,
                                                           interface.DIAGNOSTICS, 10)
        self.rejections.subscribe(JointState, interface.TORQUE_COMMAND, self._on_command,
                                  interface.CONTROL_QOS)
        self.rejections.subscribe(JointState, interface.JOINT_STATES, self._on_joint_state,
                                  interface.sensor_qos(self.lockstep))
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.create_service(Trigger, '~/emergency_stop', self._on_emergency_stop)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.timer = self.create_timer(self.period, self._on_timer)
        self.create_timer(1.0, self._publish_diagnostics)
        self._publish(self.drive.update(self._now()), self.get_clock().now().nanoseconds)

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    # -- inputs ------------------------------------------------------------------------------

    def _check_stamp(self, message, what, newest):
        """The message's stamp [ns] if it may be acted upon, None for a repeat of the newest.

        A stamp from the future (more than two periods ahead of the node's clock, which
        covers a sample that overtakes its ``/clock`` tick in lockstep) or older than the
        newest accepted one (out of order, or a reading from the far past) is rejected:
        stale or foreign data must not refresh a watchdog nor drive the motors.
        """
        stamp = conversions.stamp_ns(message.header.stamp)
        now_ns = self.get_clock().now().nanoseconds
        if stamp - now_ns > 2.0 * self.period * 1e9:
            raise conversions.MessageRejected(
                f'{what} stamped {(stamp - now_ns) * 1e-6:.1f} ms in the future')
        if newest is not None and stamp <= newest:
            if stamp == newest:
                return None        # lockstep republishes a sample while it waits
            raise conversions.MessageRejected(
                f'{what} stamped {(newest - stamp) * 1e-6:.1f} ms before the newest one')
        return stamp

    def _on_joint_state(self, message):
        angles = conversions.joint_vector(message, 'position', self.names)
        velocities = conversions.joint_vector(message, 'velocity', self.names)
        stamp = self._check_stamp(message, 'joint state', self.joint_stamp)
        if stamp is None:
            return
        # Freshness is the stream's: the reading counts from when it arrived (node clock).
        if not self.drive.joint_state(angles, velocities, self._now()):
            raise conversions.MessageRejected('joint state refused by the drive')
        self.joint_stamp = stamp

    def _on_command(self, message):
        torques = conversions.joint_vector(message, 'effort', self.names)
        stamp = self._check_stamp(message, 'torque command', self.command_stamp)
        if stamp is None:
            return
        self.command_stamp = stamp
        now = self._now()
        if not self.lockstep:
            self.command_latency.add((time.time_ns()
                                      - conversions.stamp_ns(message.header.stamp)) * 1e-9)
        if not self.drive.command(torques, now):
            raise conversions.MessageRejected('torque command refused by the drive')
        if self.enable_pending:
            ok, _ = self.drive.enable(now)
            if ok:
                self.enable_pending = False
                self.get_logger().info('enabled at the first valid command (enable_on_start)')
        self.last_command = now
        self._update(now, conversions.stamp_ns(message.header.stamp))
        # The watch fires one period past the command timeout, counted from this command.
        self.timer.reset()

    def _commands_absent(self, now):
        if self.last_command is None:
            # Before the first command: in lockstep every output advances the simulator, so
            # the driver waits for the controller rather than run the platform without it.
            return not self.lockstep
        return now - self.last_command > self.limits.command_timeout

    def _on_timer(self):
        """Updates once a period while no commands arrive (the watchdog and the stop)."""
        now = self._now()
        if self._commands_absent(now):
            self._update(now, self.get_clock().now().nanoseconds)

    # -- services ----------------------------------------------------------------------------

    def _on_enable(self, request, response):
        now = self._now()
        if request.data:
            response.success, response.message = self.drive.enable(now)
        else:
            response.success, response.message = self.drive.disable(now, 'operator disable')
        self.get_logger().info(f'~/enable {request.data}: {response.message}')
        return response

    def _on_emergency_stop(self, request, response):
        response.success, response.message = self.drive.emergency_stop(self._now())
        self.get_logger().warning(f'emergency stop: {response.message}')
        return response

    def _on_reset(self, request, response):
        response.success, response.message = self.drive.reset(self._now())
        self.get_logger().info(f'reset: {response.message}')
        return response

    # -- outputs -----------------------------------------------------------------------------

    def _update(self, now, stamp):
        self.last_update = now
        self._publish(self.drive.update(now), stamp)
        self.drive.maintain(now)

    def _publish(self, output, stamp):
        # While commands arrive they drive the updates (in lockstep too, so each period's
        # torque answers that period's command) and the timer only watches: restarted by each
        # command, it fires one period past the watchdog timeout (a watch at half the timeout
        # reacted up to three periods late); without commands it updates once a period.
        period = (self.period if self._commands_absent(self._now())
                  else self.limits.command_timeout + self.period)
        if abs(self.timer.timer_period_ns - period * 1e9) > 1.0:
            self.timer.timer_period_ns = int(round(period * 1e9))
        if output.brake != self.brake:
            self.brake = output.brake
            self.brake_publisher.publish(Bool(data=bool(output.brake)))
        changed = self.output is None or output.state != self.output.state
        if changed:
            self.get_logger().info(f'drive {output.state.value}: {output.reason}')
        self.output = output
        self.torque_publisher.publish(conversions.joint_state_msg(
            stamp, self.names, effort=output.torques))
        if changed:
            # An operator learns of a stop at once, not up to a diagnostics period later.
            self._publish_diagnostics()

    def _publish_diagnostics(self):
        output = self.output
        values = {'state': output.state.value, 'brake': output.brake,
                  'fault': output.fault or '',
                  'fault_time': '' if output.fault_time is None else output.fault_time,
                  'rejected_messages': self.rejections.total()}
        latency = self.command_latency.summary(1e3)
        values.update({'command_latency_ms_p50': latency['p50'],
                       'command_latency_ms_p99': latency['p99']})
        values.update(self.drive.counters)
        self.diagnostics_publisher.publish(diagnostic_array(
            self.get_clock().now().nanoseconds,
            [('motor_driver: drive', _LEVEL[output.state], output.reason, values)]))


def main(args=None):
    """Console script ``motor_driver_node``."""
    return run_node(MotorDriverNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
