"""Rotations off the identity and about axes of every direction, against closed forms.

From the identity, or about one axis through it, ``exp(w) R`` and ``R exp(w)`` agree, so a
test there cannot tell the base-frame update of the convention (README: twists in base-frame
axes) from the body-frame one. Each test here starts at a general orientation, with a general
sensor mounting, and compares with a result derived without the code under test: the
rotation about a fixed axis, an ODE solution of ``dR/dt = [w]x R``, the acceleration of an
offset point as the second derivative of its position.
"""

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp
import yaml

from parallel_platform.config import default_config_dir
from parallel_platform.driving.cueing import euler_rates_to_angular_velocity
from parallel_platform.kinematics import PlatformKinematics
from parallel_platform.measurement import imu_acceleration_in_base, ImuMeasurement
from parallel_platform.reference import ReferenceIntegrator, ReferenceIntegratorConfig
from parallel_platform.simulator import load_default_simulator_config, PlatformSimulator
from platform_reference import ReferencePlatform

PERIOD = 1e-3
START = pin.rpy.rpyToMatrix(0.4, -0.7, 1.9)          # a general starting orientation
AXES = [np.array(axis) / np.linalg.norm(axis)
        for axis in ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.3, -0.4, 0.866],
                     [-0.8, 0.5, 0.2])]


def _hat(vector):
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


# -- the reference integrator ----------------------------------------------------------------


@pytest.mark.parametrize('axis', AXES)
def test_integrator_turns_about_a_fixed_base_axis_from_a_general_start(axis):
    """``w`` and ``dw/dt`` along one base axis ``n``: ``R(t) = exp(n (w0 t + a t^2 / 2)) R0``."""
    rate, acceleration = 0.6, -1.5
    integrator = ReferenceIntegrator(ReferenceIntegratorConfig(PERIOD), np.zeros(3))
    integrator.reset(np.zeros(3), START, np.concatenate([np.zeros(3), rate * axis]))
    steps = 500
    for _ in range(steps):
        integrator.step(np.concatenate([np.zeros(3), acceleration * axis]))
    time = steps * PERIOD
    angle = rate * time + 0.5 * acceleration * time ** 2
    np.testing.assert_allclose(integrator.rotation, pin.exp3(angle * axis) @ START, atol=1e-10)
    np.testing.assert_allclose(integrator.twist[3:], (rate + acceleration * time) * axis,
                               atol=1e-12)
    # The base axis is what stays put: R(t) R0^T n = n (a body axis would be R0 n).
    np.testing.assert_allclose(integrator.rotation @ START.T @ axis, axis, atol=1e-10)


def test_integrator_with_a_turning_rate_axis_follows_the_ode():
    """``w(t) = w0 + a t`` with ``a`` not along ``w0``: ``dR/dt = [w]x R`` by an ODE solver.

    The update ``exp(w h + a h^2/2)`` drops the Magnus term ``h^3/12 [a, w]`` per step: over
    ``T`` that is ``T h^2 |a| |w| / 12``, about 1e-7 here.
    """
    rate = np.array([0.5, -0.8, 0.3])
    acceleration = np.array([-1.2, 0.4, 2.0])
    duration = 0.5

    def derivative(time, flat):
        return (_hat(rate + acceleration * time) @ flat.reshape(3, 3)).ravel()

    exact = solve_ivp(derivative, (0.0, duration), START.ravel(), rtol=1e-12, atol=1e-12,
                      method='DOP853').y[:, -1].reshape(3, 3)
    integrator = ReferenceIntegrator(ReferenceIntegratorConfig(PERIOD), np.zeros(3))
    integrator.reset(np.zeros(3), START, np.concatenate([np.zeros(3), rate]))
    for _ in range(int(round(duration / PERIOD))):
        integrator.step(np.concatenate([np.zeros(3), acceleration]))
    assert np.linalg.norm(pin.log3(integrator.rotation @ exact.T)) < 1e-6


# -- inverse kinematics ----------------------------------------------------------------------


def test_crank_angles_at_general_orientations_match_an_independent_closed_form(platform):
    """``PlatformKinematics`` against ``test/platform_reference.py`` (numpy from the YAML):
    forward kinematics only inverts the package's own inverse, so both could share a
    transposed rotation."""
    reference = ReferencePlatform(yaml.safe_load((default_config_dir() / 'platform.yaml')
                                                 .read_text()))
    kinematics = PlatformKinematics(platform)
    rng = np.random.default_rng(23)
    for _ in range(20):
        offset = np.concatenate([rng.uniform(-1.0, 1.0, 3) * platform.workspace_translation,
                                 rng.uniform(-1.0, 1.0, 3) * platform.workspace_rotation])
        position, rotation = reference.pose(offset)
        np.testing.assert_allclose(kinematics.crank_angles(position, rotation),
                                   reference.crank_angles(offset), atol=1e-12)


# -- the runtime IMU measurement -------------------------------------------------------------

MOUNTING = pin.rpy.rpyToMatrix(0.3, -0.5, 1.2)       # sensor axes in the endplate frame
OFFSET = np.array([0.2, -0.1, 0.05])                 # sensor origin in the endplate frame [m]
GRAVITY = np.array([0.0, 0.0, -9.81])
LINEAR = np.array([0.8, -1.1, 2.3])                  # endplate-origin acceleration [m/s^2]


class _Motion:
    """Endplate origin at constant acceleration; orientation ``exp(n theta(t)) R0``."""

    def __init__(self, axis, rate=0.9, acceleration=-2.5):
        self.axis, self.rate, self.acceleration = axis, rate, acceleration

    def origin(self, time):
        return np.array([0.0, 0.0, 0.8]) + 0.1 * time + 0.5 * LINEAR * time ** 2

    def rotation(self, time):
        angle = self.rate * time + 0.5 * self.acceleration * time ** 2
        return pin.exp3(angle * self.axis) @ START

    def angular_velocity(self, time):
        return (self.rate + self.acceleration * time) * self.axis

    def sensor_acceleration(self, time, step=1e-4):
        """Second derivative of the sensor point's position, by central differences."""
        def point(t):
            return self.origin(t) + self.rotation(t) @ OFFSET
        return (point(time + step) - 2.0 * point(time) + point(time - step)) / step ** 2

    def imu_sample(self, time):
        """What an ideal IMU reads: ``(R R_m)^T (a_sensor - g)`` and ``(R R_m)^T w``."""
        sensor = self.rotation(time) @ MOUNTING
        return (sensor.T @ (self.sensor_acceleration(time) - GRAVITY),
                sensor.T @ self.angular_velocity(time))


def _measurement():
    return ImuMeasurement(MOUNTING, OFFSET, GRAVITY, PERIOD, angular_filter_frequency=300.0)


@pytest.mark.parametrize('axis', AXES)
def test_imu_measurement_of_a_rotated_offset_sensor_gives_the_endplate_motion(axis):
    """Rigid body: ``a_sensor = a + dw/dt x r + w x (w x r)``, ``r = R p_mount``, read in the
    rotated sensor frame; the measurement must give back ``a`` and ``dw/dt`` in base axes."""
    motion = _Motion(axis)
    measurement = _measurement()
    outputs = []
    for index in range(300):
        time = index * PERIOD
        force, rate = motion.imu_sample(time)
        outputs.append(measurement.update(force, rate, motion.rotation(time)))
    # The gyro's backward difference of a rate ramp is its slope exactly; the low-pass
    # (300 rad/s) has settled long before 0.2 s.
    for output in outputs[200:]:
        np.testing.assert_allclose(output[3:], motion.acceleration * axis, atol=1e-6)
        np.testing.assert_allclose(output[:3], LINEAR, atol=1e-4)


def test_the_sensor_point_acceleration_by_differences_is_the_rigid_body_formula():
    """The finite differences the tests above use agree with the textbook formula."""
    motion = _Motion(AXES[3])
    for time in (0.05, 0.2):
        lever = motion.rotation(time) @ OFFSET
        omega = motion.angular_velocity(time)
        formula = (LINEAR + np.cross(motion.acceleration * motion.axis, lever)
                   + np.cross(omega, np.cross(omega, lever)))
        np.testing.assert_allclose(motion.sensor_acceleration(time), formula, atol=1e-5)


def test_imu_linear_of_a_rotated_sensor_at_rest_reads_gravity_away():
    """At rest at a general orientation the sensor reads ``-(R R_m)^T g``: zero acceleration."""
    measurement = _measurement()
    sensor = START @ MOUNTING
    force = -sensor.T @ GRAVITY
    np.testing.assert_allclose(measurement.linear(force, np.zeros(3), START), 0.0, atol=1e-12)
    # The tare finds a bias of the accelerometer, sensor frame, at any orientation.
    bias = np.array([0.05, -0.02, 0.11])
    for _ in range(10):
        measurement.collect_tare(force + bias, START)
    measurement.finish_tare()
    np.testing.assert_allclose(measurement.offset, bias, atol=1e-12)
    np.testing.assert_allclose(measurement.linear(force + bias, np.zeros(3), START), 0.0,
                               atol=1e-12)


def test_the_simulated_imu_of_a_tilted_platform_reads_gravity_in_its_rotated_frame(platform):
    """The simulator's first sample, at rest at a tilted pose: ``-(R R_m)^T g`` (at home the
    order of ``R`` and ``R_m`` cannot show)."""
    ideal = load_default_simulator_config().ideal()
    imu = dataclasses.replace(ideal.imu, mounting_rotation=MOUNTING, mounting_position=OFFSET)
    rotation = pin.rpy.rpyToMatrix(0.1, -0.15, 0.2)
    simulator = PlatformSimulator(platform, dataclasses.replace(ideal, imu=imu),
                                  platform.home_position, rotation)
    sample = simulator.imu_sample()
    np.testing.assert_allclose(sample.specific_force, -(rotation @ MOUNTING).T @ platform.gravity,
                               atol=1e-8)
    np.testing.assert_allclose(sample.angular_velocity, 0.0, atol=1e-12)


def test_batch_imu_acceleration_of_a_rotated_offset_sensor():
    """:func:`imu_acceleration_in_base` on the same closed-form series (central differences
    of the gyro are exact on a rate ramp)."""
    motion = _Motion(AXES[4])
    times = np.arange(50) * PERIOD
    samples = [motion.imu_sample(time) for time in times]
    force = np.array([sample[0] for sample in samples])
    rate = np.array([sample[1] for sample in samples])
    rotation = np.array([motion.rotation(time) for time in times])
    result = imu_acceleration_in_base(force, rate, rotation, MOUNTING, GRAVITY, OFFSET, PERIOD)
    np.testing.assert_allclose(result, np.tile(LINEAR, (len(times), 1)), atol=1e-4)


# -- Euler rates of the washout --------------------------------------------------------------


def test_euler_rates_give_the_base_frame_angular_velocity_at_a_general_attitude():
    """``w = vee(dR/dt R^T)`` and its derivative, by differences of ``Rz Ry Rx``."""
    angles = np.array([0.2, -0.3, 0.5])
    rates = np.array([0.4, 0.7, -0.6])
    accelerations = np.array([-1.0, 0.5, 1.5])
    step = 1e-5

    def rotation(time):
        return pin.rpy.rpyToMatrix(*(angles + rates * time + 0.5 * accelerations * time ** 2))

    def omega(time):
        derivative = (rotation(time + step) - rotation(time - step)) / (2.0 * step)
        skew = derivative @ rotation(time).T
        return np.array([skew[2, 1], skew[0, 2], skew[1, 0]])

    expected_omega = omega(0.0)
    expected_omega_dot = (omega(1e-3) - omega(-1e-3)) / 2e-3
    got_omega, got_omega_dot = euler_rates_to_angular_velocity(angles, rates, accelerations)
    np.testing.assert_allclose(got_omega, expected_omega, atol=1e-8)
    np.testing.assert_allclose(got_omega_dot, expected_omega_dot, atol=1e-5)
    assert math.isclose(np.linalg.norm(got_omega), np.linalg.norm(expected_omega),
                        rel_tol=1e-8)
