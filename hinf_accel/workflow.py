"""Identify -> design -> verify -> save, on the simulated platform or from a logged record.

The joint identification and design loop of section 4.2 of Yamane et al.
(steps 1-4) around a plant that can be excited one axis at a time
(`hinf_accel.platform_plant`), or a single design (steps 1-3) from a log of
a real platform.  Used by the ``hinf_design`` command (`platform_apps.hinf_design`).

Round ``k`` excites each axis in turn with the compensator stages found so
far in the loop (none in round 0), measures how far the response from the
loop reference to the measured acceleration is from ``G_D``
(`hinf_accel.design.tracking_error`), and, for the axes outside the
specification, designs a further stage from that round's record (the
identified loop is the new plant ``G'``).  The last round only verifies.

Logged data (`load_log`, `save_log`): ``.npz`` with arrays ``time`` (n,),
``reference`` (n, 6) and ``measured`` (n, 6), optionally ``axis`` (n,); or
``.csv`` with 13 or 14 columns in that order (``time``, six reference
accelerations, six measured accelerations, optionally ``axis``), with or
without a header line.  Units: s, m/s^2 (surge, sway, heave) and rad/s^2
(roll, pitch, yaw), base-frame axes; ``reference`` is the acceleration
reference given to the dynamic controller (the seed's ``G`` input) and
``measured`` the endplate acceleration (IMU, gravity removed; angular from
the differentiated gyro).  ``axis`` names the excited axis of each sample
(0..5; -1 when all or none are); samples of one excited axis form that
axis's identification record, and with one such segment per axis the
cross-coupling is computed too.  Without ``axis`` every axis is identified
from the whole record (a simultaneous excitation with uncorrelated
signals, e.g. `hinf_accel.design.excitation_matrix`).
"""

import dataclasses
import datetime
import hashlib
from pathlib import Path

import numpy as np
import yaml

from hinf_accel import design, identification, synthesis, two_dof, weights
from parallel_platform.model import AXIS_NAMES
from hinf_accel.frequency import response
from parallel_platform.control import ReferenceRejected

#: Design settings for the platform: a longer solver bound (a loaded machine
#: must not turn a design into a time-out) and ``G_D`` no faster than 0.35
#: times the ``W_T`` crossing (see `hinf_accel.design.DesignOptions`): then
#: ``|G_D| <= 0.11`` where the measured model error reaches 100 %, and the
#: tracking error that model error leaves above the feedback band,
#: about ``|G_D Delta|``, stays within `DEFAULT_SPEC`.  Measured on the
#: simulated platform (earlier near-radial layout): with 0.5, roll, pitch and
#: yaw ended at 0.29, 0.26 and 0.68 after two rounds; with 0.35 all six axes
#: met the spec after one.  On the crossed layout surge, sway, heave and yaw
#: meet it after one round, roll and pitch end at 0.34 and 0.30 (see
#: README).  Heave, surge and sway keep the seed's 100 rad/s (their
#: crossings are above 300 rad/s).
PLATFORM_DESIGN_OPTIONS = design.DesignOptions(timeout=90.0, desired_bandwidth_fraction=0.35)
#: Tracking specification checked after every round: ``|H - G_D| <= 0.25``
#: from 1 to 150 rad/s on the coherent bins (the seed's band of interest,
#: up to 1.5 times the 100 rad/s vibration).
DEFAULT_SPEC = design.IterationSpec(max_tracking_error=0.25, band=(1.0, 150.0),
                                    coherence_threshold=0.8)


@dataclasses.dataclass(frozen=True)
class ExperimentSettings:
    """The single-axis M-sequence experiments of every round.

    Attributes
    ----------
    duration : float
        Kept record per axis, s.
    amplitudes : tuple of float
        M-sequence level per axis [m/s^2, rad/s^2].
    hold_samples : int
        Samples per chip (8 ms at 1 kHz: flat within 3 dB to 350 rad/s,
        where every axis's response has fallen well below its peak).
    lead_time : float
        Zero reference before the excitation, s: the compensator starts from
        rest (a start on a full chip kicks the integral action).
    settle_time : float
        Start of the excitation dropped (transients), s.
    washout_frequency : float
        See `hinf_accel.platform_plant.washout`, rad/s.
    """

    duration: float = 8.0
    amplitudes: tuple = (2.0, 2.0, 2.0, 4.0, 4.0, 6.0)
    hold_samples: int = 8
    lead_time: float = 0.5
    settle_time: float = 0.5
    washout_frequency: float = 2.0

    def as_dict(self):
        """Plain-type mapping (for YAML)."""
        return {key: (list(map(float, value)) if isinstance(value, tuple) else value)
                for key, value in dataclasses.asdict(self).items()}


@dataclasses.dataclass(frozen=True)
class RoundResult:
    """One round: measurement with the stages so far, then new stages.

    Attributes
    ----------
    index : int
        Round number (0: dynamic control alone).
    experiments : hinf_accel.platform_plant.AxisExperiments or None
        Records of the round (None for a log).
    tracking_error : ndarray, shape (6,)
        ``max |H1 - G_D|`` per axis (NaN for a log).
    satisfied : ndarray of bool, shape (6,)
        Per axis.
    designs : tuple
        New stage per axis designed from this round (None where none).
    failures : tuple
        Per axis, why its new stage is missing or was dropped: the design
        failed, the stage was rolled back or not kept (None otherwise).
    identifications : tuple
        `hinf_accel.identification.IdentificationResult` of each axis's
        record of this round (the loop as it was measured).
    spectra : tuple
        `hinf_accel.identification.SpectralEstimate` per axis at the
        resolution of the spec check (`TRACKING_NPERSEG`).
    """

    index: int
    experiments: object
    tracking_error: np.ndarray
    satisfied: np.ndarray
    designs: tuple
    failures: tuple
    identifications: tuple
    spectra: tuple


@dataclasses.dataclass(frozen=True)
class WorkflowResult:
    """Everything `iterate_on_platform` or `design_from_log` produced.

    Attributes
    ----------
    rounds : tuple of RoundResult
        In order.
    stages : tuple of tuple of hinf_accel.design.AxisDesign
        Per axis, stages innermost first.
    stage_rounds : tuple of tuple of int
        Round each stage was designed in.
    satisfied : bool
        Whether the last measured round met the spec on every axis (False
        when not `verified`).
    verified : bool
        Whether the last round measured the plant with every stage in the
        loop (False for a log, or ``verify=False``).
    spec : hinf_accel.design.IterationSpec
        The specification.
    cross_coupling : hinf_accel.identification.CrossCoupling or None
        From round 0's single-axis records.
    source : dict
        Where the data came from (for the design file).
    """

    rounds: tuple
    stages: tuple
    stage_rounds: tuple
    satisfied: bool
    verified: bool
    spec: design.IterationSpec
    cross_coupling: object
    source: dict

    def compensator(self, transition_time=0.05):
        """Run-time compensator with every stage (enabled)."""
        return design.build_compensator([[stage.discrete for stage in chain]
                                         for chain in self.stages],
                                        transition_time=transition_time)

    def desired_bandwidths(self):
        """``G_D`` bandwidth per axis (rad/s; the default where an axis has no stage)."""
        return np.array([desired_bandwidth(chain[-1]) if chain else two_dof.DESIRED_BANDWIDTH
                         for chain in self.stages])


def desired_bandwidth(axis_design):
    """Bandwidth of the ``G_D`` of a stage, rad/s."""
    return float(np.sqrt(axis_design.controller.desired.den[0][0][-1]))


#: Welch segment of the spec check: 2048 samples, about one period of the
#: default M-sequence (255 chips of 8 ms), i.e. 3.1 rad/s bins with 7
#: averages over 8 s.  The identification's default (512 samples here)
#: starts at 12 rad/s, and on surge and sway its first coherent bins are at
#: 37 rad/s: their whole G_D band (13 rad/s) would go unchecked.
TRACKING_NPERSEG = 2048


def tracking_errors(references, responses, dt, spec, bandwidths, nperseg=TRACKING_NPERSEG):
    """Spec figure per axis: ``max |H1 - G_D|`` with each axis's own ``G_D``.

    Parameters
    ----------
    references, responses : sequence of ndarray, shape (n,)
        Loop reference and measured acceleration per axis.
    dt : float
        Sampling period, s.
    spec : hinf_accel.design.IterationSpec
        Band and coherence threshold.
    bandwidths : sequence of float
        ``G_D`` bandwidth per axis, rad/s.
    nperseg : int, optional
        Welch segment length (capped at the record length).

    Returns
    -------
    ndarray, shape (axes,)
        As `hinf_accel.design.tracking_error`: over the bins of the band
        whose coherence reaches the threshold; infinite if there is none.
    """
    errors = []
    for u, y, bandwidth in zip(references, responses, bandwidths):
        estimate = identification.spectral_estimate(u, y, dt, nperseg=min(nperseg, len(u)))
        mask = ((estimate.omega >= spec.band[0]) & (estimate.omega <= spec.band[1])
                & (estimate.coherence >= spec.coherence_threshold))
        if not np.any(mask):
            errors.append(np.inf)
            continue
        desired = response(two_dof.desired_response(bandwidth), estimate.omega[mask])
        errors.append(float(np.max(np.abs(estimate.response[mask] - desired))))
    return np.array(errors)


def _design_all(records, dt, options_per_axis, progress=None):
    designs, failures = [], []
    for axis, record in enumerate(records):
        if record is None:
            designs.append(None)
            failures.append(None)
            continue
        try:
            designs.append(design.design_axis(*record, dt, options_per_axis[axis]))
            failures.append(None)
        except (synthesis.SynthesisError, weights.WeightError, ValueError) as error:
            designs.append(None)
            failures.append(f'design failed: {type(error).__name__}: {error}')
        if progress is not None:
            progress(f'design {AXIS_NAMES[axis]}')
    return designs, failures


def _without_new_stages(round_result, reason):
    """``round_result`` with its new stages dropped; ``reason`` is each such axis's failure."""
    failures = tuple(reason if new is not None else failure
                     for new, failure in zip(round_result.designs, round_result.failures))
    return dataclasses.replace(round_result, designs=(None,) * len(round_result.designs),
                               failures=failures)


def _roll_back(last, stages, stage_rounds, error):
    """Drop the stages designed in round ``last``; return ``last`` without them."""
    for axis, new in enumerate(last.designs):
        if new is not None:
            stages[axis].pop()
            stage_rounds[axis].pop()
    return _without_new_stages(
        last, f'rolled back: with this stage in the loop (round {last.index + 1}) an '
              f'experiment left the workspace: {error}')


def _score(round_result):
    """Worst tracking error of a measured round (what the spec bounds)."""
    return float(np.nanmax(round_result.tracking_error))


def _best_round(results):
    """Index of the measured round with the smallest worst-axis tracking error."""
    return int(np.argmin([_score(r) for r in results]))


def _not_kept(best, later):
    """Round ``best`` without its new stages: the rounds after it measured worse."""
    return _without_new_stages(
        best, f'not kept: the stages designed from round {best.index} measured worse '
              f'(worst max |H - G_D| {min(_score(r) for r in later):.3g} against '
              f'{_score(best):.3g} in round {best.index}, which is kept)')


def _identify_all(records, dt):
    results = []
    for record in records:
        try:
            results.append(identification.identify_third_order(*record, dt))
        except ValueError:
            results.append(None)
    return tuple(results)


def _stage_options(options, chain):
    """Later stages keep the axis's ``G_D`` of its first stage."""
    if not chain:
        return options
    return dataclasses.replace(options, desired_bandwidth=desired_bandwidth(chain[0]),
                               desired_bandwidth_fraction=None)


def iterate_on_platform(plant, rounds=2, spec=DEFAULT_SPEC, settings=ExperimentSettings(),
                        options=PLATFORM_DESIGN_OPTIONS, jobs=1, progress=None, verify=True):
    """Joint identification and design on a plant, repeated until the spec holds.

    Parameters
    ----------
    plant : hinf_accel.platform_plant.SimulatedPlatformPlant
        The plant.
    rounds : int, optional
        Largest number of design rounds (each followed by a measurement).
    spec : hinf_accel.design.IterationSpec, optional
        Tracking specification per axis, against each axis's ``G_D``.
    settings : ExperimentSettings, optional
        The experiments.
    options : hinf_accel.design.DesignOptions, optional
        Design settings.
    jobs : int, optional
        Experiments run in parallel processes.
    progress : callable, optional
        Called with a short description after each experiment and design.
    verify : bool, optional
        Measure again after the last design round (False: stop after it;
        the result is then not verified and ``satisfied`` is False).

    Returns
    -------
    WorkflowResult
        If an experiment with the stages of round ``r`` in the loop leaves
        the workspace, those stages are dropped (their axes' failure says
        so) and the iteration ends with the stages measured in round ``r``.
        Of the measured rounds, the one with the smallest worst-axis
        tracking error is kept: stages designed after it are dropped (their
        failure says so) and the result is what that round measured.

    Raises
    ------
    parallel_platform.control.ReferenceRejected
        If an experiment under dynamic control alone (round 0) leaves the
        workspace: the excitation is too large for the platform.
    """
    from hinf_accel import platform_plant

    stages = [[] for _ in AXIS_NAMES]
    stage_rounds = [[] for _ in AXIS_NAMES]
    results = []
    coupling = None
    in_loop = []    # per measured round: (stages, stage_rounds) measured in it
    for index in range(rounds + 1):
        in_loop.append(([list(chain) for chain in stages], [list(r) for r in stage_rounds]))
        compensator = (design.build_compensator([[s.discrete for s in chain] for chain in stages],
                                                transition_time=0.0)
                       if any(stages) else None)
        try:
            experiments = platform_plant.single_axis_experiments(
                plant, settings.duration, settings.amplitudes, settings.hold_samples,
                settle_time=settings.settle_time, lead_time=settings.lead_time,
                washout_frequency=settings.washout_frequency, compensator=compensator,
                jobs=jobs, progress=(None if progress is None else
                                     (lambda name, i=index: progress(f'round {i}: {name}'))))
        except ReferenceRejected as error:
            if index == 0:
                raise
            # The stages of the last round drove an experiment out of the
            # workspace: they are never kept. What remains was measured (and
            # so verified) by the round before.
            results[-1] = _roll_back(results[-1], stages, stage_rounds, error)
            break
        if index == 0:
            coupling = experiments.cross_coupling()
        records = [experiments.record(axis) for axis in range(len(AXIS_NAMES))]
        bandwidths = [desired_bandwidth(chain[-1]) if chain else options.desired_bandwidth
                      for chain in stages]
        errors = tracking_errors(*zip(*records), plant.dt, spec, bandwidths)
        satisfied = errors <= spec.max_tracking_error
        designs = [None] * len(AXIS_NAMES)
        failures = [None] * len(AXIS_NAMES)
        if index < rounds and not np.all(satisfied):
            wanted = [None if satisfied[axis] else record for axis, record in enumerate(records)]
            designs, failures = _design_all(
                wanted, plant.dt, [_stage_options(options, chain) for chain in stages],
                progress)
            for axis, new in enumerate(designs):
                if new is not None:
                    stages[axis].append(new)
                    stage_rounds[axis].append(index)
        spectra = tuple(identification.spectral_estimate(u, y, plant.dt,
                                                         nperseg=min(TRACKING_NPERSEG, len(u)))
                        for u, y in records)
        results.append(RoundResult(index=index, experiments=experiments,
                                   tracking_error=errors, satisfied=satisfied.copy(),
                                   designs=tuple(designs), failures=tuple(failures),
                                   identifications=_identify_all(records, plant.dt),
                                   spectra=spectra))
        if np.all(satisfied) or index == rounds or (not verify and index == rounds - 1):
            break
    if not any(design_ is not None for design_ in results[-1].designs):
        best = _best_round(results)
        if best < len(results) - 1:
            stages, stage_rounds = in_loop[best]
            results = results[:best] + [_not_kept(results[best], results[best + 1:])]
    satisfied = results[-1].satisfied
    source = {'plant': 'parallel_platform simulator (config/simulator.yaml, '
                       'config/dynamic_control.yaml)',
              'plant_settings': dataclasses.asdict(plant.settings),
              'excitation': settings.as_dict()}
    verified = not any(design_ is not None for design_ in results[-1].designs)
    return WorkflowResult(rounds=tuple(results), stages=tuple(tuple(c) for c in stages),
                          stage_rounds=tuple(tuple(r) for r in stage_rounds),
                          satisfied=bool(np.all(satisfied)) and verified, verified=verified,
                          spec=spec,
                          cross_coupling=coupling, source=source)


# --------------------------------------------------------------------------
# Logs


@dataclasses.dataclass(frozen=True)
class LogRecord:
    """A logged record (see the module docstring for the file formats).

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
    """Read a logged record (``.npz`` or ``.csv``, see the module docstring).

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
    experiments : hinf_accel.platform_plant.AxisExperiments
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
    spec : hinf_accel.design.IterationSpec, optional
        Recorded in the result (nothing is verified on the plant).
    progress : callable, optional
        Called after each axis.

    Returns
    -------
    WorkflowResult
        One round; ``satisfied`` is False (verify on the platform with the
        new controller in place, and design again from that log).
    """
    log = load_log(path)
    records = [log.record(axis) for axis in range(len(AXIS_NAMES))]
    designs, failures = _design_all(records, log.dt, [options] * len(AXIS_NAMES), progress)
    identifications = _identify_all(records, log.dt)
    round_result = RoundResult(index=0, experiments=None,
                               tracking_error=np.full(len(AXIS_NAMES), np.nan),
                               satisfied=np.zeros(len(AXIS_NAMES), dtype=bool),
                               designs=tuple(designs), failures=tuple(failures),
                               identifications=identifications,
                               spectra=tuple(None if ident is None else ident.spectral
                                             for ident in identifications))
    return WorkflowResult(rounds=(round_result,),
                          stages=tuple((d,) if d is not None else () for d in designs),
                          stage_rounds=tuple((0,) if d is not None else () for d in designs),
                          satisfied=False, verified=False, spec=spec,
                          cross_coupling=log.cross_coupling(),
                          source={'log': str(path), 'log_sha256': log.sha256})


# --------------------------------------------------------------------------
# Design file and summary


def save_result(path, result, created=None):
    """Write the design file (`hinf_accel.design.save_design`) plus provenance.

    The extra top-level ``provenance`` mapping (ignored by
    `hinf_accel.design.load_design`) records the data source, the
    experiment and plant settings, the spec, the tracking error of every
    round, the round of every stage and the measured cross-coupling.

    Returns
    -------
    dict
        The document written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    created = created or datetime.datetime.now(datetime.timezone.utc)
    dt = result.rounds[0].experiments.dt if result.rounds[0].experiments is not None else None
    document = design.save_design(path, [list(chain) for chain in result.stages], dt=dt,
                                  created=created)
    coupling = result.cross_coupling
    document['provenance'] = {
        'tool': 'hinf_design (platform_apps.hinf_design)',
        'source': _plain(result.source),
        'spec': {'max_tracking_error': float(result.spec.max_tracking_error),
                 'band': [float(x) for x in result.spec.band],
                 'coherence_threshold': float(result.spec.coherence_threshold)},
        'satisfied': bool(result.satisfied),
        'verified': bool(result.verified),
        'rounds': [{'index': r.index,
                    'tracking_error': [None if not np.isfinite(e) else round(float(e), 5)
                                       for e in r.tracking_error],
                    'satisfied': [bool(s) for s in r.satisfied],
                    'failures': [f for f in r.failures]} for r in result.rounds],
        'stage_rounds': {name: list(rounds) for name, rounds in
                         zip(AXIS_NAMES, result.stage_rounds)},
        'cross_coupling_rms_ratio': (None if coupling is None else
                                     [[round(float(x), 4) for x in row]
                                      for row in coupling.rms_ratio]),
    }
    with open(path, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(document, stream, sort_keys=False, default_flow_style=None, width=99)
    return document


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def summary_rows(result):
    """Per-axis summary figures of the last stage of each axis (list of dict)."""
    rows = []
    last = result.rounds[-1]
    first = result.rounds[0]
    for axis, name in enumerate(AXIS_NAMES):
        chain = result.stages[axis]
        ident = first.identifications[axis]
        row = {'axis': name,
               'resonance': np.nan if ident is None else ident.parameters.natural_frequency,
               'damping': np.nan if ident is None else ident.parameters.damping_ratio,
               'fit': np.nan if ident is None else ident.fit_percent,
               'gamma': np.nan, 'sweep': np.nan, 'wt_crossing': np.nan, 'ws_bandwidth': np.nan,
               'desired_bandwidth': np.nan, 'stages': len(chain),
               'round': result.stage_rounds[axis][-1] if chain else None,
               'tracking_before': float(first.tracking_error[axis]),
               'tracking_after': (float(last.tracking_error[axis]) if result.verified
                                  else np.nan),
               'failure': next((r.failures[axis] for r in result.rounds
                                if r.failures[axis] is not None), None)}
        if chain:
            stage = chain[-1]
            row.update(gamma=stage.synthesis.gamma, sweep=stage.synthesis.sweep_norm,
                       wt_crossing=stage.complementary_weight.crossover_frequency(),
                       ws_bandwidth=stage.sensitivity_weight.bandwidth,
                       desired_bandwidth=desired_bandwidth(stage))
        rows.append(row)
    return rows


def summary_table(result):
    """The per-axis summary as plain text."""
    header = (f'{"axis":<6} {"wn [rad/s]":>10} {"zeta":>6} {"fit %":>6} {"gamma":>6} '
              f'{"J":>6} {"W_T=1":>8} {"W_S bw":>8} {"G_D bw":>7} {"round":>5} '
              f'{"track 0":>8} {"track end":>9}')
    lines = [header, '-' * len(header)]
    for row in summary_rows(result):
        lines.append(
            f'{row["axis"]:<6} {row["resonance"]:>10.1f} {row["damping"]:>6.3f} '
            f'{row["fit"]:>6.1f} {row["gamma"]:>6.3f} {row["sweep"]:>6.3f} '
            f'{row["wt_crossing"]:>8.1f} {row["ws_bandwidth"]:>8.1f} '
            f'{row["desired_bandwidth"]:>7.1f} '
            f'{"-" if row["round"] is None else row["round"]:>5} '
            f'{row["tracking_before"]:>8.3f} {row["tracking_after"]:>9.3f}')
        if row['failure']:
            lines.append(f'       {row["failure"]}')
    rounds = sum(any(d is not None for d in r.designs) for r in result.rounds)
    if not result.verified:
        verdict = (f'not verified ({rounds} design round(s); run again with the new '
                   'controller in the loop)')
    else:
        verdict = (f'{"met" if result.satisfied else "NOT met"} on every axis after '
                   f'{rounds} design round(s)')
    lines.append(f'spec: max |H - G_D| <= {result.spec.max_tracking_error:g} over '
                 f'{result.spec.band[0]:g}-{result.spec.band[1]:g} rad/s: {verdict}')
    return '\n'.join(lines)
