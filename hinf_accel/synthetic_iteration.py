"""The design iteration with a simultaneous excitation of all axes (synthetic plants, studies)."""

import numpy as np

from hinf_accel import iteration, mseq
from hinf_accel.design import DesignOptions


def excitation_matrix(n_samples, axes, amplitude=1.0, hold_samples=4, order=None):
    """Simultaneous M-sequence excitation of all axes.

    The axes get cyclic shifts of one M-sequence, ``period / axes`` chips
    apart.  Over whole periods shifted copies have cross-correlation -1/N,
    so each axis's H1 estimate sees the others as uncorrelated disturbance
    (the paper's treatment of the cross terms).

    Parameters
    ----------
    n_samples : int
        Record length.
    axes : int
        Number of axes.
    amplitude : float or array_like, optional
        Level per axis (m/s^2 or rad/s^2).
    hold_samples : int, optional
        Samples per chip.
    order : int, optional
        Register order; default as `hinf_accel.mseq.excitation`.

    Returns
    -------
    ndarray, shape (n_samples, axes)
    """
    if order is None:
        order = mseq.default_order(n_samples, hold_samples)
    one_period = mseq.maximum_length_sequence(order, 1.0, hold_samples)
    period = one_period.size
    shift = (period // axes // hold_samples) * hold_samples
    repeats = -(-n_samples // period)
    columns = [np.tile(np.roll(one_period, index * shift), repeats)[:n_samples]
               for index in range(axes)]
    levels = np.broadcast_to(np.asarray(amplitude, dtype=float), (axes,))
    return np.column_stack(columns) * levels


class SimultaneousExcitation:
    """Measurement provider of `hinf_accel.iteration.iterate`: all axes excited at once.

    Every round runs the same record, `excitation_matrix`, through the
    plant; each axis's record is its column of it (the others are
    uncorrelated disturbance to its H1 estimate).

    Parameters
    ----------
    plant_fn : callable
        ``plant_fn(reference, dt, compensator=None) -> measured``, arrays of
        shape ``(N, axes)``.  Round 0 calls it as ``plant_fn(reference,
        dt)``, so a plain ``run_closed_loop(reference, dt)`` is enough for a
        single design; later rounds pass ``compensator=``, and the callable
        must then call ``compensator.step(reference[k], latest_measurement,
        fresh)`` once per sample and send its output to the dynamic
        controller instead of ``reference[k]`` (see
        `hinf_accel.synthetic.SyntheticPlatform.run`).
    dt : float
        Control period, s.
    excitation : ndarray, shape (N, axes)
        The reference of every round [m/s^2, rad/s^2].
    settle : int
        Initial samples of each record discarded (compensator fade-in,
        transients).
    """

    #: The identification's default Welch segment.
    nperseg = None

    def __init__(self, plant_fn, dt, excitation, settle):
        self.plant_fn = plant_fn
        self.dt = dt
        self.excitation = excitation
        self.settle = settle
        self.axes = excitation.shape[1]
        self.source = {'plant': 'plant_fn', 'excitation': 'simultaneous M-sequences'}

    def measure(self, compensator=None, progress=None):
        """Run the excitation; `hinf_accel.iteration.Measurement` of it (`progress` unused)."""
        if compensator is not None:
            measured = self.plant_fn(self.excitation, self.dt, compensator=compensator)
        else:
            # A plain run_closed_loop(reference, dt) suffices for round 0.
            measured = self.plant_fn(self.excitation, self.dt)
        measured = np.asarray(measured, dtype=float)
        reference = self.excitation[self.settle:]
        measured = measured[self.settle:]
        return iteration.Measurement(
            records=tuple((reference[:, axis], measured[:, axis]) for axis in range(self.axes)),
            dt=self.dt)


def iterate_design(plant_fn, rounds=3, spec=iteration.DEFAULT_SPEC, dt=1e-3, duration=40.0,
                   amplitude=1.0, hold_samples=4, options=DesignOptions(), settle_time=0.5,
                   axes=6):
    """`hinf_accel.iteration.iterate` with `SimultaneousExcitation` (section 4.2, step 4).

    Parameters
    ----------
    plant_fn : callable
        ``plant_fn(reference, dt, compensator=None) -> measured`` (see
        `SimultaneousExcitation`).
    rounds : int, optional
        Largest number of designs per axis.
    spec : hinf_accel.iteration.IterationSpec, optional
        Tracking specification.
    dt : float, optional
        Control period, s.
    duration : float, optional
        Length of each identification experiment, s.
    amplitude : float or array_like, optional
        M-sequence level per axis (m/s^2 or rad/s^2).
    hold_samples : int, optional
        Samples per M-sequence chip.
    options : hinf_accel.design.DesignOptions, optional
        Settings for `hinf_accel.design.design_axis`.
    settle_time : float, optional
        Initial part of each record discarded (compensator fade-in,
        transients), s.
    axes : int, optional
        Number of axes of the plant.

    Returns
    -------
    hinf_accel.iteration.IterationResult
        Rounds, stages and the final compensator.
    """
    n_samples = int(round(duration / dt))
    settle = int(round(settle_time / dt))
    excitation = excitation_matrix(n_samples + settle, axes, amplitude, hold_samples)
    return iteration.iterate(SimultaneousExcitation(plant_fn, dt, excitation, settle), rounds,
                             spec, options)
