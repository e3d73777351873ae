"""Acceleration feedback on the simulated platform: the checks of issue #4.

One identification of all six axes (single-axis M-sequence experiments on
the simulated platform with default parameters) is shared by the module;
each axis is designed from it as the ``hinf_design`` command does.  Then:
the heave resonance against the simulator's dominant mode, the validation
fit, J by state space (no frequency grid), the closed loop with the
simulator, and the seed's Figure 10 step test.
"""

import dataclasses

import numpy as np
import pytest

from hinf_accel import design, design_logs, mseq, platform_iteration
from hinf_accel.axis_experiments import axis_excitation, single_axis_experiments, washout
from hinf_accel.design_file import default_design_path, load_design, save_design
from hinf_accel.platform_plant import PlantSettings, SimulatedPlatformPlant
from hinf_reference import state_space_cost
from parallel_platform.control import ReferenceRejected
from parallel_platform.model import AXIS_NAMES
from platform_apps import hinf_design as cli
from platform_apps.step_test import step_test

AXES = AXIS_NAMES
SETTINGS = platform_iteration.ExperimentSettings()


@pytest.fixture(scope='module')
def plant():
    return SimulatedPlatformPlant()


@pytest.fixture(scope='module')
def experiments(plant):
    return single_axis_experiments(plant, SETTINGS.duration, SETTINGS.amplitudes,
                                   SETTINGS.hold_samples, settle_time=SETTINGS.settle_time,
                                   lead_time=SETTINGS.lead_time,
                                   washout_frequency=SETTINGS.washout_frequency, jobs=2)


@pytest.fixture(scope='module')
def designs(experiments):
    result = []
    for axis in range(len(AXES)):
        result.append(design.design_axis(*experiments.record(axis), experiments.dt,
                                         design.PLATFORM_DESIGN_OPTIONS))
    return result


@pytest.fixture(scope='module')
def design_file(designs, tmp_path_factory):
    path = tmp_path_factory.mktemp('design') / 'acceleration_feedback.yaml'
    save_design(path, designs)
    return load_design(path)


# -- the plant interface -------------------------------------------------------------------


class _RecordingCompensator:
    """Pass-through that remembers what the plant gave it."""

    def __init__(self, offset):
        self.offset = offset
        self.calls = []

    def step(self, reference, measured, fresh):
        self.calls.append((np.array(reference), np.array(measured), bool(fresh)))
        return np.asarray(reference) + self.offset


def test_plant_calls_the_compensator_every_sample_and_uses_its_output(plant):
    reference = axis_excitation(400, 2, 1.0, plant.dt)
    offset = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    compensator = _RecordingCompensator(offset)
    record = plant.run_record(reference, compensator=compensator)
    assert len(compensator.calls) == len(reference)
    given_measured = np.array([call[1] for call in compensator.calls])
    np.testing.assert_array_equal(given_measured, record.loop_measured)
    # y' = y - b, b the low-pass of y - u at the complement's corner (AccelerationLoop).
    gain = 1.0 - np.exp(-plant.settings.complement_frequency * plant.dt)
    bias = np.zeros(6)
    for k in range(1, len(reference)):
        bias = bias + gain * (record.measured[k] - record.command[k - 1] - bias)
        np.testing.assert_allclose(record.loop_measured[k], record.measured[k] - bias,
                                   atol=1e-12)
    np.testing.assert_array_equal(record.loop_measured[0], record.measured[0])
    np.testing.assert_array_equal(np.array([call[0] for call in compensator.calls]),
                                  record.loop_reference)
    np.testing.assert_allclose(record.command, record.loop_reference + offset)
    assert all(call[2] for call in compensator.calls)      # IMU at the control rate
    # The measurement of period k is the IMU sample of t_k-1.
    np.testing.assert_allclose(record.time[1:] - record.measurement_time[1:], plant.dt,
                               atol=1e-9)
    # The 0.5 m/s^2 added by the 'compensator' reaches the endplate (less the
    # part motor friction takes while the PD terms catch up).
    bare = plant.run_record(reference)
    added = np.mean(record.true_acceleration[50:150, 2] - bare.true_acceleration[50:150, 2])
    assert 0.25 < added < 0.6


def test_plant_runs_are_deterministic_and_anchor_free_without_compensator(plant):
    reference = axis_excitation(300, 3, 2.0, plant.dt)
    first = plant.run_record(reference)
    second = plant.run_record(reference)
    np.testing.assert_array_equal(first.measured, second.measured)
    np.testing.assert_array_equal(plant.run(reference), first.measured)
    # No compensator: the dynamic controller gets the reference exactly.
    np.testing.assert_array_equal(first.command, reference)
    np.testing.assert_array_equal(first.loop_reference, reference)


def test_measured_linear_acceleration_is_the_true_one_at_rest_after_the_tare(plant):
    record = plant.run_record(np.zeros((500, 6)))
    # Biases of 0.03, -0.02, 0.05 m/s^2 are tared; noise is 0.02 m/s^2 per sample.
    assert np.all(np.abs(record.measured[:, :3].mean(axis=0)) < 0.005)
    assert np.all(record.measured[:, :3].std(axis=0) < 0.03)
    np.testing.assert_allclose(record.accelerometer_offset, [0.03, -0.02, 0.05], atol=0.005)
    # Angular: differentiated gyro noise after the 300 rad/s filter.
    assert np.all(record.measured[:, 3:].std(axis=0) < 0.3)


def test_washed_out_excitation_stays_in_the_workspace():
    dt = 1e-3
    excitation = axis_excitation(20000, 2, 2.0, dt, hold_samples=8)
    velocity = np.cumsum(excitation[:, 2]) * dt
    position = np.cumsum(velocity) * dt
    assert np.max(np.abs(position)) < 0.06                 # m, workspace +-0.15
    raw = np.zeros_like(excitation)
    raw[:, 2] = np.sign(excitation[:, 2])                   # not washed out: drifts away
    assert np.max(np.abs(np.cumsum(np.cumsum(washout(raw, dt, 0.0)[:, 2]) * dt) * dt)) > 0.15


def test_a_reference_leaving_the_workspace_is_rejected(plant):
    reference = np.zeros((800, 6))
    reference[:, 2] = 2.0                                    # 0.64 m in 0.8 s
    with pytest.raises(ReferenceRejected, match='outside the workspace'):
        plant.run(reference)


# -- identification ------------------------------------------------------------------------


def test_heave_resonance_within_5_percent_of_the_simulator_mode(plant, designs):
    mode = plant.dominant_mode()
    identified = designs[2].identification.parameters.natural_frequency
    print(f'heave: identified {identified:.2f} rad/s, simulator dominant mode '
          f'{mode.frequency:.2f} rad/s')
    assert abs(identified / mode.frequency - 1.0) < 0.05


@pytest.mark.parametrize('axis', range(len(AXES)), ids=AXES)
def test_validation_fit_at_least_85_percent(designs, axis):
    fit = designs[axis].identification.fit_percent
    print(f'{AXES[axis]}: validation fit {fit:.1f} %')
    assert fit >= 85.0


def test_cross_coupling_is_measured_and_reported(experiments):
    coupling = experiments.cross_coupling()
    np.testing.assert_allclose(np.diag(coupling.rms_ratio), 1.0)
    assert np.all(np.isfinite(coupling.gain_matrix))
    print('RMS(response) / RMS(excited), %, columns = excited axis:')
    print(np.array2string(100.0 * coupling.rms_ratio, precision=1, suppress_small=True))
    # Heave drives the other axes by no more than noise and a few per cent...
    assert np.all(np.delete(coupling.rms_ratio[:, 2], 2) < 0.15)
    # ...but surge and sway excite pitch and roll strongly through the coupled
    # surge-pitch and sway-roll structural modes (65 rad/s with the motors free):
    # 1.3 rad/s^2 per m/s^2, i.e. 0.6 m/s^2 at the payload's centre of mass
    # 0.45 m up. The seed's independence assumption holds only roughly there.
    assert coupling.rms_ratio[4, 0] > 1.0 and coupling.rms_ratio[3, 1] > 1.0


# -- design --------------------------------------------------------------------------------


@pytest.mark.parametrize('axis', range(len(AXES)), ids=AXES)
def test_cost_below_one_by_an_independent_sweep(designs, axis):
    """J of eq. (8) by state space (AB13DD and a level-set iteration), no frequency grid."""
    stage = designs[axis]
    synthesis = stage.synthesis
    slicot, level_set, poles = state_space_cost(
        stage.identification.model, synthesis.controller,
        stage.complementary_weight.transfer_function(),
        stage.sensitivity_weight.transfer_function(), stage.controller.sensor_filter)
    print(f'{AXES[axis]}: gamma {synthesis.gamma:.4f}, J (AB13DD) {slicot:.6f}, '
          f'J (level set) {level_set:.6f} ({level_set / slicot - 1.0:+.1e}), '
          f'J (sweep) {synthesis.sweep_norm:.4f}')
    assert np.max(poles.real) < 0.0
    # Measured within 2e-10 (roll, pitch) on Intel's SkylakeX OpenBLAS kernel.
    assert level_set == pytest.approx(slicot, rel=1e-7)
    assert slicot < 1.0
    assert synthesis.sweep_norm == pytest.approx(slicot, rel=1e-3)


def test_closed_loop_with_the_simulator_is_stable(plant, design_file):
    """Long run, all six compensators in: every axis excited at once, then at rest."""
    dt = plant.dt
    lead, active, rest = 500, 6000, 6000
    raw = np.zeros((lead + active + rest, 6))
    for axis, amplitude in enumerate(SETTINGS.amplitudes):
        # Six shifts of one M-sequence: simultaneous, uncorrelated excitation.
        raw[lead:lead + active, axis] = mseq.excitation(active, 0.5 * amplitude, 8, order=8,
                                                        initial_state=1 + 37 * axis)
    record = plant.run_record(washout(raw, dt), compensator=design_file.compensator())
    bare = plant.run_record(np.zeros((2000, 6)))
    noise = np.std(bare.measured, axis=0)
    late = np.std(record.measured[-2000:], axis=0)
    print('RMS at rest with feedback / without:', np.round(late / noise, 2))
    print('largest pose offset [m, rad]:', np.round(np.max(np.abs(record.pose_offset), axis=0), 3))
    # Back at rest the measured acceleration is the sensor noise plus what the
    # feedback makes of it, and neither it nor the command grows.
    assert np.all(late < 1.5 * noise)
    for series in (record.measured, record.command):
        last, before = np.std(series[-1000:], axis=0), np.std(series[-2000:-1000], axis=0)
        assert np.all(last < 1.25 * before + 0.1 * noise)
    assert np.max(np.abs(record.pose_offset)) < 0.06
    assert np.max(np.abs(record.pose_offset[-1, :3])) < 0.03


# -- Figure 10 -----------------------------------------------------------------------------


def _check_figure10(result):
    metrics = result.metrics
    print(f'RMS error vs G_D: dynamic {metrics["dynamic"]["rms_error"]:.3f}, feedback '
          f'{metrics["feedback"]["rms_error"]:.3f} m/s^2, ratio {metrics["rms_ratio"]:.1f}; '
          f'vibration {metrics["dynamic"]["vibration_db"]:.1f} -> '
          f'{metrics["feedback"]["vibration_db"]:.1f} dB; max cross-axis '
          f'{100 * metrics["feedback"]["max_cross_axis"]:.1f} %')
    assert metrics['rms_ratio'] >= 5.0
    assert metrics['vibration_reduction_db'] >= 20.0
    assert metrics['feedback']['max_cross_axis'] < 0.10
    assert result.desired_bandwidth == pytest.approx(100.0)     # the seed's G_D


def test_figure10_step_test_with_feedback(plant, design_file):
    _check_figure10(step_test(plant, design_file))


def test_committed_design_file_meets_figure10_and_is_small(plant):
    path = default_design_path()
    assert path.stat().st_size < 200_000
    loaded = load_design(path)
    assert [len(chain) >= 1 for chain in loaded.axes] == [True] * len(AXES)
    for chain in loaded.axes:
        for stage in chain:
            assert stage.gamma < 1.0 and stage.sweep_norm < 1.0
    _check_figure10(step_test(plant, loaded))


def test_platform_experiments_command_runs_figure10(tmp_path, capsys):
    from platform_apps import experiments
    assert experiments.main(['figure10', '--out', str(tmp_path)]) == 0
    output = capsys.readouterr().out
    assert (tmp_path / 'figure10_acceleration_feedback.png').stat().st_size > 10_000
    assert 'RMS error ratio' in output
    assert experiments.main(['figure10', '--out', str(tmp_path), '--design',
                             str(tmp_path / 'missing.yaml')]) == 1


# -- the command-line tool and logs --------------------------------------------------------


def test_design_from_a_log_with_the_command_line_tool(experiments, designs, tmp_path, capsys):
    log = tmp_path / 'log.npz'
    design_logs.save_log(log, experiments)
    config = tmp_path / 'feedback.yaml'
    status = cli.main(['--from-log', str(log), '--config', str(config), '--out',
                       str(tmp_path / 'report'), '--quiet'])
    output = capsys.readouterr().out
    assert status == 0
    loaded = load_design(config)
    for axis, chain in enumerate(loaded.axes):
        # The log holds exactly the fixture's records: the same designs.
        assert chain[0].raw['data_sha256'] == designs[axis].data_sha256
        assert chain[0].gamma == pytest.approx(designs[axis].synthesis.gamma, rel=1e-6)
    for name in AXES:
        assert (tmp_path / 'report' / f'figure8_{name}.png').stat().st_size > 10_000
    for name in ('weights', 'closed_loop', 'cross_coupling'):
        assert (tmp_path / 'report' / f'{name}.png').is_file()
    assert 'heave' in output and 'not verified' in output


def test_csv_log_and_its_errors(tmp_path):
    rng = np.random.default_rng(3)
    time = np.arange(2000) * 1e-3
    table = np.column_stack([time, rng.normal(size=(2000, 12)), np.full(2000, 2)])
    path = tmp_path / 'log.csv'
    header = ','.join(['time'] + [f'ref_{a}' for a in AXES] + [f'meas_{a}' for a in AXES]
                      + ['axis'])
    np.savetxt(path, table, delimiter=',', header=header, comments='')
    log = design_logs.load_log(path)
    assert log.dt == pytest.approx(1e-3)
    assert log.segments(2) == [(0, 2000)] and log.segments(0) == []
    np.testing.assert_array_equal(log.record(2)[0], table[:, 3])
    np.savetxt(path, table[:, :10], delimiter=',')
    with pytest.raises(design_logs.LogError, match='13 or 14 columns'):
        design_logs.load_log(path)
    table[5, 0] = 0.5
    np.savetxt(path, table, delimiter=',')
    with pytest.raises(design_logs.LogError, match='uniformly spaced'):
        design_logs.load_log(path)


def test_plant_settings_are_validated():
    with pytest.raises(ValueError, match='angular_filter_frequency'):
        SimulatedPlatformPlant(settings=dataclasses.replace(
            PlantSettings(), angular_filter_frequency=5000.0)).run(np.zeros((2, 6)))
