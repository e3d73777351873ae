"""Leg executors by name, the fastest of them by a timed trial, and the controller on one."""

import math
import time

import numpy as np
import pinocchio as pin

from parallel_platform.control import (ControlGains, DesiredState,
                                       ResolvedAccelerationController)
from parallel_platform.dynamics import (build_leg_chains, SerialLegExecutor,
                                        VirtualCutInverseDynamics)
from parallel_platform.kinematics import PlatformKinematics
from parallel_platform.leg_executors.fused import FusedLegExecutor
from parallel_platform.leg_executors.pickle_pool import ProcessPoolLegExecutor
from parallel_platform.leg_executors.pool import SharedMemoryPoolLegExecutor

#: Executor names accepted by :func:`make_leg_executor`: ``'serial'`` (one
#: Pinocchio chain per leg, the reference), ``'fused'`` (all legs in one model,
#: :class:`~parallel_platform.leg_executors.FusedLegExecutor`), ``'pool'``
#: (persistent shared-memory workers,
#: :class:`~parallel_platform.leg_executors.SharedMemoryPoolLegExecutor`),
#: ``'pickle_pool'`` (:class:`ProcessPoolLegExecutor`, one pickled
#: ``multiprocessing.Pool`` map per cycle), and ``'auto'`` (the fastest of
#: serial, fused and pool by a short timed trial, see
#: :func:`~parallel_platform.leg_executors.select_fastest_executor`).
LEG_EXECUTORS = ('serial', 'fused', 'pool', 'pickle_pool', 'auto')


def make_leg_executor(name, platform, **options):
    """The leg executor called ``name`` (one of :data:`LEG_EXECUTORS`) for ``platform``.

    Parameters
    ----------
    name : str
    platform : parallel_platform.model.PlatformModel
    **options
        Passed to the pool's constructor (``'pool'``, and the pool candidate
        of ``'auto'``), e.g. ``workers=1``.

    Returns
    -------
    object
        For ``VirtualCutInverseDynamics(platform, executor)``. Every executor
        has ``status()`` (a dict for diagnostics: the pool's restarts and
        fallbacks to the parent) and ``close()``. ``'auto'`` returns the
        chosen executor with ``selection`` set to
        ``{'chosen': name, 'trial_median_us': {name: us}, 'cycles': n}``.

    Raises
    ------
    ValueError
        For an unknown name.
    """
    if name == 'serial':
        return SerialLegExecutor(build_leg_chains(platform))
    if name == 'pickle_pool':
        return ProcessPoolLegExecutor(platform)
    if name == 'fused':
        return FusedLegExecutor(platform)
    if name == 'pool':
        return SharedMemoryPoolLegExecutor(platform, **options)
    if name == 'auto':
        return select_fastest_executor(platform, **options)[0]
    raise ValueError(f'executor must be one of {", ".join(LEG_EXECUTORS)}, got {name!r}')


def select_fastest_executor(platform, candidates=('serial', 'fused', 'pool'), cycles=200,
                            **pool_options):
    """Build each candidate executor, time it, keep the fastest and close the others.

    The trial runs the whole control cycle (forward kinematics from the
    encoder angles, eq. 3, inverse dynamics) of a
    :class:`~parallel_platform.control.ResolvedAccelerationController` along
    a short smooth trajectory, the candidates interleaved cycle by cycle.

    Returns
    -------
    executor : object
        The fastest executor, with its ``selection`` attribute set to the report.
    report : dict
        ``{'chosen': name, 'trial_median_us': {name: median}, 'cycles': cycles}``.
    """
    kinematics = PlatformKinematics(platform)
    executors, controllers = {}, {}
    try:
        for name in candidates:
            executors[name] = (make_leg_executor(name, platform, **pool_options)
                               if name == 'pool' else make_leg_executor(name, platform))
            controllers[name] = ResolvedAccelerationController(
                platform, ControlGains.uniform(25.0), 1e-3,
                inverse_dynamics=VirtualCutInverseDynamics(platform, executors[name]))
        references, angles = [], []
        for step in range(cycles):
            t = step * 1e-3
            offset = np.array([0.05 * math.sin(2.0 * t), 0.04 * math.sin(1.5 * t),
                               0.05 * math.sin(3.0 * t)])
            rotation = pin.exp3(np.array([0.1 * math.sin(1.3 * t), 0.08 * math.sin(2.1 * t),
                                          0.1 * math.sin(0.9 * t)]))
            references.append(DesiredState(platform.home_position + offset, rotation))
            angles.append(kinematics.crank_angles(platform.home_position + offset, rotation))
        for controller in controllers.values():
            controller.reset(angles[0], references[0].position, references[0].rotation)
        samples = {name: [] for name in candidates}
        for reference, measured in zip(references, angles):
            for name, controller in controllers.items():
                start = time.perf_counter_ns()
                controller.update(measured, reference)
                samples[name].append(time.perf_counter_ns() - start)
        medians = {name: float(np.median(values[cycles // 4:])) * 1e-3
                   for name, values in samples.items()}
        chosen = min(medians, key=medians.get)
    except BaseException:
        for executor in executors.values():
            executor.close()
        raise
    for name, executor in executors.items():
        if name != chosen:
            executor.close()
    report = {'chosen': chosen, 'trial_median_us': medians, 'cycles': cycles}
    executors[chosen].selection = report
    return executors[chosen], report


def build_dynamic_controller(platform, config, executor='auto', **pool_options):
    """The resolved acceleration controller of ``config`` on the leg executor ``executor``.

    What :func:`parallel_platform.control_config.build_controller` builds for
    ``kind='dynamic'``, with the legs run by the executor of that name (see
    :data:`LEG_EXECUTORS`) or an executor object.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    config : parallel_platform.control_config.DynamicControlConfig
    executor : str or object
        ``'auto'`` (default: the fastest of serial, fused and pool by a short
        timed trial), ``'serial'``, ``'fused'``, ``'pool'``, ``'pickle_pool'``.
    **pool_options
        For the pool (``workers``, ``join_timeout``, ...).

    Returns
    -------
    parallel_platform.control.ResolvedAccelerationController
        ``controller.inverse_dynamics.executor`` has ``name``, ``status()``
        and ``close()``, and after ``'auto'`` ``selection`` (the trial report).
        Close it (``controller.inverse_dynamics.close()``) on shutdown.
    """
    if isinstance(executor, str):
        executor = (make_leg_executor(executor, platform, **pool_options)
                    if executor in ('pool', 'auto') else make_leg_executor(executor, platform))
    try:
        return ResolvedAccelerationController(
            platform, config.gains, config.period,
            inverse_dynamics=VirtualCutInverseDynamics(platform, executor),
            evaluate_dynamics_at=config.evaluate_dynamics_at,
            velocity_cutoff_frequency=config.velocity_cutoff_frequency)
    except BaseException:
        executor.close()
        raise
