"""The graph in real time: deadline misses, sample-to-torque latency, feedback on and off."""

import argparse
import json
from pathlib import Path
import subprocess
import sys
import tempfile

REPO = Path(__file__).resolve().parents[1]


def _run(rate, duration, executor, design, domain_id, out):
    summary = out / f'graph_{rate:g}hz_{executor}.json'
    feedback = 'both' if design is None or design.is_file() else 'none'
    if feedback == 'none':
        print(f'no design for {rate:g} Hz ({design}): dynamic control only', flush=True)
        design = None
    command = [sys.executable, '-m', 'platform_graph.bringup', '--mode', 'realtime',
               '--profile', 'seed_steps', '--duration', str(duration), '--feedback', feedback,
               '--rate-hz', str(rate), '--executor', executor, '--domain-id', str(domain_id),
               '--summary-json', str(summary), '--log-dir', str(out / f'logs_{rate:g}hz')]
    if design:
        command += ['--design-file', str(design)]
    process = subprocess.run(command, cwd=REPO, capture_output=True, text=True,
                             timeout=4 * duration + 300)
    if process.returncode != 0:
        print(process.stdout + process.stderr, file=sys.stderr)
        return None
    return json.loads(summary.read_text())


def _design_for(rate, out):
    """The committed design is for 1 kHz; another rate gets its own (hinf_design --rate-hz)."""
    if rate == 1000.0:
        return None
    path = out / f'design_{rate:g}hz.yaml'
    if not path.is_file() and not (out / f'hinf_design_{rate:g}hz').is_dir():
        print(f'making a {rate:g} Hz design with hinf_design (a few minutes) ...', flush=True)
        subprocess.run([sys.executable, '-m', 'platform_apps.hinf_design', '--rate-hz', str(rate),
                        '--config', str(path), '--out', str(out / f'hinf_design_{rate:g}hz'),
                        '--no-plots', '--quiet'], cwd=REPO, check=False, timeout=3600)
    return path


def main(argv=None):
    """Run the graph at each rate and print one table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--rates', type=float, nargs='+', default=[500.0, 1000.0])
    parser.add_argument('--duration', type=float, default=60.0, help='s per phase')
    parser.add_argument('--executor', default='auto')
    parser.add_argument('--domain-id', type=int, default=44)
    parser.add_argument('--out', type=Path, default=None,
                        help='folder for summaries, logs and designs (default: a temporary one)')
    parser.add_argument('--json', type=Path, default=None, help='write all summaries here')
    arguments = parser.parse_args(argv)
    out = arguments.out or Path(tempfile.mkdtemp(prefix='bench_graph_'))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for rate in arguments.rates:
        result = _run(rate, arguments.duration, arguments.executor, _design_for(rate, out),
                      arguments.domain_id, out)
        if result is not None:
            rows.append(result)
    header = ('| rate [Hz] | missed | latency p50 / p99 [ms] | to controller p50 / p99 | '
              'cycle p50 / p99 | to driver p50 / p99 | RMS on / off [m/s^2] | ratio | CPU '
              '[cores] |')
    print(header)
    print('|' + ' --- |' * 9)
    for row in rows:
        hops = row['hops_ms']
        cells = [f"{row['rate_hz']:g}", f"{row['deadline_miss_fraction'] * 100:.2f} %",
                 f"{row['latency_ms']['p50']:.2f} / {row['latency_ms']['p99']:.2f}"]
        cells += [f"{hops[key]['p50']:.2f} / {hops[key]['p99']:.2f}"
                  for key in ('sample_to_controller', 'controller_cycle', 'sample_to_driver')]
        cells += [f"{row.get('rms_error_feedback', float('nan')):.3f} / "
                  f"{row['rms_error_off']:.3f}",
                  f"{row.get('rms_ratio', float('nan')):.1f}x",
                  f"{sum(row['cpu_cores'].values()):.2f}"]
        print('| ' + ' | '.join(cells) + ' |')
    for row in rows:
        print(f"{row['rate_hz']:g} Hz CPU per node: " + ', '.join(
            f'{name} {value:.2f}' for name, value in row['cpu_cores'].items()))
    if arguments.json:
        arguments.json.write_text(json.dumps(rows, indent=2) + '\n')
    return 0 if rows else 1


if __name__ == '__main__':
    sys.exit(main())
