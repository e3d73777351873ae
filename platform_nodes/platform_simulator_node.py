"""The simulated platform as the graph's hardware: motor torques in, encoders and IMU out."""

import collections
import dataclasses
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool

from parallel_platform.config import default_config_dir
from parallel_platform.loop_statistics import LoopStatistics
from parallel_platform.model import load_platform
from parallel_platform.simulator import load_simulator_config, PlatformSimulator
from platform_nodes import conversions, interface
from platform_nodes.runtime import (control_rate_hz, declare_parameters, diagnostic_array,
                                    OK, ParameterError, ParameterSpec, Rejections,
                                    run_node, WARN)

PARAMETERS = (
    ParameterSpec('mode', 'realtime', 'realtime: free-run on the steady clock, latest torque '
                  'held; lockstep: publish /clock and advance one control period only once '
                  "that period's torque has arrived", choices=('realtime', 'lockstep')),
    ParameterSpec('rate_hz', control_rate_hz, 'control rate: encoder and IMU samples per '
                  'second [Hz]', bounds=(50.0, 2000.0)),
    ParameterSpec('platform_file', '', 'platform YAML; empty: config/platform.yaml'),
    ParameterSpec('simulator_file', '', 'simulator YAML; empty: config/simulator.yaml'),
    ParameterSpec('initial_position', [0.0], 'endplate position at rest at start, base frame '
                  '[m]; [0.0]: the home position', bounds=(-5.0, 5.0)),
    ParameterSpec('lockstep_timeout_s', 2.0, 'lockstep: wall time to wait for a period\'s '
                  'torque before advancing with the last one (counted as a miss) [s]',
                  bounds=(0.01, 600.0)),
    ParameterSpec('clock_subscribers', 0, 'lockstep: do not start before /clock has this many '
                  'subscriptions [-]', bounds=(0, 100)),
    ParameterSpec('joint_state_subscribers', 0, 'lockstep: nor before the joint states have '
                  'this many (a node subscribes once its start-up is over) [-]',
                  bounds=(0, 100)),
    ParameterSpec('imu_subscribers', 0, 'lockstep: nor before the IMU has this many [-]',
                  bounds=(0, 100)),
    ParameterSpec('true_state_decimation', 10, 'publish the true endplate state every N '
                  'periods', bounds=(1, 10000)),
)


class PlatformSimulatorNode(Node):
    """`parallel_platform.simulator.PlatformSimulator` behind the documented topics.

    In ``lockstep`` the simulator owns ``/clock``: it publishes the time and
    the encoder sample of period ``k``, waits for the motor torque stamped
    with that sample, commands it (with the simulated actuation delay of
    ``config/simulator.yaml``, exactly as the offline runner does) and
    integrates one period; the IMU sample taken during the period is
    published as soon as it exists. In ``realtime`` it runs on the steady
    clock: at each period's due time it applies the newest motor torque
    (zero-order hold; no simulated delay: the graph's own latency is the
    delay), publishes the period's samples and integrates the period; it
    measures the latency from a sample's stamp to the moment the torque that
    answers it is applied.
    """

    def __init__(self):
        super().__init__('platform_simulator')
        self.parameters = values = declare_parameters(self, PARAMETERS)
        self.lockstep = values['mode'] == 'lockstep'
        config_dir = default_config_dir()
        self.platform = load_platform(values['platform_file'] or config_dir / 'platform.yaml')
        config = load_simulator_config(values['simulator_file']
                                       or config_dir / 'simulator.yaml')
        rate = values['rate_hz']
        self.period = 1.0 / rate
        self.period_ns = int(round(1e9 / rate))
        if abs(self.period_ns * rate - 1e9) > 1e-3:
            raise ParameterError(f"parameter 'rate_hz': {rate} Hz has no whole-nanosecond "
                                 'period')
        substeps = config.rate / rate
        if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
            raise ParameterError(f"parameter 'rate_hz': the simulator rate {config.rate:g} Hz "
                                 f'is not a multiple of {rate:g} Hz')
        self.substeps = int(round(substeps))
        # One IMU sample per control period; in real time the latency is the delay.
        config = dataclasses.replace(config, imu=dataclasses.replace(config.imu, rate=rate),
                                     delay_enabled=config.delay_enabled and self.lockstep)
        position = values['initial_position']
        if position == [0.0]:
            position = self.platform.home_position
        elif len(position) != 3:
            raise ParameterError("parameter 'initial_position': 3 values expected, got "
                                 f'{len(position)}')
        self.simulator = PlatformSimulator(self.platform, config,
                                           position=np.asarray(position, dtype=float))
        self.names = interface.ACTUATOR_JOINT_NAMES
        self.rejections = Rejections(self)
        self.statistics = LoopStatistics(self.period)
        self.brake_engaged = False
        self.applied_stamp = None
        self.pending = None            # (stamp, torques) received, not yet applied
        self.sample_stamps = collections.deque(maxlen=8)
        self.wall_origin_ns = 0
        self.period_index = 0
        self.slips = 0
        self.last_imu_time = -1.0

        lockstep = self.lockstep
        self.clock_publisher = self.create_publisher(Clock, '/clock', 10) if lockstep else None
        self.joint_publisher = self.create_publisher(JointState, interface.JOINT_STATES,
                                                     interface.sensor_qos(lockstep))
        self.imu_publisher = self.create_publisher(Imu, interface.IMU,
                                                   interface.sensor_qos(lockstep))
        self.true_state_publisher = self.create_publisher(
            conversions.Odometry, interface.TRUE_STATE, interface.CONTROL_QOS)
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray,
                                                           interface.DIAGNOSTICS, 10)
        self.rejections.subscribe(JointState, interface.MOTOR_TORQUES, self._on_motor_torques,
                                  interface.CONTROL_QOS)
        self.rejections.subscribe(Bool, interface.BRAKE, self._on_brake, interface.LATCHED_QOS)
        self.get_logger().info(
            f'{values["mode"]} at {rate:g} Hz, physics {config.rate:g} Hz '
            f'({self.substeps} steps a period), actuation delay '
            f'{"simulated" if config.delay_enabled else "none (real latency)"}')

    # -- inputs ------------------------------------------------------------------------------

    def _on_motor_torques(self, message):
        # The motor driver is the one authority on the motors: its newest message is applied,
        # whether it answers a sample (stamped like it) or comes from its own watchdog timer.
        torques = conversions.joint_vector(message, 'effort', self.names)
        self.pending = (conversions.stamp_ns(message.header.stamp), torques)

    def _on_brake(self, message):
        self.brake_engaged = bool(message.data)
        self.simulator.set_brake(self.brake_engaged)

    # -- outputs -----------------------------------------------------------------------------

    def _stamp(self, sim_time):
        """Stamp of a sample: sim time in lockstep; in real time the wall time it was due.

        Scheduled, not measured, so that the encoder and IMU samples of one period carry
        stamps one period apart and the consumers can match them exactly.
        """
        nanoseconds = int(round(sim_time * 1e9))
        return nanoseconds if self.lockstep else self.wall_origin_ns + nanoseconds

    def _publish_sample(self):
        simulator = self.simulator
        stamp = self._stamp(simulator.time)
        if self.lockstep:
            self.clock_publisher.publish(Clock(clock=conversions.time_msg(stamp)))
        velocities = (simulator.motor_velocities if simulator.compliant
                      else simulator.crank_velocities())
        self.sample_stamps.append(stamp)
        self.joint_publisher.publish(conversions.joint_state_msg(
            stamp, self.names, simulator.encoder_angles(), velocities))
        if self.period_index % self.parameters['true_state_decimation'] == 0:
            position, rotation = simulator.endplate_pose()
            self.true_state_publisher.publish(conversions.odometry_msg(
                stamp, interface.BASE_FRAME, interface.ENDPLATE_FRAME, position, rotation,
                simulator.endplate_twist()))
        return stamp

    def _publish_imu_if_new(self):
        sample = self.simulator.imu_sample()
        if sample.time > self.last_imu_time:
            self.last_imu_time = sample.time
            self.imu_publisher.publish(conversions.imu_msg(
                self._stamp(sample.time), interface.IMU_FRAME, sample.specific_force,
                sample.angular_velocity))

    def _apply_pending(self):
        """Command the newest torque; record its latency (wall time) from the sample stamp."""
        if self.pending is None:
            return
        stamp, torques = self.pending
        self.pending = None
        self.simulator.command(torques)
        if stamp in self.sample_stamps:
            self.applied_stamp = stamp
            if not self.lockstep:
                self.statistics.latency.add((time.time_ns() - stamp) * 1e-9)
        if self.lockstep:
            self.applied_stamp = stamp

    def _publish_diagnostics(self, stamp):
        values = self.statistics.values()
        values.update({'mode': self.parameters['mode'], 'sim_time_s': self.simulator.time,
                       'brake': self.brake_engaged, 'slips': self.slips,
                       'rejected_messages': self.rejections.total(),
                       'max_constraint_violation_m': self.simulator.max_constraint_violation})
        level = OK if self.statistics.miss_fraction < 0.005 else WARN
        self.diagnostics_publisher.publish(diagnostic_array(stamp, [(
            'platform_simulator: loop', level,
            f'{values["deadline_miss_fraction"] * 100:.2f} % of periods missed', values)]))

    # -- loops -------------------------------------------------------------------------------

    def spin(self, executor, stop):
        """Run the simulation until ``stop`` is set."""
        if self.lockstep:
            self._spin_lockstep(executor, stop)
        else:
            self._spin_realtime(executor, stop)

    def _integrate_period(self):
        for _ in range(self.substeps):
            self.simulator.step()
            self._publish_imu_if_new()

    def _spin_lockstep(self, executor, stop):
        timeout = self.parameters['lockstep_timeout_s']
        gates = [(self.clock_publisher, self.parameters['clock_subscribers']),
                 (self.joint_publisher, self.parameters['joint_state_subscribers']),
                 (self.imu_publisher, self.parameters['imu_subscribers'])]
        waited = time.monotonic()
        while not stop.is_set() and any(publisher.get_subscription_count() < expected
                                        for publisher, expected in gates):
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - waited > 120.0:
                self.get_logger().warning(
                    'the graph is not up after 120 s (' + ', '.join(
                        f'{publisher.topic_name} {publisher.get_subscription_count()} of '
                        f'{expected}' for publisher, expected in gates) + '); starting anyway')
                break
        diagnostics_every = int(round(1.0 / self.period))
        while not stop.is_set():
            stamp = self._publish_sample()
            started = time.monotonic()
            republished = started
            while not stop.is_set() and (self.pending is None or self.pending[0] < stamp):
                executor.spin_once(timeout_sec=0.05)
                now = time.monotonic()
                if now - started > timeout:
                    self.get_logger().warning(
                        f'no torque for t = {stamp * 1e-9:.4f} s within {timeout:g} s; '
                        'advancing with the last one', throttle_duration_sec=1.0)
                    self.statistics.miss()
                    break
                if now - republished > 0.2:
                    # Late joiners see the current time and sample (consumers drop repeats).
                    republished = now
                    self._publish_sample()
            if stop.is_set():
                break
            execution_start = time.monotonic()
            self._apply_pending()
            self._integrate_period()
            self.statistics.cycle(execution_start, time.monotonic() - execution_start)
            self.period_index += 1
            if self.period_index % diagnostics_every == 0:
                self._publish_diagnostics(stamp)

    def _spin_realtime(self, executor, stop):
        diagnostics_every = int(round(1.0 / self.period))
        origin = time.monotonic()
        sim_start = self.simulator.time
        self.wall_origin_ns = time.time_ns() - int(round(sim_start * 1e9))
        previous_stamp = None

        def wait_until(due):
            """Serve the subscriptions until ``due`` (steady clock) and return the lateness.

            One executor call costs about 80 us here, so the waits are at the period
            boundaries only, and a late period still takes what arrived (one call).
            """
            waited = False
            while not stop.is_set():
                remaining = due - time.monotonic()
                if remaining <= 0.0:
                    break
                executor.spin_once(timeout_sec=remaining)
                waited = True
            if not waited:
                executor.spin_once(timeout_sec=0.0)
            return time.monotonic() - due

        while not stop.is_set():
            lag = wait_until(origin + (self.simulator.time - sim_start))
            if lag > 10 * self.period:
                # Far behind the wall clock: restart the schedule rather than race.
                self.slips += 1
                origin += lag
                self.wall_origin_ns += int(lag * 1e9)
            period_start = time.monotonic()
            self._apply_pending()
            if previous_stamp is not None and self.applied_stamp != previous_stamp:
                self.statistics.miss()
            previous_stamp = stamp = self._publish_sample()
            tic = time.monotonic()
            for _ in range(self.substeps):
                # The period's integration steps back to back: a torque that arrives during
                # the wait before the next sample acts from that sample on (zero-order hold
                # at the control rate).
                self.simulator.step()
                self._publish_imu_if_new()
            execution = time.monotonic() - tic
            self.statistics.cycle(period_start, execution)
            self.period_index += 1
            if self.period_index % diagnostics_every == 0:
                self._publish_diagnostics(stamp)


def main(args=None):
    """Console script ``platform_simulator_node``."""
    return run_node(PlatformSimulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
