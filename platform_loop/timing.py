"""The real-time thread's clock and scheduling: absolute sleeps, priority, affinity, memory."""

import ctypes
import ctypes.util
import gc
import os
import time

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


_LIBC = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
_clock_nanosleep = _LIBC.clock_nanosleep
_clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                             ctypes.POINTER(_Timespec)]
_clock_nanosleep.restype = ctypes.c_int
_DEADLINE = _Timespec()


def now_ns():
    """The steady clock (CLOCK_MONOTONIC) [ns]."""
    return time.monotonic_ns()


def sleep_until(deadline_ns):
    """Sleep until the steady clock reads ``deadline_ns`` (absolute: no drift, no GIL held).

    ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` through ctypes, which releases
    the GIL for the call; an interrupted sleep is resumed to the same deadline.
    """
    _DEADLINE.tv_sec, _DEADLINE.tv_nsec = divmod(int(deadline_ns), 1_000_000_000)
    while True:
        code = _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(_DEADLINE), None)
        if code != 4:       # EINTR: a signal; sleep on to the same absolute time
            return


def setup_real_time(priority=0, cpus=(), lock_memory=False):
    """Real-time set-up of the calling thread's process, each step where the machine allows.

    Parameters
    ----------
    priority : int
        SCHED_FIFO priority 1-99 (0: leave the default scheduler).
    cpus : sequence of int
        CPU affinity (empty: leave it).
    lock_memory : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault in the period.

    Returns
    -------
    list of str
        One line per step: applied, or why not (no privilege, no such CPU).
    """
    lines = []
    if cpus:
        try:
            os.sched_setaffinity(0, set(cpus))
            lines.append(f'CPU affinity {sorted(cpus)}')
        except (OSError, ValueError) as error:
            lines.append(f'CPU affinity {sorted(cpus)} not applied ({error})')
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
            lines.append(f'SCHED_FIFO priority {priority}')
        except (OSError, ValueError) as error:
            lines.append(f'SCHED_FIFO {priority} not applied ({error}); default scheduler')
    if lock_memory:
        # MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT: what is mapped stays resident, and new
        # mappings are locked as they are touched rather than faulted in whole at once.
        code = _LIBC.mlockall(7)
        if code != 0:
            code = _LIBC.mlockall(3)    # kernels before 4.4 have no MCL_ONFAULT
        if code == 0:
            lines.append('memory locked (mlockall)')
        else:
            lines.append(f'mlockall not applied ({os.strerror(ctypes.get_errno())})')
    return lines


def freeze_heap():
    """Collect once, move every object to the permanent generation, stop automatic collection.

    The loop then collects the young generation itself, after the period's write
    (:func:`collect_young`), never inside a period.
    """
    gc.collect()
    gc.freeze()
    gc.disable()


def collect_young():
    """Collect the youngest generation (the objects made since the last call)."""
    gc.collect(0)
