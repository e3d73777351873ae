"""The seed's Figures 6, 7 and 10 on the simulated platform: plots, metrics table, JSON.

``platform_experiments [figure6|figure7|figure10|all] [--out DIR] [--json PATH]``
(``make figures``); ``tools/readme_report.py`` turns the JSON into the README's tables.
"""

import argparse
from dataclasses import dataclass
import json
from pathlib import Path
import sys

import numpy as np

from hinf_accel.design_file import default_design_path
from hinf_accel.platform_plant import SimulatedPlatformPlant
from parallel_platform.control_config import (load_default_dynamic_control_config,
                                              load_dynamic_control_config)
from parallel_platform.model import load_default_platform, load_platform
from parallel_platform.simulator import load_default_simulator_config, load_simulator_config
from platform_apps.plotting import headless_pyplot
from platform_apps.step_runs import (ExperimentSetup, FIGURE6_DURATIONS, FIGURE6_LEVELS,
                                     FIGURE7_DURATIONS, FIGURE7_LEVELS, run_step_experiment)
from platform_apps.step_test import metrics_table as table10
from platform_apps.step_test import plot_figure10, step_test

SPECTRUM_BAND = (30.0, 1000.0)      # rad/s searched for the vibration peak
MAX_LAG = 0.3                       # s, largest lag searched


# -- metrics ---------------------------------------------------------------------------------


def best_lag(signal, reference, period, max_lag=MAX_LAG):
    """Delay of ``signal`` behind ``reference`` that best aligns them [s].

    The shift ``s >= 0`` minimising ``sum (signal(t + s) - reference(t))^2``
    over the overlap, refined between samples by a parabola through the
    three best shifts.

    Parameters
    ----------
    signal, reference : numpy.ndarray, shape (n,)
        Same sampling.
    period : float
        Sample period [s].
    max_lag : float
        Largest shift tried [s].
    """
    signal = np.asarray(signal, dtype=float)
    reference = np.asarray(reference, dtype=float)
    shifts = np.arange(0, min(int(max_lag / period), len(signal) // 2))
    cost = np.array([np.mean((signal[shift:] - reference[:len(reference) - shift]) ** 2)
                     for shift in shifts])
    best = int(np.argmin(cost))
    offset = 0.0
    if 0 < best < len(cost) - 1:
        left, middle, right = cost[best - 1:best + 2]
        curvature = left - 2.0 * middle + right
        if curvature > 0.0:
            offset = 0.5 * (left - right) / curvature
    return (best + offset) * period


def spectral_peak(signal, period, band=SPECTRUM_BAND, padding=16, window=True):
    """Frequency of the largest spectral peak of ``signal`` inside ``band`` [rad/s].

    Mean removed, Hann window (unless ``window`` is False: for a transient
    that starts at the first sample and dies out by itself), zero-padded to
    ``padding`` times its length (interpolates the peak between the bins of
    the record length).

    Returns
    -------
    peak : float
        [rad/s].
    frequencies, magnitude : numpy.ndarray
        The one-sided spectrum [rad/s] and its magnitude (units of ``signal`` times s).
    """
    signal = np.asarray(signal, dtype=float)
    signal = signal - signal.mean()
    if window:
        signal = signal * np.hanning(len(signal))
    size = padding * len(signal)
    magnitude = np.abs(np.fft.rfft(signal, size)) * period
    frequencies = 2.0 * np.pi * np.fft.rfftfreq(size, period)
    inside = (frequencies >= band[0]) & (frequencies <= band[1])
    peak = frequencies[inside][np.argmax(magnitude[inside])]
    return float(peak), frequencies, magnitude


def position_metrics(record, start_index):
    """Heave tracking metrics of a Figure 6 run, FK height (as the seed measured) and true.

    Returns
    -------
    dict
        ``peak_error`` [m] (FK height of the encoder angles minus reference,
        from the first step on), ``lag`` [s] (:func:`best_lag`),
        ``overshoot`` [fraction of the travel] above the final reference;
        ``true_peak_error``, ``true_lag`` and ``true_overshoot`` the same for
        the true endplate height of the simulator.
    """
    reference = record.reference_position[start_index:, 2]
    measured = record.fk_position[start_index:, 2]
    true = record.true_position[start_index:, 2]
    period = float(record.time[1] - record.time[0])
    travel = reference[-1] - reference[0]
    return {
        'peak_error': float(np.max(np.abs(measured - reference))),
        'lag': best_lag(measured - reference[0], reference - reference[0], period),
        'overshoot': float(max(0.0, (np.max(measured) - reference[-1]) / travel)),
        'true_peak_error': float(np.max(np.abs(true - reference))),
        'true_lag': best_lag(true - reference[0], reference - reference[0], period),
        'true_overshoot': float(max(0.0, (np.max(true) - reference[-1]) / travel)),
    }


def acceleration_metrics(record, simulator_config, gravity, start_index, dominant_frequency):
    """Heave acceleration metrics of a Figure 7 run (IMU, gravity removed with FK orientation).

    The vibration frequency is the spectral peak of the time derivative of the
    error ``IMU - reference`` over the free ringing after the last reference
    step (to the end of the record). For a step of height ``A`` that
    derivative is ``A (G - 1)`` in the frequency domain, ``G`` the closed loop
    from reference to measured acceleration: flat where ``G`` is 1 or 0 and
    peaked at the resonance. Earlier steps are left out because steps 0.2 s
    apart would imprint a comb of period 2 pi / 0.2 s = 31 rad/s on the spectrum.

    Returns
    -------
    dict
        ``rms_error`` and ``peak_error`` [m/s^2] of the IMU heave acceleration
        against the reference from the first step on, ``lag`` [s],
        ``spectral_peak`` [rad/s], ``dominant_mode`` [rad/s] of the linearised
        simulator, ``spectrum`` (frequencies [rad/s], magnitude).
    """
    measured = record.imu_acceleration(simulator_config, gravity)[start_index:, 2]
    reference = record.reference_acceleration[start_index:, 2]
    period = float(record.time[1] - record.time[0])
    error = measured - reference
    last_step = int(np.flatnonzero(np.diff(reference))[-1]) + 1
    ringing = np.gradient(error, period)[max(0, last_step - 2):]
    peak, frequencies, magnitude = spectral_peak(ringing, period, window=False)
    return {
        'rms_error': float(np.sqrt(np.mean(error ** 2))),
        'peak_error': float(np.max(np.abs(error))),
        'lag': best_lag(measured, reference, period),
        'spectral_peak': peak,
        'dominant_mode': dominant_frequency,
        'spectrum': (frequencies, magnitude),
    }


# -- experiments -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Figure6Result:
    """Records and metrics of the Figure 6 experiment (keys ``'pd'`` and ``'dynamic'``)."""

    records: dict
    metrics: dict
    start_index: int


@dataclass(frozen=True)
class Figure7Result:
    """Record and metrics of the Figure 7 experiment.

    ``imu_acceleration`` is the IMU-measured linear acceleration in the base
    frame with gravity removed, shape (n, 3) [m/s^2].
    """

    record: object
    metrics: dict
    start_index: int
    dominant_mode: object
    imu_acceleration: np.ndarray


def figure6(setup):
    """Seed Figure 6: PD position control against dynamic control, same gains.

    Heave reference +10 m/s^2 for 0.1 s then -10 m/s^2 for 0.1 s, centred on
    home (it starts half its travel below, so it stays inside the +-0.15 m
    workspace). The endplate height comes from forward kinematics of the
    encoder angles, as the seed measured it, and beside it the true height
    the simulator knows: the encoders read the motor side of the compliant
    transmission, so the two differ by the transmission's flex.
    """
    records, metrics = {}, {}
    for kind in ('pd', 'dynamic'):
        record, start_index, _ = run_step_experiment(setup, FIGURE6_LEVELS,
                                                     FIGURE6_DURATIONS, kind)
        records[kind] = record
        metrics[kind] = position_metrics(record, start_index)
    return Figure6Result(records, metrics, start_index)


def figure7(setup):
    """Seed Figure 7: IMU acceleration under dynamic control.

    Heave reference +5 m/s^2 for 0.2 s then -5 m/s^2 for 0.2 s, centred on
    home; the IMU-measured endplate acceleration shows the vibration of the
    compliant transmission near the dominant mode, and the lag.
    """
    record, start_index, simulator = run_step_experiment(setup, FIGURE7_LEVELS,
                                                         FIGURE7_DURATIONS, 'dynamic')
    mode = simulator.dominant_mode() if simulator.compliant else None
    metrics = acceleration_metrics(record, setup.simulator_config, setup.platform.gravity,
                                   start_index, mode.frequency if mode else float('nan'))
    return Figure7Result(record, metrics, start_index, mode,
                         record.imu_acceleration(setup.simulator_config, setup.platform.gravity))


def figure10(setup, design_path=None):
    """Seed Figure 10: the Figure 7 steps with acceleration feedback, beside dynamic control.

    Parameters
    ----------
    setup : ExperimentSetup
    design_path : pathlib.Path, optional
        Design file (``config/acceleration_feedback.yaml`` when omitted).

    Returns
    -------
    platform_apps.step_test.StepTestResult
    """
    plant = SimulatedPlatformPlant(setup.platform, setup.simulator_config, setup.control_config)
    return step_test(plant, design_path)


# -- plots and table -------------------------------------------------------------------------


def plot_figure6(result, path):
    """Endplate height against time: reference, PD and dynamic control, FK and true."""
    plt = headless_pyplot()
    figure, axis = plt.subplots(figsize=(7.0, 4.5))
    start = result.start_index
    pd_record = result.records['pd']
    time = pd_record.time[start:] - pd_record.time[start]
    base = pd_record.reference_position[start, 2]
    axis.plot(time, 1e3 * (pd_record.reference_position[start:, 2] - base), 'k--',
              label='reference')
    cases = (('C0', 'pd', 'PD position control'), ('C1', 'dynamic', 'dynamic control'))
    for colour, kind, label in cases:
        record = result.records[kind]
        metrics = result.metrics[kind]
        axis.plot(time, 1e3 * (record.fk_position[start:, 2] - base), color=colour,
                  label=f'{label}, encoder FK (peak error {1e3 * metrics["peak_error"]:.1f} '
                        f'mm, lag {1e3 * metrics["lag"]:.0f} ms)')
        axis.plot(time, 1e3 * (record.true_position[start:, 2] - base), color=colour,
                  linestyle=':', label=f'{label}, true endplate (peak error '
                                       f'{1e3 * metrics["true_peak_error"]:.1f} mm)')
    ratios = figure6_ratios(result)
    axis.text(0.02, 0.97, f'PD / dynamic peak error: {ratios["fk"]:.1f}x (encoder FK), '
                          f'{ratios["true"]:.1f}x (true)', transform=axis.transAxes,
              verticalalignment='top', fontsize=8)
    axis.set_xlabel('time [s]')
    axis.set_ylabel('endplate height [mm]')
    axis.set_title('Figure 6: vertical motion, +-10 m/s^2 for 0.1 s each')
    axis.grid(True, alpha=0.3)
    axis.legend(loc='lower right', fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def figure6_ratios(result):
    """PD over dynamic peak position error, ``'fk'`` (encoder FK, the seed's) and ``'true'``."""
    pd_metrics, dynamic = result.metrics['pd'], result.metrics['dynamic']
    return {'fk': pd_metrics['peak_error'] / dynamic['peak_error'],
            'true': pd_metrics['true_peak_error'] / dynamic['true_peak_error']}


def plot_figure7(result, path):
    """IMU heave acceleration against the reference, and the spectrum of its error rate."""
    plt = headless_pyplot()
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(7.0, 7.0))
    start = result.start_index
    record = result.record
    time = record.time[start:] - record.time[start]
    metrics = result.metrics
    top.plot(time, record.reference_acceleration[start:, 2], 'k--', label='reference')
    top.plot(time, result.imu_acceleration[start:, 2],
             label='IMU (gravity removed with the FK orientation)')
    top.set_xlabel('time [s]')
    top.set_ylabel('heave acceleration [m/s^2]')
    top.set_title('Figure 7: acceleration measured on the endplate, dynamic control')
    top.grid(True, alpha=0.3)
    top.legend(loc='upper right')
    frequencies, magnitude = metrics['spectrum']
    shown = (frequencies > 5.0) & (frequencies < 1500.0)
    bottom.semilogx(frequencies[shown], magnitude[shown])
    bottom.axvline(metrics['spectral_peak'], color='C1',
                   label=f'peak {metrics["spectral_peak"]:.0f} rad/s')
    if np.isfinite(metrics['dominant_mode']):
        bottom.axvline(metrics['dominant_mode'], color='C2', linestyle=':',
                       label=f'dominant mode {metrics["dominant_mode"]:.0f} rad/s')
    bottom.set_xlabel('frequency [rad/s]')
    bottom.set_ylabel('|FFT| of d/dt (IMU - ref.) after the last step')
    bottom.grid(True, which='both', alpha=0.3)
    bottom.legend(loc='upper right')
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def metrics_table(figure6_result=None, figure7_result=None):
    """The metrics as a plain-text table (one row per run; Figure 6 twice: FK and true)."""
    header = (f'{"experiment":<10} {"controller":<10} {"position":<11} {"peak pos err":>13} '
              f'{"lag":>8} {"overshoot":>10} {"acc RMS err":>12} {"vib. peak":>10} '
              f'{"mode":>8}')
    lines = [header, '-' * len(header)]
    if figure6_result is not None:
        for kind in ('pd', 'dynamic'):
            metrics = figure6_result.metrics[kind]
            for measure, prefix in (('encoder FK', ''), ('true', 'true_')):
                lines.append(f'{"figure 6":<10} {kind:<10} {measure:<11} '
                             f'{1e3 * metrics[prefix + "peak_error"]:>10.2f} mm '
                             f'{1e3 * metrics[prefix + "lag"]:>5.1f} ms '
                             f'{100 * metrics[prefix + "overshoot"]:>8.1f} % '
                             f'{"-":>12} {"-":>10} {"-":>8}')
        ratios = figure6_ratios(figure6_result)
        lines.append(f'{"":<10} PD / dynamic peak position error: {ratios["fk"]:.1f}x '
                     f'(encoder FK, as the seed), {ratios["true"]:.1f}x (true endplate)')
    if figure7_result is not None:
        metrics = figure7_result.metrics
        lines.append(f'{"figure 7":<10} {"dynamic":<10} {"IMU":<11} {"-":>13} '
                     f'{1e3 * metrics["lag"]:>5.1f} ms {"-":>10} '
                     f'{metrics["rms_error"]:>6.2f} m/s^2 {metrics["spectral_peak"]:>4.0f} rad/s '
                     f'{metrics["dominant_mode"]:>4.0f} rad/s')
    return '\n'.join(lines)


def metrics_document(figure6_result=None, figure7_result=None, figure10_result=None):
    """The metrics of the experiments that ran, as plain JSON-ready data (SI units)."""
    document = {}
    if figure6_result is not None:
        document['figure6'] = {kind: dict(figure6_result.metrics[kind])
                               for kind in ('pd', 'dynamic')}
        document['figure6']['ratio'] = figure6_ratios(figure6_result)
    if figure7_result is not None:
        document['figure7'] = {key: value for key, value in figure7_result.metrics.items()
                               if key != 'spectrum'}
    if figure10_result is not None:
        document['figure10'] = {
            'metrics': figure10_result.metrics,
            'mode_frequency': figure10_result.mode_frequency,
            'desired_bandwidth': figure10_result.desired_bandwidth,
            'design_created': figure10_result.design_created}
    return document


# -- command line ----------------------------------------------------------------------------


def _parser():
    parser = argparse.ArgumentParser(
        prog='platform_experiments',
        description="Reproduce the seed's experiments (Figures 6, 7 and 10) on the simulated "
                    'platform; writes PNGs and prints a metrics table.')
    parser.add_argument('experiment', nargs='?', default='all',
                        choices=('figure6', 'figure7', 'figure10', 'all'),
                        help='which experiment to run (default: all)')
    parser.add_argument('--out', default='out', type=Path,
                        help='folder for the PNG plots (default: out/)')
    parser.add_argument('--platform', type=Path, help='platform YAML (default: config/)')
    parser.add_argument('--simulator', type=Path, help='simulator YAML (default: config/)')
    parser.add_argument('--control', type=Path, help='dynamic control YAML (default: config/)')
    parser.add_argument('--json', type=Path,
                        help='also write the metrics to this JSON file')
    parser.add_argument('--design', type=Path,
                        help='acceleration feedback design file for figure 10 '
                             '(default: config/acceleration_feedback.yaml)')
    return parser


def main(argv=None):
    """Command-line entry point (``platform_experiments``, ``make run``)."""
    arguments = _parser().parse_args(argv)
    setup = ExperimentSetup(
        load_platform(arguments.platform) if arguments.platform else load_default_platform(),
        (load_simulator_config(arguments.simulator) if arguments.simulator
         else load_default_simulator_config()),
        (load_dynamic_control_config(arguments.control) if arguments.control
         else load_default_dynamic_control_config()))
    arguments.out.mkdir(parents=True, exist_ok=True)
    figure6_result = figure7_result = None
    if arguments.experiment in ('figure6', 'all'):
        figure6_result = figure6(setup)
        path = arguments.out / 'figure6_vertical_position.png'
        plot_figure6(figure6_result, path)
        print(f'wrote {path}')
    if arguments.experiment in ('figure7', 'all'):
        figure7_result = figure7(setup)
        path = arguments.out / 'figure7_endplate_acceleration.png'
        plot_figure7(figure7_result, path)
        print(f'wrote {path}')
    figure10_result = None
    if arguments.experiment in ('figure10', 'all'):
        design_path = arguments.design or default_design_path()
        if design_path.is_file():
            figure10_result = figure10(setup, design_path)
            path = arguments.out / 'figure10_acceleration_feedback.png'
            plot_figure10(figure10_result, path)
            print(f'wrote {path}')
        else:
            print(f'figure 10 skipped: no design file {design_path} (run hinf_design)')
            if arguments.experiment == 'figure10':
                return 1
    if figure6_result is not None or figure7_result is not None:
        print(metrics_table(figure6_result, figure7_result))
    if figure10_result is not None:
        print(table10(figure10_result))
    if arguments.json:
        document = metrics_document(figure6_result, figure7_result, figure10_result)
        arguments.json.write_text(json.dumps(document, indent=2, sort_keys=True) + '\n')
        print(f'wrote {arguments.json}')
    sys.stdout.flush()
    return 0


if __name__ == '__main__':
    main()
