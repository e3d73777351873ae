"""Tests of the end-to-end design, the design file and the iterative loop."""

import copy

import control
import numpy as np
import pytest
import yaml

from hinf_accel import design, design_file, iteration, mseq, synthetic_iteration, two_dof
from hinf_accel.compensator import build_compensator
from hinf_accel.synthetic import AxisTruth, SyntheticPlatform
from hinf_reference import state_space_cost

DT = 1e-3
TRUTH = AxisTruth(gain=1.0, natural_frequency=100.0, damping_ratio=0.05,
                  lag_time_constant=0.004, extra_mode_frequency=700.0)


@pytest.fixture(scope='module')
def record():
    u = mseq.excitation(60000, amplitude=1.0, hold_samples=4)
    plant = SyntheticPlatform([TRUTH], DT, 1, noise_std=0.1, seed=21)
    return u, plant.run(u[:, np.newaxis])[:, 0]


@pytest.fixture(scope='module')
def axis_design(record):
    return design.design_axis(*record, DT)


def test_design_axis_figures(axis_design):
    result = axis_design
    check = result.verification
    assert check['gamma'] < design.DesignOptions().gamma_target + 1e-9
    assert check['sweep_norm'] < 1.0
    assert abs(check['sweep_norm'] - check['gamma']) < 0.03 * check['gamma']
    assert check['robust_stability'] < 1.0
    assert check['fit_percent'] >= 85.0
    assert abs(result.identification.parameters.natural_frequency / 100.0 - 1.0) < 0.02
    assert check['tracking_frequency_error'] < 0.1
    assert check['tracking_step_error'] < 0.05
    assert check['discrete_mismatch'] < 0.35
    # Sensor noise reaches the command amplified (eq. 8 has no K S term);
    # recorded so that a regression is visible (measured 2.88).
    assert 2.6 < check['noise_to_command_rms'] < 3.2
    assert result.sensitivity_weight.bandwidth <= \
        result.complementary_weight.crossover_frequency() * (1.0 + 1e-9)
    assert result.discrete.dt == DT
    assert result.discrete.prewarp_frequency == pytest.approx(
        result.identification.parameters.natural_frequency)


def test_cost_by_state_space_agrees_with_the_sweep(axis_design):
    """J of eq. (8) without a frequency grid (test/hinf_reference.py), two ways."""
    synthesis = axis_design.synthesis
    slicot, level_set, poles = state_space_cost(
        axis_design.identification.model, synthesis.controller,
        axis_design.complementary_weight.transfer_function(),
        axis_design.sensitivity_weight.transfer_function(),
        axis_design.controller.sensor_filter)
    print(f'J: AB13DD {slicot:.8f}, level set {level_set:.8f} '
          f'({level_set / slicot - 1.0:+.1e}), sweep {synthesis.sweep_norm:.6f}, '
          f'solver gamma {synthesis.gamma:.6f}')
    assert np.max(poles.real) < 0.0
    # Both routes are accurate to about 1e-10 (AB13DD's tolerance; the level
    # set's answer is an evaluated singular value, polished): measured within
    # 1e-12 on Intel's SkylakeX OpenBLAS kernel.
    assert level_set == pytest.approx(slicot, rel=1e-7)
    assert slicot < 1.0
    assert synthesis.sweep_norm == pytest.approx(slicot, rel=1e-4)
    assert synthesis.gamma == pytest.approx(slicot, rel=0.02)


def test_design_tracks_on_the_true_sampled_plant(axis_design):
    plant = SyntheticPlatform([TRUTH], DT, 1, noise_std=0.0)
    time = np.arange(0.0, 1.0, DT)
    reference = 5.0 * np.sin(2.0 * np.pi * 2.0 * time) * np.minimum(time / 0.2, 1.0)
    bare = plant.run(reference[:, np.newaxis])[:, 0]
    compensator = build_compensator([[axis_design.discrete]], transition_time=0.0)
    compensated = plant.run(reference[:, np.newaxis], compensator=compensator)[:, 0]
    wanted = np.ravel(control.forced_response(
        control.c2d(control.ss(two_dof.desired_response()), DT), U=reference).outputs)
    late = time > 0.3
    error_bare = np.sqrt(np.mean((bare[late] - wanted[late]) ** 2))
    error_compensated = float(np.sqrt(np.mean((compensated[late] - wanted[late]) ** 2)))
    print(f'RMS error vs G_D: bare {error_bare:.3f}, compensated {error_compensated:.3f}')
    assert error_compensated < 0.25 * error_bare
    assert error_compensated < 0.03 * 5.0   # RMS, against a 5 m/s^2 amplitude


def test_reference_band_caps_bandwidth(record):
    time = np.arange(0.0, 30.0, DT)
    slow = np.sin(2.0 * time) + 0.5 * np.sin(0.5 * time)
    result = design.design_axis(*record, DT, reference=slow)
    assert result.sensitivity_weight.reference_band == pytest.approx(2.0, abs=0.5)
    assert result.sensitivity_weight.bandwidth <= 2.5


def test_save_and_load_round_trip(tmp_path, axis_design, record):
    path = tmp_path / 'design.yaml'
    designs = [axis_design, None, [axis_design, axis_design], axis_design, None, axis_design]
    document = design_file.save_design(path, designs)
    loaded = design_file.load_design(path)
    assert loaded.schema_version == design_file.SCHEMA_VERSION
    assert loaded.dt == DT
    assert [len(chain) for chain in loaded.axes] == [1, 0, 2, 1, 0, 1]
    stage = document['axes'][0]['stages'][0]
    assert stage['data_sha256'] == design.data_hash(*record)
    assert stage['model']['natural_frequency'] == pytest.approx(
        axis_design.identification.parameters.natural_frequency)
    assert stage['gamma'] == pytest.approx(axis_design.synthesis.gamma)
    assert stage['sweep_norm'] == pytest.approx(axis_design.synthesis.sweep_norm)
    assert set(stage['weights']) == {'complementary', 'sensitivity'}
    np.testing.assert_array_equal(loaded.axes[0][0].discrete.a, axis_design.discrete.a)
    np.testing.assert_array_equal(loaded.axes[0][0].discrete.d, axis_design.discrete.d)
    # The file's compensator behaves exactly like one built from the design.
    direct = build_compensator([[d.discrete for d in (entry if isinstance(entry, list)
                                                      else [entry] if entry else [])]
                                for entry in designs])
    from_file = loaded.compensator()
    rng = np.random.default_rng(2)
    for reference, measured in zip(rng.normal(size=(300, 6)), rng.normal(size=(300, 6))):
        np.testing.assert_array_equal(from_file.step(reference, measured),
                                      direct.step(reference, measured))


@pytest.mark.parametrize('mutate, field', [
    (lambda doc: doc['axes'][2]['stages'][0].pop('gamma'), r'axes\[2\]\.stages\[0\]\.gamma'),
    (lambda doc: doc['axes'][0]['stages'][0]['controller']['discrete']['A'].pop(),
     r'axes\[0\]\.stages\[0\]\.controller\.discrete\.A'),
    (lambda doc: doc['axes'][3]['stages'][0].update(data_sha256='xyz'),
     r'axes\[3\]\.stages\[0\]\.data_sha256'),
    (lambda doc: doc['axes'][0]['stages'][0]['model'].update(natural_frequency=-1.0),
     r'axes\[0\]\.stages\[0\]\.model\.natural_frequency'),
    (lambda doc: doc.update(schema_version=99), r'file\.schema_version'),
    (lambda doc: doc.update(control_rate_hz=500.0), r'file\.control_rate_hz'),
    (lambda doc: doc['axes'][1].update(name='heave'), r'axes\[1\]\.name'),
    (lambda doc: doc.update(created='yesterday'), r'file\.created'),
])
def test_loader_names_the_bad_field(tmp_path, axis_design, mutate, field):
    path = tmp_path / 'design.yaml'
    document = copy.deepcopy(design_file.save_design(path, [axis_design] * 6))
    mutate(document)
    path.write_text(yaml.safe_dump(document))
    with pytest.raises(design_file.DesignFileError, match=field):
        design_file.load_design(path)


def test_iterate_design_meets_the_spec():
    rng = np.random.default_rng(8)
    axes = [AxisTruth(gain=g, natural_frequency=w, damping_ratio=z, lag_time_constant=t)
            for g, w, z, t in [(1.0, 100, 0.05, 0.004), (0.97, 95, 0.04, 0.004),
                               (1.02, 105, 0.06, 0.005), (1.0, 110, 0.05, 0.003),
                               (0.98, 90, 0.05, 0.004), (1.0, 120, 0.07, 0.006)]]
    coupling = 0.02 * rng.standard_normal((6, 6))
    np.fill_diagonal(coupling, 0.0)
    plant = SyntheticPlatform(axes, DT, delay_samples=1, noise_std=0.05, coupling=coupling,
                              seed=9)
    spec = iteration.IterationSpec(max_tracking_error=0.25, band=(1.0, 150.0))
    result = synthetic_iteration.iterate_design(plant.run, rounds=2, spec=spec, duration=20.0)
    first, last = result.rounds[0], result.rounds[-1]
    assert not np.any(first.satisfied)            # the bare platform rings
    assert np.all(first.tracking_error > 3.0)
    assert result.satisfied
    assert np.all(last.tracking_error < spec.max_tracking_error)
    assert np.all(last.tracking_error < 0.05 * first.tracking_error)
    assert all(len(chain) >= 1 for chain in result.stages)
    for chain in result.stages:
        for stage in chain:
            assert stage.synthesis.sweep_norm < 1.0
    # The returned compensator is usable as it is.
    assert result.compensator.step(np.ones(6), np.ones(6)).shape == (6,)
