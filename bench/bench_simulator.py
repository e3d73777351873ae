"""Real-time factor of the simulated platform, alone and in the closed loop.

Run: ``make bench`` or ``.venv/bin/python bench/bench_simulator.py [--seconds S]
[--json PATH]`` (``--json`` also writes the rows, with the machine's CPU count
and load average, for ``tools/readme_report.py``).

* Simulator alone at the default rates (config/simulator.yaml): simulated
  seconds per wall second, and the wall time of one integration step
  (median, 99th percentile), for the default (flexible) configuration and the
  ideal rigid one. The motors get a new torque every control period.
* Closed loop (``run_closed_loop``'s cycle): dynamic controller update plus the
  simulator steps of one control period.

Target: the simulator alone at least 2x real time on one core, so that the ROS
graph can run it live next to the controller.
"""

import argparse
import json
import os
from pathlib import Path
import platform as host
import time

import numpy as np

from parallel_platform.control_config import build_controller, load_default_dynamic_control_config
from parallel_platform.model import load_default_platform
from parallel_platform.simulator import load_default_simulator_config, PlatformSimulator
from parallel_platform.trajectories import sine_trajectory

TARGET_REAL_TIME_FACTOR = 2.0


def summary(samples_ns):
    samples = np.asarray(samples_ns) / 1e3
    return float(np.median(samples)), float(np.percentile(samples, 99))


def time_simulator(platform, config, control_rate, seconds):
    """Per-step wall times [ns] and the real-time factor of the simulator alone."""
    simulator = PlatformSimulator(platform, config)
    steps_per_period = int(round(config.rate / control_rate))
    steps = int(round(seconds * config.rate))
    holding = simulator.holding_torques
    durations = np.empty(steps)
    start = time.perf_counter()
    for index in range(steps):
        if index % steps_per_period == 0:
            # A gentle heave torque wave, so that the motion is not trivial.
            simulator.command(holding * (1.0 + 0.05 * np.sin(2.0 * np.pi * index / config.rate)))
        tick = time.perf_counter_ns()
        simulator.step()
        durations[index] = time.perf_counter_ns() - tick
    wall = time.perf_counter() - start
    return durations, seconds / wall, simulator


def time_closed_loop(platform, config, control_config, seconds):
    """Per-cycle wall times [ns] of controller update + one period of simulation."""
    reference = sine_trajectory(platform.home_position, [0.03, 0.03, 0.04, 0.05, 0.05, 0.06],
                                [0.7, 0.9, 1.1, 0.8, 1.0, 0.6], seconds, control_config.rate,
                                ramp_duration=0.5)
    simulator = PlatformSimulator(platform, config, reference.position[0], reference.rotation[0])
    controller = build_controller(platform, control_config)
    controller.reset(simulator.encoder_angles(), reference.position[0], reference.rotation[0])
    steps_per_period = int(round(config.rate / control_config.rate))
    durations = np.empty(len(reference))
    controller_durations = np.empty(len(reference))
    start = time.perf_counter()
    for index in range(len(reference)):
        tick = time.perf_counter_ns()
        output = controller.update(simulator.encoder_angles(), reference.state(index))
        middle = time.perf_counter_ns()
        simulator.command(output.actuator_torques)
        for _ in range(steps_per_period):
            simulator.step()
        durations[index] = time.perf_counter_ns() - tick
        controller_durations[index] = middle - tick
    wall = time.perf_counter() - start
    return durations, controller_durations, seconds / wall


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=4.0,
                        help='simulated seconds per measurement (default 4)')
    parser.add_argument('--json', type=Path, help='also write the rows to this JSON file')
    arguments = parser.parse_args(argv)
    load_before = os.getloadavg()
    platform = load_default_platform()
    config = load_default_simulator_config()
    control_config = load_default_dynamic_control_config()

    print(f'simulator rate {config.rate:g} Hz, control rate {control_config.rate:g} Hz, '
          f'IMU {config.imu.rate:g} Hz, {arguments.seconds:g} simulated s per row')
    header = (f'{"what":<44} {"real-time factor":>16} {"median [us]":>12} '
              f'{"p99 [us]":>10}')
    print(header)
    print('-' * len(header))
    rows = []
    results = {}
    for key, name, variant in (('flexible', 'simulator alone, default (flexible)', config),
                               ('rigid', 'simulator alone, ideal rigid', config.ideal())):
        durations, factor, simulator = time_simulator(platform, variant, control_config.rate,
                                                      arguments.seconds)
        median, p99 = summary(durations)
        rows.append((name, factor))
        results[key] = {'real_time_factor': factor, 'step_median_us': median,
                        'step_p99_us': p99}
        print(f'{name + " (per step)":<44} {factor:>15.2f}x {median:>12.1f} {p99:>10.1f}')
    durations, controller_durations, factor = time_closed_loop(platform, config, control_config,
                                                               arguments.seconds)
    median, p99 = summary(durations)
    print(f'{"closed loop (per control period)":<44} {factor:>15.2f}x {median:>12.1f} '
          f'{p99:>10.1f}')
    results['closed_loop'] = {'real_time_factor': factor, 'period_median_us': median,
                              'period_p99_us': p99}
    median, p99 = summary(controller_durations)
    print(f'{"  of which controller.update":<44} {"":>16} {median:>12.1f} {p99:>10.1f}')
    results['closed_loop'].update(controller_median_us=median, controller_p99_us=p99)
    if arguments.json:
        document = {'simulator': results, 'seconds': arguments.seconds,
                    'machine': {'cpus': os.cpu_count(), 'processor': host.processor()
                                or host.machine(), 'load_average_before': load_before[0],
                                'load_average_after': os.getloadavg()[0]}}
        arguments.json.write_text(json.dumps(document, indent=2) + '\n')
        print(f'wrote {arguments.json}')
    factor = rows[0][1]
    verdict = 'meets' if factor >= TARGET_REAL_TIME_FACTOR else 'MISSES'
    print(f'default simulator {verdict} the {TARGET_REAL_TIME_FACTOR:g}x real-time target '
          f'({factor:.2f}x)')


if __name__ == '__main__':
    main()
