"""The bringup's own node: records the streams the summary needs and calls the services."""

import threading

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import SetBool

from platform_nodes import conversions, interface


class GraphMonitor(Node):
    """Keeps the user reference per command, the measured acceleration and the diagnostics."""

    def __init__(self, lockstep, context=None):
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
