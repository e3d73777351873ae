"""``hinf_design``: identify -> design -> verify -> save, on the simulated platform or a log.

``hinf_design --help`` lists the commands, the files written and the exit status.
"""

import argparse
from pathlib import Path
import sys

# The top level imports nothing heavy, so that the solver's child processes start fast.

COMMANDS = ('iterate', 'identify', 'design')

EPILOG = """commands:
  iterate   (default) on the simulated platform: single-axis M-sequence
            experiments, a third-order model and an H-infinity design per
            axis, the experiments again with the compensator in the loop
            (verification), another design stage for the axes that miss the
            spec, up to --rounds rounds; writes the design file and the report
  identify  the experiments and the identification only: Figure 8 analogues,
            cross-coupling, and the record as a log that design --from-log
            accepts
  design    one design (no verification) from --from-log FILE, the log of a
            real platform (format: hinf_accel.design_logs.load_log), or from a
            fresh identification of the simulated platform
  --from-log FILE without a command means design --from-log FILE, and
            --from-bag DIR the same from a rosbag2 recording of the graph
            (platform_bringup --bag) of an identification run.

files: the design file (--config, default config/acceleration_feedback.yaml:
  the versioned file the run-time compensator and the ROS node load with
  hinf_accel.design_file.load_design), and in the report folder (--out,
  default out/hinf_design) figure8_<axis>.png, weights.png, closed_loop.png,
  cross_coupling.png, summary.txt and identification_log.npz.

exit status: 0 when the design file was written and the spec holds (or the
  design was not verified: design), 1 when it was written but the spec does
  not hold on every axis after the last round, 2 on bad arguments or data."""


def _parser():
    parser = argparse.ArgumentParser(
        prog='hinf_design',
        description='H-infinity acceleration feedback (Yamane et al., section 4): identify '
                    'the dynamically controlled platform axis by axis with M-sequences, '
                    'design, verify and save the compensator.',
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('command', nargs='?', choices=COMMANDS, default=None,
                        help='iterate (default), identify, or design')
    parser.add_argument('--from-log', type=Path, metavar='FILE',
                        help='design from a logged record (.npz or .csv: time, reference '
                             'accel x6, measured accel x6[, axis]) instead of the simulator')
    parser.add_argument('--from-bag', type=Path, metavar='DIR',
                        help='design from a rosbag2 recording of an identification run '
                             '(platform_bringup --bag): /platform/accel_command and '
                             '/platform/measured_accel; the settings scaled to its rate')
    parser.add_argument('--out', type=Path, default=Path('out') / 'hinf_design',
                        help='report folder (default: out/hinf_design)')
    parser.add_argument('--config', type=Path, default=None,
                        help='design file to write (default: config/acceleration_feedback.yaml)')
    parser.add_argument('--rounds', type=int, default=2,
                        help='largest number of design rounds (iterate; default 2)')
    parser.add_argument('--duration', type=float, default=None,
                        help='record length per axis and round, s (default 8)')
    parser.add_argument('--spec', type=float, default=None,
                        help='largest allowed max |H - G_D| over 1-150 rad/s (default 0.25; '
                             'the band scaled with --rate-hz below 1 kHz)')
    parser.add_argument('--rate-hz', type=float, default=None,
                        help='control (and IMU) rate of the simulated platform [Hz] (default: '
                             'config/dynamic_control.yaml, 1000); below 1 kHz the chips, G_D, '
                             'the fixed filters and the spec band scale with it '
                             '(hinf_accel.rates); the design goes to '
                             'config/acceleration_feedback_<rate>hz.yaml, which the graph loads '
                             'at that rate')
    parser.add_argument('--jobs', type=int, default=None,
                        help='experiments in parallel processes (default: up to 2 by CPU)')
    parser.add_argument('--no-plots', action='store_true', help='skip the PNG report')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    return parser


class _Progress:
    """tqdm bar fed by the iteration's progress callbacks."""

    def __init__(self, total, quiet):
        from tqdm import tqdm
        self.bar = tqdm(total=total, unit='step', disable=quiet, file=sys.stderr,
                        dynamic_ncols=True)

    def __call__(self, description):
        self.bar.set_description(description)
        self.bar.update(1)

    def close(self):
        if self.bar.n < self.bar.total:     # stopped early: the spec held
            self.bar.total = self.bar.n
            self.bar.refresh()
        self.bar.close()


def _default_jobs():
    import os
    return max(1, min(2, os.cpu_count() or 1))


def _write_outputs(result, arguments, experiments=None):
    from hinf_accel.design_file import default_design_path
    from hinf_accel.design_logs import save_log
    from hinf_accel.design_result import save_result
    from platform_apps import design_report as report

    config = arguments.config or _design_path(arguments.rate_hz) or default_design_path()
    if any(result.stages):
        save_result(config, result)
        written = [config]
    else:
        written = []
    arguments.out.mkdir(parents=True, exist_ok=True)
    if experiments is not None:
        log = arguments.out / 'identification_log.npz'
        save_log(log, experiments)
        written.append(log)
    if not arguments.no_plots:
        written.extend(report.write_report(result, arguments.out))
    return written


def _design_path(rate):
    """``config/acceleration_feedback_<rate>hz.yaml`` for a rate other than the configured one."""
    if rate is None:
        return None
    from hinf_accel.design_file import default_design_path, rate_design_name
    from parallel_platform.control_config import load_default_dynamic_control_config
    if abs(rate - load_default_dynamic_control_config().rate) < 1e-9 * rate:
        return None
    return default_design_path().parent / rate_design_name(rate)


def _coupling_text(coupling):
    from parallel_platform.model import AXIS_NAMES

    if coupling is None:
        return ''
    lines = ['cross-coupling, RMS(response) / RMS(excited) [%] (columns: excited axis):',
             ' ' * 7 + ''.join(f'{name:>8}' for name in AXIS_NAMES)]
    for row, name in zip(coupling.rms_ratio, AXIS_NAMES):
        lines.append(f'{name:<7}' + ''.join(f'{100 * value:>8.1f}' for value in row))
    return '\n'.join(lines)


def _run_identify(arguments, settings, jobs, quiet):
    from hinf_accel import identification
    from hinf_accel.design_logs import save_log
    from hinf_accel.platform_iteration import SingleAxisExperiments
    from platform_apps import design_report as report
    from parallel_platform.model import AXIS_NAMES

    plant = _plant(arguments.rate_hz)
    progress = _Progress(len(AXIS_NAMES), quiet)
    try:
        measurement = SingleAxisExperiments(plant, settings, jobs).measure(progress=progress)
    finally:
        progress.close()
    experiments = measurement.experiments
    arguments.out.mkdir(parents=True, exist_ok=True)
    lines = [f'{"axis":<6} {"K":>6} {"wn [rad/s]":>10} {"zeta":>6} {"T [ms]":>7} '
             f'{"delay":>5} {"fit %":>6}']
    for axis, name in enumerate(AXIS_NAMES):
        ident = identification.identify_third_order(*experiments.record(axis), plant.dt)
        p = ident.parameters
        lines.append(f'{name:<6} {p.gain:>6.3f} {p.natural_frequency:>10.1f} '
                     f'{p.damping_ratio:>6.3f} {1e3 * p.lag_time_constant:>7.2f} '
                     f'{p.delay_samples:>5d} {ident.fit_percent:>6.1f}')
        if not arguments.no_plots:
            report.plot_figure8(ident, axis, arguments.out / f'figure8_{name}.png')
    coupling = measurement.cross_coupling
    if not arguments.no_plots:
        report.plot_cross_coupling(coupling, arguments.out / 'cross_coupling.png')
    log = arguments.out / 'identification_log.npz'
    save_log(log, experiments)
    mode = plant.dominant_mode()
    text = '\n'.join(lines + [_coupling_text(coupling),
                              f'simulator dominant mode: {mode.frequency:.1f} rad/s'])
    (arguments.out / 'summary.txt').write_text(text + '\n')
    print(text)
    print(f'wrote {log} and the plots in {arguments.out}')
    return 0


def _plant(rate):
    """The simulated platform at the default rate or, with encoders and IMU, at ``rate``."""
    from hinf_accel.platform_plant import SimulatedPlatformPlant
    if rate is None:
        return SimulatedPlatformPlant()
    import dataclasses

    from parallel_platform.control_config import load_default_dynamic_control_config
    from parallel_platform.simulator import load_default_simulator_config
    control = dataclasses.replace(load_default_dynamic_control_config(), rate=rate)
    simulator = load_default_simulator_config()
    simulator = dataclasses.replace(simulator, imu=dataclasses.replace(simulator.imu, rate=rate))
    return SimulatedPlatformPlant(control_config=control, simulator_config=simulator)


def main(argv=None):
    """Entry point of ``hinf_design``; returns the exit status."""
    arguments = _parser().parse_args(argv)
    recorded = arguments.from_log or arguments.from_bag
    command = arguments.command or ('design' if recorded else 'iterate')
    if recorded is not None and command != 'design':
        print('hinf_design: --from-log and --from-bag go with the design command',
              file=sys.stderr)
        return 2
    if arguments.from_log is not None and arguments.from_bag is not None:
        print('hinf_design: give --from-log or --from-bag, not both', file=sys.stderr)
        return 2
    if arguments.rate_hz is not None and not 100.0 <= arguments.rate_hz <= 2000.0:
        print('hinf_design: --rate-hz must be in [100, 2000] and divide the simulator rate',
              file=sys.stderr)
        return 2
    if arguments.rounds < 0 or (arguments.duration is not None and arguments.duration <= 0):
        print('hinf_design: --rounds must be >= 0 and --duration > 0', file=sys.stderr)
        return 2

    import dataclasses

    from hinf_accel import design_logs, platform_iteration, rates
    from hinf_accel.design import PLATFORM_DESIGN_OPTIONS
    from hinf_accel.design_result import summary_table
    from hinf_accel.iteration import DEFAULT_SPEC

    settings = platform_iteration.ExperimentSettings()
    if arguments.duration is not None:
        settings = dataclasses.replace(settings, duration=arguments.duration)
    spec = DEFAULT_SPEC
    if arguments.spec is not None:
        spec = dataclasses.replace(spec, max_tracking_error=arguments.spec)
    options = PLATFORM_DESIGN_OPTIONS
    if arguments.rate_hz is not None:
        settings, spec, options = rates.scaled_settings(arguments.rate_hz, settings, spec, options)
    jobs = arguments.jobs or _default_jobs()
    quiet = arguments.quiet

    if command == 'identify':
        return _run_identify(arguments, settings, jobs, quiet)

    experiments = None
    if command == 'design' and arguments.from_bag is not None:
        from hinf_accel import bags
        progress = _Progress(6, quiet)
        try:
            log = bags.identification_log(arguments.from_bag)
            _, spec, options = rates.scaled_settings(1.0 / log.dt, settings, spec,
                                                     PLATFORM_DESIGN_OPTIONS)
            result = design_logs.design_from_record(
                log, {'bag': str(arguments.from_bag), 'bag_sha256': log.sha256}, options, spec,
                progress)
        except (OSError, bags.BagError) as error:
            print(f'hinf_design: {error}', file=sys.stderr)
            return 2
        finally:
            progress.close()
    elif command == 'design' and arguments.from_log is not None:
        progress = _Progress(6, quiet)
        try:
            result = design_logs.design_from_log(arguments.from_log, spec=spec,
                                                 progress=progress)
        except (OSError, design_logs.LogError) as error:
            progress.close()
            print(f'hinf_design: {error}', file=sys.stderr)
            return 2
        progress.close()
    else:
        from parallel_platform.control import ReferenceRejected

        verify = command == 'iterate'
        rounds = arguments.rounds if verify else 1
        progress = _Progress(6 * (rounds + int(verify)) + 6 * rounds, quiet)
        try:
            result = platform_iteration.iterate_on_platform(
                _plant(arguments.rate_hz), rounds=rounds, spec=spec, settings=settings,
                options=options, jobs=jobs, progress=progress, verify=verify)
        except ReferenceRejected as error:
            print(f'hinf_design: under dynamic control alone an experiment left the '
                  f'workspace ({error}); lower the excitation amplitudes', file=sys.stderr)
            return 2
        finally:
            progress.close()
        experiments = result.rounds[0].experiments
    written = _write_outputs(result, arguments, experiments)
    text = '\n'.join(filter(None, [summary_table(result),
                                   _coupling_text(result.cross_coupling)]))
    arguments.out.mkdir(parents=True, exist_ok=True)
    (arguments.out / 'summary.txt').write_text(text + '\n')
    print(text)
    for path in written:
        print(f'wrote {path}')
    if not any(result.stages):
        print('hinf_design: no axis could be designed', file=sys.stderr)
        return 2
    if result.verified and not result.satisfied:
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
