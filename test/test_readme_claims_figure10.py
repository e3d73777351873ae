"""The Figure 10 metric's definition, on a constructed signal with a known answer.

``platform_apps.step_test.step_test`` runs here on a stand-in plant whose
"IMU" reports, one control period late as the real plant's does, an exactly
known heave acceleration: the ``G_D``-filtered reference (computed here in
closed form, ``G_D = wd^2 / (s + wd)^2``, step response
``1 - (1 + wd t) exp(-wd t)``) plus a sine of known amplitude at the
dominant mode, and surge at a known fraction of heave.  Then the README's
figures have exact values: RMS error ``A / sqrt(2)``, band power
``10 log10(A^2 / 2)`` dB, their ratios, and the cross-axis share.  Without
the time alignment (or with the wrong one) the error picks up the
reference's one-sample increments and the figures move.
"""

from dataclasses import dataclass

import numpy as np
import pytest

from hinf_accel.design_file import default_design_path, load_design
from parallel_platform.model import load_default_platform
from platform_apps.step_test import step_test

DT = 1e-3
MODE = 100.0            # rad/s, the stand-in's dominant mode
BANDWIDTH = 100.0       # rad/s, G_D of the committed design's heave axis
AMPLITUDE = {'dynamic': 1.0, 'feedback': 0.1}   # m/s^2 of the sine on the heave error
SURGE_SHARE = 0.07


def g_d_of_steps(reference, dt, bandwidth):
    """Closed form: ``sum_j du_j h(t_k - t_j)`` over the input steps before ``t_k``."""
    steps = np.diff(np.concatenate([[0.0], reference]))
    time = np.arange(len(reference)) * dt
    out = np.zeros(len(reference))
    for index in np.flatnonzero(steps):
        age = time[index + 1:] - time[index]
        out[index + 1:] += steps[index] * (1.0 - (1.0 + bandwidth * age)
                                           * np.exp(-bandwidth * age))
    return out


@dataclass
class _Mode:
    frequency: float


@dataclass
class _Record:
    time: np.ndarray
    measurement_time: np.ndarray
    measured: np.ndarray


class ConstructedPlant:
    """Returns a known acceleration, each sample one period late (``t_k-1``)."""

    dt = DT

    def __init__(self):
        self.platform = load_default_platform()
        self.first_step = None
        self.frequency = None

    def with_start(self, position, rotation=None):
        return self

    def dominant_mode(self):
        return _Mode(MODE)

    def run_record(self, reference, compensator=None):
        case = 'dynamic' if compensator is None else 'feedback'
        count = len(reference)
        time = np.arange(count) * DT
        heave_reference = reference[:, 2]
        first = int(np.flatnonzero(heave_reference)[0])
        # A whole number of periods near MODE over the aligned window (count - 1 - first).
        window = count - 1 - first
        periods = round(MODE * window * DT / (2.0 * np.pi))
        frequency = 2.0 * np.pi * periods / (window * DT)
        self.first_step, self.frequency = first, frequency
        truth = np.zeros((count, 6))
        truth[:, 2] = g_d_of_steps(heave_reference, DT, BANDWIDTH)
        since = np.maximum(time - time[first], 0.0)
        truth[first:, 2] += AMPLITUDE[case] * np.sin(frequency * since[first:])
        truth[:, 0] = SURGE_SHARE * truth[:, 2]
        measured = np.vstack([np.zeros((1, 6)), truth[:-1]])   # sample k describes t_k-1
        return _Record(time=time, measurement_time=time - DT, measured=measured)


@pytest.fixture(scope='module')
def result():
    plant = ConstructedPlant()
    outcome = step_test(plant, load_design(default_design_path()))
    return plant, outcome


def test_construction_matches_the_design(result):
    plant, outcome = result
    assert outcome.desired_bandwidth == BANDWIDTH
    assert outcome.mode_frequency == MODE
    # Well inside the 0.7-1.3 x mode band (whole periods: 7 rad/s spacing here).
    assert abs(plant.frequency / MODE - 1.0) < 0.05


def test_rms_error_is_the_sine_alone(result):
    _, outcome = result
    for case, amplitude in AMPLITUDE.items():
        assert outcome.metrics[case]['rms_error'] == pytest.approx(amplitude / np.sqrt(2.0),
                                                                   rel=1e-9)
        assert outcome.metrics[case]['peak_error'] <= amplitude * (1.0 + 1e-9)
        assert outcome.metrics[case]['peak_error'] > 0.999 * amplitude
    assert outcome.metrics['rms_ratio'] == pytest.approx(10.0, rel=1e-9)


def test_band_power_of_the_sine(result):
    _, outcome = result
    for case, amplitude in AMPLITUDE.items():
        assert outcome.metrics[case]['vibration_db'] == pytest.approx(
            10.0 * np.log10(amplitude ** 2 / 2.0), abs=0.05)
    assert outcome.metrics['vibration_reduction_db'] == pytest.approx(20.0, abs=1e-6)


def test_cross_axis_share(result):
    _, outcome = result
    for case in AMPLITUDE:
        cross = outcome.metrics[case]['cross_axis']
        assert cross['surge'] == pytest.approx(SURGE_SHARE, rel=1e-12)
        assert all(value == 0.0 for name, value in cross.items() if name != 'surge')
        assert outcome.metrics[case]['max_cross_axis'] == pytest.approx(SURGE_SHARE,
                                                                        rel=1e-12)


def test_aligned_series_describe_their_instants(result):
    """``time`` 0 is the first step; ``desired`` is G_D of the reference there."""
    plant, outcome = result
    reference = outcome.reference[:, 2]
    assert reference[0] != 0.0
    expected = g_d_of_steps(np.concatenate([np.zeros(plant.first_step), reference]), DT,
                            BANDWIDTH)[plant.first_step:]
    np.testing.assert_allclose(outcome.desired[:, 2], expected, atol=1e-9)
    sine = AMPLITUDE['feedback'] * np.sin(plant.frequency * outcome.time)
    np.testing.assert_allclose(outcome.measured['feedback'][:, 2] - outcome.desired[:, 2],
                               sine, atol=1e-9)
