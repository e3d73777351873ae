"""The reference between its samples: closed forms, the integrator, the profiles, lockstep."""

import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp

from parallel_platform.control import DesiredState
from parallel_platform.driving.profiles import make_profile
from parallel_platform.reference import ReferenceIntegrator, ReferenceIntegratorConfig
from parallel_platform.reference_sampling import (EXTRAPOLATION_LIMIT, hold_between,
                                                  reference_at, ReferenceSamples)
from parallel_platform.trajectories import acceleration_trajectory


def _rotation_z(angle):
    """Rotation about base z by ``angle`` [rad], written out (REP 103: counter-clockwise)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_constant_acceleration_about_a_fixed_axis_is_the_closed_form():
    """p0 + v0 t + a t^2 / 2 and Rz(theta0 + w0 t + alpha t^2 / 2), numbers written out."""
    sample = DesiredState(np.array([0.01, -0.02, 0.30]), _rotation_z(0.1),
                          np.array([0.2, 0.0, -0.1, 0.0, 0.0, 0.5]),
                          np.array([1.0, -2.0, 3.0, 0.0, 0.0, -4.0]))
    t = 0.003
    later = reference_at(sample, t)
    np.testing.assert_allclose(later.position, [0.01 + 0.2 * t + 0.5 * t * t,
                                                -0.02 - 1.0 * t * t,
                                                0.30 - 0.1 * t + 1.5 * t * t], atol=1e-15)
    np.testing.assert_allclose(later.rotation, _rotation_z(0.1 + 0.5 * t - 2.0 * t * t),
                               atol=1e-15)
    np.testing.assert_allclose(later.twist, [0.2 + t, -2.0 * t, -0.1 + 3.0 * t, 0.0, 0.0,
                                             0.5 - 4.0 * t], atol=1e-15)
    np.testing.assert_array_equal(later.acceleration, sample.acceleration)
    assert reference_at(sample, 0.0) is sample and reference_at(sample, -1.0) is sample


def test_rotation_about_a_tilted_fixed_axis_against_the_ode():
    """dR/dt = [w(t)]x R with w = w0 + alpha t on one axis, integrated by scipy."""
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    start = pin.exp3(np.array([0.2, 0.1, -0.3]))
    sample = DesiredState(np.zeros(3), start, np.concatenate([np.zeros(3), 0.8 * axis]),
                          np.concatenate([np.zeros(3), -3.0 * axis]))
    t = 0.05

    def derivative(time, flat):
        omega = (0.8 - 3.0 * time) * axis
        return (pin.skew(omega) @ flat.reshape(3, 3)).ravel()
    solution = solve_ivp(derivative, (0.0, t), start.ravel(), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(reference_at(sample, t).rotation,
                               solution.y[:, -1].reshape(3, 3), atol=1e-10)


def test_one_step_is_the_integrators_many_steps():
    """The reference integrator stepped k times at h with the acceleration held."""
    acceleration = np.array([0.5, -1.0, 5.0, 0.0, 0.3, 0.0])
    integrator = ReferenceIntegrator(ReferenceIntegratorConfig(0.001), [0.0, 0.0, 0.3])
    integrator.reset([0.0, 0.0, 0.3], twist=np.array([0.1, 0.0, -0.2, 0.0, 0.4, 0.0]))
    sample = integrator.state(acceleration)
    for _ in range(4):
        integrator.step(acceleration)
    later = reference_at(sample, 0.004)
    np.testing.assert_allclose(later.position, integrator.position, atol=1e-14)
    np.testing.assert_allclose(later.rotation, integrator.rotation, atol=1e-14)
    np.testing.assert_allclose(later.twist, integrator.twist, atol=1e-14)


def test_past_the_limit_the_reference_rests_where_it_got_to():
    sample = DesiredState(np.zeros(3), np.eye(3), np.array([1.0, 0, 0, 0, 0, 0]),
                          np.array([2.0, 0, 0, 0, 0, 0]))
    edge = reference_at(sample, EXTRAPOLATION_LIMIT)
    late = reference_at(sample, 10.0)
    np.testing.assert_allclose(late.position, [EXTRAPOLATION_LIMIT + EXTRAPOLATION_LIMIT ** 2,
                                               0.0, 0.0])
    np.testing.assert_array_equal(late.position, edge.position)
    assert not np.any(late.twist) and not np.any(late.acceleration)


def test_a_held_staircase_at_250_hz_is_the_1_khz_trajectory_of_it():
    """Samples of a piecewise-constant acceleration at 250 Hz, carried on to 1 kHz, are the
    exact 1 kHz integral of the same staircase (the closed form of a zero-order hold)."""
    rng = np.random.default_rng(19)
    coarse = rng.uniform(-5.0, 5.0, (60, 6))
    coarse[:, 3:] *= 0.2
    samples = acceleration_trajectory(coarse, 250.0, [0.0, 0.0, 0.3])
    fine = acceleration_trajectory(np.repeat(coarse, 4, axis=0), 1000.0, [0.0, 0.0, 0.3])
    held = hold_between([samples.state(index) for index in range(len(samples))], 0.004, 4)
    assert len(held) == len(fine)
    np.testing.assert_array_equal(np.array([state.acceleration for state in held]),
                                  fine.acceleration)
    np.testing.assert_allclose(np.array([state.position for state in held]), fine.position,
                               atol=1e-12)
    np.testing.assert_allclose(np.array([state.twist for state in held]), fine.twist,
                               atol=1e-12)
    # Rotations: the fine trajectory turns about changing axes, one increment per 1 ms, the
    # held one per sample; they agree to the second order of the 4 ms increment.
    error = max(np.linalg.norm(pin.log3(a.rotation.T @ b)) for a, b in zip(held, fine.rotation))
    assert error < 1e-4


def test_the_seed_steps_at_250_hz_keep_their_edges_at_1_khz(platform):
    """The steps and the rests of the loop are the same 1 kHz reference at either rate: the
    edges fall on the 4 ms samples and the lead-in ends at the same pose at rest."""
    coarse = make_profile('seed_steps', platform.home_position, 250.0)
    fine = make_profile('seed_steps', platform.home_position, 1000.0)
    loop = coarse.loop
    held = hold_between([loop.state(index) for index in range(len(loop))], 0.004, 4)
    assert len(held) == len(fine.loop)
    np.testing.assert_array_equal(np.array([state.acceleration for state in held]),
                                  fine.loop.acceleration)
    np.testing.assert_allclose(np.array([state.position for state in held]),
                               fine.loop.position, atol=1e-12)
    # The lead-in's one-period sine, a 4 ms staircase instead of 1 ms: within 2 % of its peak.
    lead = hold_between([coarse.lead.state(index) for index in range(len(coarse.lead))],
                        0.004, 4)
    difference = np.array([state.acceleration[2] for state in lead]) \
        - fine.lead.acceleration[:, 2]
    peak = np.max(np.abs(fine.lead.acceleration[:, 2]))
    assert 0.0 < np.max(np.abs(difference)) < 0.02 * peak


def _state(heave, velocity=0.0, acceleration=0.0):
    return DesiredState(np.array([0.0, 0.0, heave]), np.eye(3),
                        np.array([0.0, 0.0, velocity, 0.0, 0.0, 0.0]),
                        np.array([0.0, 0.0, acceleration, 0.0, 0.0, 0.0]))


def test_samples_cover_a_stamp_once_one_at_or_after_it_is_in():
    """Lockstep's rule: a sample at or after the stamp proves every one up to it is in."""
    samples = ReferenceSamples(capacity=3)
    assert samples.at(0) is None and not samples.covers(0)
    samples.add(20_000_000, _state(0.3, 0.1, 1.0))
    # A late joiner: the stamps before its first sample get that sample's pose at rest.
    assert samples.covers(5_000_000)
    early = samples.at(5_000_000)
    np.testing.assert_array_equal(early.position, [0.0, 0.0, 0.3])
    assert not np.any(early.twist) and not np.any(early.acceleration)
    assert not samples.covers(21_000_000)
    later = samples.at(21_000_000)
    assert later.position[2] == pytest.approx(0.3 + 0.1e-3 + 0.5e-6, abs=1e-15)
    for stamp in (40_000_000, 60_000_000, 80_000_000):
        samples.add(stamp, _state(stamp * 1e-9))
    assert samples.stamps == [40_000_000, 60_000_000, 80_000_000]
    assert samples.at(80_000_000 + int(0.5e9)).position[2] == pytest.approx(0.08)
    assert samples.held == 1
