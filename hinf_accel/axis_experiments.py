"""Single-axis M-sequence experiments on the simulated platform, and the cross-coupling."""

import concurrent.futures
import copy
import dataclasses
import multiprocessing

import numpy as np

from hinf_accel import identification, mseq
from hinf_accel.bounded_call import default_start_method
from parallel_platform.control import DesiredState
from parallel_platform.model import AXIS_NAMES
from parallel_platform.processes import single_threaded_children
from parallel_platform.reference import ReferenceIntegrator, ReferenceIntegratorConfig

#: Default M-sequence levels per axis for identification: m/s^2 (surge, sway,
#: heave) and rad/s^2 (roll, pitch, yaw).  Large enough that motor friction
#: (8 N m against about 100 N m of dynamic torque) and sensor noise stay small
#: against the response, small enough that the washed-out motion stays within
#: a few cm / degrees of home.
DEFAULT_AMPLITUDES = (2.0, 2.0, 2.0, 4.0, 4.0, 6.0)
#: Washout of the identification excitation, rad/s (`washout`).
DEFAULT_WASHOUT_FREQUENCY = 2.0
#: Samples per M-sequence chip (8 ms at 1 kHz: first spectral null at
#: 785 rad/s, flat within 3 dB to about 350 rad/s).
DEFAULT_HOLD_SAMPLES = 8


def washout(acceleration, dt, frequency=DEFAULT_WASHOUT_FREQUENCY):
    """Acceleration record whose double integral stays near where it started.

    Parameters
    ----------
    acceleration : array_like, shape (n, 6)
        Raw record (e.g. an M-sequence on one axis) [m/s^2, rad/s^2].
    dt : float
        Sampling period, s.
    frequency : float, optional
        Natural frequency of the critically damped pull, rad/s (0: the record
        is returned unchanged).

    Returns
    -------
    ndarray, shape (n, 6)
        ``a + w^2 e + 2 w (0 - v)``, ``e`` and ``v`` the pose offset and
        twist of the integrated result (`ReferenceIntegrator` anchored at
        rest at its start): the transfer from ``a`` is ``s^2 / (s + w)^2``,
        and integrating the result reproduces the integrator's bounded pose.

    Notes
    -----
    An acceleration reference has no position; integrated, an M-sequence
    random-walks out of the +-0.15 m workspace in seconds.  So the
    identification excitation is washed out before it is given to the plant:
    the M-sequence plus a critically damped pull of its own integral towards
    home at 2 rad/s.  The plant is identified from the signal it really
    receives, so the washout never biases ``G``; it only removes excitation
    below about 2 rad/s, which no design here uses.  A 2 m/s^2, 8 ms-chip
    M-sequence so washed out moves the endplate by ``A sqrt(T_chip / (4
    w^3))`` = 3 cm RMS (5 cm at most in the default experiments).
    """
    acceleration = np.asarray(acceleration, dtype=float)
    if frequency <= 0.0:
        return acceleration.copy()
    origin = np.zeros(3)
    integrator = ReferenceIntegrator(ReferenceIntegratorConfig(dt, frequency), origin)
    anchor = DesiredState(origin, np.eye(3))
    return np.array([integrator.step(row, anchor).acceleration for row in acceleration])


def axis_excitation(n_samples, axis, amplitude, dt, hold_samples=DEFAULT_HOLD_SAMPLES,
                    order=None, washout_frequency=DEFAULT_WASHOUT_FREQUENCY):
    """Washed-out M-sequence on one axis, zero on the others.

    Parameters
    ----------
    n_samples : int
        Record length.
    axis : int
        Excited axis, 0..5 (surge, sway, heave, roll, pitch, yaw).
    amplitude : float
        M-sequence level [m/s^2 or rad/s^2].
    dt : float
        Sampling period, s.
    hold_samples : int, optional
        Samples per chip.
    order : int, optional
        Register order (`hinf_accel.mseq.default_order` by default).
    washout_frequency : float, optional
        See `washout`, rad/s.

    Returns
    -------
    ndarray, shape (n_samples, 6)
    """
    raw = np.zeros((int(n_samples), 6))
    raw[:, axis] = mseq.excitation(n_samples, amplitude, hold_samples, order)
    return washout(raw, dt, washout_frequency)


# --------------------------------------------------------------------------
# Single-axis experiments and cross-coupling


@dataclasses.dataclass(frozen=True)
class AxisExperiments:
    """One single-axis experiment per excited axis, all six outputs recorded.

    Attributes
    ----------
    axes : tuple of int
        Excited axis of each experiment.
    references : ndarray, shape (experiments, n)
        Reference of the outermost loop on the excited axis (settle time
        removed): the identification input.
    responses : ndarray, shape (experiments, n, 6)
        Measured acceleration of all six axes.
    commands : ndarray, shape (experiments, n, 6)
        Acceleration reference given to the dynamic controller.
    amplitudes : ndarray, shape (experiments,)
        M-sequence level of each experiment.
    dt : float
        Control period, s.
    max_pose_offset : ndarray, shape (experiments, 6)
        Largest ``|pose from home|`` per axis during each experiment [m, rad].
    """

    axes: tuple
    references: np.ndarray
    responses: np.ndarray
    commands: np.ndarray
    amplitudes: np.ndarray
    dt: float
    max_pose_offset: np.ndarray

    def record(self, axis):
        """``(u, y)`` of the experiment exciting ``axis``, on that axis."""
        index = self.axes.index(axis)
        return self.references[index], self.responses[index, :, axis]

    def cross_coupling(self, nperseg=None):
        """`hinf_accel.identification.CrossCoupling` (needs all six axes excited)."""
        if tuple(sorted(self.axes)) != tuple(range(6)):
            raise ValueError('cross-coupling needs one experiment per axis')
        order = [self.axes.index(axis) for axis in range(6)]
        return identification.cross_coupling(self.references[order], self.responses[order],
                                             self.dt, nperseg)


def _run_axis(plant, axis, n_samples, lead, settle, amplitude, hold_samples, order,
              washout_frequency, compensator):
    excitation = np.vstack([np.zeros((lead, 6)),
                            axis_excitation(n_samples + settle, axis, amplitude, plant.dt,
                                            hold_samples, order, washout_frequency)])
    record = plant.run_record(excitation, compensator=copy.deepcopy(compensator))
    keep = slice(lead + settle, None)
    return (record.loop_reference[keep, axis], record.measured[keep], record.command[keep],
            np.max(np.abs(record.pose_offset), axis=0))


def _pool(jobs):
    """Worker processes: forkserver on Linux (shared with the solver children), else spawn."""
    method = default_start_method()
    context = multiprocessing.get_context(method)
    if method == 'forkserver':
        # Whoever starts the forkserver fixes its preload: keep the solver's.
        context.set_forkserver_preload(['control', 'numpy', 'hinf_accel.synthesis',
                                        'hinf_accel.axis_experiments'])
    return concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context)


def single_axis_experiments(plant, duration, amplitudes=DEFAULT_AMPLITUDES,
                            hold_samples=DEFAULT_HOLD_SAMPLES, order=None, settle_time=0.5,
                            lead_time=0.5, washout_frequency=DEFAULT_WASHOUT_FREQUENCY,
                            compensator=None, axes=range(6), jobs=1, progress=None):
    """Excite one axis at a time with a washed-out M-sequence and record all six.

    Parameters
    ----------
    plant : SimulatedPlatformPlant
        The plant (anything with ``dt`` and ``run_record``).
    duration : float
        Length of each kept record, s.
    amplitudes : float or sequence of float, optional
        M-sequence level per axis [m/s^2, rad/s^2].
    hold_samples, order : int, optional
        M-sequence chip length and register order.
    settle_time : float, optional
        Initial part of each excitation dropped (transients), s.
    lead_time : float, optional
        Zero reference before the excitation (dropped too), s: a compensator
        then starts bumplessly from rest, not on a full M-sequence chip.
    washout_frequency : float, optional
        See `washout`, rad/s.
    compensator : hinf_accel.compensator.AccelerationCompensator, optional
        In the loop (a fresh copy per experiment): identifies ``G'``.
    axes : iterable of int, optional
        Axes to excite.
    jobs : int, optional
        Experiments run in parallel processes (results do not depend on it).
    progress : callable, optional
        Called with the axis name after each experiment.

    Returns
    -------
    AxisExperiments
    """
    axes = tuple(int(axis) for axis in axes)
    levels = np.broadcast_to(np.asarray(amplitudes, dtype=float), (6,))
    n_samples = int(round(duration / plant.dt))
    settle = int(round(settle_time / plant.dt))
    lead = int(round(lead_time / plant.dt))
    arguments = [(plant, axis, n_samples, lead, settle, float(levels[axis]), hold_samples,
                  order, washout_frequency, compensator) for axis in axes]
    results = [None] * len(axes)
    if jobs > 1 and len(axes) > 1:
        with _pool(min(jobs, len(axes))) as pool, single_threaded_children():
            futures = {pool.submit(_run_axis, *args): index
                       for index, args in enumerate(arguments)}
            for future in concurrent.futures.as_completed(futures):
                index = futures[future]
                results[index] = future.result()
                if progress is not None:
                    progress(AXIS_NAMES[axes[index]])
    else:
        for index, args in enumerate(arguments):
            results[index] = _run_axis(*args)
            if progress is not None:
                progress(AXIS_NAMES[axes[index]])
    references, responses, commands, offsets = (np.array(part) for part in zip(*results))
    return AxisExperiments(axes=axes, references=references, responses=responses,
                           commands=commands, amplitudes=levels[list(axes)].copy(),
                           dt=plant.dt, max_pose_offset=offsets)


def cross_coupling_experiment(plant, duration, experiments=None, nperseg=None, **options):
    """How much the other five axes respond when one axis is excited.

    Parameters
    ----------
    plant : SimulatedPlatformPlant
        The plant.
    duration : float
        Length of each single-axis record, s.
    experiments : AxisExperiments, optional
        Reuse these records instead of running new ones.
    nperseg : int, optional
        Welch segment length.
    **options
        Passed to `single_axis_experiments`.

    Returns
    -------
    hinf_accel.identification.CrossCoupling
        ``rms_ratio[k, j]``: RMS of axis ``k`` over RMS of axis ``j`` when
        ``j`` is excited; ``gain_matrix[k, j]``: peak H1 gain from the
        reference of ``j`` to the output of ``k`` over the coherent band of
        the direct response (mixed units: m/s^2 and rad/s^2 per unit).
    """
    if experiments is None:
        experiments = single_axis_experiments(plant, duration, **options)
    return experiments.cross_coupling(nperseg)
