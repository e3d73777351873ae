"""The seed's Figures 6 and 7 reproduced on the simulated platform, and the CLI."""

import json

import numpy as np
import pytest
from scipy import signal

from parallel_platform.kinematics import PlatformKinematics
from platform_apps import experiments
from platform_apps.experiments import (best_lag, ExperimentSetup, figure6, figure7,
                                       spectral_peak)

TARGET_MODE = 100.0  # rad/s


@pytest.fixture(scope='module')
def setup():
    return ExperimentSetup.default()


@pytest.fixture(scope='module')
def figure6_result(setup):
    return figure6(setup)


@pytest.fixture(scope='module')
def figure7_result(setup):
    return figure7(setup)


def test_figure6_dynamic_control_beats_pd_position_control_by_5x(figure6_result):
    pd_metrics = figure6_result.metrics['pd']
    dynamic = figure6_result.metrics['dynamic']
    assert pd_metrics['peak_error'] > 5.0 * dynamic['peak_error']
    # The seed's observation: PD lags and overshoots, dynamic control hardly does.
    assert pd_metrics['lag'] > 0.005 and dynamic['lag'] < 0.003
    assert pd_metrics['overshoot'] > 0.05 and dynamic['overshoot'] < 0.02
    # Both end on the reference (0.1 m up).
    for record in figure6_result.records.values():
        travel = record.reference_position[-1, 2] - record.reference_position[0, 2]
        assert travel == pytest.approx(0.1, rel=1e-9)
        assert abs(record.fk_position[-1, 2] - record.reference_position[-1, 2]) < 2e-3


def test_figure6_reported_both_ways(figure6_result):
    """README: 15.1x on the encoder FK height (the seed's measure), 5.4x on the true height."""
    ratios = experiments.figure6_ratios(figure6_result)
    assert 14.9 < ratios['fk'] < 15.3, ratios
    assert 5.3 < ratios['true'] < 5.5, ratios
    pd_metrics, dynamic = figure6_result.metrics['pd'], figure6_result.metrics['dynamic']
    assert pd_metrics['peak_error'] == pytest.approx(15.2e-3, abs=0.1e-3)
    assert dynamic['peak_error'] == pytest.approx(1.01e-3, abs=0.02e-3)
    # The true endplate flexes on the transmission: it lags and errs more than the FK.
    assert dynamic['true_peak_error'] == pytest.approx(3.39e-3, abs=0.05e-3)
    assert dynamic['true_lag'] > dynamic['lag']
    table = experiments.metrics_table(figure6_result)
    assert '15.1x (encoder FK' in table and '5.4x (true' in table


def test_figure7_vibration_sits_at_the_dominant_mode(figure7_result):
    metrics = figure7_result.metrics
    mode = figure7_result.dominant_mode
    assert abs(mode.frequency / TARGET_MODE - 1.0) < 0.1
    assert abs(metrics['spectral_peak'] / mode.frequency - 1.0) < 0.1
    # A visible vibration and lag, as in the seed (no acceleration feedback yet).
    assert metrics['peak_error'] > 2.0
    assert metrics['rms_error'] > 0.5
    assert 0.002 < metrics['lag'] < 0.05
    assert figure7_result.record.max_constraint_violation < 1e-6


def test_the_encoder_does_not_see_most_of_the_vibration(setup, figure7_result):
    """Band-passed heave acceleration from the encoder (motor) angles vs the crank angles."""
    record = figure7_result.record
    kinematics = PlatformKinematics(setup.platform)
    heave_column = kinematics.actuator_jacobian(setup.platform.home_position, np.eye(3))[:, 2]
    period = float(record.time[1] - record.time[0])
    band = signal.butter(2, [60.0 * period / np.pi, 160.0 * period / np.pi], btype='band')

    def vibration(angles):
        heave = angles @ heave_column / (heave_column @ heave_column)
        acceleration = np.gradient(np.gradient(heave, period), period)
        filtered = signal.filtfilt(*band, acceleration)[figure7_result.start_index:]
        return np.sqrt(np.mean(filtered ** 2))

    crank, encoder = vibration(record.crank_angles), vibration(record.measured_angles)
    assert crank > 0.5  # m/s^2: the structure does vibrate
    assert encoder < 0.7 * crank


def test_best_lag_recovers_a_shift():
    period = 1e-3
    time = np.arange(600) * period
    reference = np.clip(time - 0.1, 0.0, 0.2)
    delayed = np.clip(time - 0.1 - 0.0123, 0.0, 0.2)
    assert best_lag(delayed, reference, period) == pytest.approx(0.0123, abs=2e-4)


def test_spectral_peak_of_a_damped_ringing():
    period = 1e-3
    time = np.arange(500) * period
    ringing = np.exp(-5.0 * time) * np.sin(100.0 * time)
    peak, _, _ = spectral_peak(ringing, period, window=False)
    assert peak == pytest.approx(100.0, rel=0.02)


def test_command_line_writes_the_plots_and_the_table(tmp_path, capsys):
    path = tmp_path / 'metrics.json'
    assert experiments.main(['figure7', '--out', str(tmp_path), '--json', str(path)]) == 0
    output = capsys.readouterr().out
    assert (tmp_path / 'figure7_endplate_acceleration.png').stat().st_size > 10_000
    assert not (tmp_path / 'figure6_vertical_position.png').exists()
    assert 'figure 7' in output and 'rad/s' in output
    document = json.loads(path.read_text())
    assert set(document) == {'figure7'}
    assert document['figure7']['rms_error'] > 0.5


def test_command_line_rejects_an_unknown_experiment(capsys):
    with pytest.raises(SystemExit):
        experiments.main(['figure9'])
