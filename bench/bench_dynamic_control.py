"""Time one dynamic-control cycle (FK + six legs + torque transform), like the seed's Table 1.

Run: ``make bench`` or ``.venv/bin/python bench/bench_dynamic_control.py [--cycles N]``.
The encoder angles come from a smooth 6-DOF trajectory sampled at 1 kHz, so
forward kinematics is warm-started as in the real loop.
"""

import argparse
import os
import time

import numpy as np
import pinocchio as pin

from parallel_platform.control import ControlGains, DesiredState, ResolvedAccelerationController
from parallel_platform.dynamics import (combine_leg_results, ProcessPoolLegExecutor,
                                        VirtualCutInverseDynamics)
from parallel_platform.model import load_default_platform

PERIOD = 1e-3
SEED_SINGLE_THREAD_US = {  # Pentium Pro 200 MHz, seed Table 1
    'forward kinematics': 920.0, 'inverse dynamics (1 leg)': 430.0,
    'inverse dynamics (6 legs)': 2580.0, 'torque transformation': 190.0,
    'whole cycle incl. I/O': 4600.0}


def trajectory(platform, cycles):
    times = np.arange(cycles) * PERIOD
    states = []
    for t in times:
        offset = np.array([0.1 * np.sin(2.1 * t), 0.08 * np.sin(1.7 * t + 1.0),
                           0.1 * np.sin(3.1 * t + 0.3)])
        rotation = pin.exp3(np.array([0.15 * np.sin(1.3 * t), 0.12 * np.sin(2.3 * t),
                                      0.2 * np.sin(0.9 * t + 2.0)]))
        states.append(DesiredState(platform.home_position + offset, rotation))
    return states


def timed(function, *arguments):
    start = time.perf_counter_ns()
    result = function(*arguments)
    return result, (time.perf_counter_ns() - start) / 1e3


def summary(samples):
    samples = np.asarray(samples)
    return np.median(samples), np.percentile(samples, 99)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--cycles', type=int, default=5000)
    parser.add_argument('--skip-pool', action='store_true',
                        help='do not time the process-pool executor')
    arguments = parser.parse_args(argv)
    platform = load_default_platform()
    references = trajectory(platform, arguments.cycles)
    controller = ResolvedAccelerationController(platform, ControlGains.uniform(25.0), PERIOD)
    kinematics = controller.kinematics
    angles = [kinematics.crank_angles(r.position, r.rotation) for r in references]
    controller.reset(angles[0], references[0].position, references[0].rotation)
    legs = controller.inverse_dynamics.leg_chains

    names = ('forward kinematics', 'inverse dynamics (1 leg)', 'inverse dynamics (6 legs)',
             'torque transformation', 'whole cycle (controller.update)')
    timings = {name: [] for name in names}
    for reference, measured in zip(references, angles):
        _, cycle = timed(controller.update, measured, reference)
        timings['whole cycle (controller.update)'].append(cycle)
    # Per-step breakdown on the same states.
    for reference, measured in zip(references, angles):
        (position, rotation, jacobian, _), fk = timed(
            kinematics.forward_kinematics, measured, reference.position, reference.rotation)
        twist = np.zeros(6)
        acceleration = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        results, six = [], 0.0
        for leg in legs:
            result, one = timed(leg.step, position, rotation, twist, acceleration)
            results.append(result)
            timings['inverse dynamics (1 leg)'].append(one)
            six += one
        _, transform = timed(combine_leg_results, results, platform.actuator.rotor_inertia)
        timings['forward kinematics'].append(fk)
        timings['inverse dynamics (6 legs)'].append(six)
        timings['torque transformation'].append(transform)

    if not arguments.skip_pool:
        pool = VirtualCutInverseDynamics(platform, ProcessPoolLegExecutor(platform))
        serial = VirtualCutInverseDynamics(platform)
        pooled, serial_times = [], []
        twist, acceleration = np.zeros(6), np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        for reference in references[:min(2000, len(references))]:
            state = (reference.position, reference.rotation, twist, acceleration)
            pooled.append(timed(pool.actuator_torques, *state)[1])
            serial_times.append(timed(serial.actuator_torques, *state)[1])
        pool.close()
        timings['6 legs + transform, serial executor'] = serial_times
        timings[f'6 legs + transform, process pool ({os.cpu_count()} cores)'] = pooled

    print(f'dynamic-control cycle, {arguments.cycles} cycles, {os.cpu_count()} cores')
    print(f'{"step":44s} {"median us":>10s} {"p99 us":>10s} {"seed us":>10s}')
    for name, samples in timings.items():
        median, p99 = summary(samples)
        seed = SEED_SINGLE_THREAD_US.get(name, SEED_SINGLE_THREAD_US['whole cycle incl. I/O']
                                         if name.startswith('whole') else None)
        seed_text = f'{seed:10.0f}' if seed else f'{"":>10s}'
        print(f'{name:44s} {median:10.1f} {p99:10.1f} {seed_text}')


if __name__ == '__main__':
    main()
