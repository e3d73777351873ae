"""The reference publisher: a driving-simulator stand-in with built-in profiles."""

import numpy as np
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from parallel_platform.driving.profiles import make_profile, PROFILES
from parallel_platform.model import default_config_dir, load_platform
from parallel_platform.nodes import conversions, interface
from parallel_platform.nodes.runtime import (declare_parameters, ParameterSpec, run_node,
                                             sim_time_parameter)

PARAMETERS = (
    ParameterSpec('rate_hz', 1000.0, 'reference samples per second, the control rate [Hz]',
                  bounds=(1.0, 2000.0)),
    ParameterSpec('profile', 'seed_steps', 'built-in reference profile', choices=PROFILES),
    ParameterSpec('start_time_s', 1.0, 'the profile starts this long after the first clock '
                  'tick (lockstep: sim time 0); before it, the start pose at rest [s]',
                  bounds=(0.0, 3600.0)),
    ParameterSpec('sine_amplitude', [0.0, 0.0, 0.05, 0.0, 0.0, 0.0], 'sine profile: '
                  'amplitude per axis [m, m, m, rad, rad, rad]', bounds=(-0.3, 0.3), length=6),
    ParameterSpec('sine_frequency_hz', 0.5, 'sine profile: frequency [Hz]',
                  bounds=(0.01, 20.0)),
    ParameterSpec('platform_file', '', 'platform YAML (its home pose centres the profiles); '
                  'empty: config/platform.yaml'),
)


class DrivingSimulatorNode(Node):
    """Publishes mutually consistent pose, twist and acceleration references.

    All three carry the same stamp, a multiple of the control period. In
    lockstep each ``/clock`` tick ``t_k`` publishes every sample up to
    ``t_k+1``, one period ahead, so that the consumers never wait for it; in
    real time a wall-clock timer publishes the sample of the current instant.
    """

    def __init__(self):
        super().__init__('driving_simulator')
        self.parameters = values = declare_parameters(self, PARAMETERS)
        self.lockstep = sim_time_parameter(self)
        config_dir = default_config_dir()
        platform = load_platform(values['platform_file'] or config_dir / 'platform.yaml')
        rate = values['rate_hz']
        self.period_ns = int(round(1e9 / rate))
        self.profile = make_profile(values['profile'], platform.home_position, rate,
                                    np.asarray(values['sine_amplitude']),
                                    values['sine_frequency_hz'])
        self.start_ns = int(round(values['start_time_s'] * 1e9))
        self.origin_ns = None
        self.next_stamp = 0
        qos = interface.CONTROL_QOS
        self.pose_publisher = self.create_publisher(PoseStamped, interface.REFERENCE_POSE, qos)
        self.twist_publisher = self.create_publisher(TwistStamped, interface.REFERENCE_TWIST,
                                                     qos)
        self.accel_publisher = self.create_publisher(AccelStamped, interface.REFERENCE_ACCEL,
                                                     qos)
        if self.lockstep:
            self.create_subscription(Clock, '/clock', self._on_clock, 10)
        else:
            self.create_timer(1.0 / rate, self._on_timer)
        self.get_logger().info(f'profile {values["profile"]} at {rate:g} Hz from '
                               f't = {values["start_time_s"]:g} s')

    def state(self, stamp):
        """The reference for ``stamp`` [ns] (of the node's time line)."""
        since = stamp - (self.origin_ns or 0) - self.start_ns
        if since < 0:
            return self.profile.start_state()
        return self.profile.state(int(round(since / self.period_ns)))

    def publish(self, stamp):
        """Publish the three references of one sample."""
        desired = self.state(stamp)
        frame = interface.BASE_FRAME
        self.pose_publisher.publish(conversions.pose_msg(stamp, frame, desired.position,
                                                         desired.rotation))
        self.twist_publisher.publish(conversions.twist_msg(stamp, frame, desired.twist))
        self.accel_publisher.publish(conversions.accel_msg(stamp, frame, desired.acceleration))

    def _on_clock(self, message):
        now = conversions.stamp_ns(message.clock)
        if self.origin_ns is None:
            self.origin_ns = 0
        while self.next_stamp <= now + self.period_ns:
            self.publish(self.next_stamp)
            self.next_stamp += self.period_ns

    def _on_timer(self):
        now = self.get_clock().now().nanoseconds
        if self.origin_ns is None:
            self.origin_ns = now
        self.publish(now)


def main(args=None):
    """Console script ``driving_simulator_node``."""
    return run_node(DrivingSimulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
