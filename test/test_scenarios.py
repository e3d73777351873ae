"""Scenario files: built-ins, interpolation, CSV and YAML, errors that name file and row."""

import numpy as np
import pytest

from parallel_platform.driving import scenarios
from parallel_platform.driving.scenarios import load_scenario, ScenarioError


@pytest.mark.parametrize('name', scenarios.BUILT_IN)
def test_built_in_scenarios_load_and_start_and_end_at_rest(name):
    scenario = scenarios.load_built_in(name)
    assert scenario.name == name and scenario.duration > 2.0
    for time in (0.0, scenario.duration, scenario.duration + 5.0):
        motion = scenario.sample(time)
        np.testing.assert_allclose(motion.specific_force, [0.0, 0.0, 9.80665], atol=1e-3)
        np.testing.assert_allclose(motion.angular_velocity, 0.0, atol=1e-3)


def test_sample_interpolates_linearly_or_holds(tmp_path):
    path = tmp_path / 'two.yaml'
    path.write_text('scenario:\n  name: two\n  samples:\n'
                    '    - [0.0, 0, 0, 9.81, 0, 0, 0]\n'
                    '    - [1.0, 2, -4, 9.81, 0.2, 0, -1]\n')
    scenario = load_scenario(path)
    motion = scenario.sample(0.25)
    np.testing.assert_allclose(motion.specific_force, [0.5, -1.0, 9.81])
    np.testing.assert_allclose(motion.angular_velocity, [0.05, 0.0, -0.25])
    held = scenarios.scenario_from_rows([[0, 0, 0, 9.81, 0, 0, 0], [1, 2, 0, 9.81, 0, 0, 0]],
                                        'held', interpolation='previous')
    assert held.sample(0.99).specific_force[0] == 0.0
    assert held.sample(1.0).specific_force[0] == 2.0
    time, force, rate = scenario.resample(0.25)
    np.testing.assert_allclose(time, [0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(force[:, 1], [0.0, -1.0, -2.0, -3.0, -4.0])
    assert rate.shape == (5, 3)


def test_csv_scenario(tmp_path):
    path = tmp_path / 'pull.csv'
    path.write_text('# a recorded pull-away\n' + ','.join(scenarios.CSV_COLUMNS) + '\n'
                    '0.0,0,0,9.81,0,0,0\n0.5,3.0,0,9.81,0,0.01,0\n')
    scenario = load_scenario(path)
    assert scenario.name == 'pull'
    np.testing.assert_allclose(scenario.sample(0.5).specific_force, [3.0, 0.0, 9.81])


@pytest.mark.parametrize('suffix, text, message', [
    ('.csv', 'time,fx\n0,0\n', 'line 1: expected the header'),
    ('.csv', ','.join(scenarios.CSV_COLUMNS) + '\n0,0,0,9.81,0,0,0\n1,0,0,x,0,0,0\n',
     'line 3: could not convert'),
    ('.csv', ','.join(scenarios.CSV_COLUMNS) + '\n0,0,0,9.81,0,0,0\n1,0,0\n',
     'line 3: expected 7 values, got 3'),
    ('.yaml', 'scenario:\n  samples:\n    - [0, 0, 0, 9.81, 0, 0, 0]\n'
     '    - [0, 0, 0, 9.81, 0, 0, 0]\n', 'samples[1].time: must be greater than'),
    ('.yaml', 'scenario:\n  samples:\n    - [0, 0, 0, 9.81, 0, 0, 0]\n'
     '    - [1, 0, .nan, 9.81, 0, 0, 0]\n', 'samples[1].specific_force_y: expected a finite'),
    ('.yaml', 'scenario:\n  samples:\n    - [0, 0, 0, 9.81, 0, 0]\n', 'at least two rows'),
    ('.yaml', 'scenario:\n  sample: []\n', 'scenario.sample: unknown key'),
    ('.yaml', 'scenario:\n  interpolation: cubic\n  samples: []\n', 'interpolation'),
    ('.yaml', 'scenario: [\n', 'not valid YAML'),
    ('.txt', '', 'unknown scenario file type'),
])
def test_malformed_files_are_named(tmp_path, suffix, text, message):
    path = tmp_path / f'bad{suffix}'
    path.write_text(text)
    with pytest.raises(ScenarioError) as error:
        load_scenario(path)
    assert str(path) in str(error.value) and message in str(error.value)


def test_unknown_built_in_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match='no built-in scenario'):
        scenarios.load_built_in('moon_landing')
    with pytest.raises(ScenarioError, match='cannot read'):
        load_scenario(tmp_path / 'missing.yaml')
    assert scenarios.resolve_scenario('brake').name == 'brake'
