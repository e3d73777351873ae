"""The bringup's own node: records the streams the summary needs and calls the services.

With a bag it also records every topic of the graph, serialized as received,
to a rosbag2 file (`hinf_accel.bags`), stamped with its clock (sim time in
lockstep) at reception, as ``ros2 bag record`` does.
"""

import threading

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

from platform_nodes import conversions, interface

#: The graph's topics (README, "Interface") and their types, as recorded to a bag.
RECORDED_TOPICS = (
    (interface.REFERENCE_POSE, PoseStamped), (interface.REFERENCE_TWIST, TwistStamped),
    (interface.REFERENCE_ACCEL, AccelStamped), (interface.ACCEL_COMMAND, AccelStamped),
    (interface.MEASURED_ACCEL, AccelStamped), (interface.FEEDBACK_REFERENCE, AccelStamped),
    (interface.IMU, Imu), (interface.JOINT_STATES, JointState),
    (interface.TORQUE_COMMAND, JointState), (interface.MOTOR_TORQUES, JointState),
    (interface.BRAKE, Bool), (interface.STATE, Odometry), (interface.TRUE_STATE, Odometry),
    (interface.DIAGNOSTICS, DiagnosticArray), ('/clock', Clock))

#: Published best effort in real time (`interface.sensor_qos`).
SENSOR_TOPICS = (interface.IMU, interface.JOINT_STATES)


def message_type_name(message_class):
    """``geometry_msgs/msg/AccelStamped`` for ``geometry_msgs.msg.AccelStamped``."""
    return f"{message_class.__module__.split('.')[0]}/msg/{message_class.__name__}"


def recording_qos(topic, lockstep):
    """A deep queue; best effort for the real-time sensor streams; latched for the brake."""
    best_effort = topic in SENSOR_TOPICS and not lockstep
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=interface.RECORD_QOS.depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if topic == interface.BRAKE
                    else DurabilityPolicy.VOLATILE))


class GraphMonitor(Node):
    """Keeps the user reference per command, the measured acceleration and the diagnostics."""

    def __init__(self, lockstep, context=None, bag_path='', bag_storage='mcap'):
        super().__init__('graph_monitor', context=context,
                         parameter_overrides=[Parameter('use_sim_time', value=bool(lockstep))])
        self.lock = threading.Lock()
        self.reference = {}
        self.measured = {}
        self.diagnostics = {}
        qos = interface.RECORD_QOS
        self.create_subscription(AccelStamped, interface.FEEDBACK_REFERENCE,
                                 self._store(self.reference), qos)
        self.create_subscription(AccelStamped, interface.MEASURED_ACCEL,
                                 self._store(self.measured), qos)
        self.create_subscription(DiagnosticArray, interface.DIAGNOSTICS, self._on_diagnostics,
                                 10)
        self.feedback_client = self.create_client(SetBool, '/acceleration_feedback/set_enabled')
        self.enable_client = self.create_client(SetBool, '/motor_driver/enable')
        self.bag = None
        if bag_path:
            from hinf_accel.bags import BagWriter
            self.bag = bag = BagWriter(bag_path, bag_storage)
            for topic, message_class in RECORDED_TOPICS:
                if topic == '/clock' and not lockstep:
                    continue
                bag.add_topic(topic, message_type_name(message_class))
                self.create_subscription(message_class, topic, self._record(topic),
                                         recording_qos(topic, lockstep), raw=True)

    def destroy_node(self):
        """Also finish the bag."""
        super().destroy_node()
        if self.bag is not None:
            self.bag.close()

    def _record(self, topic):
        def callback(data):
            self.bag.write(topic, self.now_ns(), data)
        return callback

    def _store(self, target):
        def callback(message):
            try:
                value = conversions.accel_vector(message)
            except conversions.MessageRejected:
                return
            with self.lock:
                target[conversions.stamp_ns(message.header.stamp)] = value
        return callback

    def _on_diagnostics(self, message):
        with self.lock:
            for status in message.status:
                self.diagnostics[status.name] = (
                    status.level, status.message, {item.key: item.value for item in status.values})

    def now_ns(self):
        """The node's clock (sim time in lockstep)."""
        return self.get_clock().now().nanoseconds

    def diagnostic(self, name):
        """``(level, message, values)`` of the newest status called ``name``, or None."""
        with self.lock:
            return self.diagnostics.get(name)

    def call(self, client, data, timeout):
        """Call a SetBool service; ``(success, message)``, or ``(False, why)`` on time-out."""
        if not client.wait_for_service(timeout_sec=timeout):
            return False, f'{client.srv_name} not available within {timeout:g} s'
        done = threading.Event()
        future = client.call_async(SetBool.Request(data=data))
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout):
            return False, f'{client.srv_name} did not answer within {timeout:g} s'
        response = future.result()
        return bool(response.success), response.message

    def snapshot(self):
        """Copies of the recorded reference and measurement."""
        with self.lock:
            return dict(self.reference), dict(self.measured)
