"""The README's statics and model figures against references that share no code with them.

* The loaded model against ``config/platform.yaml`` read directly with PyYAML.
* Torques at rest (gravity alone, and the README's 2 g heave) against
  :mod:`platform_reference`: closed-form leg kinematics and virtual power in
  plain numpy from the YAML's masses, not through Pinocchio or the package.
* The README's figures, with bounds near what they state: a 5 % heavier
  crank, a wrong payload or a mis-read inertia cannot pass.
"""

import numpy as np
import pytest
import yaml

from parallel_platform.config import default_config_dir
from parallel_platform.dynamics import VirtualCutInverseDynamics
from platform_reference import ReferencePlatform

GRAVITY = 9.81
#: Half ranges of the workspace box: 0.15 m and 15 deg.
WORKSPACE = np.array([0.15, 0.15, 0.15, 0.26, 0.26, 0.26])


@pytest.fixture(scope='module')
def document():
    return yaml.safe_load((default_config_dir() / 'platform.yaml').read_text())


@pytest.fixture(scope='module')
def reference(document):
    return ReferencePlatform(document)


@pytest.fixture(scope='module')
def dynamics(platform):
    return VirtualCutInverseDynamics(platform)


def _matrix(moments):
    ixx, iyy, izz, ixy, ixz, iyz = moments
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def test_loaded_model_is_the_yaml(document, platform):
    root = document['platform']
    for name in ('crank', 'rod', 'endplate', 'payload'):
        body = getattr(platform, name)
        assert body.mass == root[name]['mass'], name
        np.testing.assert_array_equal(body.center_of_mass, root[name]['center_of_mass'])
        np.testing.assert_array_equal(body.rotational_inertia, _matrix(root[name]['inertia']))
    assert platform.crank_length == root['crank']['length']
    assert platform.rod_length == root['rod']['length']
    np.testing.assert_array_equal(platform.gravity, root['gravity'])
    np.testing.assert_array_equal(platform.home_position, root['home_position'])
    actuator = root['actuator']
    assert platform.actuator.torque_limit == actuator['torque_limit']
    assert platform.actuator.velocity_limit == actuator['velocity_limit']
    assert platform.actuator.rotor_inertia == actuator['rotor_inertia']
    np.testing.assert_allclose(np.rad2deg(platform.actuator.angle_limits),
                               actuator['angle_limits_deg'], rtol=1e-15)
    assert platform.workspace_translation == root['workspace']['translation']
    assert np.rad2deg(platform.workspace_rotation) == pytest.approx(
        root['workspace']['rotation_deg'], rel=1e-15)
    assert len(platform.legs) == len(root['legs'])
    for leg, node in zip(platform.legs, root['legs']):
        np.testing.assert_array_equal(leg.pivot, node['pivot'])
        np.testing.assert_array_equal(leg.endplate_joint, node['endplate_joint'])
        # Directions are normalised on loading (the YAML gives six digits).
        pairs = ((leg.axis, 'axis'), (leg.crank_zero_direction, 'crank_zero_direction'))
        for direction, key in pairs:
            given = np.array(node[key])
            np.testing.assert_allclose(direction, given / np.linalg.norm(given), atol=1e-15)
    # The README's "120 kg moving mass with the 70 kg payload", crank 0.60 m, rod 1.10 m.
    assert platform.moving_platform.mass == 120.0 and platform.payload.mass == 70.0
    assert (platform.crank_length, platform.rod_length) == (0.6, 1.1)


def test_reference_kinematics_agree_with_the_package(platform, reference):
    from parallel_platform.kinematics import PlatformKinematics
    kinematics = PlatformKinematics(platform)
    rng = np.random.default_rng(13)
    offsets = [np.zeros(6)] + [rng.uniform(-1.0, 1.0, 6) * WORKSPACE for _ in range(5)]
    for offset in offsets:
        position, rotation = reference.pose(offset)
        np.testing.assert_allclose(kinematics.crank_angles(position, rotation),
                                   reference.crank_angles(offset), atol=1e-12)
        np.testing.assert_allclose(kinematics.actuator_jacobian(position, rotation),
                                   reference.actuator_jacobian(offset), atol=1e-7)


def test_static_torques_at_home_by_virtual_work(platform, reference, dynamics):
    home = (platform.home_position, np.eye(3), np.zeros(6), np.zeros(6))
    torques = dynamics.actuator_torques(*home).actuator_torques
    expected = reference.static_torques()
    np.testing.assert_allclose(torques, expected, rtol=1e-7)
    # 146.5 N m per actuator, alternating in sign with the crank directions.
    np.testing.assert_allclose(np.abs(expected), 146.475, atol=0.005)
    # Lower bound: the moving platform's weight (1177 N) shared by six cranks
    # through S^-T, the legs' weight on top.
    moving_only = np.linalg.solve(reference.actuator_jacobian().T,
                                  [0.0, 0.0, 120.0 * GRAVITY, 0.0, 0.0, 0.0])
    assert np.all(np.abs(expected) > np.abs(moving_only))


def test_static_torques_away_from_home(platform, reference, dynamics):
    rng = np.random.default_rng(7)
    for _ in range(6):
        offset = rng.uniform(-1.0, 1.0, 6) * WORKSPACE
        position, rotation = reference.pose(offset)
        torques = dynamics.actuator_torques(position, rotation, np.zeros(6),
                                            np.zeros(6)).actuator_torques
        np.testing.assert_allclose(torques, reference.static_torques(offset), rtol=1e-7)


def test_rest_dynamics_against_virtual_power(platform, reference, dynamics):
    """Inertia of every body and the motors, at rest (no velocity terms), random poses."""
    rng = np.random.default_rng(8)
    for _ in range(6):
        offset = rng.uniform(-1.0, 1.0, 6) * WORKSPACE
        acceleration = rng.normal(0.0, 5.0, 6)
        position, rotation = reference.pose(offset)
        torques = dynamics.actuator_torques(position, rotation, np.zeros(6),
                                            acceleration).actuator_torques
        expected, _ = reference.torques_at_rest(acceleration, offset)
        np.testing.assert_allclose(torques, expected, rtol=1e-7,
                                   atol=1e-7 * np.max(np.abs(expected)))


def test_readme_2g_heave_figures(platform, reference, dynamics):
    """README, Workspace: 2 g of heave at home needs 1118 N m, 688 N m of it the rotors."""
    heave = np.array([0.0, 0.0, 2.0 * GRAVITY, 0.0, 0.0, 0.0])
    torques = dynamics.actuator_torques(platform.home_position, np.eye(3), np.zeros(6),
                                        heave).actuator_torques
    expected, rotor = reference.torques_at_rest(heave)
    np.testing.assert_allclose(torques, expected, rtol=1e-7)
    assert np.max(np.abs(expected)) == pytest.approx(1117.9, abs=0.05)
    assert np.max(np.abs(rotor)) == pytest.approx(687.6, abs=0.05)
    assert np.max(np.abs(expected)) < platform.actuator.torque_limit
