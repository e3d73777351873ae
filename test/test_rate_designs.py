"""The per-rate design files (config/acceleration_feedback_<rate>hz.yaml): J by state space,
the closed loop by the linearisation, and the file each rate loads."""

import control
import numpy as np
import pytest

from hinf_accel import full_loop, rates, two_dof
from hinf_accel.design_file import (default_design_path, design_path_for_rate, load_design,
                                    rate_design_name)
from hinf_accel.identification import ModelParameters
from hinf_accel.weights import ComplementaryWeight, SensitivityWeight
from hinf_reference import state_space_cost
from platform_apps.loop_stability import plant_at_rate

RATES = (500.0, 250.0)


def _stages(rate):
    design = load_design(default_design_path().parent / rate_design_name(rate))
    assert design.dt == pytest.approx(1.0 / rate, rel=1e-12)
    return design


@pytest.mark.parametrize('rate', RATES)
def test_each_rate_loads_its_own_design(rate):
    path = design_path_for_rate(rate)
    assert path.name == rate_design_name(rate)
    assert load_design(path).dt == pytest.approx(1.0 / rate, rel=1e-12)
    assert design_path_for_rate(1000.0) == default_design_path()
    assert load_design(default_design_path()).dt == pytest.approx(1e-3, rel=1e-12)


@pytest.mark.parametrize('rate', RATES)
def test_cost_below_one_by_state_space(rate):
    """J of eq. (8) of every stage rebuilt from the file (model, weights, K), AB13DD and the
    level-set iteration, as for the 1 kHz design."""
    _, _, options = rates.scaled_settings(rate)
    designed = 0
    for chain in _stages(rate).axes:
        for stage in chain:
            raw = stage.raw
            fields = raw['model']
            model = ModelParameters(fields['gain'], fields['natural_frequency'],
                                    fields['damping_ratio'], fields['lag_time_constant'],
                                    int(fields['delay_samples'])).transfer_function()
            complementary = dict(raw['weights']['complementary'])
            complementary['zero_frequencies'] = tuple(complementary['zero_frequencies'])
            w_t = ComplementaryWeight(**complementary).transfer_function()
            w_s = SensitivityWeight(**raw['weights']['sensitivity']).transfer_function()
            feedback = raw['controller']['feedback']
            controller = control.ss(*(np.array(feedback[key], dtype=float)
                                      for key in ('A', 'B', 'C', 'D')))
            sensor = two_dof.sensor_filter(raw['sensor_filter_pole'])
            slicot, level_set, poles = state_space_cost(model, controller, w_t, w_s, sensor)
            assert np.max(poles.real) < 0.0
            assert level_set == pytest.approx(slicot, rel=1e-7)
            assert slicot < 1.0
            assert raw['sweep_norm'] == pytest.approx(slicot, rel=1e-3)
            # G_D and the fixed filters scaled with the rate (hinf_accel.rates).
            assert raw['desired_bandwidth'] <= options.desired_bandwidth + 1e-9
            assert raw['sensor_filter_pole'] == pytest.approx(options.filter_pole)
            assert raw['feedforward_frequency'] == pytest.approx(options.feedforward_frequency)
            designed += 1
    assert designed >= 3


@pytest.mark.parametrize('rate', RATES)
def test_the_loop_at_the_rate_is_stable(rate):
    design = _stages(rate)
    parts = full_loop.loop_parts(plant_at_rate(rate))
    assert parts.period == pytest.approx(1.0 / rate)
    loop = full_loop.assemble(parts, [[stage.discrete for stage in chain]
                                      for chain in design.axes])
    assert loop.spectral_radius < 1.0
    assert full_loop.assemble(parts).spectral_radius < 1.0
