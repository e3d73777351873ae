"""Mixed-sensitivity H-infinity synthesis of the acceleration feedback K (eq. 8), verified."""

import dataclasses

import control
import numpy as np
from scipy import linalg, optimize

from hinf_accel.bounded_call import call_bounded
from hinf_accel.frequency import log_grid, response
from hinf_accel.state_space import balance_states, residualise_fast_modes

#: Default size of the regularising epsilon channels (see `generalized_plant`).
DEFAULT_EPSILON = 1e-3
#: Default wall-clock bound on one solver call, s.
DEFAULT_TIMEOUT = 20.0


class SynthesisError(RuntimeError):
    """Raised when the H-infinity problem is ill posed, infeasible or hangs."""


@dataclasses.dataclass(frozen=True)
class SynthesisResult:
    """Outcome of `synthesize`.

    Attributes
    ----------
    controller : control.StateSpace
        ``K``: input is the negated, filtered measurement error (the signal
        ``F (G_D r - y)`` in the 2-DOF structure), output the reference
        acceleration correction (m/s^2 or rad/s^2).  Modes faster than
        `fast_mode_cutoff` have been residualised.
    gamma : float
        H-infinity norm reported by the solver for the generalised plant
        (epsilon channels included).
    sweep_norm : float
        ``J`` of eq. (8) re-evaluated on a dense frequency grid from the
        frequency responses of `controller`, ``G_m``, ``F``, ``W_T``,
        ``W_S``, with the loop closed explicitly.
    peak_frequency : float
        Frequency of that maximum, rad/s.
    model, complementary_weight, sensitivity_weight : control.LTI
        ``G_m``, ``W_T``, ``W_S``.
    sensor_filter : control.LTI or None
        ``F`` if it was part of the loop.
    epsilons : dict
        ``{'control': eps_u, 'noise': eps_n}`` of the regularising channels.
    closed_loop_poles : ndarray
        Poles of the feedback interconnection of ``G_m`` and ``K F``.
    rcond : ndarray
        Solver's reciprocal condition estimates.
    residualised_modes : int
        Number of controller modes removed as too fast.
    solver_info : dict
        Which solver path produced `gamma`, see `hinfsyn_bounded`.
    """

    controller: control.StateSpace
    gamma: float
    sweep_norm: float
    peak_frequency: float
    model: control.LTI
    complementary_weight: control.LTI
    sensitivity_weight: control.LTI
    sensor_filter: object
    epsilons: dict
    closed_loop_poles: np.ndarray
    rcond: np.ndarray
    residualised_modes: int
    solver_info: dict


def _as_ss(system):
    return control.ss(system)


def generalized_plant(model, w_t, w_s, sensor_filter=None, control_epsilon=DEFAULT_EPSILON,
                      noise_epsilon=DEFAULT_EPSILON):
    """Assemble the generalised plant of the eq. (8) cost by hand.

    Parameters
    ----------
    model : control.LTI
        ``G_m``, SISO (acceleration in, acceleration out).
    w_t, w_s : control.LTI
        Stable weights ``W_T`` (on the control signal) and ``W_S`` (on the
        plant output).
    sensor_filter : control.LTI, optional
        ``F`` between the plant output and the controller.
    control_epsilon : float, optional
        Gain of the extra output ``z3 = eps_u u``.  It makes ``D12`` full
        column rank even when ``W_T`` is strictly proper.
    noise_epsilon : float, optional
        Gain of the extra sensor-noise input ``n`` entering the measurement
        as ``eps_n n``; it makes ``D21`` full row rank, which a strictly
        proper ``G_m`` alone never does.

    Returns
    -------
    control.StateSpace
        Inputs ``[w, n, u]`` (plant-input disturbance, sensor noise,
        control), outputs ``[z1, z2, z3, v]`` with

        * ``z1 = W_T u``
        * ``z2 = W_S y_m``, ``y_m = G_m (u + w)``
        * ``z3 = eps_u u``
        * ``v = -(F y_m + eps_n n)``

        so that ``u = K v`` (the lower-LFT convention of `control.hinfsyn`)
        is the negative feedback ``u = -K F y_m``, and ``w -> (z1, z2)`` is
        ``(-W_T T_i, W_S G_m S_i)``, the columns of eq. (8).  States are
        ``[x_G, x_WT, x_WS, x_F]``.

    Notes
    -----
    The cost is eq. (8) of Yamane et al.::

        J = || [ W_T K (1 + G_m K)^-1 G_m ;  W_S G_m (1 + K G_m)^-1 ] ||_inf < 1,

    i.e. ``W_T`` times the input complementary sensitivity ``T_i`` (robust
    stability against ``G = G_m (1 + Delta)``, ``|Delta| <= |W_T|``) stacked
    on ``W_S`` times ``S G_m`` (response to a disturbance at the plant input,
    which includes the resonance peak of ``G_m``).  With the sensor filter
    ``F`` of the 2-DOF structure in the loop, ``K`` above stands for the whole
    feedback path ``K F``; synthesis and verification both use it.

    Written as explicit block matrices rather than with
    `control.interconnect` so that the state order, and hence the rank tests
    of `check_rank_conditions`, are easy to read.
    """
    g, wt, ws = _as_ss(model), _as_ss(w_t), _as_ss(w_s)
    f = _as_ss(sensor_filter if sensor_filter is not None else control.tf([1.0], [1.0]))
    for name, system in (('G_m', g), ('W_T', wt), ('W_S', ws), ('F', f)):
        if system.ninputs != 1 or system.noutputs != 1:
            raise SynthesisError(f'{name} must be SISO')
    sizes = [g.nstates, wt.nstates, ws.nstates, f.nstates]
    n = sum(sizes)
    offsets = np.cumsum([0] + sizes)
    blocks = [slice(offsets[i], offsets[i + 1]) for i in range(4)]
    ig, it, isw, i_f = blocks
    a = np.zeros((n, n))
    b = np.zeros((n, 3))        # columns: w, n, u
    c = np.zeros((4, n))        # rows: z1, z2, z3, v
    d = np.zeros((4, 3))
    ag, bg, cg, dg = (np.asarray(m) for m in (g.A, g.B, g.C, g.D))
    at, bt, ct_, dt_ = (np.asarray(m) for m in (wt.A, wt.B, wt.C, wt.D))
    aw, bw, cw, dw = (np.asarray(m) for m in (ws.A, ws.B, ws.C, ws.D))
    af, bf, cf, df = (np.asarray(m) for m in (f.A, f.B, f.C, f.D))
    # Plant: x_G' = Ag x_G + Bg (w + u), y_m = Cg x_G + Dg (w + u).
    a[ig, ig] = ag
    b[ig, 0] = bg[:, 0]
    b[ig, 2] = bg[:, 0]
    # W_T on u.
    a[it, it] = at
    b[it, 2] = bt[:, 0]
    c[0, it] = ct_[0]
    d[0, 2] = dt_[0, 0]
    # W_S on y_m.
    a[isw, isw] = aw
    a[isw, ig] = bw @ cg
    b[isw, 0] = bw[:, 0] * dg[0, 0]
    b[isw, 2] = bw[:, 0] * dg[0, 0]
    c[1, isw] = cw[0]
    c[1, ig] = dw[0, 0] * cg[0]
    d[1, 0] = d[1, 2] = dw[0, 0] * dg[0, 0]
    # z3 = eps_u u.
    d[2, 2] = control_epsilon
    # F on y_m, v = -(F y_m + eps_n n).
    a[i_f, i_f] = af
    a[i_f, ig] = bf @ cg
    b[i_f, 0] = b[i_f, 2] = bf[:, 0] * dg[0, 0]
    c[3, i_f] = -cf[0]
    c[3, ig] = -df[0, 0] * cg[0]
    d[3, 0] = d[3, 2] = -df[0, 0] * dg[0, 0]
    d[3, 1] = -noise_epsilon
    return control.ss(a, b, c, d, inputs=['w', 'n', 'u'], outputs=['z1', 'z2', 'z3', 'v'])


def _rank_deficient(matrix, rows, tolerance, scale):
    """Whether ``matrix`` lacks full row (``rows``) or column rank.

    Returns the verdict and the deciding singular value divided by
    ``scale``.
    """
    singular = linalg.svdvals(matrix)
    needed = matrix.shape[0] if rows else matrix.shape[1]
    if singular.size < needed or needed > min(matrix.shape):
        return True, 0.0
    smallest = float(singular[needed - 1]) / scale
    return smallest <= tolerance, smallest


def check_rank_conditions(plant, nmeas, ncon, omega=None, tolerance=1e-9):
    """Check the assumptions of the Glover-Doyle solution before solving.

    Parameters
    ----------
    plant : control.StateSpace
        Generalised plant, inputs ``[w; u]``, outputs ``[z; v]``.
    nmeas, ncon : int
        Number of measurements ``v`` and controls ``u``.
    omega : array_like, optional
        Frequencies (rad/s) for the imaginary-axis tests, in addition to
        ``w = 0``; default 50 points per decade from 1e-3 times the slowest
        to 1e3 times the fastest pole of the plant.
    tolerance : float, optional
        Smallest singular value that counts as full rank, relative to
        ``max(1, ||[A, B; C, D]||_2)`` (a scale that does not grow with
        ``w``, so that ``D21 = eps`` is still seen as full rank at high
        frequency, where ``A - jwI`` dominates the norm).

    Raises
    ------
    SynthesisError
        Naming the first failing condition: (A1) stabilisability of
        ``(A, B2)`` / detectability of ``(C2, A)``, (A2) rank of ``D12`` and
        ``D21``, (A3) ``[A - jwI, B2; C1, D12]`` full column rank, (A4)
        ``[A - jwI, B1; C2, D21]`` full row rank.
    """
    a, b, c, d = (np.asarray(m, dtype=float) for m in (plant.A, plant.B, plant.C, plant.D))
    n = a.shape[0]
    nz = c.shape[0] - nmeas
    nw = b.shape[1] - ncon
    b1, b2 = b[:, :nw], b[:, nw:]
    c1, c2 = c[:nz], c[nz:]
    d12, d21 = d[:nz, nw:], d[nz:, :nw]
    scale = max(1.0, float(np.linalg.norm(np.block([[a, b], [c, d]]), 2)))
    failed, value = _rank_deficient(d12, False, tolerance, scale)
    if failed:
        raise SynthesisError(f'(A2) D12 ({nz}x{ncon}) is not full column rank '
                             f'(smallest singular value {value:.3g})')
    failed, value = _rank_deficient(d21, True, tolerance, scale)
    if failed:
        raise SynthesisError(f'(A2) D21 ({nmeas}x{nw}) is not full row rank '
                             f'(smallest singular value {value:.3g})')
    eigenvalues = linalg.eigvals(a) if n else np.array([])
    for eigenvalue in eigenvalues:
        if eigenvalue.real >= -1e-12:
            shifted = a - eigenvalue * np.eye(n)
            if _rank_deficient(np.hstack([shifted, b2]), True, tolerance, scale)[0]:
                raise SynthesisError(f'(A1) (A, B2) is not stabilisable: mode '
                                     f'{eigenvalue:.4g} is uncontrollable')
            if _rank_deficient(np.vstack([shifted, c2]), False, tolerance, scale)[0]:
                raise SynthesisError(f'(A1) (C2, A) is not detectable: mode '
                                     f'{eigenvalue:.4g} is unobservable')
    if omega is None:
        magnitudes = np.abs(eigenvalues[np.abs(eigenvalues) > 0]) if n else np.array([1.0])
        low = 1e-3 * (magnitudes.min() if magnitudes.size else 1.0)
        high = 1e3 * (magnitudes.max() if magnitudes.size else 1.0)
        omega = log_grid(low, high, 50)
    grid = np.concatenate([[0.0], np.asarray(omega, dtype=float)])
    shifted = a[np.newaxis, :, :] - 1j * grid[:, np.newaxis, np.newaxis] * np.eye(n)
    count = grid.size
    top = np.concatenate([
        np.concatenate([shifted, np.broadcast_to(b2, (count,) + b2.shape)], axis=2),
        np.broadcast_to(np.hstack([c1, d12]), (count, nz, n + ncon))], axis=1)
    bottom = np.concatenate([
        np.concatenate([shifted, np.broadcast_to(b1, (count,) + b1.shape)], axis=2),
        np.broadcast_to(np.hstack([c2, d21]), (count, nmeas, n + nw))], axis=1)
    for name, stack, needed, text in (
            ('A3', top, n + ncon, '[A - jwI, B2; C1, D12] loses column rank'),
            ('A4', bottom, n + nmeas, '[A - jwI, B1; C2, D21] loses row rank')):
        singular = np.linalg.svd(stack, compute_uv=False)
        if singular.shape[1] < needed:
            raise SynthesisError(f'({name}) {text}: matrix too small')
        smallest = singular[:, needed - 1] / scale
        worst = int(np.argmin(smallest))
        if smallest[worst] <= tolerance:
            raise SynthesisError(f'({name}) {text} at w = {grid[worst]:.4g} rad/s '
                                 f'(relative singular value {smallest[worst]:.3g})')


def _solve(plant, nmeas, ncon, tolerance):
    """`control.hinfsyn`, checked against its own closed loop.

    If the reported gamma and the swept norm of ``lft(P, K)`` disagree by
    more than `tolerance` (SB10AD's gamma iteration does this on badly
    scaled problems), gamma is found again by bisection with SB10FD, the
    fixed-gamma central controller, accepting a gamma only when its
    controller is verified: stable closed loop and swept norm at most
    ``gamma (1 + 1e-3)``.
    """
    controller, _, gamma, rcond = control.hinfsyn(plant, nmeas, ncon)
    norm = _lft_norm(plant, controller)
    info = {'method': 'hinfsyn', 'hinfsyn_gamma': float(gamma),
            'hinfsyn_closed_loop_norm': float(norm)}
    if abs(norm - gamma) <= tolerance * gamma:
        return controller, float(gamma), np.asarray(rcond), info
    from slycot import sb10fd

    def verified(level):
        try:
            ak, bk, ck, dk, level_rcond = sb10fd(plant.nstates, plant.ninputs,
                                                 plant.noutputs, ncon, nmeas, level,
                                                 plant.A, plant.B, plant.C, plant.D)
        except Exception:  # noqa: B902 - any SLICOT failure means not admissible
            return None
        candidate = control.ss(ak, bk, ck, dk)
        if _lft_norm(plant, candidate) <= level * (1.0 + 1e-3):
            return candidate, np.asarray(level_rcond)
        return None

    high = max(norm if np.isfinite(norm) else 0.0, gamma, 1e-6) * 1.05
    best = verified(high)
    while best is None and high < 1e6:
        high *= 2.0
        best = verified(high)
    if best is None:
        raise SynthesisError('no verified controller found for gamma up to 1e6')
    low = 0.0
    while high - low > 1e-3 * high:
        middle = 0.5 * (low + high)
        candidate = verified(middle)
        if candidate is None:
            low = middle
        else:
            high, best = middle, candidate
    info['method'] = 'sb10fd-bisection'
    return best[0], float(high), best[1], info


def _solve_arrays(a, b, c, d, nmeas, ncon, tolerance):
    """`_solve` on plain arrays, its controller as arrays (what the child process sends)."""
    controller, gamma, rcond, info = _solve(control.ss(a, b, c, d), nmeas, ncon, tolerance)
    return (np.asarray(controller.A), np.asarray(controller.B), np.asarray(controller.C),
            np.asarray(controller.D), gamma, rcond, info)


def hinfsyn_bounded(plant, nmeas, ncon, timeout=DEFAULT_TIMEOUT, start_method=None,
                    consistency_tolerance=0.02):
    """Call `control.hinfsyn` in a child process with a wall-clock bound.

    SLICOT's SB10AD can spin without end on an ill-posed problem and cannot
    be interrupted from Python; running it in a separate process
    (`hinf_accel.bounded_call.call_bounded`) lets the caller kill it.

    Parameters
    ----------
    plant : control.StateSpace
        Generalised plant.
    nmeas, ncon : int
        Number of measurements and controls.
    timeout : float, optional
        Seconds to wait for the child before killing it.
    start_method : {'forkserver', 'spawn'}, optional
        See `hinf_accel.bounded_call.call_bounded` (forkserver on Linux,
        preloading `control`; a script calling this must guard its top
        level with ``if __name__ == '__main__':``).
    consistency_tolerance : float, optional
        Relative disagreement between hinfsyn's gamma and the swept norm of
        its own closed loop beyond which gamma is recomputed by verified
        bisection (see `_solve`).

    Returns
    -------
    controller : control.StateSpace
        The controller (lower-LFT convention ``u = K v``).
    gamma : float
        Closed-loop H-infinity norm bound of that controller.
    rcond : ndarray
        Reciprocal condition estimates of the last solve.
    info : dict
        ``method`` ('hinfsyn' or 'sb10fd-bisection'), hinfsyn's own gamma
        and the swept norm of its closed loop.

    Raises
    ------
    SynthesisError
        If the solver fails, the child dies, or the time bound is reached.
    """
    arrays = [np.asarray(m, dtype=float) for m in (plant.A, plant.B, plant.C, plant.D)]
    status, payload = call_bounded(_solve_arrays, (*arrays, nmeas, ncon, consistency_tolerance),
                                   timeout, 'hinfsyn', start_method,
                                   preload=('control', 'numpy', 'hinf_accel.synthesis'))
    if status == 'timeout':
        raise SynthesisError(f'hinfsyn did not finish within {timeout:g} s; the child '
                             'process was killed (ill-posed problem?)')
    if status == 'died':
        raise SynthesisError(f'hinfsyn child process died (exit code {payload})')
    if status != 'ok':
        raise SynthesisError(f'hinfsyn failed: {payload}')
    ak, bk, ck, dk, gamma, rcond, info = payload
    return control.ss(ak, bk, ck, dk), gamma, rcond, info


def _lft_norm(plant, controller, omega=None):
    """Swept H-infinity norm of the lower LFT of plant and controller (inf if unstable)."""
    closed = plant.lft(controller)
    poles = np.asarray(closed.poles())
    if poles.size and np.max(poles.real) >= 0.0:
        return np.inf
    if omega is None:
        omega = log_grid(1e-4, 1e6, 100)
    values = np.moveaxis(response(closed, omega), 2, 0)
    return float(np.max(np.linalg.svd(values, compute_uv=False)[:, 0]))


def closed_loop_sweep(controller, model, w_t, w_s, sensor_filter=None, omega=None):
    """Evaluate the eq. (8) cost pointwise from frequency responses.

    Parameters
    ----------
    controller, model, w_t, w_s : control.LTI
        ``K``, ``G_m``, ``W_T``, ``W_S``.
    sensor_filter : control.LTI, optional
        ``F``; the feedback path is ``K F``.
    omega : array_like, optional
        Frequencies, rad/s; default 400 points per decade from 1e-3 to
        1e5 rad/s.

    Returns
    -------
    omega : ndarray
        The grid.
    norm : ndarray
        ``sqrt(|W_T T_i|^2 + |W_S G_m S_i|^2)`` with
        ``S_i = 1 / (1 + K F G_m)`` and ``T_i = 1 - S_i``; the 2-norm of the
        column of eq. (8) at each frequency.
    """
    if omega is None:
        omega = log_grid(1e-3, 1e5, 400)
    omega = np.asarray(omega, dtype=float)
    g = response(model, omega)
    k = response(controller, omega)
    f = response(sensor_filter, omega) if sensor_filter is not None else 1.0
    loop = k * f * g
    sensitivity = 1.0 / (1.0 + loop)
    complementary = loop * sensitivity
    first = response(w_t, omega) * complementary
    second = response(w_s, omega) * g * sensitivity
    return omega, np.sqrt(np.abs(first) ** 2 + np.abs(second) ** 2)


def _sweep_peak(controller, model, w_t, w_s, sensor_filter):
    omega, norm = closed_loop_sweep(controller, model, w_t, w_s, sensor_filter)
    best = int(np.argmax(norm))
    peak_frequency, peak = float(omega[best]), float(norm[best])
    # Refine between the neighbouring grid points (the peak of a lightly
    # damped closed loop can be narrower than the grid spacing).
    low, high = omega[max(best - 1, 0)], omega[min(best + 1, omega.size - 1)]
    if high > low:
        def negative(log_frequency):
            return -closed_loop_sweep(controller, model, w_t, w_s, sensor_filter,
                                      [np.exp(log_frequency)])[1][0]
        refined = optimize.minimize_scalar(negative, bounds=(np.log(low), np.log(high)),
                                           method='bounded', options={'xatol': 1e-6})
        if -refined.fun > peak:
            peak, peak_frequency = float(-refined.fun), float(np.exp(refined.x))
    return peak, peak_frequency


def synthesize(model, w_t, w_s, sensor_filter=None, control_epsilon=DEFAULT_EPSILON,
               noise_epsilon=DEFAULT_EPSILON, timeout=DEFAULT_TIMEOUT, fast_mode_cutoff=None,
               require_below_one=True, start_method=None, consistency_tolerance=0.02):
    """Design ``K`` for eq. (8) and verify it independently.

    Parameters
    ----------
    model : control.LTI
        Identified model ``G_m`` (acceleration in, acceleration out).
    w_t, w_s : control.LTI
        Weights ``W_T`` and ``W_S`` (e.g. from `hinf_accel.weights`).
    sensor_filter : control.LTI, optional
        ``F``; if given, the measurement is ``F y`` and eq. (8) is imposed
        on the loop ``K F G_m``.
    control_epsilon, noise_epsilon : float, optional
        Regularising channels, see `generalized_plant`.  Their influence on
        the solver's ``gamma`` is of their own order of magnitude.
    timeout : float, optional
        Wall-clock bound on the solver, s.
    fast_mode_cutoff : float, optional
        Controller modes faster than this (rad/s) are residualised; default
        10 times the fastest pole of the plant, weights and filter.  The
        regularisation puts modes near 1e5 rad/s into the solver's
        controller; at a 1 kHz control rate they would become lightly
        damped modes at the Nyquist frequency after Tustin discretisation.
    require_below_one : bool, optional
        Raise if the achieved cost is not below 1.
    start_method : str, optional
        See `hinfsyn_bounded`.
    consistency_tolerance : float, optional
        See `hinfsyn_bounded`.

    Returns
    -------
    SynthesisResult
        Controller, solver ``gamma``, swept ``J``, and the pieces.

    Raises
    ------
    SynthesisError
        If a rank condition fails (checked before calling the solver), the
        solver fails or exceeds `timeout`, the closed loop is unstable, or
        (with `require_below_one`) ``gamma >= 1`` or ``J >= 1``.

    Examples
    --------
    >>> import control
    >>> g = control.tf([1e4], [1, 10, 1e4]) * control.tf([1], [0.004, 1])
    >>> w_t = control.tf([0.1 / 150, 0.1], [1 / 3000, 1])
    >>> w_s = control.tf([0.5, 30], [1, 0.3])
    >>> result = synthesize(g, w_t, w_s)
    >>> bool(result.sweep_norm < 1.0)
    True
    """
    plant = balance_states(generalized_plant(model, w_t, w_s, sensor_filter,
                                             control_epsilon, noise_epsilon))
    check_rank_conditions(plant, 1, 1)
    solver_controller, gamma, rcond, info = hinfsyn_bounded(
        plant, 1, 1, timeout, start_method, consistency_tolerance)
    if require_below_one and gamma >= 1.0:
        raise SynthesisError(f'specification infeasible: solver gamma = {gamma:.4g} >= 1 '
                             '(relax W_S or W_T)')
    if fast_mode_cutoff is None:
        poles = np.concatenate([np.atleast_1d(control.poles(s)) for s in
                                (model, w_t, w_s) + ((sensor_filter,) if sensor_filter
                                                     is not None else ())])
        fast_mode_cutoff = 10.0 * max(float(np.max(np.abs(poles))), 1.0)
    controller, removed = residualise_fast_modes(solver_controller, fast_mode_cutoff)
    feedback_path = controller if sensor_filter is None else controller * _as_ss(sensor_filter)
    closed_loop = control.feedback(_as_ss(model), feedback_path, sign=-1)
    poles = np.asarray(closed_loop.poles())
    if poles.size and np.max(poles.real) >= 0.0:
        raise SynthesisError(f'closed loop unstable: pole at {poles[np.argmax(poles.real)]:.4g}')
    sweep_norm, peak_frequency = _sweep_peak(controller, model, w_t, w_s, sensor_filter)
    if require_below_one and sweep_norm >= 1.0:
        raise SynthesisError(f'frequency sweep gives J = {sweep_norm:.4g} >= 1 at '
                             f'{peak_frequency:.4g} rad/s (solver gamma = {gamma:.4g})')
    return SynthesisResult(
        controller=controller, gamma=float(gamma), sweep_norm=sweep_norm,
        peak_frequency=peak_frequency, model=model, complementary_weight=w_t,
        sensitivity_weight=w_s, sensor_filter=sensor_filter,
        epsilons={'control': float(control_epsilon), 'noise': float(noise_epsilon)},
        closed_loop_poles=poles, rcond=np.asarray(rcond), residualised_modes=removed,
        solver_info=info)
