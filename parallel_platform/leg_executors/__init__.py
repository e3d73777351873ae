"""Leg executors of the virtual-cut inverse dynamics.

``'serial'`` (:class:`~parallel_platform.dynamics.SerialLegExecutor`),
``'fused'`` (:class:`FusedLegExecutor`: all legs in one Pinocchio model),
``'pool'`` (:class:`SharedMemoryPoolLegExecutor`: persistent workers over
shared memory) and ``'pickle_pool'`` (:class:`ProcessPoolLegExecutor`), made
by name with :func:`make_leg_executor`.
"""

from parallel_platform.leg_executors.fused import FusedLegExecutor, FusedLegModel
from parallel_platform.leg_executors.pickle_pool import ProcessPoolLegExecutor
from parallel_platform.leg_executors.pool import SharedMemoryPoolLegExecutor
from parallel_platform.leg_executors.selection import (build_dynamic_controller,
                                                       LEG_EXECUTORS, make_leg_executor,
                                                       select_fastest_executor)
from parallel_platform.leg_executors.stacked import combine_stacked, StackedLegResults

__all__ = ['FusedLegExecutor', 'FusedLegModel', 'LEG_EXECUTORS', 'ProcessPoolLegExecutor',
           'SharedMemoryPoolLegExecutor', 'StackedLegResults', 'build_dynamic_controller',
           'combine_stacked', 'make_leg_executor', 'select_fastest_executor']
