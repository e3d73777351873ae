"""A short run of the cueing quality CLI: scenario agreement and frequency response."""

import math

import numpy as np
import pytest

from platform_apps import cueing_quality


def test_agreement_metrics_on_known_signals():
    dt = 0.01
    time = np.arange(2000) * dt
    vehicle = np.sin(2.0 * time)
    delayed = np.sin(2.0 * (time - 0.1))
    metrics = cueing_quality.agreement(vehicle, delayed, dt, floor=0.01)
    assert metrics['delay'] == pytest.approx(0.1, abs=dt)
    assert metrics['correlation'] == pytest.approx(math.cos(0.2), abs=0.01)
    assert cueing_quality.agreement(vehicle, vehicle, dt, 0.01)['naad'] == 0.0
    assert cueing_quality.agreement(vehicle, 0 * vehicle, dt, 0.01)['naad'] == 1.0
    assert math.isnan(cueing_quality.agreement(1e-4 * vehicle, vehicle, dt, 0.01)['naad'])


def test_omct_harmonics_pick_the_nearest_distinct_harmonic():
    chosen = dict(cueing_quality.omct_harmonics(0.5))
    assert chosen[1.0] == 2 and chosen[2.512] == 5 and chosen[15.85] == 32
    assert 0.1 not in chosen                     # no harmonic of 0.5 rad/s near 0.1 rad/s


def test_short_cli_run(tmp_path, capsys):
    # 1.5 s of the brake scenario and a 3.1 s multi-sine on heave (0.5 rad/s * 4 harmonics)
    result = cueing_quality.main([
        '--scenarios', 'brake', '--max-duration', '1.5', '--axes', 'heave',
        '--record-time', str(math.pi), '--settle-time', '1.0', '--jobs', '1',
        '--out', str(tmp_path)])
    printed = capsys.readouterr().out
    assert 'platform vs vehicle' in printed and 'heave: OMCT nominal' in printed
    assert (tmp_path / 'scenario_brake.png').stat().st_size > 0
    assert (tmp_path / 'frequency_response.png').stat().st_size > 0
    brake = result['scenarios'][0]
    # the platform reproduces the washout's surge cue (feedback on) closely
    assert brake['tracking']['surge']['correlation'] > 0.9
    response = result['frequency'][0]
    assert response['axis'] == 'heave' and len(response['frequency']) >= 4
    chain, cue = np.array(response['gain']), np.array(response['cue_gain'])
    assert np.all(np.isfinite(chain)) and np.all(chain > 0.0)
    # the acceleration loop passes the heave cue with at most 30 % gain error up to 16 rad/s
    assert np.all(np.abs(chain / cue - 1.0) < 0.3)
