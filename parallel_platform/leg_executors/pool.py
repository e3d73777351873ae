"""The shared-memory pool's parent side: worker handles and SharedMemoryPoolLegExecutor."""

import math
import multiprocessing
from multiprocessing import shared_memory
import os
import select
import time
import weakref

import numpy as np

from parallel_platform.dynamics import build_leg_chains, InverseDynamicsResult
from parallel_platform.kinematics import PlatformKinematics
from parallel_platform.leg_executors.fused import _LegForwardKinematics, FusedLegModel
from parallel_platform.leg_executors.pool_worker import (_block_bytes, _DISPATCH_NS, _DONE,
                                                         _FAILED, _INPUT_FIXED, _READY,
                                                         _SEQUENCE, _SLEEPING, _STOP, _TAKEN,
                                                         _worker_main, _WorkerBlock)
from parallel_platform.leg_executors.stacked import combine_stacked, StackedLegResults
from parallel_platform.processes import single_threaded_children


class _Worker:
    """Parent-side handle of one worker process and its shared block."""

    def __init__(self, context, platform, leg_indices, policy):
        self.leg_indices = tuple(int(i) for i in leg_indices)
        self.count = len(self.leg_indices)
        self.memory = shared_memory.SharedMemory(create=True, size=_block_bytes(self.count))
        self.block = _WorkerBlock(self.memory.buf, self.count)
        self.block.control[:] = 0
        self.context, self.platform, self.policy = context, platform, policy
        self.process = None
        self.poller = None
        self.wake_writer = None
        self.dispatched = 0
        self.retry_at = 0.0
        self.window_given = self.window_served = 0
        self.benched_until = 0  # cycle count before which the worker is not used

    def start(self):
        """Start (or restart) the process; it is usable once ``ready``."""
        control = self.block.control
        control[_READY] = 0
        control[_STOP] = 0
        control[_SLEEPING] = 0
        reader, writer = self.context.Pipe(duplex=False)
        self.process = self.context.Process(
            target=_worker_main, name=f'leg_worker_{"_".join(map(str, self.leg_indices))}',
            args=(self.platform, self.leg_indices, self.memory.name, reader, self.policy),
            daemon=True)
        with single_threaded_children():
            self.process.start()
        reader.close()
        self.wake_writer = writer
        self.poller = select.poll()
        self.poller.register(self.process.sentinel, select.POLLIN)

    @property
    def ready(self):
        return bool(self.process is not None
                    and self.block.control[_READY] == self.process.pid)

    def alive(self):
        """False once the process has exited (non-blocking, via its sentinel)."""
        return self.process is not None and not self.poller.poll(0)

    def wake(self):
        """Write the wake pipe if the worker sleeps on it."""
        if self.block.control[_SLEEPING]:
            try:
                os.write(self.wake_writer.fileno(), b'\0')
            except OSError:
                pass  # full of wake-ups already, or the worker has gone (the join sees it)

    def dispatch(self, sequence, state=None, joints=None, crank=None):
        """Publish the inputs, then the sequence number; wake the worker if it sleeps."""
        block = self.block
        if state is not None:
            block.state[...] = state
            block.joints[...] = joints
            block.crank[...] = crank
        block.control[_DISPATCH_NS] = time.monotonic_ns()
        block.control[_SEQUENCE] = sequence
        self.dispatched = sequence
        self.wake()

    def stop(self, timeout=2.0):
        """Ask the process to stop, then terminate and kill it if it does not."""
        if self.process is None:
            return
        self.block.control[_STOP] = 1
        try:
            os.write(self.wake_writer.fileno(), b'\0')
        except OSError:
            pass
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout)
        self.process.close()
        self.wake_writer.close()
        self.process = None

    def release(self):
        self.block = None
        self.memory.close()
        self.memory.unlink()


def _close_workers(workers):
    for worker in workers:
        try:
            worker.stop()
        finally:
            worker.release()


class SharedMemoryPoolLegExecutor:
    """Persistent worker processes over shared memory; the parent computes its own share.

    The legs are split between the parent and ``workers`` processes, each
    owning a :class:`FusedLegModel` of its legs, built once. Per cycle the
    parent writes the endplate state (and the forward-kinematics leg data) to
    each worker's shared block and bumps its sequence counter (one dispatch),
    computes its own legs, then waits for each worker's done counter to reach
    that sequence (one join) and copies its outputs. Outputs are accepted only
    for the sequence just dispatched, so no torque is computed from stale data.

    A worker that has died (checked through its process sentinel while
    waiting), fails, or has not answered within ``join_timeout`` has its legs
    computed by the parent in that cycle, counted in :meth:`status`; a dead
    worker is restarted at once (the new process is used once it says it is
    ready, until then the parent computes its legs).

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    workers : int, optional
        Worker processes; ``os.cpu_count() - 1`` (at least 1, at most 5) when omitted.
    start_method : str
        ``'forkserver'`` (default): workers are forked from a single-threaded
        server process started by fork+exec, never from the caller, so
        starting or restarting them beside rclpy/DDS threads is safe.
    join_timeout : float
        Longest wait for a live worker that has started the cycle before the
        parent computes its legs [s].
    steal_unstarted : bool
        When the parent has finished its own share and a worker has not yet
        taken the cycle (descheduled on a loaded machine, or still waking),
        compute its legs in the parent instead of waiting (default True).
        False makes the parent wait up to ``join_timeout`` in any case.
    wake_margin, spin_pure, spin_window, max_sleep : float
        Worker waiting policy [s] (see
        :func:`~parallel_platform.leg_executors.pool_worker._worker_main`).
    ready_timeout : float
        Longest wait at start-up for the workers to build their models [s].
    max_restarts : int
        Restarts of dead workers over the pool's life; beyond that the parent
        computes their legs (a worker that keeps dying must not cost a restart
        every cycle).
    bench_window, bench_cycles : int
        A worker whose share was done by the parent in more than 3/4 of the
        last ``bench_window`` cycles it was given (a loaded machine: it is not
        scheduled in time) is neither woken nor dispatched for the next
        ``bench_cycles`` cycles; with no worker in use the parent runs all legs
        in one fused model, so the pool then costs what the fused executor
        does instead of two half-size evaluations plus the handshake.

    Notes
    -----
    Create the pool before ``rclpy.init()`` (the forkserver is then launched
    from a process without DDS threads; later restarts go through it). The
    shared blocks are ``multiprocessing.shared_memory`` segments created and
    unlinked by the parent; the workers map them by name through ``/dev/shm``
    without registering them with a resource tracker, so a worker's exit never
    unlinks them. Workers exit when the parent's wake pipe reaches end of file
    (the parent died) or on :meth:`close`. The counters rely on aligned 8-byte
    stores being atomic and ordered (x86-64 and the Python interpreter's own
    ordering).
    """

    name = 'pool'

    def __init__(self, platform, workers=None, start_method='forkserver', join_timeout=5e-4,
                 wake_margin=2.5e-4, spin_pure=2e-5, spin_window=4e-4, max_sleep=2e-2,
                 ready_timeout=60.0, steal_unstarted=True, max_restarts=20,
                 bench_window=200, bench_cycles=2000):
        leg_count = len(platform.legs)
        if workers is None:
            workers = max(1, min(leg_count - 1, (os.cpu_count() or 2) - 1))
        if not 1 <= workers < leg_count:
            raise ValueError(f'workers must be in 1..{leg_count - 1}, got {workers}')
        self.platform = platform
        self.kinematics = PlatformKinematics(platform)
        self.leg_chains = build_leg_chains(platform, self.kinematics)
        self.rotor_inertia = platform.actuator.rotor_inertia
        shares = np.array_split(np.arange(leg_count), workers + 1)
        self.parent_legs = shares[0]
        self.parent_model = FusedLegModel(platform, self.kinematics, self.leg_chains,
                                          self.parent_legs)
        # Models of the workers' legs, for the cycles the parent computes them.
        self.fallback_models = [FusedLegModel(platform, self.kinematics, self.leg_chains, share)
                                for share in shares[1:]]
        # All legs at once, for the cycles in which no worker is used.
        self.all_legs_model = FusedLegModel(platform, self.kinematics, self.leg_chains,
                                            range(leg_count))
        self.bench_window, self.bench_cycles = bench_window, bench_cycles
        self.join_timeout_ns = int(join_timeout * 1e9)
        self.steal_unstarted = steal_unstarted
        self.max_restarts = max_restarts
        policy = {'wake_margin': wake_margin, 'spin_pure': spin_pure,
                  'spin_window': spin_window, 'max_sleep': max_sleep}
        context = multiprocessing.get_context(start_method)
        if start_method == 'forkserver':  # restarts fork with the modules already imported
            context.set_forkserver_preload(['parallel_platform.leg_executors'])
        self.workers = []
        self._finalizer = weakref.finalize(self, _close_workers, self.workers)
        for share in shares[1:]:
            self.workers.append(_Worker(context, platform, share, policy))
        for worker in self.workers:
            worker.start()
        self._wait_ready(ready_timeout)
        self._legs = _LegForwardKinematics(self.kinematics)
        self._sequence = 0
        self._leg_count = leg_count
        self._inverse_jacobians = np.empty((leg_count, 6, 6))
        self._torques = np.empty((leg_count, 6))
        self._q = np.empty((leg_count, 7))
        self._velocities = np.empty((leg_count, 6))
        self._accelerations = np.empty((leg_count, 6))
        self._state = np.empty(_INPUT_FIXED)
        self.counters = {'cycles': 0, 'worker_cycles': 0, 'restarts': 0, 'fallbacks': 0,
                         'benched': 0, 'benchings': 0,
                         'fallbacks_dead': 0, 'fallbacks_late': 0, 'fallbacks_not_started': 0,
                         'fallbacks_not_ready': 0, 'fallbacks_failed': 0}
        self.last_fallback = None
        self.last_start_error = None

    def _wait_ready(self, timeout):
        deadline = time.monotonic() + timeout
        while not all(worker.ready for worker in self.workers):
            for worker in self.workers:
                if not worker.ready and not worker.alive():
                    self.close()
                    raise RuntimeError(f'leg worker {worker.leg_indices} exited at start-up')
            if time.monotonic() > deadline:
                self.close()
                raise RuntimeError('leg workers did not start in time')
            time.sleep(1e-3)

    def forward_kinematics(self, angles, initial_position, initial_rotation, tolerance=1e-10,
                           max_iterations=20):
        """As :meth:`PlatformKinematics.forward_kinematics`, keeping the leg data for the pool.

        Also wakes sleeping workers, so that they spin by the time of the dispatch.
        """
        cycle = self.counters['cycles']
        for worker in self.workers:
            if cycle >= worker.benched_until:
                worker.wake()
        position, rotation, joints, crank, iterations = self._legs.solve(
            np.asarray(angles, dtype=float), initial_position, initial_rotation, tolerance,
            max_iterations)
        jacobian = self.kinematics.actuator_jacobian(position, rotation, crank)
        return position, rotation, jacobian, iterations

    def inverse_dynamics(self, position, rotation, twist, acceleration):
        """Virtual-cut inverse dynamics (seed steps 4-6): parent and workers in parallel.

        Arguments and result as for :meth:`FusedLegExecutor.inverse_dynamics`.
        """
        joints, crank = self._legs.legs_at(position, rotation)
        self._sequence += 1
        sequence = self._sequence
        state = self._state
        state[:3] = position
        state[3:12] = rotation.reshape(-1)
        state[12:18] = twist
        state[18:] = acceleration
        cycle = self.counters['cycles']
        dispatched = []
        for worker in self.workers:
            if cycle < worker.benched_until:
                self.counters['benched'] += 1
            elif worker.ready:
                legs = worker.leg_indices
                worker.dispatch(sequence, state, joints[legs[0]:legs[-1] + 1],
                                crank[legs[0]:legs[-1] + 1])
                dispatched.append(worker)
            else:
                self._fallback('not_ready', worker)
                self._tend(worker)
        if not dispatched:
            self._store(range(self._leg_count), self.all_legs_model.evaluate(
                position, rotation, twist, acceleration, joints, crank))
        else:
            own = self.parent_model.evaluate(position, rotation, twist, acceleration,
                                             joints[self.parent_legs], crank[self.parent_legs])
            self._store(self.parent_model.leg_indices, own)
            for index, worker in enumerate(self.workers):
                if worker not in dispatched:
                    model = self.fallback_models[index]
                    self._store(model.leg_indices, model.evaluate(
                        position, rotation, twist, acceleration, joints[model.leg_indices],
                        crank[model.leg_indices]))
                elif self._join(worker, sequence):
                    self._copy(worker)
                    self.counters['worker_cycles'] += 1
                    self._score(worker, True)
                else:
                    self._score(worker, False)
                    model = self.fallback_models[index]
                    self._store(model.leg_indices, model.evaluate(
                        position, rotation, twist, acceleration, joints[model.leg_indices],
                        crank[model.leg_indices]))
        actuator_torques, jacobian, actuator_accelerations = combine_stacked(
            self._inverse_jacobians, self._torques, self._accelerations, self.rotor_inertia)
        self.counters['cycles'] += 1
        return InverseDynamicsResult(actuator_torques, jacobian, actuator_accelerations,
                                     StackedLegResults(self._inverse_jacobians.copy(),
                                                       self._torques.copy(), self._q.copy(),
                                                       self._velocities.copy(),
                                                       self._accelerations.copy()))

    def _store(self, legs, evaluated):
        inverse_jacobians, torques, q, velocities, accelerations = evaluated
        first, last = legs[0], legs[-1] + 1
        self._inverse_jacobians[first:last] = inverse_jacobians
        self._torques[first:last] = torques
        self._q[first:last] = q
        self._velocities[first:last] = velocities
        self._accelerations[first:last] = accelerations

    def _copy(self, worker):
        block = worker.block
        first, last = worker.leg_indices[0], worker.leg_indices[-1] + 1
        self._inverse_jacobians[first:last] = block.inverse_jacobians
        self._torques[first:last] = block.torques
        self._q[first:last] = block.q
        self._velocities[first:last] = block.velocities
        self._accelerations[first:last] = block.accelerations
        # The worker only writes outputs for a later sequence, which is not yet dispatched.

    def _join(self, worker, sequence):
        """Wait for ``worker`` to finish ``sequence``; False if it must be computed here."""
        control = worker.block.control
        if control[_DONE] == sequence:
            return self._accept(worker, sequence)
        if self.steal_unstarted and control[_TAKEN] != sequence:
            # Not even started while the parent did its own share (descheduled, or asleep):
            # cheaper to compute its legs here than to wait for it to be scheduled.
            if not worker.alive():
                self._fallback('dead', worker)
                self._restart(worker)
            else:
                self._fallback('not_started', worker)
            return False
        start = time.monotonic_ns()
        check_every = 50_000
        next_check = start + check_every
        while control[_DONE] != sequence:
            now = time.monotonic_ns()
            if now - start > 20_000:
                os.sched_yield()  # let the worker run if it shares this core
            if now >= next_check:
                if not worker.alive():
                    self._fallback('dead', worker)
                    self._restart(worker)
                    return False
                if now - start > self.join_timeout_ns:
                    self._fallback('late', worker)
                    return False
                next_check = now + check_every
        return self._accept(worker, sequence)

    def _accept(self, worker, sequence):
        if worker.block.control[_FAILED] == sequence:
            self._fallback('failed', worker)
            return False
        return True

    def _fallback(self, reason, worker):
        self.counters['fallbacks'] += 1
        self.counters['fallbacks_' + reason] += 1
        self.last_fallback = {'reason': reason, 'legs': worker.leg_indices,
                              'cycle': self.counters['cycles']}

    def _score(self, worker, served):
        """Count a dispatched share; bench a worker that seldom gets to run in time."""
        worker.window_given += 1
        worker.window_served += served
        if worker.window_given >= self.bench_window:
            if 4 * worker.window_served < worker.window_given:
                worker.benched_until = self.counters['cycles'] + 1 + self.bench_cycles
                self.counters['benchings'] += 1
            worker.window_given = worker.window_served = 0

    def _tend(self, worker):
        """A worker that is not ready: restart it if it has died, else let it start."""
        if worker.process is None:
            if time.monotonic() >= worker.retry_at:
                self._restart(worker)
        elif not worker.alive():
            self._restart(worker)

    def _restart(self, worker):
        """Replace a dead worker (about 1 ms through the forkserver), at most ``max_restarts``."""
        if worker.process is not None:
            worker.process.join(1.0)  # it has exited: the forkserver reaps it
            worker.process.close()
            worker.wake_writer.close()
            worker.process = None
        if self.counters['restarts'] >= self.max_restarts:
            worker.retry_at = math.inf  # gave up: the parent computes these legs from now on
            return
        self.counters['restarts'] += 1
        try:
            worker.start()
        except Exception as error:  # e.g. the forkserver is gone; try again in a second
            worker.process = None
            worker.retry_at = time.monotonic() + 1.0
            self.last_start_error = repr(error)

    def map(self, position, rotation, twist, acceleration):
        """The six :class:`LegStepResult` for one cycle (the generic executor interface)."""
        return list(self.inverse_dynamics(position, rotation, twist, acceleration).legs)

    def dispatch_round_trip(self):
        """One dispatch and join with empty work per worker; the elapsed time [s].

        Measures only the shared-memory handshake (the worker sees a sequence
        whose input it does not evaluate: the 'probe' writes no output).
        """
        start = time.perf_counter_ns()
        self._sequence += 1
        for worker in self.workers:
            worker.dispatch(-self._sequence)
        begun = time.monotonic_ns()
        for worker in self.workers:
            while worker.block.control[_DONE] != -self._sequence:
                waited = time.monotonic_ns() - begun
                if waited > 100_000_000:
                    break
                if waited > 20_000:
                    os.sched_yield()  # let a worker that shares this core run
        return (time.perf_counter_ns() - start) * 1e-9

    def status(self):
        """Diagnostics for the node to publish.

        Returns
        -------
        dict
            ``cycles``; ``worker_cycles`` (worker shares accepted);
            ``fallbacks`` (worker shares computed by the parent) and per reason
            ``fallbacks_not_started`` (worker not running yet when the parent
            finished its share), ``fallbacks_late`` (started, not done within
            ``join_timeout``), ``fallbacks_dead``, ``fallbacks_not_ready``
            (restarting), ``fallbacks_failed`` (the worker's legs raised);
            ``restarts``; ``benched`` (worker shares not offered because the
            worker was benched) and ``benchings``; ``workers`` (legs, pid,
            ready, benched); ``parent_legs``;
            ``last_fallback`` (reason, legs, cycle) and ``last_start_error``.
        """
        status = {'name': self.name, **self.counters,
                  'workers': [{'legs': list(w.leg_indices),
                               'pid': None if w.process is None else w.process.pid,
                               'ready': w.ready,
                               'benched': self.counters['cycles'] < w.benched_until}
                              for w in self.workers],
                  'parent_legs': [int(i) for i in self.parent_legs],
                  'last_fallback': self.last_fallback,
                  'last_start_error': self.last_start_error}
        return status

    def close(self):
        """Stop the workers and unlink the shared memory (idempotent)."""
        self._finalizer()
