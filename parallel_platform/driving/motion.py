"""The vehicle-motion record that telemetry, scenarios and the washout share."""

from typing import NamedTuple

import numpy as np

#: Standard gravity used to split the vehicle's specific force into its
#: acceleration and the gravity reaction [m/s^2].
STANDARD_GRAVITY = 9.80665


class VehicleMotion(NamedTuple):
    """Vehicle motion the washout takes, vehicle frame (x forward, y left, z up).

    Attributes
    ----------
    specific_force : numpy.ndarray, shape (3,)
        What an accelerometer fixed to the vehicle reads, ``R_v^T (a_v - g)``
        [m/s^2]: ``[0, 0, +9.81]`` at rest on level ground.
    angular_velocity : numpy.ndarray, shape (3,)
        Roll, pitch and yaw rate about the vehicle axes [rad/s].
    """

    specific_force: np.ndarray
    angular_velocity: np.ndarray


def neutral_motion(gravity=STANDARD_GRAVITY):
    """The vehicle at rest on level ground: ``[0, 0, g]`` and no rotation."""
    return VehicleMotion(np.array([0.0, 0.0, gravity]), np.zeros(3))
