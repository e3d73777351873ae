"""Vestibular models and the perception score against published transfer functions."""

import math

import control
import numpy as np
import pytest

from parallel_platform.driving.perception_score import agreement, perception_score, THRESHOLDS
from parallel_platform.driving.vestibular import (CANAL, discrete_state_space,
                                                  frequency_response, OTOLITH, perceive)

FREQUENCIES = np.logspace(-3, 3, 61)        # rad/s

# Telban and Cardullo (2005), NASA CR-2005-213747, typed here from the report, not read
# from the module: otolith K (tau_a s + 1) / ((tau_l s + 1)(tau_s s + 1)),
# canal tau_l tau_a s^2 / ((tau_a s + 1)(tau_l s + 1)(tau_s s + 1)).
OTOLITH_PUBLISHED = {'K': 0.4, 'tau_a': 10.0, 'tau_l': 5.0, 'tau_s': 0.016}
CANAL_PUBLISHED = {'tau_l': 5.73, 'tau_s': 0.005, 'tau_a': 80.0}


def _otolith_published(s):
    p = OTOLITH_PUBLISHED
    return p['K'] * (p['tau_a'] * s + 1.0) / ((p['tau_l'] * s + 1.0) * (p['tau_s'] * s + 1.0))


def _canal_published(s):
    p = CANAL_PUBLISHED
    return (p['tau_l'] * p['tau_a'] * s ** 2 / ((p['tau_a'] * s + 1.0) * (p['tau_l'] * s + 1.0)
                                                * (p['tau_s'] * s + 1.0)))


@pytest.mark.parametrize('model, published', [(OTOLITH, _otolith_published),
                                              (CANAL, _canal_published)])
def test_frequency_response_is_the_published_transfer_function(model, published):
    expected = published(1j * FREQUENCIES)
    np.testing.assert_allclose(frequency_response(model, FREQUENCIES), expected, rtol=1e-10)
    # and by numpy polyval on the model's own polynomials
    numerator, denominator = model.transfer_function()
    s = 1j * FREQUENCIES
    np.testing.assert_allclose(np.polyval(numerator, s) / np.polyval(denominator, s), expected,
                               rtol=1e-10)


def test_published_shapes():
    # otolith: DC gain K, K tau_a / tau_l in the band 0.3..30 rad/s
    assert abs(_otolith_published(1e-6j)) == pytest.approx(0.4, rel=1e-4)
    band = np.abs(frequency_response(OTOLITH, [1.0, 3.0, 10.0]))
    np.testing.assert_allclose(band, 0.8, rtol=0.06)
    # canal: unit gain 1..50 rad/s, a high-pass of the rate below 0.1 rad/s
    band = np.abs(frequency_response(CANAL, [1.0, 10.0, 50.0]))
    np.testing.assert_allclose(band, 1.0, rtol=0.05)
    assert abs(frequency_response(CANAL, [0.01])[0]) < 0.1


@pytest.mark.parametrize('model, published', [(OTOLITH, OTOLITH_PUBLISHED),
                                              (CANAL, CANAL_PUBLISHED)])
def test_sampled_response_to_a_step_matches_python_control(model, published):
    """``perceive`` (ZOH state space) against python-control on the published polynomials."""
    if model is OTOLITH:
        p = published
        system = control.tf([p['K'] * p['tau_a'], p['K']],
                            np.polymul([p['tau_l'], 1.0], [p['tau_s'], 1.0]))
    else:
        p = published
        system = control.tf([p['tau_l'] * p['tau_a'], 0.0, 0.0],
                            np.polymul(np.polymul([p['tau_a'], 1.0], [p['tau_l'], 1.0]),
                                       [p['tau_s'], 1.0]))
    period = 0.001
    time = np.arange(0.0, 20.0, period)
    step = np.where(time >= 0.5, 1.0, 0.0)
    expected = control.forced_response(control.c2d(system, period, 'zoh'), time, step).outputs
    # the two realisations round differently (canal poles from 0.0125 to 200 rad/s)
    np.testing.assert_allclose(perceive(model, step, period), expected, atol=1e-6)
    # a step of rate is felt, then fades with the cupula (5.73 s) and adapts (80 s): the
    # canal output undershoots, the otolith's settles at its DC gain
    if model is CANAL:
        assert expected[int(1.0 / period)] > 0.9 and expected[-1] < 0.0
    else:
        assert expected[-1] == pytest.approx(0.4 * (1.0 + np.exp(-19.5 / 5.0)), rel=0.01)


def test_discrete_model_follows_the_continuous_one_below_nyquist():
    period = 0.01
    for model in (OTOLITH, CANAL):
        a, b, c, d = discrete_state_space(model, period)
        system = control.ss(a, b, c, d, period)
        frequencies = np.array([0.1, 1.0, 10.0])
        sampled = np.array([complex(system(np.exp(1j * w * period))) for w in frequencies])
        continuous = frequency_response(model, frequencies)
        np.testing.assert_allclose(np.abs(sampled), np.abs(continuous), rtol=0.02)
        # the zero-order hold lags, by about half a period (0.05 rad at 10 rad/s)
        lag = np.angle(continuous / sampled)
        assert np.all(lag > 0.0) and np.all(lag < frequencies * period)


def test_agreement_on_constructed_signals():
    period = 0.001
    time = np.arange(0.0, 10.0, period)

    def pulse(delay):
        return np.exp(-((time - 5.0 - delay) / 0.5) ** 2)

    vehicle = pulse(0.0)
    same = agreement(vehicle, vehicle, period, 0.01)
    assert same['correlation'] == pytest.approx(1.0) and same['naad'] == 0.0
    assert same['delay'] == 0.0
    delayed = agreement(vehicle, pulse(0.1), period, 0.01)
    assert delayed['delay'] == pytest.approx(0.1, abs=period)
    assert agreement(vehicle, pulse(-0.2), period, 0.01)['delay'] == pytest.approx(-0.2,
                                                                                   abs=period)
    opposite = agreement(vehicle, -vehicle, period, 0.01)
    assert opposite['correlation'] == pytest.approx(-1.0) and opposite['naad'] == 2.0


def test_score_counts_false_cues_of_the_wrong_sign():
    period = 0.001
    time = np.arange(0.0, 8.0, period)
    vehicle = np.zeros((len(time), 6))
    vehicle[:, 1] = 2.0 * np.sin(time)                 # sway specific force
    vehicle[:, 5] = 0.2 * np.sin(time)                 # yaw rate
    score = perception_score(vehicle, vehicle, period)
    assert score['force']['rms_error'] == 0.0 and score['force']['false_cue_s'] == 0.0
    assert score['force']['correlation'] == pytest.approx(1.0)
    reversed_cue = vehicle.copy()
    reversed_cue[:, 1] *= -1.0
    score = perception_score(vehicle, reversed_cue, period)
    perceived = score['perceived_platform'][:, 1]
    felt = np.count_nonzero(np.abs(perceived) > THRESHOLDS[1]) * period
    assert score['axes'][1]['false_cue_s'] == pytest.approx(felt)
    assert felt > 5.0
    assert score['axes'][5]['false_cue_s'] == 0.0
    assert score['force']['rms_error'] == pytest.approx(
        2.0 * math.sqrt(np.mean(score['perceived_vehicle'][:, 1] ** 2)))
