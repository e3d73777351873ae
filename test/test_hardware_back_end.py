"""The simulated back end by the hardware interface's contract, not through the loop.

What `parallel_platform.hardware.interface.HardwareInterface` promises a reader: an IMU
sample handed out once (None when none arrived since the last read) and motor velocities
that are the rate of the encoder angles, sign included.
"""

import numpy as np

from parallel_platform.hardware import SimulatedHardware
from parallel_platform.simulator import load_default_simulator_config

PERIOD = 1e-3


def test_an_imu_sample_is_handed_out_once(platform):
    """Each read at ``t_k`` hands out the sample of ``t_k-1`` (the newest complete one),
    and a second read at the same instant hands out nothing."""
    hardware = SimulatedHardware(platform, PERIOD)
    times = []
    for index in range(12):
        now = index * PERIOD
        reading = hardware.read(now)
        if reading.imu is not None:
            times.append(reading.imu.time)
        assert hardware.read(now).imu is None            # nothing new since the last read
        hardware.write(np.zeros(6), True, now)
    assert np.all(np.diff(times) > 0.0)
    np.testing.assert_allclose(times[-10:], np.arange(1, 11) * PERIOD, atol=1e-12)


def test_motor_velocities_are_the_rate_of_the_encoder_angles(platform):
    """Released with no torque the platform falls: the velocities the back end reports agree
    with the central difference of its encoder angles, sign included."""
    hardware = SimulatedHardware(platform, PERIOD, load_default_simulator_config().ideal())
    readings = []
    for index in range(30):
        readings.append(hardware.read(index * PERIOD))
        hardware.write(np.zeros(6), False, index * PERIOD)
    angles = np.array([reading.angles for reading in readings])
    velocities = np.array([reading.velocities for reading in readings])
    difference = (angles[2:] - angles[:-2]) / (2.0 * PERIOD)
    assert np.max(np.abs(velocities[-1])) > 0.05              # it has moved
    np.testing.assert_allclose(velocities[1:-1][-10:], difference[-10:],
                               atol=0.02 * np.max(np.abs(difference)))
