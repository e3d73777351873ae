"""Kinematics of the platform: closed form against Pinocchio chains and finite differences."""

import itertools

import numpy as np
import pinocchio as pin
import pytest

from parallel_platform.dynamics import build_leg_chains
from parallel_platform.kinematics import KinematicsError, PlatformKinematics, retract
from parallel_platform.leg_chain import LOCAL_WORLD_ALIGNED


@pytest.fixture(scope='module')
def kinematics(platform):
    return PlatformKinematics(platform)


@pytest.fixture(scope='module')
def legs(platform, kinematics):
    return build_leg_chains(platform, kinematics)


def random_pose(platform, rng):
    position = platform.home_position + rng.uniform(-1.0, 1.0, 3) * platform.workspace_translation
    rotation = pin.exp3(rng.uniform(-1.0, 1.0, 3) * platform.workspace_rotation)
    return position, rotation


def pose_difference(first, second):
    """[p1 - p2, log(R1 R2^T)]: a base-frame twist increment."""
    return np.concatenate([first[0] - second[0], pin.log3(first[1] @ second[1].T)])


def test_forward_kinematics_inverts_inverse_kinematics(platform, kinematics):
    rng = np.random.default_rng(1)
    for _ in range(50):
        position, rotation = random_pose(platform, rng)
        angles = kinematics.crank_angles(position, rotation)
        found_position, found_rotation, _, iterations = kinematics.forward_kinematics(
            angles, platform.home_position, np.eye(3))
        assert np.max(np.abs(found_position - position)) < 1e-10
        assert np.max(np.abs(found_rotation - rotation)) < 1e-10
        assert iterations <= 8


def test_leg_chains_reach_the_pose_their_configuration_was_solved_for(platform, legs):
    rng = np.random.default_rng(2)
    for _ in range(20):
        pose = random_pose(platform, rng)
        for leg in legs:
            q = leg.configuration(*pose)
            assert np.max(np.abs(pose_difference(leg.endplate_pose(q), pose))) < 1e-12


def test_leg_jacobian_matches_finite_differences(platform, legs):
    rng = np.random.default_rng(3)
    h = 1e-6
    for leg in legs:
        q = leg.configuration(*random_pose(platform, rng))
        numeric = np.zeros((6, 6))
        for k in range(6):
            step = np.zeros(6)
            step[k] = h
            numeric[:, k] = pose_difference(
                leg.endplate_pose(pin.integrate(leg.model, q, step)),
                leg.endplate_pose(pin.integrate(leg.model, q, -step))) / (2 * h)
        np.testing.assert_allclose(leg.endplate_jacobian(q), numeric, atol=1e-8)


def test_actuator_jacobian_matches_finite_differences_and_the_leg_chains(
        platform, kinematics, legs):
    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(10):
        position, rotation = random_pose(platform, rng)
        analytic = kinematics.actuator_jacobian(position, rotation)
        numeric = np.column_stack([
            (kinematics.crank_angles(*retract(position, rotation, h * unit))
             - kinematics.crank_angles(*retract(position, rotation, -h * unit))) / (2 * h)
            for unit in np.eye(6)])
        np.testing.assert_allclose(analytic, numeric, atol=1e-7)
        # S gathered from the G_i rows of the actuated joints (seed step 4).
        gathered = np.array([np.linalg.inv(leg.endplate_jacobian(leg.configuration(
            position, rotation)))[0] for leg in legs])
        np.testing.assert_allclose(gathered, analytic, atol=1e-10)


def test_drift_term_matches_finite_differences(platform, legs):
    """dJ/dt theta_dot: the classical acceleration at zero joint acceleration."""
    rng = np.random.default_rng(5)
    h = 1e-5
    for leg in legs:
        q = leg.configuration(*random_pose(platform, rng))
        velocity = rng.normal(0.0, 1.0, 6)
        model, data = leg.model, leg.data

        def twist(time):
            qt = pin.integrate(model, q, velocity * time)
            return leg.endplate_jacobian(qt) @ velocity

        pin.forwardKinematics(model, data, q, velocity, np.zeros(6))
        drift = pin.getFrameClassicalAcceleration(model, data, leg.endplate_frame,
                                                  LOCAL_WORLD_ALIGNED).vector
        np.testing.assert_allclose(drift, (twist(h) - twist(-h)) / (2 * h), atol=1e-6)


def test_forward_kinematics_fails_clearly(platform, kinematics):
    angles = kinematics.crank_angles(platform.home_position + np.array([0.1, 0.0, 0.1]),
                                     np.eye(3))
    with pytest.raises(KinematicsError, match='did not converge in 1 iterations'):
        kinematics.forward_kinematics(angles, platform.home_position, np.eye(3),
                                      max_iterations=1)
    with pytest.raises(KinematicsError):
        kinematics.forward_kinematics(np.full(6, 3.0), platform.home_position, np.eye(3))


def workspace_poses(platform, levels=3):
    """Every combination of the six axes at -max, 0 and +max: the workspace box corners."""
    span = np.linspace(-1.0, 1.0, levels)
    for combination in itertools.product(span, repeat=6):
        combination = np.array(combination)
        position = platform.home_position + combination[:3] * platform.workspace_translation
        roll, pitch, yaw = combination[3:] * platform.workspace_rotation
        rotation = pin.rpy.rpyToMatrix(roll, pitch, yaw)
        yield position, rotation


def test_workspace_has_no_singularity_and_respects_joint_limits(platform, kinematics, legs):
    lower, upper = platform.actuator.angle_limits
    worst_condition = worst_angle = 0.0
    for position, rotation in workspace_poses(platform):
        angles = kinematics.crank_angles(position, rotation)
        assert np.all((lower < angles) & (angles < upper))
        worst_angle = max(worst_angle, np.max(np.abs(angles)))
        jacobian = kinematics.actuator_jacobian(position, rotation, angles)
        worst_condition = max(worst_condition, np.linalg.cond(jacobian))
        for leg in legs:
            leg.configuration(position, rotation)  # raises near a universal-joint singularity
    # Reported in the README (workspace section): 9.0 at worst (measured 8.976),
    # 4.1 at home; the earlier near-radial layout had 24.7 and 11.6.
    assert 8.9 < worst_condition < 9.05, worst_condition
    home = np.linalg.cond(kinematics.actuator_jacobian(platform.home_position, np.eye(3)))
    assert 4.05 < home < 4.15, home
    # README: crank angles within +-72 deg (measured 71.7).
    assert 71.5 < np.rad2deg(worst_angle) < 72.0
