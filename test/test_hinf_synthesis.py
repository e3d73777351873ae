"""Tests of the mixed-sensitivity synthesis, its guards and its verification."""

import control
import numpy as np
import pytest

from hinf_accel import synthesis, two_dof, weights
from hinf_accel.frequency import log_grid, response
from hinf_accel.state_space import residualise_fast_modes

PLANT = (control.tf([1e4], [1.0, 2 * 0.05 * 100.0, 1e4])
         * control.tf([1.0], [0.004, 1.0]))
# First-order W_T covering a 1 ms transport delay (|exp(-jw tau) - 1| ~ w tau).
W_T = weights.ComplementaryWeight(0.1, (150.0,), np.pi / 1e-3, 1.0, 0.0, 1e3)
W_S = weights.SensitivityWeight(2.0, 0.01, 30.0)
FILTER = two_dof.sensor_filter()


@pytest.fixture(scope='module')
def design():
    return synthesis.synthesize(PLANT, W_T.transfer_function(), W_S.transfer_function(),
                                FILTER)


def test_sweep_norm_below_one_and_matches_gamma(design):
    assert design.sweep_norm < 1.0
    assert design.gamma < 1.0
    assert abs(design.sweep_norm - design.gamma) <= 0.03 * design.gamma
    # The sweep is of eq. (8) only; the epsilon channels cannot make it larger.
    assert design.sweep_norm <= design.gamma * (1.0 + 1e-3)
    assert design.epsilons == {'control': synthesis.DEFAULT_EPSILON,
                               'noise': synthesis.DEFAULT_EPSILON}


def test_closed_loop_stable_and_robust_to_a_delay(design):
    assert np.all(design.closed_loop_poles.real < 0.0)
    feedback = design.controller * control.ss(FILTER)
    delayed = PLANT * control.tf(*control.pade(1e-3, 6))
    poles = control.feedback(control.ss(delayed), feedback).poles()
    assert np.all(poles.real < 0.0)


def test_generalised_plant_matches_pointwise_formulas(design):
    plant = synthesis.generalized_plant(PLANT, W_T.transfer_function(),
                                        W_S.transfer_function(), FILTER)
    closed = plant.lft(design.controller)
    omega = log_grid(0.1, 1e4, 20)
    values = response(closed, omega)
    g = response(PLANT, omega)
    loop = response(design.controller, omega) * response(FILTER, omega) * g
    sensitivity = 1.0 / (1.0 + loop)
    np.testing.assert_allclose(values[0, 0], -response(W_T.transfer_function(), omega)
                               * loop * sensitivity, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(values[1, 0], response(W_S.transfer_function(), omega)
                               * g * sensitivity, rtol=1e-6, atol=1e-9)
    _, norm = synthesis.closed_loop_sweep(design.controller, PLANT, W_T.transfer_function(),
                                          W_S.transfer_function(), FILTER, omega)
    np.testing.assert_allclose(norm, np.hypot(np.abs(values[0, 0]), np.abs(values[1, 0])),
                               rtol=1e-6)


def test_controller_has_no_mode_beyond_the_cutoff(design):
    fastest = np.max(np.abs(control.poles(W_T.transfer_function())))
    assert np.max(np.abs(design.controller.poles())) <= 10.0 * fastest


def test_rank_deficient_d12_raises_before_solver():
    strictly_proper = control.tf([0.1], [1.0 / 300.0, 1.0])
    with pytest.raises(synthesis.SynthesisError, match=r'\(A2\) D12'):
        synthesis.synthesize(PLANT, strictly_proper, W_S.transfer_function(),
                             control_epsilon=0.0)


def test_rank_deficient_d21_raises_before_solver():
    with pytest.raises(synthesis.SynthesisError, match=r'\(A2\) D21'):
        synthesis.synthesize(PLANT, W_T.transfer_function(), W_S.transfer_function(),
                             noise_epsilon=0.0)


def test_solver_on_rank_deficient_plant_is_bounded():
    """SB10AD spins on D12 = 0; the child is killed and an error raised."""
    strictly_proper = control.tf([0.1], [1.0 / 300.0, 1.0])
    plant = synthesis.generalized_plant(PLANT, strictly_proper, W_S.transfer_function(),
                                        control_epsilon=0.0)
    with pytest.raises(synthesis.SynthesisError, match='hinfsyn'):
        synthesis.hinfsyn_bounded(plant, 1, 1, timeout=3.0)


def test_imaginary_axis_zero_conditions():
    # P12 = -s / (s + 1) has a zero at s = 0 -> (A3) fails at w = 0.
    a3 = control.ss([[-1.0]], [[1.0, 1.0]], [[1.0], [1.0]], [[0.0, -1.0], [1.0, 0.0]])
    with pytest.raises(synthesis.SynthesisError, match=r'\(A3\).*w = 0'):
        synthesis.check_rank_conditions(a3, 1, 1)
    # P21 = -s / (s + 1) -> (A4) fails at w = 0.
    a4 = control.ss([[-1.0]], [[1.0, 1.0]], [[1.0], [1.0]], [[0.0, 1.0], [-1.0, 0.0]])
    with pytest.raises(synthesis.SynthesisError, match=r'\(A4\).*w = 0'):
        synthesis.check_rank_conditions(a4, 1, 1)


def test_undetectable_weight_mode_raises():
    integrator = control.tf([0.5, 30.0], [1.0, 0.0])
    with pytest.raises(synthesis.SynthesisError, match=r'\(A1\)'):
        synthesis.synthesize(PLANT, W_T.transfer_function(), integrator)


def test_infeasible_specification_reports_gamma():
    demanding = weights.SensitivityWeight(1.1, 1e-3, 2000.0).transfer_function()
    with pytest.raises(synthesis.SynthesisError, match=r'gamma = [0-9.]+ >= 1'):
        synthesis.synthesize(PLANT, W_T.transfer_function(), demanding, FILTER)
    relaxed = synthesis.synthesize(PLANT, W_T.transfer_function(), demanding, FILTER,
                                   require_below_one=False)
    assert relaxed.gamma > 1.0
    assert abs(relaxed.sweep_norm - relaxed.gamma) <= 0.03 * relaxed.gamma


def test_residualisation_keeps_slow_behaviour():
    slow = control.tf([1.0], [1.0, 1.0])
    fast = control.tf([1e5], [1.0, 1e5])
    system = control.ss(slow * fast)
    reduced, removed = residualise_fast_modes(system, 1e3)
    assert removed == 1 and reduced.nstates == 1
    omega = log_grid(0.01, 100.0, 20)
    np.testing.assert_allclose(response(reduced, omega), response(system, omega),
                               rtol=2e-3)
    assert control.dcgain(reduced) == pytest.approx(control.dcgain(system))
