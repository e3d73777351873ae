"""The eq. (8) cost ``J`` by state space, sharing no code with ``closed_loop_sweep``.

``closed_loop_sweep`` evaluates ``sqrt(|W_T T_i|^2 + |W_S G S_i|^2)`` from
frequency responses on a grid.  Here the closed loop is built as one
state-space system with python-control's interconnections (``feedback``,
series products) and its H-infinity norm is computed twice, without a
frequency grid: by SLICOT's AB13DD (``control.linfnorm``) and by the
Boyd-Balakrishnan / Bruinsma-Steinbuch level-set iteration written out here
(python-control's own, ``control.norm(p='inf', method='scipy')``, mis-sizes
its identity for systems with more outputs than inputs in version 0.10.2).
The level-set iteration's answer is always a singular value it evaluated,
so no threshold on the Hamiltonian's eigenvalues (which depends on the BLAS
kernel and on the Hamiltonian's conditioning) decides the result.
"""

import control
import numpy as np
from scipy import linalg, optimize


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
    """``(J by AB13DD, J by the level-set iteration, the closed-loop poles)``."""
    system = closed_loop_column(model, controller, w_t, w_s, sensor_filter)
    poles = np.linalg.eigvals(system.A)
    slicot = float(control.linfnorm(system, tol=1e-10)[0])
    level_set = level_set_norm(system.A, system.B, system.C, system.D)
    return slicot, level_set, poles


def frequency_gain(a, b, c, d, frequency):
    """Largest singular value of ``C (j w I - A)^-1 B + D`` at ``w`` [rad/s], by a solve."""
    identity = np.eye(a.shape[0])
    response = c @ np.linalg.solve(1j * frequency * identity - a, b) + d
    return float(np.linalg.svd(response, compute_uv=False)[0])


def _imaginary_axis_frequencies(a, b, c, d, gamma):
    """Candidate frequencies where ``sigma_max(G(j w)) = gamma``: the Hamiltonian's
    eigenvalues near the imaginary axis, with a loose, norm-scaled test.

    The test only proposes frequencies; each is confirmed (or not) by evaluating
    the singular value there, so its threshold decides nothing about the result.
    """
    inputs, outputs = b.shape[1], c.shape[0]
    r_inv = np.linalg.inv(gamma ** 2 * np.eye(inputs) - d.T @ d)
    top_left = a + b @ r_inv @ d.T @ c
    hamiltonian = np.block([
        [top_left, b @ r_inv @ b.T],
        [-c.T @ (np.eye(outputs) + d @ r_inv @ d.T) @ c, -top_left.T]])
    eigenvalues = np.linalg.eigvals(hamiltonian)
    scale = np.linalg.norm(hamiltonian, 1)
    near_axis = np.abs(eigenvalues.real) < 1e-6 * scale
    return np.unique(np.abs(eigenvalues[near_axis].imag))


def _refine_peak(a, b, c, d, frequency):
    """Polish a peak of ``sigma_max(G(j w))`` near ``frequency`` by a bounded scalar
    maximisation on ``log w`` (Brent's method); ``(frequency, value)``."""
    if frequency <= 0.0:
        return 0.0, frequency_gain(a, b, c, d, 0.0)
    result = optimize.minimize_scalar(
        lambda log_w: -frequency_gain(a, b, c, d, np.exp(log_w)),
        bounds=(np.log(frequency / 1.5), np.log(frequency * 1.5)), method='bounded',
        options={'xatol': 1e-12})
    return float(np.exp(result.x)), -float(result.fun)


def level_set_norm(a, b, c, d, relative_tolerance=1e-9, max_iterations=100):
    """H-infinity norm of a stable ``(A, B, C, D)`` by the level-set iteration.

    Boyd-Balakrishnan / Bruinsma-Steinbuch: start from a lower bound ``gamma``
    (``sigma_max`` at DC, at infinity and at the poles' frequencies), find the
    frequencies where ``sigma_max(G(j w))`` crosses ``gamma (1 + 2 tol)`` from
    the Hamiltonian's imaginary-axis eigenvalues, evaluate ``sigma_max`` at the
    midpoints of those intervals, and raise ``gamma`` to the largest value
    found.  Every ``gamma`` is a singular value actually evaluated, so the
    result is a true lower bound of the norm; the iteration ends when the
    Hamiltonian at ``gamma (1 + 2 tol)`` shows no crossing that evaluates
    above ``gamma``, and the peak is polished by a scalar maximisation.
    Convergence is quadratic; no threshold on eigenvalue real parts decides the
    answer (a candidate frequency is only accepted by its evaluated value).
    """
    a, transform = linalg.matrix_balance(a, permute=False, separate=False)
    b = np.linalg.solve(transform, b)
    c = c @ transform
    poles = np.linalg.eigvals(a)
    candidates = np.concatenate([[0.0], np.abs(poles.imag), np.abs(poles)])
    gains = [frequency_gain(a, b, c, d, w) for w in candidates]
    best = int(np.argmax(gains))
    gamma, peak = gains[best], float(candidates[best])
    gamma = max(gamma, float(np.linalg.norm(d, 2)) if d.size else 0.0)
    for _ in range(max_iterations):
        level = gamma * (1.0 + 2.0 * relative_tolerance)
        crossings = _imaginary_axis_frequencies(a, b, c, d, level)
        if crossings.size == 0:
            break
        edges = np.concatenate([[0.0], crossings])
        midpoints = 0.5 * (edges[:-1] + edges[1:])
        probes = np.concatenate([midpoints, crossings])
        values = np.array([frequency_gain(a, b, c, d, w) for w in probes])
        if values.max() <= level:
            break
        index = int(np.argmax(values))
        gamma, peak = float(values[index]), float(probes[index])
    # Polish: the peak's own maximum, near the frequency where it was found.
    _, value = _refine_peak(a, b, c, d, peak)
    return max(gamma, value)
