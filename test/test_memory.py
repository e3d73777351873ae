"""No growth of the process per period: eigenpy's Quaternion(Matrix3) leak kept out.

eigenpy 3.13 leaks the column-major copy it makes of a row-major (C-ordered) numpy matrix
for ``pinocchio.Quaternion(R)``, about 80 bytes a call; every per-period path hands it a
column-major one (`conversions.pose_msg`, `LegChain.configuration`, the fused executor).
"""

import numpy as np
import pinocchio as pin

from hinf_accel.platform_plant import SimulatedPlatformPlant
from platform_nodes import conversions


def _resident_mib():
    with open('/proc/self/status') as status:
        return int(status.read().split('VmRSS:')[1].split()[0]) / 1024.0


def test_pose_messages_do_not_grow_the_process():
    """Two hundred thousand pose messages (3.3 min of a 1 kHz stream): eigenpy's
    Quaternion(Matrix3) leaked about 80 bytes a call on a row-major matrix, 15 MiB here."""
    rotation = pin.exp3(np.array([0.1, -0.2, 0.3]))
    position = np.array([0.0, 0.0, 0.3])
    for index in range(1000):
        conversions.pose_msg(index, 'base', position, rotation)
    before = _resident_mib()
    for index in range(200_000):
        conversions.pose_msg(index, 'base', position, rotation)
    assert _resident_mib() - before < 2.0
    # Still REP 103: a rotation about z by theta is (0, 0, sin(theta/2), cos(theta/2)).
    message = conversions.pose_msg(0, 'base', position, pin.exp3(np.array([0.0, 0.0, 0.6])))
    orientation = message.pose.orientation
    np.testing.assert_allclose([orientation.x, orientation.y, orientation.z, orientation.w],
                               [0.0, 0.0, np.sin(0.3), np.cos(0.3)], atol=1e-15)


def test_the_control_loop_does_not_grow_the_process():
    """Three thousand periods of the controller (its six leg chains) and the simulator: the
    leak grew this process by 1.8 MiB (630 bytes a period, 38 MiB a minute at 1 kHz)."""
    reference = np.zeros((3000, 6))
    reference[:, 2] = 0.5 * np.cos(np.arange(3000) * 2.0 * np.pi / 1000.0)
    plant = SimulatedPlatformPlant()
    plant.run_record(reference)         # the record's arrays, the solvers' first allocations
    before = _resident_mib()
    plant.run_record(reference)
    assert _resident_mib() - before < 0.5
