"""The washout presets cue lane changes in phase: race_car's sway no longer anti-correlates."""

import math

import numpy as np
import pytest
from scipy import signal

from parallel_platform.driving import scenarios
from parallel_platform.driving.cueing import ClassicalWashout
from parallel_platform.driving.cueing_config import load_cueing_config, preset_names
from parallel_platform.driving.motion import STANDARD_GRAVITY
from platform_apps.cueing_quality import agreement, scenario_quality

#: The lane change: one 2.5 s sine of lateral acceleration [rad/s].
LANE_CHANGE_FREQUENCY = 2.0 * math.pi / 2.5
SWAY = 1


def _sway_phase_deg(preset, frequency):
    """Phase of the sway high-pass at ``frequency`` from its poles and zeros [deg], lead > 0.

    An independent route to :func:`parallel_platform.driving.cueing.translation_filter`:
    ``s^2 / (s + w)^2`` (critically damped) times ``s / (s + w_b)`` for the third order.
    """
    channel = load_cueing_config(preset=preset).translation
    omega, zeta = channel.washout_frequency[SWAY], channel.damping_ratio[SWAY]
    _, response = signal.freqs([1.0, 0.0, 0.0], [1.0, 2.0 * zeta * omega, omega ** 2],
                               [frequency])
    phase = np.angle(response[0], deg=True)
    if channel.order == 3:
        phase += 90.0 - math.degrees(math.atan2(frequency, channel.return_frequency[SWAY]))
    return phase


@pytest.mark.parametrize('preset', preset_names())
def test_sway_high_pass_leads_a_lane_change_by_less_than_a_quarter_period(preset):
    # A high-pass that leads the lane change by more than 90 deg cues it against the
    # vehicle (race_car had a 5 rad/s corner: 149 deg, correlation -0.43); the tilt,
    # held to 3 deg/s, lags and cannot make up for it.
    assert 0.0 < _sway_phase_deg(preset, LANE_CHANGE_FREQUENCY) < 90.0


@pytest.mark.parametrize('name, floor', [('lane_change', 0.25), ('slalom', 0.7)])
def test_race_car_washout_cues_sway_in_phase(platform, name, floor):
    # Washout alone, its specific force in the endplate frame (R^T (a - g)) against the
    # vehicle's; measured 0.30 on the lane change and 0.78 on the slalom (was -0.48, -0.61).
    period = 0.002
    scenario = scenarios.resolve_scenario(name)
    _, force, rate = scenario.resample(period, scenario.duration + 2.0)
    washout = ClassicalWashout(platform, load_cueing_config(preset='race_car'), period)
    references = [washout.step(f, w) for f, w in zip(force, rate)]
    gravity = np.array([0.0, 0.0, -STANDARD_GRAVITY])
    cue = np.array([reference.rotation.T @ (reference.acceleration[:3] - gravity)
                    for reference in references])
    metrics = agreement(force[:, SWAY], cue[:, SWAY], period, 0.05)
    assert metrics['correlation'] > floor


def test_race_car_platform_follows_the_lane_change_in_sway():
    # The whole chain (washout, H-infinity feedback, simulated platform), as
    # `python -m platform_apps.cueing_quality --preset race_car` measures it: 0.256
    # (was -0.43).
    result = scenario_quality('lane_change', 'race_car')
    assert result['platform']['sway']['correlation'] > 0.2
