"""The eq. (8) cost ``J`` by state space, sharing no code with ``closed_loop_sweep``.

``closed_loop_sweep`` evaluates ``sqrt(|W_T T_i|^2 + |W_S G S_i|^2)`` from
frequency responses on a grid.  Here the closed loop is built as one
state-space system with python-control's interconnections (``feedback``,
series products) and its H-infinity norm is computed twice, without a
frequency grid: by SLICOT's AB13DD (``control.linfnorm``) and by a
Hamiltonian-eigenvalue bisection written out here (python-control's own,
``control.norm(p='inf', method='scipy')``, mis-sizes its identity for
systems with more outputs than inputs in version 0.10.2).
"""

import control
import numpy as np
from scipy import linalg


def closed_loop_column(model, controller, w_t, w_s, sensor_filter=None):
    """``[W_T T_i; W_S G S_i]`` as a one-input, two-output state-space system."""
    model, controller = control.ss(model), control.ss(controller)
    feedback_path = controller if sensor_filter is None else controller * control.ss(
        sensor_filter)
    loop = feedback_path * model
    first = control.ss(w_t) * control.feedback(loop, 1, sign=-1)       # W_T L / (1 + L)
    second = control.ss(w_s) * control.feedback(model, feedback_path, sign=-1)  # W_S G/(1+L)
    a = linalg.block_diag(first.A, second.A)
    b = np.vstack([first.B, second.B])
    c = linalg.block_diag(first.C, second.C)
    d = np.vstack([first.D, second.D])
    return control.ss(a, b, c, d)


def state_space_cost(model, controller, w_t, w_s, sensor_filter=None):
    """``(J by AB13DD, J by Hamiltonian bisection, the closed-loop poles)``."""
    system = closed_loop_column(model, controller, w_t, w_s, sensor_filter)
    poles = np.linalg.eigvals(system.A)
    slicot = float(control.linfnorm(system, tol=1e-10)[0])
    hamiltonian = hamiltonian_bisection(system.A, system.B, system.C, system.D)
    return slicot, hamiltonian, poles


def _has_imaginary_eigenvalue(a, b, c, d, gamma, tolerance):
    inputs, outputs = b.shape[1], c.shape[0]
    r = gamma ** 2 * np.eye(inputs) - d.T @ d
    r_inv = np.linalg.inv(r)
    top_left = a + b @ r_inv @ d.T @ c
    hamiltonian = np.block([
        [top_left, b @ r_inv @ b.T],
        [-c.T @ (np.eye(outputs) + d @ r_inv @ d.T) @ c, -top_left.T]])
    eigenvalues = np.linalg.eigvals(hamiltonian)
    return bool(np.any(np.abs(eigenvalues.real) < tolerance * np.maximum(
        1.0, np.abs(eigenvalues))))


def hamiltonian_bisection(a, b, c, d, relative_tolerance=1e-7, tolerance=1e-7):
    """H-infinity norm of a stable ``(A, B, C, D)``: bisection on gamma.

    ``||G||_inf < gamma`` (with ``gamma > sigma_max(D)``) if and only if the
    Hamiltonian of ``gamma`` has no eigenvalue on the imaginary axis.  The
    state-space data are balanced first (scipy's ``matrix_balance``).
    """
    a, transform = linalg.matrix_balance(a, permute=False, separate=False)
    b = np.linalg.solve(transform, b)
    c = c @ transform
    low = float(np.linalg.norm(d, 2)) if d.size else 0.0
    high = max(2.0 * low, 1.0)
    while _has_imaginary_eigenvalue(a, b, c, d, high, tolerance):
        high *= 2.0
    low = max(low, 1e-12)
    while high - low > relative_tolerance * high:
        middle = 0.5 * (low + high)
        if _has_imaginary_eigenvalue(a, b, c, d, middle, tolerance):
            low = middle
        else:
            high = middle
    return 0.5 * (low + high)
