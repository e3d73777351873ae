"""Tests of the run-time compensator (discretisation, switching, limits)."""

import control
import numpy as np
import pytest

from hinf_accel import compensator, synthesis, two_dof, weights
from hinf_accel.frequency import response
from hinf_accel.synthetic import AxisTruth, SyntheticPlatform

DT = 1e-3
MODEL = (control.tf([1e4], [1.0, 2 * 0.05 * 100.0, 1e4])
         * control.tf([1.0], [0.004, 1.0]))


@pytest.fixture(scope='module')
def k_hat():
    w_t = weights.ComplementaryWeight(0.1, (150.0,), np.pi / DT, 1.0, 0.0, 1e3)
    w_s = weights.SensitivityWeight(2.0, 0.01, 30.0)
    feedback = synthesis.synthesize(MODEL, w_t.transfer_function(), w_s.transfer_function(),
                                    two_dof.sensor_filter()).controller
    return two_dof.build_two_dof(feedback, MODEL).k_hat


@pytest.fixture(scope='module')
def filter_(k_hat):
    return compensator.discretise(k_hat, DT, prewarp_frequency=100.0)


class _Switching:
    """Compensator wrapper that records commands and runs a schedule."""

    def __init__(self, axis, schedule):
        self.axis = axis
        self.schedule = schedule
        self.commands = []
        self.sample = 0

    def step(self, reference, measured, fresh):
        action = self.schedule.get(self.sample)
        if action is not None:
            getattr(self.axis, action)()
        fresh = fresh and self.sample not in self.schedule.get('stale', ())
        command = self.axis.step(reference[0], measured[0], fresh)
        self.commands.append(command)
        self.sample += 1
        return np.array([command])


def _plant(gain=0.95):
    # A plant that differs from the model (DC gain, lag) and has a delay.
    return SyntheticPlatform([AxisTruth(gain=gain, lag_time_constant=0.006)], DT, 1, 0.0)


def test_tustin_with_prewarp_is_exact_on_the_warped_axis(k_hat, filter_):
    omega = np.linspace(1.0, 0.9 * np.pi / DT, 200)
    warped = 100.0 / np.tan(100.0 * DT / 2) * np.tan(omega * DT / 2)
    np.testing.assert_allclose(response(filter_.as_statespace(), omega),
                               response(k_hat, warped), rtol=1e-7, atol=1e-9)


def test_discrete_matches_continuous_below_a_third_of_nyquist(k_hat, filter_):
    nyquist = np.pi / DT
    for fraction, tolerance in ((0.1, 0.02), (0.2, 0.1), (0.3, 0.3)):
        omega = np.linspace(1.0, fraction * nyquist, 300)
        mismatch = compensator.frequency_mismatch(k_hat, filter_, omega)
        assert np.max(mismatch) < tolerance, fraction
    # At the prewarp frequency (the resonance) the match is exact.
    assert np.max(compensator.frequency_mismatch(k_hat, filter_, [100.0])) < 1e-9


def test_disabled_is_exact_pass_through(filter_):
    axis = compensator.AxisCompensator(filter_)
    rng = np.random.default_rng(0)
    for reference, measured in rng.normal(0.0, 5.0, (500, 2)):
        assert axis.step(reference, measured, True) == reference
    # After a full enable / disable cycle it is exact again.
    axis.enable()
    for _ in range(200):
        axis.step(1.0, 1.0, True)
    axis.disable()
    for _ in range(100):
        axis.step(1.0, 1.0, True)
    for reference in rng.normal(0.0, 5.0, 50):
        assert axis.step(reference, 0.3, True) == reference


def test_stale_measurement_passes_reference_through(filter_):
    axis = compensator.AxisCompensator(filter_, transition_time=0.0, enabled=True)
    for _ in range(300):
        axis.step(2.0, 1.9, True)
    assert axis.step(2.0, 1.9, True) != 2.0
    for reference in (2.0, 2.5, -1.0):
        assert axis.step(reference, 123.0, False) == reference
    assert axis.enabled
    assert axis.step(2.0, 1.9, True) == 2.0  # fresh again: restarts from pass-through
    # With a fade, stale data lead to exact pass-through after the fade time.
    axis = compensator.AxisCompensator(filter_, transition_time=0.02, enabled=True)
    for _ in range(300):
        axis.step(2.0, 1.9, True)
    outputs = [axis.step(2.0, 123.0, False) for _ in range(30)]
    assert outputs[0] != 2.0
    assert outputs[-10:] == [2.0] * 10


def test_enable_at_steady_reference_is_bumpless(filter_):
    reference = np.full((1500, 1), 2.0)
    jumps = {}
    for transition in (0.05, 0.0):
        axis = compensator.AxisCompensator(filter_, transition_time=transition)
        recorder = _Switching(axis, {800: 'enable'})
        measured = _plant().run(reference, compensator=recorder)[:, 0]
        commands = np.array(recorder.commands)
        np.testing.assert_array_equal(commands[:800], 2.0)
        window = np.abs(np.diff(commands[795:1100]))
        jumps[transition] = float(np.max(window))
        # Enabled, the loop removes the 5 % gain error of the plant.
        assert abs(measured[-1] - 2.0) < 0.02
    assert jumps[0.05] < 0.02 * 2.0
    assert jumps[0.05] < 0.5 * jumps[0.0]


def test_stale_then_fresh_re_enters_without_jump(filter_):
    reference = np.full((1500, 1), 2.0)
    axis = compensator.AxisCompensator(filter_, transition_time=0.05, enabled=True)
    recorder = _Switching(axis, {'stale': range(700, 800)})
    _plant().run(reference, compensator=recorder)
    commands = np.array(recorder.commands)
    np.testing.assert_array_equal(commands[760:800], 2.0)   # faded out: pass-through
    assert commands[699] - 2.0 > 0.05                         # it was correcting
    assert np.max(np.abs(np.diff(commands[650:1100]))) < 0.02 * 2.0


def test_saturation_and_windup(filter_):
    time = np.arange(0.0, 2.0, DT)
    reference = np.where(time < 0.8, 4.0, 1.0)
    reference[:50] = np.linspace(0.0, 4.0, 50)
    outcomes = {}
    for anti_windup in (True, False):
        axis = compensator.AxisCompensator(filter_, -3.0, 3.0, 0.0, anti_windup=anti_windup,
                                           enabled=True)
        recorder = _Switching(axis, {})
        measured = _plant(gain=0.9).run(reference[:, np.newaxis], compensator=recorder)[:, 0]
        commands = np.array(recorder.commands)
        assert np.all(commands <= 3.0) and np.all(commands >= -3.0)
        after = time >= 0.8
        error = np.abs(measured[after] - reference[after])
        outcomes[anti_windup] = (float(np.sum(error) * DT),
                                 int(np.sum(np.abs(commands[after]) >= 3.0)))
    # Held at the limit while the reference asks for more.
    assert outcomes[True][0] < 0.25 * outcomes[False][0]
    # Without anti-windup the command stays saturated long after the
    # reference came back within reach (wound-up states); with it, it does not.
    assert outcomes[False][1] > 100
    assert outcomes[True][1] < 20
    # Recovery: with anti-windup the output tracks within 5 % after 0.2 s.
    axis = compensator.AxisCompensator(filter_, -3.0, 3.0, 0.0, enabled=True)
    recorder = _Switching(axis, {})
    measured = _plant(gain=0.9).run(reference[:, np.newaxis], compensator=recorder)[:, 0]
    late = time >= 1.0
    assert np.max(np.abs(measured[late] - 1.0)) < 0.05


def test_reset_returns_to_pass_through(filter_):
    axis = compensator.AxisCompensator(filter_, enabled=True)
    for _ in range(100):
        axis.step(1.0, 0.5, True)
    axis.reset()
    assert not axis.enabled
    assert axis.step(0.7, 0.0, True) == 0.7


def test_six_axes_with_stage_chains(filter_):
    chains = [[compensator.AxisCompensator(filter_), compensator.AxisCompensator(filter_)]
              for _ in range(6)]
    system = compensator.AccelerationCompensator(chains)
    reference = np.arange(6.0)
    np.testing.assert_array_equal(system.step(reference, np.zeros(6)), reference)
    system.enable()
    command = system.step(reference, reference, [True, False, True, True, True, True])
    np.testing.assert_array_equal(command, reference)  # first sample of a fade-in
    assert len(system.stages()) == 12


def test_bad_configuration(k_hat):
    with pytest.raises(ValueError):
        compensator.discretise(k_hat, DT, prewarp_frequency=4000.0)
    with pytest.raises(ValueError):
        compensator.AxisCompensator(compensator.discretise(k_hat, DT), 1.0, -1.0)
