"""Resolved acceleration control (eq. 2-3) and reference checks."""

import numpy as np
import pinocchio as pin
import pytest
import yaml

from parallel_platform.config import default_config_dir
from parallel_platform.control import (check_reference, ControlGains, DesiredState,
                                       JointPDController, pose_error,
                                       ReferenceRejected, ResolvedAccelerationController)
from platform_reference import ReferencePlatform

PERIOD = 1e-3


def test_pose_error_is_the_rotation_vector_on_so3(platform):
    rotation_vector = np.array([0.2, -0.1, 0.25])
    actual = pin.exp3(np.array([0.05, 0.1, -0.3]))
    desired = pin.exp3(rotation_vector) @ actual
    error = pose_error(platform.home_position, desired, platform.home_position, actual)
    np.testing.assert_allclose(error[3:], rotation_vector, atol=1e-12)
    np.testing.assert_allclose(error[:3], 0.0)


def test_endplate_velocity_from_differentiated_encoders(platform):
    """Eq. 2: x_dot_E = S^-1 theta_dot_1 with theta_dot_1 by backward difference."""
    controller = ResolvedAccelerationController(platform, ControlGains.uniform(25.0), PERIOD)
    twist = np.array([0.1, -0.05, 0.2, 0.3, -0.2, 0.1])
    position, rotation = platform.home_position, np.eye(3)
    kinematics = controller.kinematics
    controller.reset(kinematics.crank_angles(position, rotation))
    for step in range(1, 4):
        position_t = platform.home_position + twist[:3] * step * PERIOD
        rotation_t = pin.exp3(twist[3:] * step * PERIOD)
        reference = DesiredState(position_t, rotation_t)
        output = controller.update(kinematics.crank_angles(position_t, rotation_t), reference)
    np.testing.assert_allclose(output.position, position_t, atol=1e-10)
    # A backward difference along a constant twist is exact to second order.
    np.testing.assert_allclose(output.twist, twist, rtol=2e-3, atol=1e-5)


def test_on_the_reference_the_command_is_the_reference_acceleration(platform):
    controller = ResolvedAccelerationController(platform, ControlGains.uniform(25.0), PERIOD)
    position = platform.home_position + np.array([0.02, 0.0, -0.03])
    rotation = pin.exp3(np.array([0.0, 0.05, 0.0]))
    controller.reset(controller.kinematics.crank_angles(position, rotation), position, rotation)
    acceleration = np.array([1.0, -2.0, 3.0, 0.5, 0.0, -0.5])
    command = controller.commanded_acceleration(
        DesiredState(position, rotation, np.zeros(6), acceleration))
    np.testing.assert_allclose(command, acceleration, atol=1e-9)
    # A pure position error is fed back with K_P.
    command = controller.commanded_acceleration(
        DesiredState(position + np.array([0.0, 0.0, 0.01]), rotation))
    assert command[2] == pytest.approx(25.0 ** 2 * 0.01, rel=1e-9)


def test_pd_controller_holds_home_with_gravity_torques(platform):
    controller = JointPDController(platform, ControlGains.uniform(25.0), PERIOD)
    home = controller.kinematics.crank_angles(platform.home_position, np.eye(3))
    controller.reset(home)
    output = controller.update(home, DesiredState(platform.home_position, np.eye(3)))
    np.testing.assert_allclose(output.actuator_torques, controller.gravity_torques)
    assert np.all(controller.joint_inertia > platform.actuator.rotor_inertia)
    # The gravity torques themselves, against statics by virtual work computed
    # from config/platform.yaml with plain numpy (test/platform_reference.py).
    document = yaml.safe_load((default_config_dir() / 'platform.yaml').read_text())
    np.testing.assert_allclose(controller.gravity_torques,
                               ReferencePlatform(document).static_torques(), rtol=1e-7)


@pytest.mark.parametrize('offset, rotation, reason', [
    (np.array([0.0, 0.0, np.nan]), np.eye(3), 'non-finite'),
    (np.zeros(3), 2.0 * np.eye(3), 'not a rotation'),
    (np.array([0.3, 0.0, 0.0]), np.eye(3), 'outside the workspace'),
    (np.zeros(3), pin.exp3(np.array([0.0, 0.0, 1.0])), 'orientation is outside'),
])
def test_bad_references_are_rejected(platform, offset, rotation, reason):
    """``offset`` is the reference position relative to home [m]."""
    reference = DesiredState(platform.home_position + offset, rotation)
    with pytest.raises(ReferenceRejected, match=reason):
        check_reference(platform, reference)
