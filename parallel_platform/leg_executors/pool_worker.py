"""The shared-memory pool's worker side: the layout of a worker's block and the worker process."""

import collections
import mmap
import os
import select
import time

import numpy as np

from parallel_platform.dynamics import build_leg_chains
from parallel_platform.kinematics import KinematicsError, PlatformKinematics
from parallel_platform.leg_executors.fused import FusedLegModel

# Control words (int64) at the start of each worker's block.
_SEQUENCE, _DONE, _SLEEPING, _STOP, _READY, _FAILED, _DISPATCH_NS, _TAKEN = range(8)
_CONTROL_WORDS = 8
_LONGEST_PERIOD_NS = 20_000_000  # slower cycles are not predicted
_INPUT_FIXED = 3 + 9 + 6 + 6  # position, rotation, twist, acceleration


def _block_layout(count):
    """Float offsets of one worker's block: input, then output, for ``count`` legs."""
    sizes = {'state': _INPUT_FIXED, 'joints': 3 * count, 'crank': count,
             'inverse_jacobians': 36 * count, 'torques': 6 * count, 'q': 7 * count,
             'velocities': 6 * count, 'accelerations': 6 * count}
    layout, offset = {}, _CONTROL_WORDS
    for name, size in sizes.items():
        layout[name] = (offset, offset + size)
        offset += size
    return layout, offset


class _WorkerBlock:
    """Typed numpy views on one worker's shared block (parent or worker side)."""

    def __init__(self, buffer, count):
        layout, size = _block_layout(count)
        self.control = np.ndarray((_CONTROL_WORDS,), np.int64, buffer)
        floats = np.ndarray((size,), np.float64, buffer)
        self.state = floats[slice(*layout['state'])]
        self.joints = floats[slice(*layout['joints'])].reshape(count, 3)
        self.crank = floats[slice(*layout['crank'])]
        start, _ = layout['inverse_jacobians']
        _, stop = layout['accelerations']
        self.output = floats[start:stop]
        self.inverse_jacobians = floats[slice(*layout['inverse_jacobians'])].reshape(count, 6, 6)
        self.torques = floats[slice(*layout['torques'])].reshape(count, 6)
        self.q = floats[slice(*layout['q'])].reshape(count, 7)
        self.velocities = floats[slice(*layout['velocities'])].reshape(count, 6)
        self.accelerations = floats[slice(*layout['accelerations'])].reshape(count, 6)


def _block_bytes(count):
    return 8 * _block_layout(count)[1]


def _worker_main(platform, leg_indices, shm_name, wake_reader, policy):
    """Worker process: own the fused model of ``leg_indices``, serve cycles until told to stop.

    Waiting policy (``policy`` dict, seconds): after a cycle, sleep on the
    wake pipe until ``wake_margin`` before the next dispatch is due (the last
    one plus the median of the last nine intervals, for periods under
    20 ms: a periodic control loop); then spin
    on the sequence counter (pure spin for ``spin_pure``, then spin with
    ``sched_yield`` up to ``spin_window``); then sleep on the pipe with a
    back-off doubling from 1 ms up to ``max_sleep``. The parent writes the
    pipe only when the worker says it sleeps: at the start of each cycle's
    forward kinematics (a heads-up some 40 us before the dispatch) and at the
    dispatch. End of file on the pipe means the parent is gone: exit.
    """
    kinematics = PlatformKinematics(platform)
    model = FusedLegModel(platform, kinematics, build_leg_chains(platform, kinematics),
                          leg_indices)
    descriptor = os.open('/dev/shm/' + shm_name.lstrip('/'), os.O_RDWR)
    try:
        buffer = mmap.mmap(descriptor, _block_bytes(len(leg_indices)))
    finally:
        os.close(descriptor)
    block = _WorkerBlock(buffer, len(leg_indices))
    control = block.control
    wake = wake_reader.fileno()
    os.set_blocking(wake, False)
    margin_ns = int(policy['wake_margin'] * 1e9)
    spin_pure_ns = int(policy['spin_pure'] * 1e9)
    spin_window_ns = int(policy['spin_window'] * 1e9)
    max_sleep = policy['max_sleep']
    seen = int(control[_SEQUENCE])
    control[_READY] = os.getpid()
    last_dispatch = 0
    intervals = collections.deque(maxlen=9)  # between recent dispatches [ns]
    clock = time.monotonic_ns

    def sleep(timeout_s):
        """Sleep on the wake pipe; False when the parent has gone."""
        control[_SLEEPING] = 1
        try:
            if control[_SEQUENCE] != seen or control[_STOP]:
                return True
            if select.select([wake], [], [], max(0.0, timeout_s))[0]:
                try:
                    if not os.read(wake, 4096):
                        return False
                except BlockingIOError:
                    pass
            return True
        finally:
            control[_SLEEPING] = 0

    while not control[_STOP]:
        if control[_SEQUENCE] == seen:
            now = clock()
            if len(intervals) >= 5:  # periodic cycles: sleep until just before the next one
                period = sorted(intervals)[len(intervals) // 2]
                if period < _LONGEST_PERIOD_NS:
                    wake_at = last_dispatch + period - margin_ns
                    if wake_at - now > 50_000 and not sleep((wake_at - now) * 1e-9):
                        return
            start = clock()
            while control[_SEQUENCE] == seen and not control[_STOP]:
                elapsed = clock() - start
                if elapsed > spin_window_ns:
                    break
                if elapsed > spin_pure_ns:
                    os.sched_yield()
            backoff = 1e-3
            while control[_SEQUENCE] == seen and not control[_STOP]:
                if not sleep(backoff):
                    return
                backoff = min(2.0 * backoff, max_sleep)
            continue
        sequence = int(control[_SEQUENCE])
        if sequence < 0:  # a probe of the handshake alone
            seen = sequence
            control[_DONE] = sequence
            continue
        dispatched_at = int(control[_DISPATCH_NS])
        if last_dispatch:
            intervals.append(dispatched_at - last_dispatch)
        last_dispatch = dispatched_at
        state = block.state.copy()
        joints, crank = block.joints.copy(), block.crank.copy()
        seen = sequence
        if control[_SEQUENCE] != sequence:
            continue  # inputs overwritten while copying: this cycle was given up on
        control[_TAKEN] = sequence
        try:
            inverse_jacobians, torques, q, velocities, accelerations = model.evaluate(
                state[:3], state[3:12].reshape(3, 3), state[12:18], state[18:24],
                joints, crank)
        except (KinematicsError, np.linalg.LinAlgError):
            control[_FAILED] = sequence
            control[_DONE] = sequence
            continue
        block.inverse_jacobians[...] = inverse_jacobians
        block.torques[...] = torques
        block.q[...] = q
        block.velocities[...] = velocities
        block.accelerations[...] = accelerations
        control[_DONE] = sequence
