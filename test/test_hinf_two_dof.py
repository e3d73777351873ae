"""Tests of the Figure 9 two-degree-of-freedom structure."""

import control
import numpy as np
import pytest

from hinf_accel import synthesis, two_dof, weights
from hinf_accel.frequency import log_grid, response

MODEL = (control.tf([1e4], [1.0, 2 * 0.05 * 100.0, 1e4])
         * control.tf([1.0], [0.004, 1.0]))
OMEGA = log_grid(0.1, 1e4, 100)


@pytest.fixture(scope='module')
def feedback():
    w_t = weights.ComplementaryWeight(0.1, (150.0,), np.pi / 1e-3, 1.0, 0.0, 1e3)
    w_s = weights.SensitivityWeight(2.0, 0.01, 30.0)
    return synthesis.synthesize(MODEL, w_t.transfer_function(), w_s.transfer_function(),
                                two_dof.sensor_filter()).controller


def test_desired_response_and_filter():
    np.testing.assert_allclose(two_dof.desired_response().den[0][0], [1.0, 200.0, 1e4])
    assert control.dcgain(two_dof.desired_response()) == pytest.approx(1.0)
    assert control.dcgain(two_dof.sensor_filter()) == pytest.approx(1.0)
    assert two_dof.sensor_filter().poles()[0] == pytest.approx(-300.0)


def test_k_hat_channels(feedback):
    controller = two_dof.build_two_dof(feedback, MODEL)
    k_hat = controller.k_hat
    assert (k_hat.ninputs, k_hat.noutputs) == (2, 1)
    assert k_hat.input_labels == ['reference', 'measured']
    values = response(k_hat, OMEGA)
    k = response(feedback, OMEGA)
    f = response(controller.sensor_filter, OMEGA)
    q = response(controller.feedforward.q, OMEGA)
    g_d = response(controller.desired, OMEGA)
    np.testing.assert_allclose(values[0, 0], q + k * f * g_d, rtol=1e-6)
    np.testing.assert_allclose(values[0, 1], -k * f, rtol=1e-6)
    assert np.all(k_hat.poles().real < 0.0)


def test_reference_response_close_to_desired(feedback):
    controller = two_dof.build_two_dof(feedback, MODEL)
    assert controller.feedforward.added_poles == 1
    frequency_error, step_error = two_dof.reference_tracking_error(controller, MODEL)
    assert frequency_error < 0.08
    assert step_error < 0.04
    # The deviation is exactly -G_D s / (s + w_f) S_F (module docstring).
    achieved = response(controller.reference_response(MODEL), OMEGA)
    g_d = response(controller.desired, OMEGA)
    loop = (response(feedback, OMEGA) * response(controller.sensor_filter, OMEGA)
            * response(MODEL, OMEGA))
    s = 1j * OMEGA
    predicted = -g_d * s / (s + controller.feedforward.filter_frequency) / (1.0 + loop)
    np.testing.assert_allclose(achieved - g_d, predicted, atol=1e-6)
    # A faster extra pole gets closer (the price is Q's high-frequency gain).
    faster = two_dof.build_two_dof(feedback, MODEL, filter_frequency=3000.0)
    assert two_dof.reference_tracking_error(faster, MODEL)[0] < 0.5 * frequency_error


def test_exact_for_relative_degree_two(feedback):
    model = MODEL * control.tf([0.004, 1.0], [1.0])   # zero cancels the lag
    controller = two_dof.build_two_dof(feedback, model)
    assert controller.feedforward.added_poles == 0
    frequency_error, step_error = two_dof.reference_tracking_error(controller, model)
    assert frequency_error < 1e-8
    assert step_error < 1e-6


def test_non_minimum_phase_zero_is_reflected(feedback):
    model = MODEL * control.tf([-0.002, 1.0], [1.0])  # zero at +500 rad/s
    controller = two_dof.build_two_dof(feedback, model)
    assert controller.feedforward.reflected_zeros == pytest.approx((500.0 + 0j,))
    assert np.all(control.poles(controller.feedforward.q).real < 0.0)
    # The zero brings the relative degree to 2: no extra pole.  The
    # feed-forward path alone, G_m Q = G_D B, matches |G_D| exactly and has
    # the all-pass phase of B.
    assert controller.feedforward.added_poles == 0
    s_points = 1j * OMEGA
    allpass = (1.0 - s_points / 500.0) / (1.0 + s_points / 500.0)
    forward = response(model, OMEGA) * response(controller.feedforward.q, OMEGA)
    g_d = response(controller.desired, OMEGA)
    np.testing.assert_allclose(forward, g_d * allpass, rtol=1e-6, atol=1e-12)
    # With the feedback closed the response is stable with unit DC gain.
    closed = controller.reference_response(model)
    assert np.all(closed.poles().real < 0.0)
    assert control.dcgain(closed) == pytest.approx(1.0, abs=1e-9)


def test_zero_on_imaginary_axis_rejected():
    with pytest.raises(ValueError, match='imaginary axis'):
        two_dof.feedforward_filter(MODEL * control.tf([1.0, 0.0], [1.0]))
