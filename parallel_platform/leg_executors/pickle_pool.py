"""The leg steps in a ``multiprocessing.Pool``: one pickled fork/join per cycle."""

import multiprocessing

from parallel_platform.dynamics import build_leg_chains
from parallel_platform.processes import single_threaded_children

_WORKER_LEGS = {}


def _worker_initialise(platform):
    _WORKER_LEGS['chains'] = build_leg_chains(platform)


def _worker_step(arguments):
    index, position, rotation, twist, acceleration = arguments
    return _WORKER_LEGS['chains'][index].step(position, rotation, twist, acceleration)


class ProcessPoolLegExecutor:
    """Runs the six leg steps in a pool of worker processes: one fork/join per cycle.

    Each worker builds its own Pinocchio chains once (models are not shared
    between processes); per cycle only the endplate state goes out and the
    :class:`LegStepResult` comes back.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
        Platform to build the chains from in every worker.
    processes : int, optional
        Worker count; defaults to ``min(6, os.cpu_count())``.
    start_method : str
        multiprocessing start method; ``'forkserver'`` keeps workers clean of
        the parent's threads (rclpy, DDS).
    """

    name = 'pickle_pool'

    def __init__(self, platform, processes=None, start_method='forkserver'):
        context = multiprocessing.get_context(start_method)
        processes = processes or min(len(platform.legs), multiprocessing.cpu_count())
        self.leg_count = len(platform.legs)
        with single_threaded_children():
            self.pool = context.Pool(processes, initializer=_worker_initialise,
                                     initargs=(platform,))

    def map(self, position, rotation, twist, acceleration):
        """Return the six :class:`LegStepResult` for one cycle."""
        work = [(index, position, rotation, twist, acceleration)
                for index in range(self.leg_count)]
        return self.pool.map(_worker_step, work, chunksize=1)

    def status(self):
        """Diagnostics: ``{'name': 'pickle_pool'}``."""
        return {'name': 'pickle_pool'}

    def close(self):
        """Stop the workers."""
        self.pool.terminate()
        self.pool.join()
