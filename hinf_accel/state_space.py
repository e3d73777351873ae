"""State-space transformations of the synthesis: diagonal balancing, residualising fast modes."""

import control
import numpy as np
from scipy import linalg


def balance_states(system):
    """Diagonal state scaling that equalises row and column norms of ``A``.

    Parameters
    ----------
    system : control.StateSpace
        Any state-space system.

    Returns
    -------
    control.StateSpace
        Same transfer function, better-conditioned matrices
        (`scipy.linalg.matrix_balance` without permutation).

    Notes
    -----
    Without it the companion-form realisation of ``G_m`` (entries up to
    ``wn^2 / T``) drives SB10AD's gamma iteration to report gammas a factor
    ten below the norm its own closed loop has.
    """
    a = np.asarray(system.A, dtype=float)
    if a.size == 0:
        return system
    _, (scale, _) = linalg.matrix_balance(a, permute=False, separate=True)
    return control.ss(a * (scale[np.newaxis, :] / scale[:, np.newaxis]),
                      np.asarray(system.B) / scale[:, np.newaxis],
                      np.asarray(system.C) * scale[np.newaxis, :], system.D,
                      inputs=system.input_labels, outputs=system.output_labels)


def residualise_fast_modes(system, cutoff):
    """Remove modes faster than a cutoff by singular perturbation.

    Parameters
    ----------
    system : control.StateSpace
        Continuous-time system.
    cutoff : float
        Modes with ``|lambda| > cutoff`` (rad/s) are residualised: their
        states are set to their quasi-steady values, which keeps the DC gain
        and moves their effect into the feedthrough.

    Returns
    -------
    reduced : control.StateSpace
        System with only the slow modes.
    removed : int
        Number of modes removed.

    Notes
    -----
    The regularising epsilon channel makes the solver's estimator put one
    mode near ``1 / eps^2`` rad/s; it is far outside the band of a sampled
    controller and would map to ``z = -1`` under Tustin.
    """
    a, b, c, d = (np.asarray(m, dtype=float) for m in (system.A, system.B, system.C, system.D))
    n = a.shape[0]
    if n == 0:
        return system, 0
    t, z, slow = linalg.schur(a, output='real', sort=lambda re, im: np.hypot(re, im) <= cutoff)
    if slow == n:
        return system, 0
    # In Schur coordinates A = [[A11, A12], [0, A22]]; decouple with X
    # solving A11 X - X A22 = -A12 so that diag(A11, A22) remains.
    a_t = t
    b_t = z.T @ b
    c_t = c @ z
    a11, a12, a22 = a_t[:slow, :slow], a_t[:slow, slow:], a_t[slow:, slow:]
    x = linalg.solve_sylvester(a11, -a22, -a12)
    b1 = b_t[:slow] - x @ b_t[slow:]
    b2 = b_t[slow:]
    c1 = c_t[:, :slow]
    c2 = c_t[:, :slow] @ x + c_t[:, slow:]
    d_reduced = d - c2 @ linalg.solve(a22, b2)
    return control.ss(a11, b1, c1, d_reduced), n - slow
