"""Pointwise frequency-response helpers shared by the design modules."""

import control
import numpy as np


def response(system, omega):
    """Complex frequency response of an LTI system on a grid.

    Parameters
    ----------
    system : control.TransferFunction or control.StateSpace or float
        Continuous- or discrete-time system.  A plain number is a static
        gain.  For a discrete-time system the response is evaluated on the
        unit circle, ``z = exp(j * omega * dt)``.
    omega : array_like, shape (n,)
        Frequencies in rad/s.

    Returns
    -------
    values : ndarray of complex
        Shape ``(n,)`` for a SISO system, ``(outputs, inputs, n)`` otherwise.
    """
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    if np.isscalar(system) or isinstance(system, np.ndarray):
        return np.full(omega.shape, complex(np.asarray(system).item()))
    if control.isdtime(system, strict=True):
        points = np.exp(1j * omega * system.dt)
    else:
        points = 1j * omega
    if isinstance(system, control.StateSpace):
        values = _statespace_response(system, points)
    else:
        values = np.asarray(system(points, squeeze=False))
    if values.shape[0] == 1 and values.shape[1] == 1:
        return values[0, 0, :]
    return values


def _statespace_response(system, points):
    """``C (sI - A)^-1 B + D`` at many points with one batched solve."""
    a = np.asarray(system.A, dtype=float)
    b = np.asarray(system.B, dtype=float)
    c = np.asarray(system.C, dtype=float)
    d = np.asarray(system.D, dtype=float)
    if a.shape[0] == 0:
        return np.repeat(d[:, :, np.newaxis].astype(complex), points.size, axis=2)
    shifted = points[:, np.newaxis, np.newaxis] * np.eye(a.shape[0]) - a
    solved = np.linalg.solve(shifted, np.broadcast_to(b, (points.size,) + b.shape))
    values = np.einsum('ij,kjl->ilk', c, solved) + d[:, :, np.newaxis]
    return values


def log_grid(low, high, points_per_decade=200):
    """Logarithmically spaced frequencies.

    Parameters
    ----------
    low, high : float
        Grid limits in rad/s, ``0 < low < high``.
    points_per_decade : int, optional
        Density of the grid.

    Returns
    -------
    omega : ndarray of float
        Frequencies in rad/s, including both limits.
    """
    decades = np.log10(high / low)
    count = max(int(np.ceil(decades * points_per_decade)) + 1, 2)
    return np.logspace(np.log10(low), np.log10(high), count)
