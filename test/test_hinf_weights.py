"""Tests of the data-derived weighting functions."""

import control
import numpy as np
import pytest

from hinf_accel import identification, mseq, weights
from hinf_accel.frequency import log_grid, response
from hinf_accel.synthetic import AxisTruth, SyntheticPlatform

DT = 1e-3


def _identify(truth, noise_std, samples=60000, seed=2):
    u = mseq.excitation(samples, amplitude=1.0, hold_samples=4)
    y = SyntheticPlatform([truth], DT, 1, noise_std, seed=seed).run(u[:, np.newaxis])[:, 0]
    return identification.identify_third_order(u, y, DT)


@pytest.fixture(scope='module', params=[None, 700.0], ids=['plain', 'extra_mode'])
def case(request):
    truth = AxisTruth(extra_mode_frequency=request.param)
    result = _identify(truth, 0.08)
    return truth, result, weights.complementary_weight(result)


def test_w_t_bounds_measured_error_everywhere_trusted(case):
    _, result, w_t = case
    omega, error, sigma = identification.relative_error(
        result, weights.WEIGHT_COHERENCE_THRESHOLD)
    inside = omega <= w_t.band_edge
    bound = w_t.margin * (error + w_t.confidence * sigma * (1.0 + error))
    magnitude = w_t.magnitude(omega[inside])
    assert np.all(magnitude >= bound[inside] * (1.0 - 1e-9))
    assert np.all(magnitude >= w_t.margin * error[inside] * (1.0 - 1e-9))
    # 100 % uncertainty from the end of the trusted band on.
    assert w_t.magnitude([w_t.band_edge])[0] >= 1.0 - 1e-9
    assert w_t.crossover_frequency() <= w_t.band_edge * (1.0 + 1e-9)


def test_w_t_bounds_the_true_model_error(case):
    truth, result, w_t = case
    omega = log_grid(1.0, w_t.band_edge, 100)
    true_error = np.abs(response(truth.transfer_function(), omega)
                        * np.exp(-1j * omega * 1.5 * DT)  # delay + zero-order hold
                        / response(result.model, omega) - 1.0)
    assert np.all(w_t.magnitude(omega) >= true_error)


def test_w_t_shape(case):
    _, _, w_t = case
    tf = w_t.transfer_function()
    assert np.all(tf.poles().real < 0) and np.all(tf.zeros().real < 0)
    omega = log_grid(1e-2, 1e5, 50)
    magnitude = w_t.magnitude(omega)
    assert np.all(np.diff(magnitude) >= -1e-12)
    assert magnitude[0] == pytest.approx(w_t.low_frequency_gain, rel=1e-3)
    assert magnitude[-1] == pytest.approx(w_t.high_frequency_gain, rel=1e-2)
    assert w_t.pole_frequency == pytest.approx(np.pi / DT)
    assert abs(w_t.magnitude([w_t.crossover_frequency()])[0] - 1.0) < 1e-6


@pytest.mark.parametrize('truth, noise_std, expected_order, least_gain', [
    # An unmodelled mode at 700 rad/s: the slope-2 weight more than triples the crossing.
    (AxisTruth(extra_mode_frequency=700.0), 0.08, 2, 3.0),
    # A plain axis whose best second-order crossing is 6.1 % above the first order's.
    (AxisTruth(), 0.2, 2, 1.0),
    # The same axis, other noise: second order only 3.2 % better, so first order kept.
    (AxisTruth(), 0.15, 1, None),
], ids=['pays', 'pays_barely', 'does_not_pay'])
def test_second_order_weight_only_when_it_pays(truth, noise_std, expected_order, least_gain):
    result = _identify(truth, noise_std)
    first = weights.complementary_weight(result, order=1)
    chosen = weights.complementary_weight(result, order=2)
    assert first.order == 1
    assert chosen.order == expected_order
    if expected_order == 2:
        assert chosen.crossover_frequency() > least_gain * first.crossover_frequency()
        assert len(chosen.zero_frequencies) == 2
    else:
        assert chosen == first


def test_sensitivity_weight_classic_form_and_band_cap(case):
    _, result, w_t = case
    w_s = weights.sensitivity_weight(w_t, result.model, peak_sensitivity=2.0,
                                     low_frequency_sensitivity=0.01)
    tf = w_s.transfer_function()
    assert abs(control.dcgain(tf)) == pytest.approx(100.0)
    assert abs(response(tf, [1e7])[0]) == pytest.approx(0.5, rel=1e-3)
    assert w_s.bandwidth == pytest.approx(w_t.crossover_frequency())
    # A reference whose power is below 5 rad/s caps the bandwidth there.
    time = np.arange(0.0, 60.0, DT)
    reference = np.sin(3.0 * time) + 0.3 * np.sin(1.0 * time)
    capped = weights.sensitivity_weight(w_t, result.model, reference=reference, dt=DT)
    assert capped.reference_band == pytest.approx(3.0, abs=0.5)
    assert capped.bandwidth == pytest.approx(capped.reference_band)


def test_pointwise_condition_detects_an_impossible_pair(case):
    _, result, w_t = case
    omega = log_grid(1.0, 3e3, 50)
    feasible = weights.SensitivityWeight(2.0, 0.01, 1.0).transfer_function()
    # |S| < 1e-4 at every frequency cannot coexist with |T| < 1 / |W_T|.
    demanding = weights.SensitivityWeight(1e-4, 1e-4, 1000.0).transfer_function()
    assert np.min(weights.pointwise_feasibility(
        w_t.transfer_function(), feasible, result.model, omega)) > 1.0
    assert np.min(weights.pointwise_feasibility(
        w_t.transfer_function(), demanding, result.model, omega)) < 1.0
    with pytest.raises(weights.WeightError, match='violate'):
        weights.sensitivity_weight(w_t, result.model, peak_sensitivity=1.0001,
                                   low_frequency_sensitivity=1e-4, bandwidth=1e7)


def test_reference_band_of_a_sine():
    time = np.arange(0.0, 100.0, DT)
    band = weights.reference_band(np.sin(20.0 * time), DT, 0.95)
    assert band == pytest.approx(20.0, abs=1.0)


def test_no_coherent_data_raises():
    rng = np.random.default_rng(4)
    u = mseq.excitation(20000, hold_samples=4)
    y = 1e-3 * identification.simulate(identification.ModelParameters(1.0, 100.0, 0.05, 0.004),
                                       u, DT) + rng.standard_normal(u.size)
    result = identification.identify_third_order(u, y, DT)
    with pytest.raises(weights.WeightError):
        weights.complementary_weight(result)
