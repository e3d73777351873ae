"""Regenerate the README's figures: ``make report`` (``.venv/bin/python tools/readme_report.py``).

Every table (and figure-bearing paragraph) of the README that this script
owns sits between markers ``<!-- report:NAME -->`` and
``<!-- /report:NAME -->``; the script recomputes the figures from the
commands named in each block and rewrites only what is between the
markers (a block whose source fails is left as it was, with a message).

Blocks:

* ``workspace``: worst crank angle and cond(S) over the workspace box, the
  2 g heave torque and the rotors' share of it (the package's dynamics;
  ``test/test_readme_claims.py`` pins them against an independent reference).
* ``stability``: the largest uniform natural frequency of the dynamic
  controller for which the linearised sampled loop is stable.
* ``experiments`` and ``figure10``: ``python -m platform_apps.experiments
  all --json`` (Figures 6 both ways, 7 and 10).
* ``hinf_design`` and ``cross_coupling``: the committed design file
  ``config/acceleration_feedback.yaml`` (written by ``platform_apps.hinf_design``) and
  the simulator's dominant mode.
* ``hinf_runtime`` (only with ``--time-hinf-design``): wall time of a full
  ``platform_apps.hinf_design`` run into a scratch folder (the committed design is not
  touched).
* ``bench_simulator``: ``bench/bench_simulator.py --json``.
* ``bench_dynamic_control``: ``bench/bench_dynamic_control.py --cycles N
  --json`` with the schema ``{"executors": {NAME: {"cycle_median_us",
  "cycle_p99_us", "legs_median_us", "ratio_to_serial"}}, "dispatch_us"}``
  (or ``--dynamic-control-json FILE`` to read a file measured before).

Timings say on what machine (CPU count, load average before and after) and
how noisy (p99 beside the median).
"""

import argparse
import dataclasses
import itertools
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

AXES = ('surge', 'sway', 'heave', 'roll', 'pitch', 'yaw')
GRAVITY = 9.81


class Unavailable(RuntimeError):
    """A block's source could not be run or read; the block is left as it is."""


def _run(arguments, timeout=1800):
    environment = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND='Agg',
                       ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    environment.setdefault('ROS_DOMAIN_ID', '77')
    completed = subprocess.run([sys.executable] + arguments, cwd=ROOT, env=environment,
                               capture_output=True, text=True, timeout=timeout)
    if completed.returncode != 0:
        raise Unavailable(f'{" ".join(arguments)} exited with {completed.returncode}: '
                          f'{completed.stderr.strip()[-400:]}')
    return completed.stdout


def _machine(before, after):
    return (f'{os.cpu_count()} cores, load average {before:.2f} before and {after:.2f} after '
            'the run; other work shares the cores')


# -- workspace and stability ---------------------------------------------------------------


def workspace_figures(levels=(3, 5)):
    """Figures of the README's Workspace section, from the package."""
    import pinocchio as pin

    from parallel_platform.dynamics import VirtualCutInverseDynamics
    from parallel_platform.kinematics import PlatformKinematics
    from parallel_platform.model import load_default_platform

    platform = load_default_platform()
    kinematics = PlatformKinematics(platform)
    figures = {}
    for level in levels:
        worst_condition = worst_angle = 0.0
        span = np.linspace(-1.0, 1.0, level)
        for combination in itertools.product(span, repeat=6):
            combination = np.array(combination)
            position = platform.home_position + combination[:3] * platform.workspace_translation
            rotation = pin.rpy.rpyToMatrix(*(combination[3:] * platform.workspace_rotation))
            angles = kinematics.crank_angles(position, rotation)
            worst_angle = max(worst_angle, float(np.max(np.abs(angles))))
            worst_condition = max(worst_condition, float(np.linalg.cond(
                kinematics.actuator_jacobian(position, rotation, angles))))
        figures[level] = {'condition': worst_condition, 'angle': np.rad2deg(worst_angle)}
    home = (platform.home_position, np.eye(3), np.zeros(6))
    dynamics = VirtualCutInverseDynamics(platform)
    heave = np.array([0.0, 0.0, 2.0 * GRAVITY, 0.0, 0.0, 0.0])
    result = dynamics.actuator_torques(*home, heave)
    static = dynamics.actuator_torques(*home, np.zeros(6)).actuator_torques
    return {'grids': figures,
            'home_condition': float(np.linalg.cond(kinematics.actuator_jacobian(
                platform.home_position, np.eye(3)))),
            'static': float(np.max(np.abs(static))),
            'heave_2g': float(np.max(np.abs(result.actuator_torques))),
            'rotor_2g': float(np.max(np.abs(platform.actuator.rotor_inertia
                                            * result.actuator_accelerations))),
            'torque_limit': platform.actuator.torque_limit,
            'angle_limit': float(np.rad2deg(platform.actuator.angle_limits[1]))}


def workspace_block(levels=(3, 5)):
    figures = workspace_figures(levels)
    rows = ['| figure | value | pinned by |', '| --- | ---: | --- |']
    for level, grid in figures['grids'].items():
        pinned = '`test_kinematics.py::test_workspace_...`' if level == 3 else 'report only'
        rows.append(f'| largest crank angle, {level}^6 = {level ** 6} poses | '
                    f'{grid["angle"]:.1f} deg (limit {figures["angle_limit"]:.0f}) | '
                    f'{pinned} |')
        rows.append(f'| worst cond(S), {level}^6 poses | {grid["condition"]:.2f} | '
                    f'{pinned} |')
    rows += [f'| cond(S) at home | {figures["home_condition"]:.2f} | '
             '`test_kinematics.py::test_workspace_...` |',
             f'| static torque at home, per actuator | {figures["static"]:.1f} N m | '
             '`test_readme_claims.py::test_static_torques_at_home_by_virtual_work` |',
             f'| 2 g heave at home (3 g with gravity), per actuator | '
             f'{figures["heave_2g"]:.1f} N m (limit {figures["torque_limit"]:.0f}) | '
             '`test_readme_claims.py::test_readme_2g_heave_figures` |',
             f'| of which the reflected rotor inertia | {figures["rotor_2g"]:.1f} N m | '
             '`test_readme_claims.py::test_readme_2g_heave_figures` |']
    return '\n'.join(rows)


def stability_block():
    from parallel_platform.control_config import (build_controller,
                                                  load_default_dynamic_control_config)
    from parallel_platform.sampled_loop import sampled_closed_loop
    from parallel_platform.model import load_default_platform
    from parallel_platform.simulator import load_default_simulator_config, PlatformSimulator

    platform = load_default_platform()
    simulator = PlatformSimulator(platform, load_default_simulator_config())
    config = load_default_dynamic_control_config()

    def analysis(frequency):
        uniform = dataclasses.replace(config, natural_frequency=np.full(6, float(frequency)))
        return sampled_closed_loop(simulator, build_controller(platform, uniform))

    configured = sampled_closed_loop(simulator, build_controller(platform, config))
    stable, unstable = 50.0, 400.0
    if analysis(unstable).spectral_radius < 1.0:
        raise Unavailable('uniform gains of 400 rad/s still stable: widen the search')
    while unstable - stable > 1.0:
        middle = 0.5 * (stable + unstable)
        if analysis(middle).spectral_radius < 1.0:
            stable = middle
        else:
            unstable = middle
    rows = ['| dynamic-control gains (zeta 1) | spectral radius | slowest decay [1/s] |',
            '| --- | ---: | ---: |',
            f'| configured (`config/dynamic_control.yaml`) | {configured.spectral_radius:.4f} | '
            f'{configured.slowest_decay_rate:.1f} |']
    for frequency in (50.0, 100.0):
        result = analysis(frequency)
        rows.append(f'| uniform {frequency:.0f} rad/s | {result.spectral_radius:.4f} | '
                    f'{result.slowest_decay_rate:.1f} |')
    rows.append(f'| largest stable uniform natural frequency | {np.floor(stable):.0f} rad/s '
                f'(unstable at {np.ceil(unstable):.0f}) | |')
    return '\n'.join(rows)


# -- experiments ---------------------------------------------------------------------------


def experiments_document():
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / 'experiments.json'
        _run(['-m', 'platform_apps.experiments', 'all', '--out', str(ROOT / 'out'),
              '--json', str(path)])
        return json.loads(path.read_text())


def experiments_block(document):
    six, seven = document['figure6'], document['figure7']
    rows = ['| run | measured on | peak position error | lag | overshoot |',
            '| --- | --- | ---: | ---: | ---: |']
    for kind, name in (('pd', 'PD position control'), ('dynamic', 'dynamic control')):
        for prefix, measure in (('', 'encoder FK (as the seed)'), ('true_', 'true endplate')):
            metrics = six[kind]
            rows.append(f'| Figure 6, {name} | {measure} | '
                        f'{1e3 * metrics[prefix + "peak_error"]:.2f} mm | '
                        f'{1e3 * metrics[prefix + "lag"]:.1f} ms | '
                        f'{100 * metrics[prefix + "overshoot"]:.1f} % |')
    rows.append(f'| Figure 6, PD / dynamic | | {six["ratio"]["fk"]:.1f}x (encoder FK), '
                f'{six["ratio"]["true"]:.1f}x (true) | | |')
    rows.append('')
    rows.append('| Figure 7, dynamic control | IMU heave RMS error | lag | vibration peak | '
                'simulator dominant mode |')
    rows.append('| --- | ---: | ---: | ---: | ---: |')
    rows.append(f'| | {seven["rms_error"]:.2f} m/s^2 | {1e3 * seven["lag"]:.1f} ms | '
                f'{seven["spectral_peak"]:.0f} rad/s | {seven["dominant_mode"]:.1f} rad/s |')
    return '\n'.join(rows)


def figure10_block(document):
    if 'figure10' not in document:
        raise Unavailable('figure 10 did not run (no design file?)')
    figure = document['figure10']
    metrics = figure['metrics']
    mode = figure['mode_frequency']
    return (f'- **Figure 10** (`make figures`), the ±5 m/s^2 heave steps: RMS error against the\n'
            f'  G_D-filtered reference is {metrics["rms_ratio"]:.1f}x smaller '
            f'({metrics["dynamic"]["rms_error"]:.3f} to {metrics["feedback"]["rms_error"]:.3f} '
            f'm/s^2), the vibration\n  at {0.7 * mode:.0f}-{1.3 * mode:.0f} rad/s is '
            f'{metrics["vibration_reduction_db"]:.1f} dB lower, and the largest cross-axis '
            f'response is {100 * metrics["feedback"]["max_cross_axis"]:.1f} %\n'
            f'  ({100 * metrics["dynamic"]["max_cross_axis"]:.1f} % under dynamic control '
            'alone; the metric is pinned on a\n  constructed signal in '
            '`test/test_readme_claims_figure10.py`).')


# -- acceleration feedback -----------------------------------------------------------------


def _design_document():
    return yaml.safe_load((ROOT / 'config' / 'acceleration_feedback.yaml').read_text())


def hinf_design_block():
    document = _design_document()
    rounds = document['provenance']['rounds']
    first, last = rounds[0]['tracking_error'], rounds[-1]['tracking_error']
    rows = ['| axis | resonance [rad/s] | zeta | validation fit | gamma | J (sweep) | '
            'G_D [rad/s] | max \\|H - G_D\\| before -> after |',
            '| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |']
    for index, axis in enumerate(document['axes']):
        stages = axis['stages']
        if not stages:
            rows.append(f'| {axis["name"]} | no stage | | | | | | |')
            continue
        model, stage = stages[0]['model'], stages[-1]
        rows.append(f'| {axis["name"]} | {model["natural_frequency"]:.1f} | '
                    f'{model["damping_ratio"]:.2f} | {model["fit_percent"]:.1f} % | '
                    f'{stage["gamma"]:.3f} | {stage["sweep_norm"]:.3f} | '
                    f'{stage["desired_bandwidth"]:.0f} | {first[index]:.2f} -> '
                    f'{last[index]:.2f} |')
    from hinf_accel.platform_plant import SimulatedPlatformPlant
    mode = SimulatedPlatformPlant().dominant_mode().frequency
    heave = document['axes'][2]['stages'][0]['model']['natural_frequency']
    rows.append('')
    rows.append(textwrap.fill(
        f'Design file of {document["created"][:10]}, {len(rounds) - 1} verified round(s). '
        f"Heave resonance identified at {heave:.1f} rad/s against the simulator's "
        f'{mode:.1f} rad/s dominant mode ({100 * abs(heave / mode - 1.0):.1f} %).', width=88))
    return '\n'.join(rows)


def cross_coupling_block():
    document = _design_document()
    ratio = np.array(document['provenance']['cross_coupling_rms_ratio'])
    surge, sway = (document['axes'][axis]['stages'][0]['model']['natural_frequency']
                   for axis in (0, 1))
    # Rows: responding axis; columns: excited axis.
    off = ratio - np.diag(np.diag(ratio))
    heave_drives = off[:, 2]
    into_heave = off[2, :]
    lines = [f'- **Cross-coupling** (RMS response over RMS excitation, from the single-axis\n'
             f'  experiments of the committed design): heave drives the other axes by at most '
             f'{100 * heave_drives.max():.1f} %\n  ({AXES[int(np.argmax(heave_drives))]}); '
             f'the largest drive into heave is {100 * into_heave.max():.1f} % from '
             f'{AXES[int(np.argmax(into_heave))]}; surge drives pitch\n  by '
             f'{ratio[4, 0]:.2f} rad/s^2 per m/s^2 and sway drives roll by {ratio[3, 1]:.2f}, '
             'through the coupled\n  surge-pitch and sway-roll structural modes (identified '
             f"at {surge:.1f} and {sway:.1f} rad/s),\n  so the seed's independent SISO axes are "
             'an approximation there.',
             '',
             '  | response \\ excited | ' + ' | '.join(AXES) + ' |',
             '  | --- |' + ' ---: |' * 6]
    for row, name in enumerate(AXES):
        lines.append(f'  | {name} | ' + ' | '.join(
            '-' if row == column else f'{100 * ratio[row, column]:.1f} %'
            for column in range(6)) + ' |')
    return '\n'.join(lines)


def hinf_runtime_block():
    before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        try:
            _run(['-m', 'platform_apps.hinf_design', '--config', str(Path(folder) / 'design.yaml'),
                  '--out', str(Path(folder) / 'report'), '--quiet'])
        except Unavailable as error:
            if 'exited with 1' not in str(error):     # 1: written, spec not met everywhere
                raise
        wall = time.perf_counter() - start
    minutes, seconds = divmod(round(wall), 60)
    return (f'`.venv/bin/python -m platform_apps.hinf_design` took {minutes} min {seconds:02d} s '
            f'({_machine(before, os.getloadavg()[0])}).')


# -- benchmarks ----------------------------------------------------------------------------


def bench_simulator_block(seconds):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / 'simulator.json'
        _run(['bench/bench_simulator.py', '--seconds', f'{seconds:g}', '--json', str(path)])
        document = json.loads(path.read_text())
    rows = document['simulator']
    machine = document['machine']
    flexible, rigid, loop = rows['flexible'], rows['rigid'], rows['closed_loop']
    text = (f'Simulator alone (`bench/bench_simulator.py`, 2 kHz, {document["seconds"]:g} '
            f'simulated s per row): default flexible plant {flexible["real_time_factor"]:.1f}x '
            f'real time ({flexible["step_median_us"]:.0f} us median per step, '
            f'{flexible["step_p99_us"]:.0f} us p99); the ideal rigid plant '
            f'{rigid["real_time_factor"]:.1f}x ({rigid["step_median_us"]:.0f} us median, '
            f'{rigid["step_p99_us"]:.0f} us p99). Closed loop (controller update plus one '
            f'period of simulation): {loop["real_time_factor"]:.2f}x '
            f'({loop["period_median_us"]:.0f} us median, {loop["period_p99_us"]:.0f} us p99). '
            f'Measured on {machine["cpus"]} cores, load average '
            f'{machine["load_average_before"]:.2f} before and '
            f'{machine["load_average_after"]:.2f} after; under load the factors fall and the '
            'p99 shows it first.')
    return textwrap.fill(text, width=88, break_on_hyphens=False)


EXECUTOR_KEYS = ('cycle_median_us', 'cycle_p99_us', 'legs_median_us', 'ratio_to_serial')


def dynamic_control_block(cycles, path=None):
    before = os.getloadavg()[0]
    if path is None:
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / 'dynamic_control.json'
            _run(['bench/bench_dynamic_control.py', '--cycles', str(cycles), '--json', str(path)])
            document = json.loads(path.read_text())
    else:
        document = json.loads(Path(path).read_text())
    executors = document.get('executors')
    if not isinstance(executors, dict) or not executors or not all(
            isinstance(row, dict) and all(key in row for key in EXECUTOR_KEYS)
            for row in executors.values()):
        raise Unavailable(f'bench_dynamic_control JSON lacks executors with {EXECUTOR_KEYS}')
    rows = ['| executor (one dynamic-control cycle) | cycle median us | cycle p99 us | '
            'six legs median us | cycle / serial |',
            '| --- | ---: | ---: | ---: | ---: |']
    for name, row in executors.items():
        rows.append(f'| {name} | {row["cycle_median_us"]:.1f} | {row["cycle_p99_us"]:.1f} | '
                    f'{row["legs_median_us"]:.1f} | {row["ratio_to_serial"]:.2f} |')
    if document.get('dispatch_us') is not None:
        dispatch = document['dispatch_us']
        if isinstance(dispatch, dict):
            dispatch = ', '.join(f'{key} {value:.1f} us' for key, value in dispatch.items()
                                 if isinstance(value, (int, float)))
            rows += ['', f'Dispatch overhead: {dispatch}.']
        else:
            rows += ['', f'Dispatch overhead: {float(dispatch):.1f} us.']
    machine = document.get('machine')
    if isinstance(machine, dict):
        rows += ['', 'Measured on ' + ', '.join(f'{key} {value}' for key, value in
                                                machine.items()) + '.']
    else:
        rows += ['', f'Measured on {_machine(before, os.getloadavg()[0])}.']
    return '\n'.join(rows)


# -- README --------------------------------------------------------------------------------


def replace_block(text, name, body):
    """``text`` with the block ``name`` replaced; ``None`` when its markers are missing."""
    pattern = re.compile(rf'<!-- report:{re.escape(name)} -->.*?<!-- /report:'
                         rf'{re.escape(name)} -->', re.DOTALL)
    if not pattern.search(text):
        return None
    block = f'<!-- report:{name} -->\n{body}\n<!-- /report:{name} -->'
    return pattern.sub(lambda match: block, text, count=1)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--readme', type=Path, default=ROOT / 'README.md')
    parser.add_argument('--only', nargs='+', metavar='BLOCK',
                        help='regenerate only these blocks')
    parser.add_argument('--skip-bench', action='store_true', help='leave the timing blocks')
    parser.add_argument('--time-hinf-design', action='store_true',
                        help='also time a full hinf_design run (about 1-3 min)')
    parser.add_argument('--simulator-seconds', type=float, default=4.0)
    parser.add_argument('--cycles', type=int, default=5000)
    parser.add_argument('--dynamic-control-json', type=Path,
                        help='read the dynamic-control benchmark from this file')
    parser.add_argument('--print', action='store_true', help='print the blocks, leave README')
    arguments = parser.parse_args(argv)

    cache = {}

    def experiments(name):
        if 'experiments' not in cache:
            cache['experiments'] = experiments_document()
        return cache['experiments']

    blocks = {
        'workspace': workspace_block,
        'stability': stability_block,
        'experiments': lambda: experiments_block(experiments('experiments')),
        'figure10': lambda: figure10_block(experiments('figure10')),
        'hinf_design': hinf_design_block,
        'cross_coupling': cross_coupling_block,
    }
    if arguments.time_hinf_design:
        blocks['hinf_runtime'] = hinf_runtime_block
    if not arguments.skip_bench:
        blocks['bench_simulator'] = lambda: bench_simulator_block(arguments.simulator_seconds)
        blocks['bench_dynamic_control'] = lambda: dynamic_control_block(
            arguments.cycles, arguments.dynamic_control_json)
    if arguments.only:
        blocks = {name: blocks[name] for name in arguments.only if name in blocks}
    results = {}
    for name, build in blocks.items():
        start = time.perf_counter()
        try:
            results[name] = build()
            print(f'{name}: regenerated ({time.perf_counter() - start:.0f} s)')
        except (Unavailable, OSError, KeyError, ValueError, json.JSONDecodeError,
                subprocess.TimeoutExpired) as error:
            print(f'{name}: left untouched: {error}')
    if arguments.print:
        for name, body in results.items():
            print(f'<!-- report:{name} -->\n{body}\n<!-- /report:{name} -->')
        return 0
    # Read just before writing: others may edit other sections meanwhile.
    text = arguments.readme.read_text()
    for name, body in results.items():
        updated = replace_block(text, name, body)
        if updated is None:
            print(f'{name}: no <!-- report:{name} --> markers in {arguments.readme}')
            continue
        text = updated
    if text != arguments.readme.read_text():
        arguments.readme.write_text(text)
        print(f'wrote {arguments.readme}')
    else:
        print(f'{arguments.readme} unchanged')
    return 0


if __name__ == '__main__':
    sys.exit(main())
