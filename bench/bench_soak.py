"""Soak: the graph in real time for ten minutes on a long profile; misses, latency, memory."""

import argparse
import json
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import psutil

REPO = Path(__file__).resolve().parents[1]
#: Resident growth a process may show over the soak (issue #19's floor) [MiB].
GROWTH_LIMIT_MIB = 5.0


def _node_name(process):
    """The graph node a child process runs (``platform_nodes.<name>_node``), or None."""
    try:
        command = process.cmdline()
    except psutil.Error:
        return None
    for word in command:
        if word.startswith('platform_nodes.') and word.endswith('_node'):
            return word[len('platform_nodes.'):-len('_node')]
    return None


def _sample(bringup, samples, started):
    """Append ``(seconds, {node: resident MiB})`` of the bringup's node processes now."""
    resident = {}
    for child in bringup.children(recursive=True):
        name = _node_name(child)
        if name is None:
            continue
        try:
            resident[name] = child.memory_info().rss / 2 ** 20
        except psutil.Error:
            continue
    if resident:
        samples.append((time.monotonic() - started, resident))


def _growth_table(samples):
    """Per node: resident memory at the first and last sample, growth, and its rate."""
    first_time, first = samples[0]
    last_time, last = samples[-1]
    minutes = max((last_time - first_time) / 60.0, 1e-9)
    lines = ['| node | resident MiB, first sample | last sample | growth [MiB] | [MiB/min] |',
             '| --- | ---: | ---: | ---: | ---: |']
    worst = 0.0
    for name in sorted(last):
        if name not in first:
            continue
        growth = last[name] - first[name]
        worst = max(worst, growth)
        lines.append(f'| {name} | {first[name]:.1f} | {last[name]:.1f} | {growth:+.1f} | '
                     f'{growth / minutes:+.2f} |')
    return lines, worst, last_time - first_time


def main(argv=None):
    """Run one long real-time bringup; print what drifted between its start and end."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--duration', type=float, default=600.0, help='wall seconds')
    parser.add_argument('--profile', default='sine', help='reference profile (long, smooth)')
    parser.add_argument('--rt-priority', type=int, default=None,
                        help="the bringup's --rt-priority (default: its own)")
    parser.add_argument('--domain-id', type=int, default=45)
    parser.add_argument('--sample-every', type=float, default=10.0,
                        help='seconds between samples of every node\'s resident memory')
    arguments = parser.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix='bench_soak_'))
    summary_path = out / 'soak.json'
    command = [sys.executable, '-m', 'platform_graph.bringup', '--mode', 'realtime',
               '--profile', arguments.profile, '--duration', str(arguments.duration),
               '--feedback', 'on', '--domain-id', str(arguments.domain_id),
               *(['--rt-priority', str(arguments.rt_priority)]
                 if arguments.rt_priority is not None else []), '--summary-json',
               str(summary_path), '--log-dir', str(out / 'logs'),
               '--timeout', str(arguments.duration + 300)]
    started = time.monotonic()
    with open(out / 'bringup.out', 'w') as stdout, open(out / 'bringup.err', 'w') as stderr:
        process = subprocess.Popen(command, cwd=REPO, stdout=stdout, stderr=stderr, text=True)
        bringup = psutil.Process(process.pid)
        samples = []
        # Resident memory over the run, not only at its ends: a leak shows as a steady rate.
        while process.poll() is None:
            if time.monotonic() - started > arguments.duration + 600:
                process.kill()
                break
            _sample(bringup, samples, started)
            time.sleep(arguments.sample_every)
    print((out / 'bringup.out').read_text())
    if process.returncode != 0:
        print((out / 'bringup.err').read_text(), file=sys.stderr)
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
    minutes = [line.split('loop host: ', 1)[1] for line in
               (out / 'logs' / 'loop_host.log').read_text().splitlines()
               if 'loop host: the last' in line] if (out / 'logs' / 'loop_host.log').is_file() \
        else []
    if minutes:
        # Steady or not: the loop's misses minute by minute.
        print('\nthe loop, minute by minute:')
        print('\n'.join(minutes))
    # The samples of the measured run: after the first minute (start-up, the DDS
    # discovery and the first allocations) up to the last one before the shutdown.
    steady = [sample for sample in samples if sample[0] >= 60.0] or samples
    if len(steady) >= 2:
        lines, worst, span = _growth_table(steady)
        print(f'\nresident memory sampled every {arguments.sample_every:g} s over {span:.0f} s '
              f'(from 60 s on):')
        print('\n'.join(lines))
        print(f'largest growth {worst:+.1f} MiB: '
              f'{"within" if worst < GROWTH_LIMIT_MIB else "over"} the '
              f'{GROWTH_LIMIT_MIB:g} MiB floor')
    return 0


if __name__ == '__main__':
    sys.exit(main())
