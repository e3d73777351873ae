"""Solve time of the model-predictive cueing, and the QP solvers it was chosen from.

Run: ``.venv/bin/python bench/bench_mpc_cueing.py [--scenario slalom] [--json PATH]``.

1. Records every channel QP of ``road_car_mpc`` on a scenario (live and
   preview), then solves each recorded QP with every candidate solver that
   is installed (DAQP, ProxSuite, PIQP, OSQP, Clarabel; only DAQP is a
   dependency, the others are measured if present), warm-started from the
   previous solution of the same channel where the solver takes one:
   median, p99 and max per QP, failures, and the largest cost excess over
   the best solver's solution.
2. Times the whole cueing sample at 100 Hz (four QPs, the plan's
   inverse-kinematics check, the safety filter) in both modes.

Goal: per cueing sample p99 <= 5 ms and max <= 8 ms on the two-core
machine. Read ``uptime`` first: a load average above 1.5 means the figures
were measured under load.
"""

import argparse
import json
import os
import time

import numpy as np

from parallel_platform.driving import scenarios
from parallel_platform.driving.cueing_config import load_mpc_config
from parallel_platform.driving.mpc_cueing import daqp_solver, MpcCueing
from parallel_platform.model import load_default_platform

CONTROL_PERIOD = 0.001


def _daqp(cold=False):
    solve = daqp_solver()

    def run(qp, start):
        return solve(*qp, None if cold else start)
    return run


def _proxsuite():
    import proxsuite
    cache = {}

    def run(qp, start):
        hessian, gradient, matrix, upper, lower_bounds, upper_bounds = qp
        key = hessian.shape[0]
        n = hessian.shape[0]
        full = np.vstack([np.eye(n), matrix])
        low = np.concatenate([lower_bounds, np.full(len(upper), -1e20)])
        high = np.concatenate([upper_bounds, upper])
        solver = cache.get(key)
        if solver is None:
            solver = proxsuite.proxqp.dense.QP(n, 0, full.shape[0])
            solver.settings.eps_abs = 1e-6
            solver.init(hessian, gradient, None, None, full, low, high)
            cache[key] = solver
        else:
            solver.settings.initial_guess = (
                proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT)
            solver.update(H=hessian, g=gradient, C=full, l=low, u=high)
        solver.solve()
        if solver.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
            raise RuntimeError(str(solver.results.info.status))
        return np.array(solver.results.x)
    return run


def _piqp():
    import piqp

    def run(qp, start):
        hessian, gradient, matrix, upper, lower_bounds, upper_bounds = qp
        solver = piqp.DenseSolver()
        solver.setup(hessian, gradient, None, None, matrix, np.full(len(upper), -1e30), upper,
                     lower_bounds, upper_bounds)
        status = solver.solve()
        if status != piqp.PIQP_SOLVED:
            raise RuntimeError(str(status))
        return np.array(solver.result.x)
    return run


def _osqp():
    import osqp
    from scipy import sparse
    cache = {}

    def run(qp, start):
        hessian, gradient, matrix, upper, lower_bounds, upper_bounds = qp
        n = hessian.shape[0]
        full = sparse.csc_matrix(np.vstack([np.eye(n), matrix]))
        low = np.concatenate([lower_bounds, np.full(len(upper), -np.inf)])
        high = np.concatenate([upper_bounds, upper])
        solver = cache.get(n)
        if solver is None:
            solver = osqp.OSQP()
            solver.setup(sparse.csc_matrix(np.triu(hessian)), gradient, full, low, high,
                         verbose=False, eps_abs=1e-6, eps_rel=1e-6, max_iter=20000,
                         polishing=True)
            cache[n] = solver
        else:
            solver.update(q=gradient, l=low, u=high,
                          Px=sparse.csc_matrix(np.triu(hessian)).data, Ax=full.data)
            if start is not None:
                solver.warm_start(x=start)
        result = solver.solve()
        if result.info.status_val not in (1,):
            raise RuntimeError(result.info.status)
        return np.array(result.x)
    return run


def _clarabel():
    import clarabel
    from scipy import sparse

    def run(qp, start):
        hessian, gradient, matrix, upper, lower_bounds, upper_bounds = qp
        n = hessian.shape[0]
        rows = np.vstack([matrix, np.eye(n), -np.eye(n)])
        bound = np.concatenate([upper, upper_bounds, -lower_bounds])
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        solver = clarabel.DefaultSolver(sparse.csc_matrix(np.triu(hessian)), gradient,
                                        sparse.csc_matrix(rows), bound,
                                        [clarabel.NonnegativeConeT(len(bound))], settings)
        solution = solver.solve()
        if str(solution.status) != 'Solved':
            raise RuntimeError(str(solution.status))
        return np.array(solution.x)
    return run


CANDIDATES = {'daqp (warm)': lambda: _daqp(False), 'daqp (cold)': lambda: _daqp(True),
              'proxsuite dense (warm)': _proxsuite, 'piqp dense': _piqp,
              'osqp (warm)': _osqp, 'clarabel': _clarabel}


def record(platform, scenario_name, preview):
    """Run the cueing on a scenario; return it and the QPs of every solve, per channel."""
    config, washout_config = load_mpc_config(preset='road_car_mpc')
    recorded = []
    base = daqp_solver()

    def recording(*qp):
        recorded.append(tuple(np.array(value, copy=True) for value in qp[:6]))
        return base(*qp)

    cueing = MpcCueing(platform, config, washout_config, CONTROL_PERIOD, solver=recording)
    scenario = scenarios.resolve_scenario(scenario_name)
    _, force, rate = scenario.resample(CONTROL_PERIOD, scenario.duration + 2.0)
    motion = np.hstack([force, rate])
    for k, (f, w) in enumerate(zip(force, rate)):
        future = None
        if preview and k % cueing.substeps == 0:
            future = motion[k::cueing.substeps][:cueing.steps_ahead]
        cueing.step(f, w, future)
    return cueing, recorded


def _cost(qp, x):
    hessian, gradient = qp[0], qp[1]
    return 0.5 * x @ hessian @ x + gradient @ x


def compare_solvers(recorded, channels):
    """Time every installed candidate on the recorded QPs (channel by channel, in order)."""
    rows = []
    solutions = {}
    for name, factory in CANDIDATES.items():
        try:
            run = factory()
        except ImportError:
            continue
        times, failures, previous, result = [], 0, [None] * channels, []
        for index, qp in enumerate(recorded):
            channel = index % channels
            tick = time.perf_counter()
            try:
                x = run(qp, previous[channel])
            except Exception:         # noqa: BLE001 - a failing candidate is counted, not fatal
                x = None
                failures += 1
            times.append(time.perf_counter() - tick)
            previous[channel] = x
            result.append(x)
        solutions[name] = result
        rows.append({'solver': name, 'median_us': 1e6 * float(np.median(times)),
                     'p99_us': 1e6 * float(np.percentile(times, 99)),
                     'max_us': 1e6 * float(np.max(times)), 'failures': failures})
    for row in rows:
        excess = 0.0
        for index, qp in enumerate(recorded):
            costs = [_cost(qp, values[index]) for values in solutions.values()
                     if values[index] is not None]
            mine = solutions[row['solver']][index]
            if mine is not None:
                excess = max(excess, (_cost(qp, mine) - min(costs)) / max(1.0, abs(min(costs))))
        row['cost_excess'] = excess
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default='slalom')
    parser.add_argument('--json', default=None)
    arguments = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    platform = load_default_platform()
    summary = {'cpu_count': os.cpu_count(), 'scenario': arguments.scenario, 'modes': {}}
    print(f'scenario {arguments.scenario}, road_car_mpc, cueing at 100 Hz; load average '
          f'{load_before:.2f} before')
    print(f'{"mode":<8} {"cueing sample median ms":>24} {"p99 ms":>8} {"max ms":>8} '
          f'{"late":>5} {"failed":>6}')
    recorded_live = None
    for mode in ('live', 'preview'):
        cueing, recorded = record(platform, arguments.scenario, mode == 'preview')
        recorded_live = recorded_live or recorded
        times = 1e3 * np.array(cueing.solve_times)
        summary['modes'][mode] = {'median_ms': float(np.median(times)),
                                  'p99_ms': float(np.percentile(times, 99)),
                                  'max_ms': float(times.max()), 'samples': len(times),
                                  'late': cueing.counters['late'],
                                  'failed': cueing.counters['failed']}
        print(f'{mode:<8} {np.median(times):>24.2f} {np.percentile(times, 99):>8.2f} '
              f'{times.max():>8.2f} {cueing.counters["late"]:>5} {cueing.counters["failed"]:>6}')
    rows = compare_solvers(recorded_live, len(cueing.channels))
    summary['solvers'] = rows
    print(f'\nQP solvers on the {len(recorded_live)} recorded live QPs (one per channel and '
          'sample):')
    print(f'{"solver":<24} {"median us":>10} {"p99 us":>10} {"max us":>10} {"failed":>7} '
          f'{"cost excess":>12}')
    for row in rows:
        print(f'{row["solver"]:<24} {row["median_us"]:>10.0f} {row["p99_us"]:>10.0f} '
              f'{row["max_us"]:>10.0f} {row["failures"]:>7} {row["cost_excess"]:>12.1e}')
    load_after = os.getloadavg()[0]
    summary['load_average_before'], summary['load_average_after'] = load_before, load_after
    print(f'\nload average {load_before:.2f} before, {load_after:.2f} after, '
          f'{os.cpu_count()} CPUs' + ('' if max(load_before, load_after) < 1.5
                                      else ': measured under load'))
    if arguments.json:
        with open(arguments.json, 'w') as stream:
            json.dump(summary, stream, indent=1)
    return summary


if __name__ == '__main__':
    main()
