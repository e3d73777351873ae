"""The linearised compensated loop (hinf_accel.full_loop) against the nonlinear simulator."""

import dataclasses

import control
import numpy as np
import pytest

from hinf_accel import full_loop
from hinf_accel.compensator import build_compensator
from hinf_accel.design_file import default_design_path, load_design
from hinf_accel.platform_plant import SimulatedPlatformPlant
from parallel_platform.model import HEAVE
from parallel_platform.simulator import load_default_simulator_config

STEP_START, PERIODS = 100, 600


@pytest.fixture(scope='module')
def stages():
    design = load_design(default_design_path())
    return [[stage.discrete for stage in chain] for chain in design.axes]


@pytest.fixture(scope='module')
def plant():
    return SimulatedPlatformPlant()


@pytest.fixture(scope='module')
def parts(plant):
    return full_loop.loop_parts(plant)


@pytest.fixture(scope='module')
def margins(parts, stages):
    return full_loop.loop_margins(parts, stages)


def _with_heave_feedback_gain(stages, factor):
    """The design with heave's measurement path (``y`` column of B and D) times ``factor``."""
    scaled = [list(chain) for chain in stages]
    stage = scaled[HEAVE][0]
    b, d = stage.b.copy(), stage.d.copy()
    b[:, 1] *= factor
    d[1] *= factor
    scaled[HEAVE][0] = dataclasses.replace(stage, b=b, d=d)
    return scaled


def _step(axis, amplitude):
    reference = np.zeros((PERIODS, 6))
    reference[STEP_START:, axis] = amplitude
    return reference


def _relative_rms(linear, nonlinear):
    return float(np.sqrt(np.mean((linear - nonlinear) ** 2)) / np.sqrt(np.mean(nonlinear ** 2)))


def test_committed_design_closes_a_stable_loop(parts, stages):
    loop = full_loop.assemble(parts, stages)
    assert loop.spectral_radius < 1.0
    # Dynamic control alone: the slowest pole is the anchor's (0.5 rad/s, critically damped).
    alone = full_loop.assemble(parts)
    slowest = -np.log(alone.spectral_radius) / parts.period
    assert slowest == pytest.approx(0.5, rel=0.03)


def test_margins_of_the_committed_design(margins):
    assert np.all(margins.gain_margin > 1.2)
    assert np.all(margins.phase_margin > 15.0)
    assert np.all(margins.disk_margin > 0.2)
    # Perturbing one loop is a special case of perturbing all six at once.
    assert 0.1 < margins.coupled_disk_margin <= margins.disk_margin.min() + 1e-9


def test_raised_gain_is_flagged_where_the_nonlinear_loop_diverges(parts, stages, margins, plant):
    def radius(factor):
        return full_loop.assemble(parts, _with_heave_feedback_gain(stages, factor)).spectral_radius

    low, high = 1.0, 4.0
    assert radius(low) < 1.0 < radius(high)
    for _ in range(16):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if radius(middle) < 1.0 else (low, middle)
    # Two routes to the same limit: eigenvalues of the closed loop, the Nyquist
    # sweep of the heave loop broken at its measurement.
    assert low == pytest.approx(margins.gain_margin[HEAVE], rel=1e-3)
    limit = plant.platform.actuator.torque_limit
    for factor, diverges in ((0.8 * low, False), (1.25 * low, True)):
        assert (radius(factor) > 1.0) == diverges
        compensator = build_compensator(_with_heave_feedback_gain(stages, factor))
        record = plant.run_record(_step(HEAVE, 0.5), compensator=compensator)
        peak_torque = np.abs(record.motor_torques).max()
        settled = record.true_acceleration[-100:, HEAVE]
        if diverges:
            assert peak_torque >= limit - 1e-6
            assert np.abs(settled - 0.5).max() > 1.0
        else:
            # Where the stable linear loop settles: the raised measurement gain also lowers
            # the DC gain (u = r / factor where the loop takes its own command for y, below
            # the complement's 5 rad/s), so not at 0.5.
            linear = control.forced_response(
                full_loop.assemble(parts, _with_heave_feedback_gain(stages, factor)).system,
                U=_step(HEAVE, 0.5).T).outputs[12 + HEAVE, -100:]
            assert peak_torque < 0.5 * limit
            assert np.abs(settled - linear).max() < 0.15


def _ideal_plant():
    """The simulator without what the linearisation leaves out (friction, quantisation, IMU
    noise and bias)."""
    config = load_default_simulator_config()
    config = dataclasses.replace(
        config, friction=dataclasses.replace(config.friction, enabled=False),
        encoder_quantisation_enabled=False,
        imu=dataclasses.replace(config.imu, noise_enabled=False, bias_enabled=False))
    return SimulatedPlatformPlant(simulator_config=config)


@pytest.mark.parametrize('axis, amplitude, coupled', [(HEAVE, 0.5, None), (0, 0.3, 4)])
def test_step_response_matches_the_nonlinear_simulator(stages, axis, amplitude, coupled):
    plant = _ideal_plant()
    loop = full_loop.assemble(full_loop.loop_parts(plant), stages)
    reference = _step(axis, amplitude)
    record = plant.run_record(reference, compensator=build_compensator(stages))
    outputs = control.forced_response(loop.system, U=reference.T).outputs
    measured, command, true_acceleration = outputs[:6].T, outputs[6:12].T, outputs[12:].T
    assert _relative_rms(true_acceleration[:, axis], record.true_acceleration[:, axis]) < 0.01
    assert _relative_rms(measured[:, axis], record.measured[:, axis]) < 0.01
    assert _relative_rms(command[:, axis], record.command[:, axis]) < 0.01
    if coupled is not None:     # surge drives pitch through the coupled structural mode
        peak = np.abs(record.true_acceleration[:, coupled]).max()
        assert peak > 0.2 * amplitude
        assert np.abs(true_acceleration[:, coupled]).max() == pytest.approx(peak, rel=0.02)


def test_step_response_with_friction_and_noise(plant, parts, stages):
    record = plant.run_record(_step(HEAVE, 0.5), compensator=build_compensator(stages))
    loop = full_loop.assemble(parts, stages)
    outputs = control.forced_response(loop.system, U=_step(HEAVE, 0.5).T).outputs
    assert _relative_rms(outputs[12 + HEAVE], record.true_acceleration[:, HEAVE]) < 0.05
