"""The 2-DOF H-infinity acceleration compensator on the IMU stream (seed section 4)."""

from pathlib import Path
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_srvs.srv import SetBool

from hinf_accel.acceleration_loop import (AccelerationLoop, AccelerationLoopSettings,
                                          ANCHOR_FREQUENCY, COMPLEMENT_FREQUENCY,
                                          VelocityCorrectedTare)
from hinf_accel.design_file import DesignFileError, design_path_for_rate, load_design
from parallel_platform.config import default_config_dir
from parallel_platform.measurement import ImuMeasurement
from parallel_platform.model import load_platform
from parallel_platform.simulator import load_simulator_config
from platform_nodes import conversions, interface
from platform_nodes.runtime import (control_rate_hz, declare_parameters, diagnostic_array,
                                    OK, ParameterError, ParameterSpec, Rejections,
                                    run_node, sim_time_parameter, WARN)
from platform_nodes.stamps import ReferenceStreams, StampedBuffer

PARAMETERS = (
    ParameterSpec('rate_hz', control_rate_hz, 'control rate [Hz]; the design file must be '
                  'made for it', bounds=(50.0, 2000.0)),
    ParameterSpec('design_file', '', 'design YAML written by hinf_design; empty: '
                  'config/acceleration_feedback_<rate_hz>hz.yaml if there is one, else '
                  'config/acceleration_feedback.yaml'),
    ParameterSpec('platform_file', '', 'platform YAML; empty: config/platform.yaml'),
    ParameterSpec('imu_file', '', 'YAML with the IMU mounting (simulator.imu.mounting); '
                  'empty: config/simulator.yaml'),
    ParameterSpec('enabled', True, 'compensator on at start (switch with ~/set_enabled)',
                  read_only=False),
    ParameterSpec('tare_time_s', 1.0, 'time at rest from the first IMU sample during which '
                  'the accelerometer is tared and the reference passes through [s]',
                  bounds=(0.0, 60.0)),
    ParameterSpec('tare_skip_s', 0.2, 'start of the tare window after the first sample [s]',
                  bounds=(0.0, 60.0)),
    ParameterSpec('anchor_frequency', ANCHOR_FREQUENCY, 'pull of the integrated command '
                  'towards the reference pose, added to the compensator\'s reference [rad/s]',
                  bounds=(0.0, 10.0)),
    ParameterSpec('complement_frequency', COMPLEMENT_FREQUENCY, 'corner below which the '
                  'compensator sees its own command instead of the IMU, whose DC is its bias '
                  '[rad/s]; 0: the IMU at every frequency', bounds=(0.0, 10.0)),
    ParameterSpec('angular_filter_frequency', 300.0, 'low-pass on the differentiated gyro '
                  '[rad/s], as identified', bounds=(1.0, 3000.0)),
    ParameterSpec('transition_time_s', 0.05, 'bumpless fade on switching [s]',
                  bounds=(0.0, 5.0)),
    ParameterSpec('stale_imu_periods', 3, 'periods without an IMU sample after which the '
                  'correction fades out (real time)', bounds=(1, 1000)),
)


class AccelerationFeedbackNode(Node):
    """``K_hat`` of the design file between the reference and the dynamic controller.

    Per control period ``k`` one step of `hinf_accel.acceleration_loop.AccelerationLoop`
    (as `hinf_accel.platform_plant.SimulatedPlatformPlant` runs it offline):
    ``r'_k = r_k + alpha_k`` with the anchor ``alpha`` pulling the integral of
    the commands towards the reference pose; ``u_k = K_hat(r'_k, y'_k)`` with
    ``y'`` the IMU sample of the previous period (turned into the base frame
    with the controller's forward-kinematics orientation, ``/platform/state``)
    above ``complement_frequency`` and the command below it; ``u_k`` is published on
    ``/platform/accel_command`` stamped ``t_k``, the stamp of the encoder sample
    it serves. In lockstep every input is waited for by stamp; in real time the
    newest of each is used and ``u`` goes out as soon as the IMU sample is in.
    """

    def __init__(self):
        super().__init__('acceleration_feedback')
        self.parameters = values = declare_parameters(self, PARAMETERS)
        self.lockstep = sim_time_parameter(self)
        config_dir = default_config_dir()
        rate = values['rate_hz']
        self.period_ns = int(round(1e9 / rate))
        design_path = Path(values['design_file'] or design_path_for_rate(rate, config_dir))
        try:
            design = load_design(design_path)
        except (OSError, DesignFileError) as error:
            raise ParameterError(f"parameter 'design_file': {design_path}: {error}") from error
        if abs(design.dt * rate - 1.0) > 1e-9:
            raise ParameterError(
                f"parameter 'rate_hz': {rate:g} Hz, but {design_path} is designed for "
                f'{1.0 / design.dt:g} Hz (make one with hinf_design for this rate)')
        self.design = design
        self.compensator = design.compensator(transition_time=values['transition_time_s'],
                                              enabled=values['enabled'])
        self.platform = load_platform(values['platform_file'] or config_dir / 'platform.yaml')
        imu = load_simulator_config(values['imu_file'] or config_dir / 'simulator.yaml')
        self.measurement = ImuMeasurement(
            imu.imu.mounting_rotation, imu.imu.mounting_position, self.platform.gravity,
            1.0 / rate, values['angular_filter_frequency'])
        self.tare = VelocityCorrectedTare(self.measurement, 1.0 / rate)
        self.loop_settings = AccelerationLoopSettings(1.0 / rate, values['anchor_frequency'],
                                                      values['complement_frequency'])
        self.loop = None                # AccelerationLoop, started at the first reference pose
        self.rejections = Rejections(self)
        self.imu_samples = StampedBuffer(64)
        self.states = StampedBuffer(64)
        self.references = ReferenceStreams(64)
        self.first_imu_stamp = None
        self.processed_imu_stamp = None
        self.tare_done = values['tare_time_s'] == 0.0
        self.latest = np.zeros(6)
        self.next_stamp = None
        self.published = 0
        self.last_imu_wall = None
        self.stale_count = 0
        self.held_references = 0
        self.last_command_stamp = None

        self.command_publisher = self.create_publisher(AccelStamped, interface.ACCEL_COMMAND,
                                                       interface.CONTROL_QOS)
        self.measured_publisher = self.create_publisher(AccelStamped, interface.MEASURED_ACCEL,
                                                        interface.RECORD_QOS)
        self.reference_publisher = self.create_publisher(
            AccelStamped, interface.FEEDBACK_REFERENCE, interface.RECORD_QOS)
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray,
                                                           interface.DIAGNOSTICS, 10)
        subscribe = self.rejections.subscribe
        subscribe(Imu, interface.IMU, self._on_imu, interface.sensor_qos(self.lockstep))
        subscribe(Odometry, interface.STATE, self._on_state, interface.CONTROL_QOS)
        self.references.subscribe(subscribe, self._advance)
        self.create_service(SetBool, '~/set_enabled', self._on_set_enabled)
        self.create_timer(1.0, self._publish_diagnostics)
        if not self.lockstep:
            # Watches for a stale IMU at a fifth of the control rate (cheaper than a 1 kHz
            # timer); a stale stream fades the correction out by one step per check.
            self.create_timer(5.0 / rate, self._check_stale)
        self.get_logger().info(
            f'design {design_path} ({design.created}), compensator '
            f'{"on" if values["enabled"] else "off"}, '
            f'{"lockstep" if self.lockstep else "real time"} at {rate:g} Hz')

    # -- inputs ------------------------------------------------------------------------------

    def _on_imu(self, message):
        stamp = conversions.stamp_ns(message.header.stamp)
        if self.processed_imu_stamp is not None and stamp <= self.processed_imu_stamp:
            raise conversions.MessageRejected('IMU stamp not newer than the last sample')
        self.imu_samples.add(stamp, conversions.imu_vectors(message))
        self.last_imu_wall = time.monotonic()
        self._advance()

    def _on_state(self, message):
        position, rotation, _ = conversions.odometry_arrays(message)
        self.states.add(conversions.stamp_ns(message.header.stamp), (position, rotation))
        self._advance()

    def _on_set_enabled(self, request, response):
        if request.data:
            self.compensator.enable()
        else:
            self.compensator.disable()
        response.success = True
        response.message = f'compensator {"enabled" if request.data else "disabled"} ' \
            f'(fading over {self.parameters["transition_time_s"]:g} s)'
        self.get_logger().info(response.message)
        return response

    # -- the period --------------------------------------------------------------------------

    def _process_imu(self):
        """Turn every IMU sample whose orientation is known into the measurement, in order."""
        for stamp, (force, rate) in list(zip(self.imu_samples.stamps, self.imu_samples.values)):
            if self.processed_imu_stamp is not None and stamp <= self.processed_imu_stamp:
                continue
            state = (self.states.get(stamp) if self.lockstep
                     else self.states.at_or_before(stamp))
            if state is None:
                if self.lockstep or self.states.latest() is None:
                    return
                state = self.states.latest()[1]
            position, rotation = state
            if self.first_imu_stamp is None:
                self.first_imu_stamp = stamp
            since = (stamp - self.first_imu_stamp) * 1e-9
            if not self.tare_done:
                if since >= self.parameters['tare_skip_s']:
                    self.tare.collect(force, rotation, position)
                if since + 1e-12 >= self.parameters['tare_time_s'] - 1e-9 * self.period_ns:
                    self.tare.finish()
                    self.tare_done = True
                    self.latest = self.measurement.update(force, rate, rotation)
                    self.latest[:3] = self.measurement.linear(force, rate, rotation)
                else:
                    self.latest = self.measurement.update(force, rate, rotation)
            else:
                self.latest = self.measurement.update(force, rate, rotation)
            self.processed_imu_stamp = stamp
            self.measured_publisher.publish(conversions.accel_msg(
                stamp, interface.BASE_FRAME, self.latest))
            if not self.lockstep:
                self.next_stamp = stamp + self.period_ns

    def _reference(self, stamp):
        # The reference between its samples (lockstep: once they cover the stamp).
        reference = self.references.at(stamp, self.lockstep)
        self.held_references = self.references.held
        if reference is None:
            return None
        return (reference.position, reference.rotation), reference.twist, reference.acceleration

    def _advance(self):
        self._process_imu()
        while True:
            if self.next_stamp is None:
                if not self.lockstep:
                    return
                self.next_stamp = 0       # lockstep starts at t = 0
            stamp = self.next_stamp
            if self.last_command_stamp is not None and stamp <= self.last_command_stamp:
                return
            if self.lockstep and self.processed_imu_stamp is not None \
                    and self.processed_imu_stamp < stamp - self.period_ns:
                return
            if self.lockstep and self.processed_imu_stamp is None and self.published:
                return
            reference = self._reference(stamp)
            if reference is None:
                return
            self._publish_command(stamp, reference, fresh=True)
            if not self.lockstep:
                return
            self.next_stamp = stamp + self.period_ns

    def _publish_command(self, stamp, reference, fresh):
        (position, rotation), twist, acceleration = reference
        if self.loop is None:
            self.loop = AccelerationLoop(self.compensator, self.loop_settings, position,
                                         rotation)
        measured = (self.latest if self.tare_done and self.processed_imu_stamp is not None
                    else None)
        command = self.loop.step(position, rotation, twist, acceleration, measured, fresh)
        self.command_publisher.publish(conversions.accel_msg(stamp, interface.BASE_FRAME,
                                                             command))
        self.reference_publisher.publish(conversions.accel_msg(stamp, interface.BASE_FRAME,
                                                               acceleration))
        self.last_command_stamp = stamp
        self.published += 1

    def _check_stale(self):
        """Real time: without IMU samples the correction fades out, the reference goes on."""
        if self.last_imu_wall is None or self.last_command_stamp is None:
            return
        age = time.monotonic() - self.last_imu_wall
        if age < self.parameters['stale_imu_periods'] * self.period_ns * 1e-9:
            return
        self.stale_count += 1
        stamp = self.last_command_stamp + self.period_ns
        reference = self._reference(stamp)
        if reference is not None:
            self._publish_command(stamp, reference, fresh=False)

    def _publish_diagnostics(self):
        stages = self.compensator.stages()
        blend = max((getattr(stage, 'blend', 0.0) for stage in stages), default=0.0)
        values = {'enabled': any(getattr(stage, 'enabled', False) for stage in stages),
                  'blend': float(blend), 'tared': self.tare_done,
                  'accelerometer_offset': np.round(self.measurement.offset, 5).tolist(),
                  'commands': self.published, 'stale_imu_periods': self.stale_count,
                  'held_references': self.held_references,
                  'rejected_messages': self.rejections.total(),
                  'design_created': self.design.created}
        level = WARN if self.stale_count or not self.tare_done else OK
        stamp = self.get_clock().now().nanoseconds
        self.diagnostics_publisher.publish(diagnostic_array(stamp, [(
            'acceleration_feedback: compensator', level,
            'on' if values['enabled'] else 'off (pass-through)', values)]))


def main(args=None):
    """Console script ``acceleration_feedback_node``."""
    return run_node(AccelerationFeedbackNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
