"""Tests of the third-order identification, spectral estimate and coupling figures."""

import control
import numpy as np
import pytest

from hinf_accel import identification, mseq
from hinf_accel.frequency import response
from hinf_accel.synthetic import AxisTruth, SyntheticPlatform

DT = 1e-3


def _record(truth, noise_fraction, samples=60000, seed=1, delay=1):
    """M-sequence experiment on one synthetic axis, noise as a fraction of output RMS."""
    u = mseq.excitation(samples, amplitude=1.0, hold_samples=4)
    clean = SyntheticPlatform([truth], DT, delay, 0.0).run(u[:, np.newaxis])[:, 0]
    rng = np.random.default_rng(seed)
    y = clean + rng.standard_normal(samples) * noise_fraction * np.std(clean)
    return u, y


@pytest.fixture(scope='module')
def realistic():
    """Resonance 100 rad/s, zeta 0.05, 4 ms lag, 1 sample delay, an unmodelled
    mode at 700 rad/s and 8 % (of output RMS) white sensor noise."""
    truth = AxisTruth(gain=1.0, natural_frequency=100.0, damping_ratio=0.05,
                      lag_time_constant=0.004, extra_mode_frequency=700.0)
    u, y = _record(truth, 0.08)
    return truth, identification.identify_third_order(u, y, DT)


def test_resonance_and_fit_on_realistic_data(realistic):
    truth, result = realistic
    parameters = result.parameters
    assert abs(parameters.natural_frequency / truth.natural_frequency - 1.0) < 0.02
    assert abs(parameters.gain - truth.gain) < 0.03
    assert abs(parameters.damping_ratio / truth.damping_ratio - 1.0) < 0.2
    assert result.fit_percent >= 85.0
    # With 8 % noise the ceiling is about 100 * (1 - 0.08); the estimation fit
    # must not be much better than the validation fit (no over-fitting).
    assert result.fit_percent <= 100.0 * (1.0 - 0.08 / np.sqrt(1 + 0.08 ** 2)) + 1.0
    assert abs(result.estimation_fit_percent - result.fit_percent) < 2.0


def test_model_is_the_documented_form(realistic):
    _, result = realistic
    p = result.parameters
    model = result.model
    assert control.dcgain(model) == pytest.approx(p.gain, rel=1e-9)
    assert model.zeros().size == 0
    poles = np.sort_complex(model.poles())
    assert np.all(poles.real < 0)
    complex_pair = poles[np.abs(poles.imag) > 0]
    np.testing.assert_allclose(np.abs(complex_pair), p.natural_frequency, rtol=1e-9)
    real_pole = poles[np.abs(poles.imag) == 0]
    np.testing.assert_allclose(real_pole, [-1.0 / p.lag_time_constant], rtol=1e-9)


def test_exact_parameters_and_delay_without_noise():
    truth = AxisTruth(gain=0.95, natural_frequency=120.0, damping_ratio=0.04,
                      lag_time_constant=0.006)
    u, y = _record(truth, 0.0, samples=30000)
    result = identification.identify_third_order(u, y, DT)
    p = result.parameters
    assert p.delay_samples == 1
    np.testing.assert_allclose([p.gain, p.natural_frequency, p.damping_ratio,
                                p.lag_time_constant], [0.95, 120.0, 0.04, 0.006], rtol=1e-3)
    assert result.fit_percent > 99.5


def test_model_agrees_with_spectral_estimate(realistic):
    truth, result = realistic
    spectral = result.spectral
    band = spectral.trusted(0.95) & (spectral.omega < 200.0)
    assert np.count_nonzero(band) > 20
    model = response(result.model, spectral.omega[band])
    true = response(truth.transfer_function(), spectral.omega[band])
    measured = spectral.response[band]
    # Magnitudes: the H1 estimate against the true plant and the model.
    assert np.max(np.abs(np.abs(measured) / np.abs(true) - 1.0)) < 0.2
    assert np.max(np.abs(np.abs(model) / np.abs(true) - 1.0)) < 0.1
    # The peak of the estimate sits at the identified resonance.
    peak = spectral.omega[band][np.argmax(np.abs(measured))]
    assert abs(peak / result.parameters.natural_frequency - 1.0) < 0.03


def test_spectral_estimate_of_a_known_filter():
    rng = np.random.default_rng(5)
    u = rng.standard_normal(2 ** 16)
    system = control.c2d(control.tf([50.0], [1.0, 50.0]), DT, method='zoh')
    y = np.ravel(control.forced_response(system, U=u).outputs)
    estimate = identification.spectral_estimate(u, y, DT, nperseg=1024)
    band = estimate.omega < 1000.0
    true = response(system, estimate.omega[band])
    assert np.max(np.abs(estimate.response[band] - true)) < 0.02
    assert np.min(estimate.coherence[band]) > 0.99
    assert estimate.averages == (2 ** 16 - 512) // 512


def test_fit_percent_reference_values():
    y = np.sin(np.linspace(0.0, 20.0, 500))
    assert identification.fit_percent(y, y) == pytest.approx(100.0)
    assert identification.fit_percent(y, np.full_like(y, y.mean())) == pytest.approx(0.0)
    assert identification.fit_percent(y, y + 0.1 * (y - y.mean())) == pytest.approx(90.0)
    with pytest.raises(ValueError):
        identification.fit_percent(np.ones(10), np.zeros(10))


def test_cross_coupling_recovers_input_coupling():
    rng = np.random.default_rng(11)
    coupling = rng.uniform(-0.05, 0.05, (6, 6))
    np.fill_diagonal(coupling, 0.0)
    plant = SyntheticPlatform(noise_std=0.002, coupling=coupling, seed=3)
    samples = 16384
    excitation = mseq.excitation(samples, amplitude=1.0, hold_samples=4)
    references = np.zeros((6, samples))
    responses = np.zeros((6, samples, 6))
    for axis in range(6):
        experiment = np.zeros((samples, 6))
        experiment[:, axis] = excitation
        references[axis] = excitation
        responses[axis] = plant.run(experiment)
    result = identification.cross_coupling(references, responses, DT, nperseg=2048)
    np.testing.assert_allclose(np.diag(result.rms_ratio), 1.0)
    off = ~np.eye(6, dtype=bool)
    # Identical axes: the RMS ratio is |coupling| (plus a little noise).
    np.testing.assert_allclose(result.rms_ratio[off], np.abs(coupling[off]), atol=0.004)
    # H1 at low frequency is the signed coupling times the unit DC gain.
    low = result.omega < 10.0
    low_gain = np.real(result.h1[:, :, low].mean(axis=2))
    np.testing.assert_allclose(low_gain[off], coupling[off], atol=0.004)
    # Peak gain: coupling times the peak of the direct response (about
    # 1 / (2 zeta) = 10, lowered by the lag and the Welch window).
    direct = np.diag(result.gain_matrix)
    assert np.all((direct > 7.0) & (direct < 10.5))
    expected = np.abs(coupling) * direct[np.newaxis, :]
    np.testing.assert_allclose(result.gain_matrix[off], expected[off], rtol=0.2, atol=0.01)


def test_bad_inputs():
    with pytest.raises(ValueError):
        identification.identify_third_order(np.zeros(1000), np.zeros(999), DT)
    with pytest.raises(ValueError):
        identification.identify_third_order(np.zeros(1000), np.zeros(1000), DT,
                                            validation_fraction=1.5)
