"""One function call in a child process with a wall-clock bound (the solver's time-out)."""

import multiprocessing
import sys

from parallel_platform.processes import single_threaded_children


def default_start_method():
    """'forkserver' (cheap children, modules preloaded) where it exists, else 'spawn'."""
    if sys.platform.startswith('linux') and \
            'forkserver' in multiprocessing.get_all_start_methods():
        return 'forkserver'
    return 'spawn'


def _worker(function, arguments, connection):
    """Child-process entry point: call and send the outcome through a pipe."""
    try:
        connection.send(('ok', function(*arguments)))
    except Exception as error:  # noqa: B902 - every failure is reported to the parent
        connection.send(('error', f'{type(error).__name__}: {error}'))
    finally:
        connection.close()


def call_bounded(function, arguments, timeout, name, start_method=None, preload=()):
    """Call ``function(*arguments)`` in a child process; kill it after `timeout`.

    A C extension that spins without end (SLICOT's SB10AD on an ill-posed
    problem) cannot be interrupted from Python; in a separate process the
    caller can kill it.

    Parameters
    ----------
    function : callable
        A module-level function (the child imports it by name); its
        arguments and return value must pickle.
    arguments : tuple
        Its positional arguments.
    timeout : float
        Seconds to wait for the child before killing it.
    name : str
        Name of the child process.
    start_method : {'forkserver', 'spawn'}, optional
        Multiprocessing start method; forkserver on Linux by default (its
        server preloads `preload`, so each child starts in milliseconds),
        spawn elsewhere.  'fork' is not offered: forking a process with
        threads (ROS executors, BLAS pools) is unsafe.  Either way a script
        calling this must guard its top level with
        ``if __name__ == '__main__':``.
    preload : sequence of str, optional
        Modules the forkserver imports once (whoever starts it first fixes
        the list).

    Returns
    -------
    status : {'ok', 'error', 'timeout', 'died'}
        What happened.
    payload : object
        The return value ('ok'), ``'ExceptionType: message'`` of what the
        function raised ('error'), None ('timeout', the child was killed),
        or the child's exit code when it died without an answer ('died').

    Raises
    ------
    ValueError
        For another start method.
    """
    method = start_method or default_start_method()
    if method not in ('forkserver', 'spawn'):
        raise ValueError(f'start_method must be forkserver or spawn, got {method!r}')
    context = multiprocessing.get_context(method)
    if method == 'forkserver':
        context.set_forkserver_preload(list(preload))
    receiver, sender = context.Pipe(duplex=False)
    child = context.Process(target=_worker, args=(function, arguments, sender), daemon=True,
                            name=name)
    with single_threaded_children():
        child.start()
    sender.close()
    try:
        if not receiver.poll(timeout):
            return 'timeout', None
        try:
            return receiver.recv()
        except EOFError:
            return 'died', child.exitcode
    finally:
        if child.is_alive():
            child.terminate()
            child.join(2.0)
            if child.is_alive():
                child.kill()
        child.join(2.0)
        receiver.close()
