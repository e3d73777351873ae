"""Logged records of a (real) platform: the log files, and one design of every axis from a log."""

import dataclasses
import hashlib
from pathlib import Path

import numpy as np

from hinf_accel import identification
from hinf_accel.design import PLATFORM_DESIGN_OPTIONS
from hinf_accel.iteration import (DEFAULT_SPEC, design_axes, identify_axes, IterationResult,
                                  RoundResult, stage_compensator)
from parallel_platform.model import AXIS_NAMES


@dataclasses.dataclass(frozen=True)
class LogRecord:
    """A logged record (see `load_log` for the file formats).

    Attributes
    ----------
    time : ndarray, shape (n,)
        s.
    reference, measured : ndarray, shape (n, 6)
        Acceleration reference to the dynamic controller and measured
        acceleration.
    axis : ndarray of int, shape (n,) or None
        Excited axis per sample.
    dt : float
        Sampling period (median of the time steps), s.
    sha256 : str
        Digest of the file.
    """

    time: np.ndarray
    reference: np.ndarray
    measured: np.ndarray
    axis: np.ndarray
    dt: float
    sha256: str

    def segments(self, axis):
        """Contiguous ``(start, stop)`` sample ranges in which ``axis`` is excited."""
        if self.axis is None:
            return [(0, len(self.time))]
        mask = (self.axis == axis) | (self.axis == -1)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
        return list(zip(edges[::2], edges[1::2]))

    def record(self, axis):
        """``(u, y)`` of an axis: its longest excited segment."""
        segments = self.segments(axis)
        if not segments:
            raise ValueError(f'log has no samples exciting {AXIS_NAMES[axis]}')
        start, stop = max(segments, key=lambda edge: edge[1] - edge[0])
        return self.reference[start:stop, axis], self.measured[start:stop, axis]

    def cross_coupling(self):
        """Cross-coupling from one single-axis segment per axis, or None."""
        if self.axis is None:
            return None
        pieces = []
        for axis in range(len(AXIS_NAMES)):
            segments = [edge for edge in self.segments(axis)
                        if not np.any(self.axis[edge[0]:edge[1]] == -1)]
            if not segments:
                return None
            pieces.append(max(segments, key=lambda edge: edge[1] - edge[0]))
        length = min(stop - start for start, stop in pieces)
        references = np.array([self.reference[start:start + length, axis]
                               for axis, (start, _) in enumerate(pieces)])
        responses = np.array([self.measured[start:start + length]
                              for start, _ in pieces])
        return identification.cross_coupling(references, responses, self.dt)


class LogError(ValueError):
    """A log file is malformed; the message says what is wrong."""


def _file_hash(path):
    digest = hashlib.sha256()
    with open(path, 'rb') as stream:
        for block in iter(lambda: stream.read(1 << 20), b''):
            digest.update(block)
    return digest.hexdigest()


def load_log(path):
    """Read a logged record (``.npz`` or ``.csv``).

    ``.npz``: arrays ``time`` (n,), ``reference`` (n, 6) and ``measured``
    (n, 6), optionally ``axis`` (n,).  ``.csv``: 13 or 14 columns in that
    order (``time``, six reference accelerations, six measured
    accelerations, optionally ``axis``), with or without a header line.
    Units: s, m/s^2 (surge, sway, heave) and rad/s^2 (roll, pitch, yaw),
    base-frame axes; ``reference`` is the acceleration reference given to
    the dynamic controller (the seed's ``G`` input) and ``measured`` the
    endplate acceleration (IMU, gravity removed; angular from the
    differentiated gyro).  ``axis`` names the excited axis of each sample
    (0..5; -1 when all or none are); samples of one excited axis form that
    axis's identification record, and with one such segment per axis the
    cross-coupling is computed too.  Without ``axis`` every axis is
    identified from the whole record (a simultaneous excitation with
    uncorrelated signals, e.g.
    `hinf_accel.synthetic_iteration.excitation_matrix`).

    Returns
    -------
    LogRecord

    Raises
    ------
    LogError
        If a column is missing, the shapes disagree, a value is not finite
        or the time stamps are not uniformly spaced.
    """
    path = Path(path)
    if path.suffix == '.npz':
        with np.load(path) as archive:
            missing = {'time', 'reference', 'measured'} - set(archive.files)
            if missing:
                raise LogError(f'{path}: missing array(s) {sorted(missing)}')
            time = np.asarray(archive['time'], dtype=float)
            reference = np.asarray(archive['reference'], dtype=float)
            measured = np.asarray(archive['measured'], dtype=float)
            axis = np.asarray(archive['axis'], dtype=int) if 'axis' in archive.files else None
    elif path.suffix == '.csv':
        with open(path, encoding='utf-8') as stream:
            first = stream.readline()
        try:
            [float(value) for value in first.split(',')]
            skip = 0
        except ValueError:
            skip = 1
        table = np.loadtxt(path, delimiter=',', skiprows=skip, ndmin=2)
        if table.shape[1] not in (13, 14):
            raise LogError(f'{path}: expected 13 or 14 columns (time, 6 reference, 6 measured'
                           f'[, axis]), got {table.shape[1]}')
        time, reference, measured = table[:, 0], table[:, 1:7], table[:, 7:13]
        axis = table[:, 13].astype(int) if table.shape[1] == 14 else None
    else:
        raise LogError(f'{path}: expected a .npz or .csv file')
    count = time.shape[0]
    if reference.shape != (count, 6) or measured.shape != (count, 6):
        raise LogError(f'{path}: reference and measured must have shape ({count}, 6), got '
                       f'{reference.shape} and {measured.shape}')
    if axis is not None and axis.shape != (count,):
        raise LogError(f'{path}: axis must have shape ({count},)')
    for name, values in (('time', time), ('reference', reference), ('measured', measured)):
        if not np.all(np.isfinite(values)):
            raise LogError(f'{path}: {name} contains a non-finite value')
    if count < 2:
        raise LogError(f'{path}: fewer than two samples')
    steps = np.diff(time)
    # Mean step to 12 significant digits: time stamps k * dt give dt itself,
    # not dt plus rounding noise (which would change the design slightly).
    dt = float(f'{(time[-1] - time[0]) / (count - 1):.12g}')
    if dt <= 0.0 or np.max(np.abs(steps - dt)) > 1e-3 * dt:
        raise LogError(f'{path}: time stamps are not uniformly spaced')
    return LogRecord(time=time, reference=reference, measured=measured, axis=axis, dt=dt,
                     sha256=_file_hash(path))


def save_log(path, experiments):
    """Write single-axis experiments as one log (``.npz``, with the ``axis`` column).

    Parameters
    ----------
    path : str or os.PathLike
        Output ``.npz`` file.
    experiments : hinf_accel.axis_experiments.AxisExperiments
        Records to write, concatenated in experiment order.
    """
    reference = []
    for index, axis in enumerate(experiments.axes):
        block = np.zeros((experiments.references.shape[1], 6))
        block[:, axis] = experiments.references[index]
        reference.append(block)
    reference = np.concatenate(reference)
    measured = np.concatenate(list(experiments.responses))
    axis = np.repeat(np.asarray(experiments.axes, dtype=int), experiments.references.shape[1])
    time = np.arange(len(axis)) * experiments.dt
    np.savez_compressed(path, time=time, reference=reference, measured=measured, axis=axis)


def design_from_log(path, options=PLATFORM_DESIGN_OPTIONS, spec=DEFAULT_SPEC, progress=None):
    """Design every axis from a logged record of a (real) platform (steps 1-3).

    Parameters
    ----------
    path : str or os.PathLike
        The log.
    options : hinf_accel.design.DesignOptions, optional
        Design settings.
    spec : hinf_accel.iteration.IterationSpec, optional
        Recorded in the result (nothing is verified on the plant).
    progress : callable, optional
        Called after each axis.

    Returns
    -------
    hinf_accel.iteration.IterationResult
        One round; ``satisfied`` is False (verify on the platform with the
        new controller in place, and design again from that log).
    """
    log = load_log(path)
    return design_from_record(log, {'log': str(path), 'log_sha256': log.sha256}, options, spec,
                              progress)


def design_from_record(log, source, options=PLATFORM_DESIGN_OPTIONS, spec=DEFAULT_SPEC,
                       progress=None):
    """`design_from_log` on a `LogRecord` read by any route (a log file, a rosbag2 bag).

    Parameters
    ----------
    log : LogRecord
    source : dict
        Provenance written to the design file (the file and its digest).
    options, spec, progress
        As `design_from_log`.

    Returns
    -------
    hinf_accel.iteration.IterationResult
    """
    records = [log.record(axis) for axis in range(len(AXIS_NAMES))]
    designs, failures = design_axes(records, log.dt, [options] * len(AXIS_NAMES), progress)
    identifications = identify_axes(records, log.dt)
    round_result = RoundResult(index=0, experiments=None,
                               tracking_error=np.full(len(AXIS_NAMES), np.nan),
                               satisfied=np.zeros(len(AXIS_NAMES), dtype=bool),
                               designs=tuple(designs), failures=tuple(failures),
                               identifications=identifications,
                               spectra=tuple(None if ident is None else ident.spectral
                                             for ident in identifications))
    stages = tuple((d,) if d is not None else () for d in designs)
    return IterationResult(rounds=(round_result,), stages=stages,
                           stage_rounds=tuple((0,) if d is not None else () for d in designs),
                           satisfied=False, verified=False, spec=spec,
                           cross_coupling=log.cross_coupling(), source=dict(source),
                           compensator=stage_compensator(stages))
