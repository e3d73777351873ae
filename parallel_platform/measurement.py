"""The runtime IMU measurement: endplate acceleration from IMU samples and an orientation."""

import numpy as np
from scipy import signal


def imu_acceleration_in_base(specific_force, angular_velocity, rotation, mounting_rotation,
                             gravity, mounting_position=None, period=None):
    """Endplate-origin acceleration in the base frame from IMU samples and an orientation.

    ``a_sensor = R R_mount f + g`` removes gravity with the orientation ``R``
    (forward kinematics on the real machine). If the IMU is not at the
    endplate origin, the rigid lever arm ``r = R p_mount`` is removed:
    ``a_origin = a_sensor - alpha x r - w x (w x r)`` with ``w = R R_mount
    gyro`` and ``alpha`` its central difference over the series (so
    ``period`` is then needed).

    Parameters
    ----------
    specific_force, angular_velocity : numpy.ndarray, shape (n, 3)
        IMU samples in the sensor frame [m/s^2, rad/s].
    rotation : numpy.ndarray, shape (n, 3, 3)
        Endplate orientation at each sample (endplate to base).
    mounting_rotation : numpy.ndarray, shape (3, 3)
        Sensor axes in the endplate frame.
    gravity : numpy.ndarray, shape (3,)
        [m/s^2], base frame.
    mounting_position : numpy.ndarray, shape (3,), optional
        Sensor origin in the endplate frame [m]; zero when omitted.
    period : float, optional
        Sample period [s], needed for a non-zero ``mounting_position``.

    Returns
    -------
    numpy.ndarray, shape (n, 3)
        Linear acceleration of the endplate origin, base frame [m/s^2].
    """
    sensor = np.asarray(rotation) @ np.asarray(mounting_rotation)
    acceleration = np.einsum('nij,nj->ni', sensor, specific_force) + np.asarray(gravity)
    if mounting_position is None or not np.any(mounting_position):
        return acceleration
    if period is None:
        raise ValueError('period is needed to remove the lever arm of an offset IMU')
    rates = np.einsum('nij,nj->ni', sensor, angular_velocity)
    angular_acceleration = np.gradient(rates, period, axis=0)
    lever = np.asarray(rotation) @ np.asarray(mounting_position)
    return (acceleration - np.cross(angular_acceleration, lever)
            - np.cross(rates, np.cross(rates, lever)))


class GyroDifferentiator:
    """Angular acceleration from gyro rates: backward difference, Butterworth low-pass.

    The angular-axis measurement of the plant identified here; a run-time
    measurement of the angular axes must use the same filter (cutoff in
    the design file's ``provenance.source.plant_settings``), or the
    compensator sees another plant than the one it was designed for.

    Parameters
    ----------
    period : float
        Sample period of the rates, s.
    cutoff : float
        Corner of the second-order Butterworth low-pass, rad/s (below the
        Nyquist frequency).

    Examples
    --------
    >>> import numpy as np
    >>> differentiator = GyroDifferentiator(1e-3, 300.0)
    >>> rates = [differentiator.update(np.full(3, 2e-3 * k)) for k in range(200)]
    >>> np.round(rates[-1], 6).tolist()       # a ramp of 2 rad/s^2
    [2.0, 2.0, 2.0]
    """

    def __init__(self, period, cutoff):
        nyquist = np.pi / period
        if not 0.0 < cutoff < nyquist:
            raise ValueError(f'angular_filter_frequency must be in (0, {nyquist:.4g}) rad/s')
        self.b, self.a = signal.butter(2, cutoff / nyquist)
        self.period = period
        self.previous = None
        self.state = np.zeros((2, 3))

    def update(self, rate):
        """Filtered ``d rate / dt`` for one new sample, shape (3,)."""
        if self.previous is None:
            self.previous = rate.copy()
        difference = (rate - self.previous) / self.period
        self.previous = rate.copy()
        # Direct form II transposed.
        b, a, state = self.b, self.a, self.state
        output = b[0] * difference + state[0]
        state[0] = b[1] * difference - a[1] * output + state[1]
        state[1] = b[2] * difference - a[2] * output
        return output


class ImuMeasurement:
    """IMU sample plus forward-kinematics orientation -> the six measured accelerations.

    Linear axes: the specific force less the accelerometer offset found at
    rest (`collect_tare`, `finish_tare`), turned into the base frame with the
    orientation and with gravity removed; angular axes: the gyro rate in the
    base frame through `GyroDifferentiator`. With an IMU off the endplate
    origin the rigid lever arm is removed.

    Parameters
    ----------
    mounting_rotation : numpy.ndarray, shape (3, 3)
        Sensor axes in the endplate frame.
    mounting_position : numpy.ndarray, shape (3,)
        Sensor origin in the endplate frame [m].
    gravity : numpy.ndarray, shape (3,)
        Base frame [m/s^2].
    period : float
        IMU sample period [s].
    angular_filter_frequency : float
        Corner of the angular-acceleration low-pass [rad/s].
    """

    def __init__(self, mounting_rotation, mounting_position, gravity, period,
                 angular_filter_frequency):
        self.mounting_rotation = np.asarray(mounting_rotation, dtype=float)
        self.mounting_position = np.asarray(mounting_position, dtype=float)
        self.gravity = np.asarray(gravity, dtype=float)
        self.filter = GyroDifferentiator(period, angular_filter_frequency)
        self.offset = np.zeros(3)
        self._tare = []

    @classmethod
    def from_simulator_config(cls, simulator_config, gravity, angular_filter_frequency):
        """The measurement of the IMU described by a `SimulatorConfig` (mounting, rate)."""
        imu = simulator_config.imu
        return cls(imu.mounting_rotation, imu.mounting_position, gravity, 1.0 / imu.rate,
                   angular_filter_frequency)

    def collect_tare(self, specific_force, rotation):
        """Remember the offset of one sample taken at rest (true specific force ``-R^T g``)."""
        sensor = rotation @ self.mounting_rotation
        self._tare.append(specific_force + sensor.T @ self.gravity)

    def finish_tare(self):
        """Set the accelerometer offset to the mean of the collected samples."""
        if self._tare:
            self.offset = np.mean(self._tare, axis=0)
        self._tare = []

    def linear(self, specific_force, angular_velocity, rotation):
        """Sensor-point acceleration, base frame, gravity and tared offset removed [m/s^2]."""
        force = specific_force - self.offset
        return imu_acceleration_in_base(force[np.newaxis], angular_velocity[np.newaxis],
                                        rotation[np.newaxis], self.mounting_rotation,
                                        self.gravity)[0]

    def update(self, specific_force, angular_velocity, rotation):
        """Measured ``[dv/dt, dw/dt]`` of the endplate origin, base frame [m/s^2, rad/s^2].

        Parameters
        ----------
        specific_force, angular_velocity : numpy.ndarray, shape (3,)
            One IMU sample, sensor frame [m/s^2, rad/s].
        rotation : numpy.ndarray, shape (3, 3)
            Endplate orientation at the sample (endplate to base).
        """
        linear = self.linear(specific_force, angular_velocity, rotation)
        rate = rotation @ self.mounting_rotation @ angular_velocity
        angular = self.filter.update(rate)
        if np.any(self.mounting_position):
            lever = rotation @ self.mounting_position
            linear = linear - np.cross(angular, lever) - np.cross(rate, np.cross(rate, lever))
        return np.concatenate([linear, angular])
