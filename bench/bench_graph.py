"""The graph in real time, both arrangements side by side: deadline misses, latency, CPU,
and the heave error against G_D with the compensator on and off.

Run: ``.venv/bin/python bench/bench_graph.py [--arrangements loop_host nodes] [--rates 1000]
[--duration 30] [--profile seed_steps] [--json PATH]``. Each run is a ``platform_bringup``
in real time with the reference publisher and the Rerun logger (writing an .rrd) running,
the compensator on for one phase and switched off for the next; figures are the
bringup's summary (README, "Real time").
"""

import argparse
import json
from pathlib import Path
import subprocess
import sys
import tempfile

REPO = Path(__file__).resolve().parents[1]


def run(arrangement, rate, duration, profile, domain_id, out, design=None):
    """One bringup; its summary (dict), or None if it failed."""
    tag = f"{arrangement.replace(':', '_')}_{rate:g}hz"
    summary = out / f'{tag}.json'
    feedback = 'both' if rate == 1000.0 or design else 'none'
    base, _, loop_process = arrangement.partition(':')
    command = [sys.executable, '-m', 'platform_graph.bringup', '--arrangement', base,
               *(['--loop-process', loop_process] if loop_process else []),
               '--mode', 'realtime', '--profile', profile, '--duration', str(duration),
               '--feedback', feedback, '--rate-hz', str(rate), '--domain-id', str(domain_id),
               '--rrd', str(out / f'{tag}.rrd'), '--summary-json', str(summary),
               '--log-dir', str(out / f'logs_{tag}')]
    if design:
        command += ['--design-file', str(design)]
    process = subprocess.run(command, cwd=REPO, capture_output=True, text=True,
                             timeout=4 * duration + 300)
    if process.returncode != 0:
        print(f'{tag} failed:\n{process.stdout}{process.stderr}', file=sys.stderr)
        return None
    return json.loads(summary.read_text())


def table(rows):
    """The README's table of the runs."""
    lines = ['| arrangement | rate [Hz] | missed | latency p50 / p99 / max [ms] | '
             'heave RMS on / off [m/s^2] | ratio | CPU [cores] |',
             '|' + ' --- |' * 7]
    for row in rows:
        latency = row['latency_ms']
        lines.append('| ' + ' | '.join([
            row['arrangement'] + ('' if row.get('loop_process', 'process') == 'process'
                                  or row['arrangement'] == 'nodes' else ' (thread)'),
            f"{row['rate_hz']:g}",
            f"{row['deadline_miss_fraction'] * 100:.2f} %",
            f"{latency['p50']:.2f} / {latency['p99']:.2f} / {latency['max']:.2f}",
            f"{row.get('rms_error_feedback', float('nan')):.3f} / "
            f"{row.get('rms_error_off', float('nan')):.3f}",
            f"{row.get('rms_ratio', float('nan')):.1f}x",
            f"{row['cpu_cores_total']:.2f}"]) + ' |')
    for row in rows:
        lines.append(f"{row['arrangement']} {row['rate_hz']:g} Hz, CPU per process: " + ', '.join(
            f'{name} {value:.2f}' for name, value in row['cpu_cores'].items()))
        hops = row.get('hops_ms', {})
        lines.append('  from the sample stamp, p50 / p99 [ms]: ' + ', '.join(
            f"{name.replace('_', ' ')} {value['p50']:.2f} / {value['p99']:.2f}"
            for name, value in hops.items()))
    return '\n'.join(lines)


def main(argv=None):
    """Run each arrangement at each rate and print one table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--arrangements', nargs='+', default=['loop_host', 'nodes'],
                        choices=('loop_host', 'loop_host:thread', 'nodes'),
                        help='loop_host: the loop in a process of its own (default); '
                        'loop_host:thread: in a thread beside the executor; nodes: one process '
                        'per node')
    parser.add_argument('--rates', type=float, nargs='+', default=[1000.0])
    parser.add_argument('--duration', type=float, default=30.0, help='s per phase')
    parser.add_argument('--profile', default='seed_steps')
    parser.add_argument('--design-file', type=Path, default=None,
                        help='a design for a rate other than 1 kHz (else: no feedback there)')
    parser.add_argument('--domain-id', type=int, default=44)
    parser.add_argument('--out', type=Path, default=None,
                        help='folder for summaries, recordings and logs (default: temporary)')
    parser.add_argument('--json', type=Path, default=None, help='write all summaries here')
    arguments = parser.parse_args(argv)
    out = arguments.out or Path(tempfile.mkdtemp(prefix='bench_graph_'))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for rate in arguments.rates:
        for arrangement in arguments.arrangements:
            result = run(arrangement, rate, arguments.duration, arguments.profile,
                         arguments.domain_id, out,
                         arguments.design_file if rate != 1000.0 else None)
            if result is not None:
                rows.append(result)
    print(table(rows))
    if arguments.json:
        arguments.json.write_text(json.dumps(rows, indent=2) + '\n')
    return 0 if rows else 1


if __name__ == '__main__':
    sys.exit(main())
