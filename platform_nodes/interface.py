"""The graph's interface: topic names, QoS profiles, joint names and frame ids."""

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

#: Actuator joint names, legs 0..5 in ``config/platform.yaml`` order.
ACTUATOR_JOINT_NAMES = tuple(f'actuator_{index}' for index in range(6))
#: Frame ids: the base (fixed to the floor), the endplate, the IMU.
BASE_FRAME = 'base'
ENDPLATE_FRAME = 'endplate'
IMU_FRAME = 'imu'

REFERENCE_POSE = '/platform/reference/pose'
REFERENCE_TWIST = '/platform/reference/twist'
REFERENCE_ACCEL = '/platform/reference/accel'
ACCEL_COMMAND = '/platform/accel_command'
MEASURED_ACCEL = '/platform/measured_accel'
FEEDBACK_REFERENCE = '/platform/feedback/reference'
IMU = '/platform/imu'
JOINT_STATES = '/platform/joint_states'
TORQUE_COMMAND = '/platform/torque_command'
MOTOR_TORQUES = '/platform/motor_torques'
BRAKE = '/platform/brake'
STATE = '/platform/state'
TRUE_STATE = '/platform/true_state'
DIAGNOSTICS = '/diagnostics'

#: Control-loop streams: reliable, a short queue (a late sample is useless, a lost one is a
#: deadline miss that the receiver counts), and transient local: a node that joins late (or
#: finishes its start-up after the first lockstep tick) still gets the last few samples.
CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Streams that are recorded, not acted upon (measured acceleration, the reference of each
#: command): a deep queue so that a slow recorder loses nothing, also in lockstep, where the
#: loop runs as fast as it can.
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Sensor streams in real time (ROS sensor-data QoS).
SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
#: The brake state: latched, so that a late subscriber learns it at once.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def sensor_qos(lockstep):
    """Sensor QoS: best effort in real time; reliable in lockstep, where a lost sample would
    make a run differ from the offline one (a reliable publisher still serves best-effort
    subscribers)."""
    return CONTROL_QOS if lockstep else SENSOR_QOS
