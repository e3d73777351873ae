"""Child processes for numerical work: one BLAS thread each, whoever starts the forkserver."""

import contextlib
import os

#: Thread-count variables of the BLAS / OpenMP runtimes numpy, scipy and slycot load.
THREAD_VARIABLES = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')


@contextlib.contextmanager
def single_threaded_children():
    """Start child processes (and the forkserver) inside this block with one BLAS thread each.

    A child, and multiprocessing's forkserver if this block starts it, reads these
    variables when it loads its BLAS; the parent's own BLAS is unaffected, and a
    variable the user has set is kept. Every start of a forkserver-based process in
    this package goes through here, because the forkserver is one per process and the
    first start fixes its environment for every later child: a forkserver started with
    multi-threaded OpenBLAS gives children whose BLAS threads busy-wait, and with other
    processes on the cores a 0.5 s ``hinfsyn`` call was measured at 10 to 25 s. The
    problems here (tens of states, 6x6 matrices) gain nothing from threads.
    """
    saved = {name: os.environ.get(name) for name in THREAD_VARIABLES}
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, '1')
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
