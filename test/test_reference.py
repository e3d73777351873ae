"""Online reference integration against the exact integrals of acceleration steps."""

import numpy as np
import pinocchio as pin

from parallel_platform.control import DesiredState
from parallel_platform.reference import ReferenceIntegrator, ReferenceIntegratorConfig
from parallel_platform.trajectories import vertical_acceleration_steps

RATE = 1000.0


def test_integrating_the_seed_steps_reproduces_the_precomputed_trajectory():
    start = np.array([0.0, 0.0, 0.9])
    exact = vertical_acceleration_steps((10.0, -10.0), (0.1, 0.1), RATE, start)
    integrator = ReferenceIntegrator(ReferenceIntegratorConfig(1.0 / RATE), start)
    for index in range(len(exact)):
        reference = integrator.step(exact.acceleration[index])
        np.testing.assert_allclose(reference.position, exact.position[index], atol=1e-12)
        np.testing.assert_allclose(reference.twist, exact.twist[index], atol=1e-12)
    # +10 m/s^2 for 0.1 s then -10 m/s^2 for 0.1 s: 0.1 m up and at rest.
    assert abs(integrator.position[2] - start[2] - 0.1) < 1e-12
    assert np.max(np.abs(integrator.twist)) < 1e-12


def test_rotation_about_a_fixed_axis_is_exact():
    axis = np.array([0.3, -0.4, 0.866])
    axis /= np.linalg.norm(axis)
    integrator = ReferenceIntegrator(ReferenceIntegratorConfig(1e-3), np.zeros(3))
    steps = 500
    for _ in range(steps):
        integrator.step(np.concatenate([np.zeros(3), 2.0 * axis]))
    time = steps * 1e-3
    np.testing.assert_allclose(integrator.rotation, pin.exp3(axis * time ** 2), atol=1e-12)
    np.testing.assert_allclose(integrator.twist[3:], 2.0 * axis * time, atol=1e-12)


def test_anchor_pulls_drift_back_without_overshoot():
    anchor = DesiredState(np.array([0.0, 0.0, 1.0]), np.eye(3))
    config = ReferenceIntegratorConfig(1e-3, anchor_frequency=2.0)
    integrator = ReferenceIntegrator(config, np.array([0.0, 0.0, 1.05]))
    heights = []
    for _ in range(5000):
        integrator.step(np.zeros(6), anchor)
        heights.append(integrator.position[2])
    heights = np.array(heights) - 1.0
    # Critically damped from rest at 5 cm: h(t) = 0.05 (1 + w t) exp(-w t).
    time = np.arange(1, 5001) * 1e-3
    analytic = 0.05 * (1.0 + 2.0 * time) * np.exp(-2.0 * time)
    # The loop is discretised at h = 1 ms: first-order error of order w h = 0.2 % of 5 cm.
    np.testing.assert_allclose(heights, analytic, atol=0.05 * 2.0 * 1e-3)
    assert np.min(heights) > 0.0  # no overshoot
