"""Soak: the graph in real time for ten minutes on a long profile; misses, latency, memory."""

import argparse
import json
from pathlib import Path
import subprocess
import sys
import tempfile

REPO = Path(__file__).resolve().parents[1]


def main(argv=None):
    """Run one long real-time bringup and print what drifted between its start and end."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--duration', type=float, default=600.0, help='wall seconds')
    parser.add_argument('--profile', default='sine', help='reference profile (long, smooth)')
    parser.add_argument('--rt-priority', type=int, default=0)
    parser.add_argument('--domain-id', type=int, default=45)
    arguments = parser.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix='bench_soak_'))
    summary_path = out / 'soak.json'
    command = [sys.executable, '-m', 'platform_graph.bringup', '--mode', 'realtime',
               '--profile', arguments.profile, '--duration', str(arguments.duration),
               '--feedback', 'on', '--domain-id', str(arguments.domain_id),
               '--rt-priority', str(arguments.rt_priority), '--summary-json',
               str(summary_path), '--log-dir', str(out / 'logs'),
               '--timeout', str(arguments.duration + 300)]
    process = subprocess.run(command, cwd=REPO, capture_output=True, text=True,
                             timeout=arguments.duration + 600)
    print(process.stdout)
    if process.returncode != 0:
        print(process.stderr, file=sys.stderr)
        return 1
    summary = json.loads(summary_path.read_text())
    print(f"soak {arguments.duration:g} s: deadline misses "
          f"{summary['deadline_miss_fraction'] * 100:.3f} %, latency p50 "
          f"{summary['latency_ms']['p50']:.2f} ms, p99 {summary['latency_ms']['p99']:.2f} ms")
    print('| node | resident MiB at start | at end |')
    print('| --- | ---: | ---: |')
    for name, memory in summary['resident_mb'].items():
        print(f"| {name} | {memory['start']:.1f} | {memory['end']:.1f} |")
    print(json.dumps(summary['resident_mb']))
    return 0


if __name__ == '__main__':
    sys.exit(main())
