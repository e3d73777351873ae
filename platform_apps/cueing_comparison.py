"""Washout against model-predictive cueing, scored by perceived motion: table, goals, plots."""

import argparse
import dataclasses
import math
from pathlib import Path
import sys
import time

import numpy as np
import pinocchio as pin

from parallel_platform.driving import scenarios as scenario_files
from parallel_platform.driving.cueing import ClassicalWashout
from parallel_platform.driving.cueing_config import load_mpc_config
from parallel_platform.driving.motion import STANDARD_GRAVITY
from parallel_platform.driving.mpc_cueing import MpcCueing
from parallel_platform.driving.perception_score import MAX_LAG, perception_score
from parallel_platform.model import AXIS_NAMES, load_default_platform

#: The algorithms compared: name -> (MPC?, preview?).
ALGORITHMS = {'washout': (False, False), 'mpc': (True, False), 'mpc preview': (True, True)}
#: The issue's goals: specific-force RMS error below the washout's by (live, preview),
#: rotation at most this much worse, correlation up by, NAAD at most.
FORCE_GAIN_GOAL = (0.25, 0.50)
ROTATION_LOSS_GOAL = 0.05
CORRELATION_GOAL = 0.2
NAAD_GOAL = 0.75


def cue_motion(references, gravity):
    """Specific force less rest and body rates of references, endplate frame, shape (n, 6)."""
    rotations = np.array([reference.rotation for reference in references])
    acceleration = np.array([reference.acceleration[:3] for reference in references])
    omega = np.array([reference.twist[3:] for reference in references])
    force = np.einsum('nji,nj->ni', rotations, acceleration + [0.0, 0.0, gravity])
    force[:, 2] -= gravity
    return np.hstack([force, np.einsum('nji,nj->ni', rotations, omega)])


def run_algorithm(platform, algorithm, force, rate, period, preset='road_car_mpc', fault=None,
                  wall_clock=False):
    """References of one algorithm on sampled vehicle motion, the cueing, its tilt rates.

    Offline the solve deadline is off unless ``wall_clock``: the score is the
    algorithm's, not the machine's load; lateness comes from ``fault``.
    """
    mpc_config, washout_config = load_mpc_config(preset=preset)
    if not wall_clock:
        mpc_config = dataclasses.replace(mpc_config, fallback=dataclasses.replace(
            mpc_config.fallback, deadline=math.inf))
    use_mpc, preview = ALGORITHMS[algorithm]
    references, tilt_rates = [], []
    if not use_mpc:
        cueing = ClassicalWashout(platform, washout_config, period)
        for f, w in zip(force, rate):
            references.append(cueing.step(f, w))
            tilt_rates.append(cueing.parts.tilt_rate)
        return references, cueing, np.array(tilt_rates)
    cueing = MpcCueing(platform, mpc_config, washout_config, period)
    cueing.fault = fault
    motion = np.hstack([force, rate])
    for k, (f, w) in enumerate(zip(force, rate)):
        future = None
        if preview and k % cueing.substeps == 0:
            future = motion[k::cueing.substeps][:cueing.steps_ahead]
        tilt_rates.append(cueing.tilt_rates)
        references.append(cueing.step(f, w, future))
    return references, cueing, np.array(tilt_rates)


def violations(platform, cueing, references, tilt_rates):
    """Samples outside the box or the tilt-rate limit, and the smallest crank margin [deg]."""
    offsets = np.array([np.concatenate([r.position - platform.home_position,
                                        pin.rpy.matrixToRpy(r.rotation)]) for r in references])
    if isinstance(cueing, MpcCueing):
        box = np.concatenate([cueing.config.translation_box, cueing.config.rotation_box])
        limit = cueing.config.tilt_rate_limit
    else:
        box = cueing.bounds
        limit = cueing.config.tilt.rate_limit
    outside = int(np.count_nonzero(np.any(np.abs(offsets) > box + 1e-9, axis=1)))
    over = int(np.count_nonzero(np.any(np.abs(tilt_rates) > limit * (1.0 + 1e-9), axis=1)))
    return {'box': outside, 'tilt_rate': over,
            'tilt_rate_limit': limit, 'crank_margin_deg': math.degrees(
                cueing.smallest_crank_margin)}


def scenario_rows(name, period=0.001, tail=2.0, faults=True, wall_clock=False):
    """Every algorithm on one scenario: the perception score, limits, solve times."""
    platform = load_default_platform()
    scenario = scenario_files.resolve_scenario(name)
    _, force, rate = scenario.resample(period, scenario.duration + tail)
    vehicle = np.hstack([force - [0.0, 0.0, STANDARD_GRAVITY], rate])
    gravity = float(np.linalg.norm(platform.gravity))
    runs = [(algorithm, None) for algorithm in ALGORITHMS]
    if faults:
        late = np.random.default_rng(24).random(100000) < 0.05
        runs += [('mpc', ('5 % late', lambda sample: 'late' if late[sample] else None)),
                 ('mpc', ('1 s outage', lambda sample: 'fail' if 100 <= sample < 200
                          else None))]
    rows = []
    for algorithm, fault in runs:
        references, cueing, tilt_rates = run_algorithm(
            platform, algorithm, force, rate, period, fault=None if fault is None else fault[1],
            wall_clock=wall_clock)
        cue = cue_motion(references, gravity)
        score = perception_score(vehicle, cue, period)
        row = {'scenario': scenario.name, 'algorithm': algorithm + (
            '' if fault is None else f', {fault[0]}'), 'score': score, 'time': np.arange(
                len(cue)) * period, 'limits': violations(platform, cueing, references, tilt_rates)}
        if isinstance(cueing, MpcCueing):
            times = 1e3 * np.array(cueing.solve_times)
            row['solve_ms'] = (float(np.percentile(times, 99)), float(times.max()))
            row['counters'] = dict(cueing.counters)
        rows.append(row)
    return rows


def replay_rows(path, telemetry, period=0.001, tail=2.0, wall_clock=False):
    """Washout and MPC (live) on a recorded telemetry stream, through the replay source.

    The capture plays through :func:`parallel_platform.driving.sources.make_source`
    (loopback socket, decoder, fade), as the node would play it; the vehicle
    motion scored against is the stream as the source decoded it.
    """
    from parallel_platform.driving.sources import make_source, SourceSettings
    platform = load_default_platform()
    gravity = float(np.linalg.norm(platform.gravity))
    rows = []
    for algorithm, preset in (('washout', 'road_car'), ('mpc', 'road_car_mpc')):
        source = make_source(SourceSettings(source='udp', telemetry=telemetry,
                                            telemetry_replay_file=str(path),
                                            cueing_preset=preset), platform, 1.0 / period)
        cueing = source.washout
        if isinstance(cueing, MpcCueing) and not wall_clock:
            cueing.config = dataclasses.replace(cueing.config, fallback=dataclasses.replace(
                cueing.config.fallback, deadline=math.inf))
        count = int(round((source.motion.datagrams[-1][0] + tail) / period))
        references, vehicle, tilt_rates = [], [], []
        try:
            for k in range(count):
                tilt_rates.append(cueing.tilt_rates if isinstance(cueing, MpcCueing)
                                  else cueing.parts.tilt_rate)
                references.append(source.reference(k * period))
                motion = source.last_motion
                vehicle.append(np.concatenate([motion.specific_force - [0.0, 0.0,
                                                                        STANDARD_GRAVITY],
                                               motion.angular_velocity]))
        finally:
            source.close()
        score = perception_score(np.array(vehicle), cue_motion(references, gravity), period)
        row = {'scenario': Path(path).stem, 'algorithm': algorithm, 'score': score,
               'time': np.arange(count) * period,
               'limits': violations(platform, cueing, references, np.array(tilt_rates))}
        if isinstance(cueing, MpcCueing):
            times = 1e3 * np.array(cueing.solve_times)
            row['solve_ms'] = (float(np.percentile(times, 99)), float(times.max()))
            row['counters'] = dict(cueing.counters)
        rows.append(row)
    return rows


def goals(rows):
    """The issue's goals per scenario: ``(scenario, goal, value, met)``."""
    results = []
    by_key = {(row['scenario'], row['algorithm']): row['score'] for row in rows}
    for scenario in dict.fromkeys(row['scenario'] for row in rows):
        washout = by_key[(scenario, 'washout')]
        for algorithm, needed in (('mpc', FORCE_GAIN_GOAL[0]),
                                  ('mpc preview', FORCE_GAIN_GOAL[1])):
            score = by_key.get((scenario, algorithm))
            if score is None:            # a replay: live only
                continue
            gain = 1.0 - score['force']['rms_error'] / washout['force']['rms_error']
            results.append((scenario, f'{algorithm}: force RMS below washout >= '
                            f'{100 * needed:.0f} %', f'{100 * gain:.0f} %', gain >= needed))
        score = by_key[(scenario, 'mpc')]
        loss = score['rotation']['rms_error'] / washout['rotation']['rms_error'] - 1.0
        results.append((scenario, 'mpc: rotation RMS worse <= 5 %', f'{100 * loss:+.0f} %',
                        loss <= ROTATION_LOSS_GOAL))
        gain = score['force']['correlation'] - washout['force']['correlation']
        results.append((scenario, 'mpc: force correlation up >= 0.2', f'{gain:+.2f}',
                        gain >= CORRELATION_GOAL))
        results.append((scenario, 'mpc: force NAAD <= 0.75', f'{score["force"]["naad"]:.2f}',
                        score['force']['naad'] <= NAAD_GOAL))
    for row in rows:
        limits = row['limits']
        clean = limits['box'] == 0 and limits['tilt_rate'] == 0 and limits[
            'crank_margin_deg'] > 0.0
        results.append((row['scenario'], f'{row["algorithm"]}: no box, tilt-rate or joint '
                        'violation', f'{limits["box"]} / {limits["tilt_rate"]} / margin '
                        f'{limits["crank_margin_deg"]:.1f} deg', clean))
    return results


def _value(value, spec):
    return '-' if value is None or not math.isfinite(value) else format(value, spec)


def _delay(delay):
    """Delay in ms; ``>=500`` when the search hit its bound (no clear lag)."""
    if math.isfinite(delay) and abs(delay) >= MAX_LAG - 1e-9:
        return f'{">=" if delay > 0 else "<=-"}{1e3 * MAX_LAG:.0f}'
    return _value(1e3 * delay, '.0f')


def markdown_table(rows):
    """The README's comparison table."""
    lines = ['| scenario | cueing | force RMS [m/s^2] | corr | NAAD | delay [ms] | '
             'false cues [s] | rotation RMS [deg/s] | rotation corr | solve p99 / max [ms] |',
             '| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |']
    for row in rows:
        force, rotation = row['score']['force'], row['score']['rotation']
        solve = row.get('solve_ms')
        lines.append(
            f'| {row["scenario"]} | {row["algorithm"]} | {force["rms_error"]:.3f} | '
            f'{_value(force["correlation"], ".2f")} | {_value(force["naad"], ".2f")} | '
            f'{_delay(force["delay"])} | '
            f'{force["false_cue_s"] + rotation["false_cue_s"]:.2f} | '
            f'{math.degrees(rotation["rms_error"]):.2f} | '
            f'{_value(rotation["correlation"], ".2f")} | '
            + ('-' if solve is None else f'{solve[0]:.1f} / {solve[1]:.1f}') + ' |')
    return '\n'.join(lines)


def plot_scenario(rows, path):
    """Perceived vehicle against perceived cue: the axes with most signal, one panel each."""
    from platform_apps.plotting import headless_pyplot
    plt = headless_pyplot()
    rows = [row for row in rows if ', ' not in row['algorithm']]
    vehicle = rows[0]['score']['perceived_vehicle']
    rms = np.sqrt(np.mean(vehicle ** 2, axis=0))
    axes_shown = [int(np.argmax(rms[:3])), 3 + int(np.argmax(rms[3:]))]
    figure, panels = plt.subplots(len(axes_shown), 1, figsize=(10.0, 6.5), sharex=True)
    time_ = rows[0]['time']
    for panel, axis in zip(panels, axes_shown):
        scale = 1.0 if axis < 3 else math.degrees(1.0)
        panel.plot(time_, scale * vehicle[:, axis], 'k', linewidth=1.4, label='vehicle')
        for colour, row in zip(('C0', 'C1', 'C2'), rows):
            score = row['score']
            panel.plot(time_, scale * score['perceived_platform'][:, axis], colour,
                       linewidth=0.9, label=f'{row["algorithm"]} (RMS error '
                       f'{scale * score["axes"][axis]["rms_error"]:.2f})')
        unit = 'm/s^2' if axis < 3 else 'deg/s'
        kind = 'specific force' if axis < 3 else 'rotation'
        panel.set_ylabel(f'perceived {AXIS_NAMES[axis]} {kind} [{unit}]', fontsize=8)
        panel.grid(True, alpha=0.3)
        panel.legend(fontsize=7, loc='upper right')
    panels[-1].set_xlabel('time [s]')
    figure.suptitle(f'{rows[0]["scenario"]}: perceived motion (otolith and canal models, '
                    'Telban and Cardullo 2005)', fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def build_parser():
    parser = argparse.ArgumentParser(
        prog='cueing_comparison',
        description='The classical washout against model-predictive cueing (live and with '
                    'preview) on the driving scenarios, scored by perceived specific force '
                    'and rotation; the issue #24 goals; plots. ROS-free.')
    parser.add_argument('--scenarios', nargs='*', default=list(scenario_files.BUILT_IN))
    parser.add_argument('--period', type=float, default=0.001, help='control period [s]')
    parser.add_argument('--no-faults', action='store_true',
                        help='skip the runs with 5 %% late solves and a 1 s outage')
    parser.add_argument('--replay', default=None,
                        help='also score a recorded telemetry stream (pcap), live only')
    parser.add_argument('--telemetry', default='beamng', help='decoder of --replay')
    parser.add_argument('--wall-clock', action='store_true',
                        help='discard solves slower than the preset deadline, as live (the '
                             'score then depends on the machine\'s load)')
    parser.add_argument('--out', default='out/cueing_comparison', help='folder for the PNGs')
    return parser


def main(argv=None):
    """Run, print the table and the goals, write the plots."""
    arguments = build_parser().parse_args(argv)
    started = time.monotonic()
    out = Path(arguments.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in arguments.scenarios:
        scenario = scenario_rows(name, arguments.period, faults=not arguments.no_faults,
                                 wall_clock=arguments.wall_clock)
        plot_scenario(scenario, out / f'{scenario[0]["scenario"]}.png')
        rows += scenario
    print(markdown_table(rows))
    print()
    for scenario, goal, value, met in goals(rows):
        print(f'{"met    " if met else "NOT MET"} {scenario:<12} {goal}: {value}')
    if arguments.replay:
        replayed = replay_rows(arguments.replay, arguments.telemetry, arguments.period,
                               wall_clock=arguments.wall_clock)
        print('\n' + markdown_table(replayed))
        rows += replayed
    print(f'\nplots in {out}/ ({time.monotonic() - started:.0f} s)')
    return rows


if __name__ == '__main__':
    main(sys.argv[1:])
