"""Time the dynamic-control cycle per leg executor, interleaved, like the seed's Table 1.

Run: ``make bench`` or ``.venv/bin/python bench/bench_dynamic_control.py [--cycles N]
[--json PATH]``. The encoder angles come from a smooth 6-DOF trajectory sampled
at 1 kHz; each controller warm-starts forward kinematics one period ahead
along its last twist, so every cycle takes a real Newton step, as in the loop.
All executors run in the same loop, one cycle each in turn, so that their
ratios share the machine's load; then the six-leg segments alike, in a loop
of their own so that a pool worker sees one dispatch per loop turn. By
default the turns follow back to back (the code's own cost, warm caches);
``--slot-ms`` starts every cycle in its own time slot instead, after a short
sleep as in a control node (slower for every executor: cold caches). Medians
are the figures to read, p99 shows the noise.
"""

import argparse
import json
import os
import time

import numpy as np
import pinocchio as pin

from parallel_platform.control import ControlGains, DesiredState, ResolvedAccelerationController
from parallel_platform.dynamics import combine_leg_results, VirtualCutInverseDynamics
from parallel_platform.leg_executors import combine_stacked, make_leg_executor
from parallel_platform.model import load_default_platform

PERIOD = 1e-3
SEED_SINGLE_THREAD_US = {  # Pentium Pro 200 MHz, seed Table 1
    'forward kinematics': 920.0, 'inverse dynamics (1 leg)': 430.0,
    'inverse dynamics (6 legs)': 2580.0, 'torque transformation': 190.0,
    'whole cycle': 4600.0}
CYCLE_GOAL = 0.5          # fastest whole cycle / serial whole cycle
CYCLE_STRETCH_US = 100.0  # fastest whole cycle, median
DISPATCH_GOAL_US = 5.0    # pool dispatch plus join, median
POOL_LEGS_GOAL = 0.75     # pool six-leg segment / serial six-leg segment


def trajectory(platform, cycles):
    """Reference poses of a smooth 6-DOF motion at the control period."""
    states = []
    for t in np.arange(cycles) * PERIOD:
        offset = np.array([0.1 * np.sin(2.1 * t), 0.08 * np.sin(1.7 * t + 1.0),
                           0.1 * np.sin(3.1 * t + 0.3)])
        rotation = pin.exp3(np.array([0.15 * np.sin(1.3 * t), 0.12 * np.sin(2.3 * t),
                                      0.2 * np.sin(0.9 * t + 2.0)]))
        states.append(DesiredState(platform.home_position + offset, rotation))
    return states


def clock_us(function, *arguments):
    """Call ``function``; return its result and the wall time [us]."""
    start = time.perf_counter_ns()
    result = function(*arguments)
    return result, (time.perf_counter_ns() - start) * 1e-3


def median_p99(samples):
    samples = np.asarray(samples, dtype=float)
    return float(np.median(samples)), float(np.percentile(samples, 99))


class Pacer:
    """Sleep until the next slot boundary, slots of ``slot_ms`` back to back.

    A late slot moves the later boundaries back instead of being caught up, so
    that each executor's cycle starts one fixed period after its previous one
    (a periodic control loop, as the pool's workers expect) whenever the work
    fits its slot.
    """

    def __init__(self, slot_ms):
        self.slot = 1e-3 * slot_ms
        self.boundary = None

    def __call__(self):
        if not self.slot:
            return
        now = time.monotonic()
        if self.boundary is None or now > self.boundary + self.slot:
            self.boundary = now
        else:
            self.boundary += self.slot
        if self.boundary > now:
            time.sleep(self.boundary - now)


def warm_start(controller):
    """The controller's own forward-kinematics guess: one period ahead along its twist."""
    return (controller.position + controller.period * controller.twist[:3],
            pin.exp3(controller.period * controller.twist[3:]) @ controller.rotation)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--cycles', type=int, default=20000,
                        help='control cycles per executor (default 20000)')
    parser.add_argument('--json', metavar='PATH', help='write the summary as JSON')
    parser.add_argument('--executors', default='serial,fused,pool',
                        help='comma-separated names (serial first), e.g. '
                             'serial,fused,pool,pickle_pool')
    parser.add_argument('--workers', type=int, default=None,
                        help='pool worker processes (default: cores - 1)')
    parser.add_argument('--keep-workers', action='store_true',
                        help='never bench a pool worker that misses its cycles (the raw '
                             'pool; by default a worker the machine cannot schedule in time '
                             'is benched and the parent runs all legs fused)')
    parser.add_argument('--slot-ms', type=float, default=0.0,
                        help='each executor\'s cycle (and the per-step breakdown) starts '
                             'in its own slot of this length, so every executor runs '
                             'periodically with a short sleep before it, like a control '
                             'node; half of it for the six-leg loop (default 0: back to '
                             'back, the code\'s own cost with warm caches)')
    arguments = parser.parse_args(argv)
    names = [name.strip() for name in arguments.executors.split(',') if name.strip()]
    if names[0] != 'serial':
        names.insert(0, 'serial')
    platform = load_default_platform()
    references = trajectory(platform, arguments.cycles)
    executors = {}
    try:
        for name in names:
            options = {}
            if name == 'pool':
                options = {'workers': arguments.workers}
                if arguments.keep_workers:
                    options['bench_window'] = 2 ** 62
            executors[name] = make_leg_executor(name, platform, **options)
        run(platform, references, executors, arguments)
    finally:
        for executor in executors.values():
            executor.close()


def run(platform, references, executors, arguments):
    cycles = len(references)
    controllers = {name: ResolvedAccelerationController(
        platform, ControlGains.uniform(25.0), PERIOD,
        inverse_dynamics=VirtualCutInverseDynamics(platform, executor))
        for name, executor in executors.items()}
    serial = controllers['serial']
    kinematics = serial.kinematics
    angles = [kinematics.crank_angles(r.position, r.rotation) for r in references]
    for controller in controllers.values():
        controller.reset(angles[0], references[0].position, references[0].rotation)
    fused = controllers.get('fused')
    pool = executors.get('pool')
    legs = serial.inverse_dynamics.leg_chains
    rotor_inertia = platform.actuator.rotor_inertia

    cycle = {name: [] for name in controllers}
    six_legs = {name: [] for name in controllers}
    steps = {name: [] for name in (
        'forward kinematics', 'inverse dynamics (1 leg)', 'inverse dynamics (6 legs)',
        'torque transformation', 'fused: forward kinematics', 'fused: leg configurations',
        'fused: leg Jacobians and inverses', 'fused: joint motion, drift and RNEA',
        'fused: torque transformation')}
    newton_steps, dispatch, states = [], [], []
    pace = Pacer(arguments.slot_ms)
    for reference, measured in zip(references, angles):
        pace()
        # Per-step breakdown at the serial controller's state, before its update.
        guess = warm_start(serial)
        (position, rotation, _, iterations), fk = clock_us(
            kinematics.forward_kinematics, measured, *guess)
        steps['forward kinematics'].append(fk)
        newton_steps.append(iterations)
        twist, acceleration = serial.twist, serial.commanded_acceleration(reference)
        results, total = [], 0.0
        for leg in legs:
            result, one = clock_us(leg.step, position, rotation, twist, acceleration)
            results.append(result)
            steps['inverse dynamics (1 leg)'].append(one)
            total += one
        steps['inverse dynamics (6 legs)'].append(total)
        steps['torque transformation'].append(
            clock_us(combine_leg_results, results, rotor_inertia)[1])
        if fused is not None:
            time_fused_stages(fused, measured, warm_start(fused), twist, acceleration,
                              rotor_inertia, steps)
        # The whole cycle per executor, each in its own slot.
        for name, controller in controllers.items():
            pace()
            output, elapsed = clock_us(controller.update, measured, reference)
            cycle[name].append(elapsed)
            if name == 'serial':
                states.append((output.position, output.rotation, output.twist,
                               output.commanded_acceleration))
    # The six legs + eq. 6 from a cold pose (no forward-kinematics hand-over), interleaved
    # and slotted the same way.
    pace = Pacer(0.5 * arguments.slot_ms)
    for state in states:
        for name, controller in controllers.items():
            pace()
            cold = (state[0].copy(), state[1].copy(), state[2], state[3])
            six_legs[name].append(
                clock_us(controller.inverse_dynamics.actuator_torques, *cold)[1])
    if pool is not None:  # back to back, so the worker is spinning: the handshake alone
        dispatch = [pool.dispatch_round_trip() * 1e6 for _ in range(min(cycles, 5000))]

    summary = {'cycles': cycles, 'cores': os.cpu_count(),
               'load_average': list(os.getloadavg()), 'executors': {},
               'dispatch_us': median_p99(dispatch)[0] if dispatch else None}
    serial_cycle = median_p99(cycle['serial'])[0]
    for name in controllers:
        cycle_median, cycle_p99 = median_p99(cycle[name])
        summary['executors'][name] = {
            'cycle_median_us': cycle_median, 'cycle_p99_us': cycle_p99,
            'legs_median_us': median_p99(six_legs[name])[0],
            'ratio_to_serial': cycle_median / serial_cycle}
    report(summary, cycle, six_legs, steps, newton_steps, dispatch, executors)
    if arguments.json:
        with open(arguments.json, 'w') as stream:
            json.dump({'executors': {name: {key: entry[key] for key in (
                'cycle_median_us', 'cycle_p99_us', 'legs_median_us', 'ratio_to_serial')}
                for name, entry in summary['executors'].items()},
                'dispatch_us': summary['dispatch_us']}, stream, indent=2)
            stream.write('\n')


def time_fused_stages(controller, measured, guess, twist, acceleration, rotor_inertia, steps):
    """The fused executor's stages one by one, at the fused controller's own warm start."""
    executor = controller.inverse_dynamics.executor
    model = executor.model
    (position, rotation, joints, crank, _), fk = clock_us(
        executor.kinematics.forward_kinematics_with_legs, measured, *guess)
    q, configure = clock_us(model.configuration, position, rotation, joints, crank)
    inverse_jacobians, jacobians = clock_us(model.inverse_jacobians, position, q)
    (torques, _, accelerations), dynamics = clock_us(
        model.dynamics, q, inverse_jacobians, twist, acceleration)
    transform = clock_us(combine_stacked, inverse_jacobians, torques, accelerations,
                         rotor_inertia)[1]
    for name, value in (('forward kinematics', fk), ('leg configurations', configure),
                        ('leg Jacobians and inverses', jacobians),
                        ('joint motion, drift and RNEA', dynamics),
                        ('torque transformation', transform)):
        steps['fused: ' + name].append(value)


def report(summary, cycle, six_legs, steps, newton_steps, dispatch, executors):
    load = ', '.join(f'{value:.2f}' for value in summary['load_average'])
    print(f'dynamic-control cycle, {summary["cycles"]} cycles per executor interleaved, '
          f'{summary["cores"]} cores, load average {load}')
    print(f'forward kinematics: {np.mean(newton_steps):.2f} Newton steps per cycle '
          '(warm start one period ahead along the last twist)')
    print()
    print(f'{"step (serial per-leg path unless named)":44s} {"median us":>10s} '
          f'{"p99 us":>10s} {"seed us":>10s}')
    for name, samples in steps.items():
        if not samples:
            continue
        median, p99 = median_p99(samples)
        seed = SEED_SINGLE_THREAD_US.get(name)
        seed_text = f'{seed:10.0f}' if seed else f'{"":>10s}'
        print(f'{name:44s} {median:10.1f} {p99:10.1f} {seed_text}')
    print()
    print(f'{"executor":14s} {"cycle median us":>16s} {"cycle p99 us":>13s} '
          f'{"6 legs+eq.6 us":>15s} {"ratio to serial":>16s}')
    for name, entry in summary['executors'].items():
        print(f'{name:14s} {entry["cycle_median_us"]:16.1f} {entry["cycle_p99_us"]:13.1f} '
              f'{entry["legs_median_us"]:15.1f} {entry["ratio_to_serial"]:16.2f}')
    if dispatch:
        median, p99 = median_p99(dispatch)
        print(f'pool dispatch + join, empty work, back to back: {median:.2f} us median, '
              f'{p99:.1f} us p99')
    for name, executor in executors.items():
        if name == 'pool':
            status = executor.status()
            print('pool status: ' + ', '.join(f'{key} {status[key]}' for key in (
                'cycles', 'worker_cycles', 'fallbacks', 'fallbacks_not_started',
                'fallbacks_late', 'fallbacks_dead', 'restarts', 'benched', 'benchings')))
            if status['benched'] > status['worker_cycles']:
                print('  (the worker was benched for most cycles: the machine did not schedule '
                      'it in time, so the pool figures are mostly the parent running all '
                      'legs fused; --keep-workers measures the raw pool)')
    print()
    goals(summary, steps, dispatch)


def goals(summary, steps, dispatch):
    """Print each goal of issue #10 as met or not, and where the time goes if not."""
    entries = summary['executors']
    serial = entries['serial']
    fastest = min(entries, key=lambda name: entries[name]['cycle_median_us'])
    best = entries[fastest]
    lines = [(best['ratio_to_serial'] <= CYCLE_GOAL,
              f'fastest whole cycle ({fastest}) at most {CYCLE_GOAL}x serial: '
              f'{best["ratio_to_serial"]:.2f}x ({best["cycle_median_us"]:.1f} us)'),
             (best['cycle_median_us'] <= CYCLE_STRETCH_US,
              f'stretch: fastest whole cycle at most {CYCLE_STRETCH_US:.0f} us median: '
              f'{best["cycle_median_us"]:.1f} us')]
    if dispatch:
        lines.append((summary['dispatch_us'] < DISPATCH_GOAL_US,
                      f'pool dispatch + join under {DISPATCH_GOAL_US:.0f} us median: '
                      f'{summary["dispatch_us"]:.2f} us'))
    if 'pool' in entries:
        ratio = entries['pool']['legs_median_us'] / serial['legs_median_us']
        lines.append((ratio <= POOL_LEGS_GOAL,
                      f'pool six-leg segment at most {POOL_LEGS_GOAL}x serial (quiet machine): '
                      f'{ratio:.2f}x'))
    for met, text in lines:
        print(('met:     ' if met else 'NOT MET: ') + text)
    if all(met for met, _ in lines[:2]) or not steps['fused: forward kinematics']:
        return
    print()
    print('where the fused cycle goes (medians, us):')
    parts = {name[len('fused: '):]: median_p99(samples)[0]
             for name, samples in steps.items() if name.startswith('fused: ')}
    whole = entries['fused']['cycle_median_us']
    for name, value in parts.items():
        print(f'  {name:38s} {value:7.1f}  ({100.0 * value / whole:4.1f} %)')
    rest = whole - sum(parts.values())
    print(f'  {"controller glue (eq. 2, 3, limits)":38s} {rest:7.1f}  '
          f'({100.0 * rest / whole:4.1f} %)')
    print('  Pinocchio itself takes about 7 us of it (one computeJointJacobians, one '
          'computeJointJacobiansTimeVariation, one rnea); the rest is some 150 numpy '
          'calls on 6-vectors and 6x3x3 stacks at 0.3-1 us each.')
    if 'pool' in entries:
        print('  The pool adds the dispatch, the wait for the worker and the copy of its '
              'outputs to a parent share that costs almost as much as all six fused legs '
              '(numpy call overhead does not shrink with the leg count); a worker not yet '
              'running when the parent finishes its share has its legs done by the parent.')


if __name__ == '__main__':
    main()
