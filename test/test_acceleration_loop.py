"""One period of the acceleration feedback (hinf_accel.acceleration_loop), and the whole
compensated loop's low-frequency behaviour: the reference pose is its equilibrium (#18)."""

import dataclasses

import control
import numpy as np
import pinocchio as pin
import pytest

from hinf_accel import full_loop
from hinf_accel.acceleration_loop import (AccelerationLoop, AccelerationLoopSettings,
                                          COMPLEMENT_FREQUENCY, VelocityCorrectedTare)
from hinf_accel.compensator import build_compensator, discretise
from hinf_accel.design_file import default_design_path, load_design
from hinf_accel.platform_plant import PlantSettings, SimulatedPlatformPlant
from parallel_platform.measurement import ImuMeasurement
from parallel_platform.model import HEAVE
from parallel_platform.reference import ReferenceIntegrator, ReferenceIntegratorConfig

PERIOD = 1e-3
GRAVITY = np.array([0.0, 0.0, -9.81])
HOME = np.array([0.0, 0.0, 0.834461])


@pytest.fixture(scope='module')
def design():
    return load_design(default_design_path())


def _high_gain_compensator():
    """``u = r + 100 / (s + 1) (r - y)`` on every axis: a DC gain of 100 on the measurement,
    like the design's 117-155, and stable around a platform that does what it is told."""
    k_hat = control.ss([[-1.0]], [[100.0, -100.0]], [[1.0]], [[1.0, 0.0]])
    return build_compensator([[discretise(k_hat, PERIOD)]] * 6)


def _ideal_platform_run(loop, seconds, bias):
    """A platform that does exactly what it is commanded (one period late) under a biased IMU:
    ``y_k = u_k-1 + b``; the reference is home at rest."""
    command = np.zeros(6)
    for _ in range(int(round(seconds / PERIOD))):
        command = loop.step(HOME, np.eye(3), np.zeros(6), np.zeros(6), command + bias)
    return loop.commanded


def test_without_a_measurement_the_command_is_the_anchored_reference():
    settings = AccelerationLoopSettings(PERIOD, anchor_frequency=2.0)
    loop = AccelerationLoop(None, settings, HOME + [0.01, 0.0, 0.0])
    # The same law by hand: r' = r + w^2 (p_ref - p_c) + 2 w (v_ref - v_c), p_c integrated.
    integrator = ReferenceIntegrator(ReferenceIntegratorConfig(PERIOD), HOME + [0.01, 0.0, 0.0])
    rng = np.random.default_rng(3)
    # (orientation error log(R_d R^T) with R_d = I; the pull and damping both 4 at w = 2)
    for _ in range(300):
        acceleration = rng.normal(0.0, 1.0, 6)
        expected = acceleration.copy()
        expected[:3] += 4.0 * (HOME - integrator.position) - 4.0 * integrator.twist[:3]
        expected[3:] += 4.0 * pin.log3(integrator.rotation.T) - 4.0 * integrator.twist[3:]
        command = loop.step(HOME, np.eye(3), np.zeros(6), acceleration)
        np.testing.assert_allclose(command, expected, atol=1e-12)
        assert loop.desired.acceleration == pytest.approx(command)
        integrator.step(command)
    np.testing.assert_allclose(loop.commanded.position, integrator.position, atol=1e-15)


def test_a_biased_imu_moves_the_pose_by_b_over_w_squared_without_the_complement():
    bias = np.array([0.0, 0.0, 0.004, 0.0, 0.0, 0.0])
    settings = AccelerationLoopSettings(PERIOD, anchor_frequency=2.0, complement_frequency=0.0)
    commanded = _ideal_platform_run(AccelerationLoop(_high_gain_compensator(), settings, HOME),
                                    8.0, bias)
    # The loop holds y = r' at DC: u = r' - (100 / 101) b, and the anchor settles there:
    # -b / w^2 = -1 mm (less 1 %).
    assert commanded.position[2] - HOME[2] == pytest.approx(-0.004 / 4.0 * 100 / 101, rel=1e-3)


def test_with_the_complement_a_biased_imu_leaves_the_pose_at_the_reference():
    bias = np.array([0.002, -0.003, 0.004, 0.0, 0.0, 0.0])
    settings = AccelerationLoopSettings(PERIOD, anchor_frequency=2.0, complement_frequency=2.0)
    loop = AccelerationLoop(_high_gain_compensator(), settings, HOME)
    commanded = _ideal_platform_run(loop, 10.0, bias)
    np.testing.assert_allclose(commanded.position, HOME, atol=2e-5)
    np.testing.assert_allclose(commanded.twist, 0.0, atol=2e-5)
    np.testing.assert_allclose(loop.bias, bias, atol=1e-5)


def test_the_tare_removes_the_mean_acceleration_of_its_window():
    """A platform settling during the tare: the plain mean takes its acceleration for bias."""
    measurement = ImuMeasurement(np.eye(3), np.zeros(3), GRAVITY, PERIOD, 300.0)
    tare = VelocityCorrectedTare(measurement, PERIOD)
    bias = np.array([0.03, -0.02, 0.05])
    rng = np.random.default_rng(5)
    time = np.arange(800) * PERIOD + 0.2
    tau = 0.15
    # z(t) = -2 mm (1 - exp(-t / tau)): velocity and acceleration in closed form.
    position = -0.002 * (1.0 - np.exp(-time / tau))
    acceleration = 0.002 / tau ** 2 * np.exp(-time / tau)
    rotation = pin.exp3(np.array([0.01, -0.02, 0.0]))
    plain = []
    for z, a in zip(position, acceleration):
        force = rotation.T @ (np.array([0.0, 0.0, a]) - GRAVITY) + bias
        force = force + rng.normal(0.0, 1e-4, 3)
        quantised = np.round(np.array([0.0, 0.0, z]) / 1e-6) * 1e-6
        tare.collect(force, rotation, quantised)
        plain.append(force + rotation.T @ GRAVITY)
    mean_acceleration = np.mean(acceleration)
    assert mean_acceleration > 4e-3         # what the plain mean takes for bias
    np.testing.assert_allclose(np.mean(plain, axis=0) - bias,
                               rotation.T @ [0.0, 0.0, mean_acceleration], atol=2e-5)
    offset = tare.finish()
    np.testing.assert_allclose(offset, bias, atol=4e-4)
    assert np.max(np.abs(offset - bias)) < 0.1 * mean_acceleration


@pytest.mark.parametrize('field, value', [('period', 0.0), ('anchor_frequency', -1.0),
                                          ('complement_frequency', 5000.0),
                                          ('complement_frequency', float('nan'))])
def test_settings_are_validated(field, value):
    values = dict(period=PERIOD, anchor_frequency=0.5, complement_frequency=2.0)
    values[field] = value
    with pytest.raises(ValueError, match=field):
        AccelerationLoopSettings(**values)


# -- the whole loop, linearised (simulator, controller, measurement, compensators) -------------

POSE, FK_POSE, BIAS = slice(24, 30), slice(30, 36), slice(6, 9)


def _linear_loop(design, complement_frequency):
    plant = SimulatedPlatformPlant(settings=PlantSettings(
        complement_frequency=complement_frequency))
    parts = full_loop.loop_parts(plant)
    stages = [[stage.discrete for stage in chain] for chain in design.axes]
    return parts, full_loop.assemble(parts, stages, with_bias=True)


def _dc_gain(loop, outputs, inputs):
    """DC gain of the loop states (the reference integrators left out: no bias reaches them)."""
    count, system = loop.loop_states, loop.system
    a, b = system.A[:count, :count], system.B[:count, inputs]
    return (system.C[outputs, :count] @ np.linalg.solve(np.eye(count) - a, b)
            + system.D[outputs, inputs])


def _pose_over_reference_pose(parts, loop, outputs, frequency):
    """Pose per reference pose at ``frequency`` [rad/s]: the response to ``r`` over the
    double integral of ``r`` that the reference pose is."""
    system, h = loop.system, parts.period
    z = np.exp(1j * frequency * h)
    response = (system.C[outputs] @ np.linalg.solve(z * np.eye(system.A.shape[0]) - system.A,
                                                    system.B[:, :6]) + system.D[outputs, :6])
    return response / (0.5 * h * h * (z + 1.0) / (z - 1.0) ** 2)


@pytest.fixture(scope='module')
def loops(design):
    return {frequency: _linear_loop(design, frequency)
            for frequency in (0.0, COMPLEMENT_FREQUENCY)}


def test_linearised_loop_without_the_complement_has_the_bias_in_its_equilibrium(loops):
    """What would have shown issue #18: a tare residual ``b`` moves the pose by ``-b / w^2``."""
    parts, loop = loops[0.0]
    assert loop.spectral_radius < 1.0
    gain = _dc_gain(loop, FK_POSE, BIAS)
    assert gain[HEAVE, 2] == pytest.approx(-1.0 / parts.anchor_frequency ** 2, rel=0.02)
    assert np.all(np.abs(np.diag(gain)[:3]) > 2.0)       # m per m/s^2, every linear axis
    # and even without a bias, surge did not reach the reference pose at 0.01 rad/s.
    alone = full_loop.assemble(parts, with_bias=True)
    ratio = _pose_over_reference_pose(parts, loop, FK_POSE, 0.01)
    reference = _pose_over_reference_pose(parts, alone, FK_POSE, 0.01)
    assert abs(ratio[0, 0] - reference[0, 0]) > 0.1


def test_linearised_loop_holds_the_reference_pose_whatever_the_bias(loops):
    parts, loop = loops[COMPLEMENT_FREQUENCY]
    assert loop.spectral_radius < 1.0
    for outputs in (POSE, FK_POSE):
        assert np.max(np.abs(_dc_gain(loop, outputs, BIAS))) < 1e-6
    # Below the anchor the compensated loop puts the platform where dynamic control alone
    # does (its own static error on the springs: within 1.3 % of the reference pose).
    alone = full_loop.assemble(parts, with_bias=True)
    for frequency in (0.001, 0.003, 0.01):
        for outputs in (POSE, FK_POSE):
            ratio = _pose_over_reference_pose(parts, loop, outputs, frequency)
            reference = _pose_over_reference_pose(parts, alone, outputs, frequency)
            np.testing.assert_allclose(ratio, reference, atol=2e-3)
            np.testing.assert_allclose(np.abs(np.diag(reference)), 1.0, atol=0.03)


def test_linearised_loop_keeps_its_margins_with_the_complement(design, loops):
    parts, _ = loops[COMPLEMENT_FREQUENCY]
    stages = [[stage.discrete for stage in chain] for chain in design.axes]
    margins = full_loop.loop_margins(parts, stages)
    before = full_loop.loop_margins(dataclasses.replace(parts, complement_frequency=0.0), stages)
    # No axis loses margin (measured: every disk margin grows, surge 0.34 -> 0.58).
    assert np.all(margins.disk_margin >= before.disk_margin), (margins, before)
    assert np.all(margins.gain_margin >= 0.98 * before.gain_margin), (margins, before)
    assert margins.coupled_disk_margin >= before.coupled_disk_margin, (margins, before)
