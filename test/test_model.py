"""Platform YAML loading: values land where they should, bad fields are named."""

import copy

import numpy as np
import pytest
import yaml

from parallel_platform.config import ConfigError, default_config_dir
from parallel_platform.model import load_platform, platform_from_dict


@pytest.fixture(scope='module')
def document():
    return yaml.safe_load((default_config_dir() / 'platform.yaml').read_text())


def test_default_platform_is_a_driving_simulator(document):
    platform = platform_from_dict(document)
    assert len(platform.legs) == 6
    assert platform.payload.mass == pytest.approx(70.0)
    assert platform.moving_platform.mass == pytest.approx(120.0)
    assert platform.workspace_translation >= 0.15
    assert np.rad2deg(platform.workspace_rotation) == pytest.approx(15.0)
    for leg in platform.legs:
        assert abs(leg.axis @ leg.crank_zero_direction) < 1e-12


def test_combined_inertia_uses_the_parallel_axis_theorem(document):
    platform = platform_from_dict(document)
    moving = platform.moving_platform
    # Payload 0.45 m above the endplate origin: com at 70 * 0.45 / 120 m.
    assert moving.center_of_mass[2] == pytest.approx(70.0 * 0.45 / 120.0)
    lever_endplate, lever_payload = moving.center_of_mass[2], 0.45 - moving.center_of_mass[2]
    expected_ixx = 4.5 + 50.0 * lever_endplate ** 2 + 6.0 + 70.0 * lever_payload ** 2
    assert moving.rotational_inertia[0, 0] == pytest.approx(expected_ixx)


@pytest.mark.parametrize('path, value, message', [
    (('legs', 2, 'axis'), [1.0, 0.0], r'platform\.legs\[2\]\.axis: expected a list of 3'),
    (('legs', 0, 'pivot', 1), 'x', r'platform\.legs\[0\]\.pivot\[1\]: expected a number'),
    (('legs', 4, 'crank_zero_direction'), [0.0, 0.0, 0.0],
     r'platform\.legs\[4\]\.crank_zero_direction'),
    (('crank', 'length'), -0.6, r'platform\.crank\.length: must be > 0'),
    (('rod', 'mass'), None, r'platform\.rod\.mass: expected a finite number'),
    (('payload', 'inertia'), [1.0, 1.0, 5.0, 0.0, 0.0, 0.0],
     r'platform\.payload\.inertia: violates the triangle inequality'),
    (('actuator', 'angle_limits_deg'), [80.0, -80.0], r'platform\.actuator\.angle_limits_deg'),
    (('rod', 'length'), 5.0, r'platform\.legs\[0\]: home pose not reachable'),
    (('gravity',), [0.0, 0.0, float('nan')], r'platform\.gravity\[2\]: must be finite'),
])
def test_bad_field_is_named(document, path, value, message):
    broken = copy.deepcopy(document)
    node = broken['platform']
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(ConfigError, match=message):
        platform_from_dict(broken)


def test_missing_section_and_unreadable_file(document, tmp_path):
    broken = copy.deepcopy(document)
    del broken['platform']['actuator']
    with pytest.raises(ConfigError, match=r'platform\.actuator: missing'):
        platform_from_dict(broken)
    path = tmp_path / 'bad.yaml'
    path.write_text('platform: [unclosed')
    with pytest.raises(ConfigError, match='bad.yaml'):
        load_platform(path)
