"""The design iteration (section 4.2, step 4): measure, check the spec, design the failing axes.

The measurements come from a provider (`iterate`): single-axis experiments
on the simulated platform (`hinf_accel.platform_iteration`) or a
simultaneous excitation of a synthetic plant
(`hinf_accel.synthetic_iteration`).
"""

import dataclasses

import numpy as np

from hinf_accel import identification, synthesis, two_dof, weights
from hinf_accel.compensator import AccelerationCompensator, build_compensator
from hinf_accel.design import design_axis, desired_bandwidth, DesignOptions
from hinf_accel.frequency import response
from parallel_platform.control import ReferenceRejected
from parallel_platform.model import AXIS_NAMES


@dataclasses.dataclass(frozen=True)
class IterationSpec:
    """Tracking specification checked after every round.

    Attributes
    ----------
    max_tracking_error : float
        Largest allowed ``|H(jw) - G_D(jw)|`` over the band, where ``H`` is
        the measured (H1) response from user reference to measured
        acceleration of the axis (dimensionless).
    band : tuple of float
        Frequency band (rad/s) of the check.
    coherence_threshold : float
        Bins with lower coherence are ignored.
    """

    max_tracking_error: float = 0.25
    band: tuple = (1.0, 150.0)
    coherence_threshold: float = 0.8


#: Tracking specification checked after every round: ``|H - G_D| <= 0.25``
#: from 1 to 150 rad/s on the coherent bins (the seed's band of interest,
#: up to 1.5 times the 100 rad/s vibration).
DEFAULT_SPEC = IterationSpec(max_tracking_error=0.25, band=(1.0, 150.0),
                             coherence_threshold=0.8)


@dataclasses.dataclass(frozen=True)
class Measurement:
    """What a provider measured in one round.

    Attributes
    ----------
    records : tuple of (ndarray, ndarray)
        Per axis ``(u, y)``: the loop reference (the input of the outermost
        stage) and the measured acceleration of that axis, shape (n,) each
        [m/s^2 or rad/s^2].
    dt : float
        Sampling period, s.
    experiments : object or None
        The round's raw records, kept as `RoundResult.experiments` (e.g.
        `hinf_accel.axis_experiments.AxisExperiments`).
    cross_coupling : hinf_accel.identification.CrossCoupling or None
        Measured without a compensator, if the provider can (the result
        keeps round 0's).
    """

    records: tuple
    dt: float
    experiments: object = None
    cross_coupling: object = None


@dataclasses.dataclass(frozen=True)
class RoundResult:
    """One round: measurement with the stages so far, then new stages.

    Attributes
    ----------
    index : int
        Round number (0: dynamic control alone).
    experiments : object or None
        `Measurement.experiments` of the round (None for a log).
    tracking_error : ndarray, shape (axes,)
        ``max |H1 - G_D|`` per axis (NaN for a log).
    satisfied : ndarray of bool, shape (axes,)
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
        resolution of the spec check (the provider's ``nperseg``).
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
class IterationResult:
    """Everything `iterate` (or `hinf_accel.design_logs.design_from_log`) produced.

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
    spec : IterationSpec
        The specification.
    cross_coupling : hinf_accel.identification.CrossCoupling or None
        From round 0's measurement.
    source : dict
        Where the data came from (for the design file).
    compensator : hinf_accel.compensator.AccelerationCompensator
        Run-time compensator with every stage (enabled, 0.05 s fade).
    """

    rounds: tuple
    stages: tuple
    stage_rounds: tuple
    satisfied: bool
    verified: bool
    spec: IterationSpec
    cross_coupling: object
    source: dict
    compensator: AccelerationCompensator

    def desired_bandwidths(self):
        """``G_D`` bandwidth per axis (rad/s; the default where an axis has no stage)."""
        return np.array([desired_bandwidth(chain[-1]) if chain else two_dof.DESIRED_BANDWIDTH
                         for chain in self.stages])


def stage_compensator(stages, transition_time=0.05):
    """Run-time compensator of stages per axis (`hinf_accel.design.AxisDesign`)."""
    return build_compensator([[stage.discrete for stage in chain] for chain in stages],
                             transition_time=transition_time)


def spectral_estimates(records, dt, nperseg=None):
    """H1 estimate per axis record ``(u, y)``; `nperseg` (capped at the length) or the default."""
    return tuple(identification.spectral_estimate(
        u, y, dt, nperseg=None if nperseg is None else min(nperseg, len(u)))
        for u, y in records)


def tracking_errors(spectra, spec, bandwidths):
    """Spec figure per axis: ``max |H1 - G_D|`` with each axis's own ``G_D``.

    Parameters
    ----------
    spectra : sequence of hinf_accel.identification.SpectralEstimate
        H1 estimate per axis, from the loop reference to the measured
        acceleration (`spectral_estimates`).
    spec : IterationSpec
        Band and coherence threshold.
    bandwidths : sequence of float
        ``G_D`` bandwidth per axis, rad/s.

    Returns
    -------
    ndarray, shape (axes,)
        Over the bins of the band whose coherence reaches the threshold;
        infinite if there is none.
    """
    errors = []
    for estimate, bandwidth in zip(spectra, bandwidths):
        mask = ((estimate.omega >= spec.band[0]) & (estimate.omega <= spec.band[1])
                & (estimate.coherence >= spec.coherence_threshold))
        if not np.any(mask):
            errors.append(np.inf)
            continue
        desired = response(two_dof.desired_response(bandwidth), estimate.omega[mask])
        errors.append(float(np.max(np.abs(estimate.response[mask] - desired))))
    return np.array(errors)


def design_axes(records, dt, options_per_axis, progress=None):
    """`hinf_accel.design.design_axis` per record (None: skipped); a failure is recorded.

    Returns
    -------
    designs, failures : list
        Per axis the new design or None, and why it is missing (None if not).
    """
    designs, failures = [], []
    for axis, record in enumerate(records):
        if record is None:
            designs.append(None)
            failures.append(None)
            continue
        try:
            designs.append(design_axis(*record, dt, options_per_axis[axis]))
            failures.append(None)
        except (synthesis.SynthesisError, weights.WeightError, ValueError) as error:
            designs.append(None)
            failures.append(f'design failed: {type(error).__name__}: {error}')
        if progress is not None:
            progress(f'design {AXIS_NAMES[axis]}')
    return designs, failures


def identify_axes(records, dt):
    """Third-order identification per record (None where the fit fails)."""
    results = []
    for record in records:
        try:
            results.append(identification.identify_third_order(*record, dt))
        except ValueError:
            results.append(None)
    return tuple(results)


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


def _stage_options(options, chain):
    """Later stages keep the axis's ``G_D`` of its first stage."""
    if not chain:
        return options
    return dataclasses.replace(options, desired_bandwidth=desired_bandwidth(chain[0]),
                               desired_bandwidth_fraction=None)


def iterate(provider, rounds=2, spec=DEFAULT_SPEC, options=DesignOptions(), progress=None,
            verify=True):
    """Joint identification and design, repeated until the spec holds.

    Round ``k`` measures the plant with the stages found so far (none in
    round 0), checks how far the response from the loop reference to the
    measured acceleration is from each axis's ``G_D`` (`tracking_errors`),
    and, for the axes outside the spec, designs a further stage from that
    round's record (the identified loop is the new plant ``G'``), added
    outermost.  The last round only verifies.

    Parameters
    ----------
    provider : object
        The measurements: attributes ``axes`` (int), ``nperseg`` (Welch
        segment of the spec check, int or None for the default of
        `hinf_accel.identification.spectral_estimate`) and ``source``
        (dict, for the design file), and the method
        ``measure(compensator, progress) -> Measurement``, ``compensator``
        being an `hinf_accel.compensator.AccelerationCompensator` of the
        stages so far (no fade) or None.  It raises
        `parallel_platform.control.ReferenceRejected` if an experiment
        leaves the workspace.
    rounds : int, optional
        Largest number of design rounds (each followed by a measurement).
    spec : IterationSpec, optional
        Tracking specification per axis, against each axis's ``G_D``.
    options : hinf_accel.design.DesignOptions, optional
        Design settings (later stages of an axis keep its first ``G_D``).
    progress : callable, optional
        Called with a short description after each experiment (as the
        provider reports them) and design.
    verify : bool, optional
        Measure again after the last design round (False: stop after it;
        the result is then not verified and ``satisfied`` is False).

    Returns
    -------
    IterationResult
        If a measurement with the stages of round ``r`` in the loop leaves
        the workspace, those stages are dropped (their axes' failure says
        so) and the iteration ends with the stages measured in round ``r``.
        Of the measured rounds, the one with the smallest worst-axis
        tracking error is kept: stages designed after it are dropped (their
        failure says so) and the result is what that round measured.

    Raises
    ------
    parallel_platform.control.ReferenceRejected
        If a measurement without a compensator (round 0) leaves the
        workspace: the excitation is too large for the platform.
    """
    stages = [[] for _ in range(provider.axes)]
    stage_rounds = [[] for _ in range(provider.axes)]
    results = []
    coupling = None
    in_loop = []    # per measured round: (stages, stage_rounds) measured in it
    for index in range(rounds + 1):
        in_loop.append(([list(chain) for chain in stages], [list(r) for r in stage_rounds]))
        compensator = stage_compensator(stages, transition_time=0.0) if any(stages) else None
        try:
            measurement = provider.measure(
                compensator, None if progress is None else
                (lambda name, i=index: progress(f'round {i}: {name}')))
        except ReferenceRejected as error:
            if index == 0:
                raise
            # The stages of the last round drove an experiment out of the
            # workspace: they are never kept. What remains was measured (and
            # so verified) by the round before.
            results[-1] = _roll_back(results[-1], stages, stage_rounds, error)
            break
        if index == 0:
            coupling = measurement.cross_coupling
        records, dt = measurement.records, measurement.dt
        bandwidths = [desired_bandwidth(chain[-1]) if chain else options.desired_bandwidth
                      for chain in stages]
        spectra = spectral_estimates(records, dt, provider.nperseg)
        errors = tracking_errors(spectra, spec, bandwidths)
        satisfied = errors <= spec.max_tracking_error
        designs = [None] * provider.axes
        failures = [None] * provider.axes
        if index < rounds and not np.all(satisfied):
            wanted = [None if satisfied[axis] else record for axis, record in enumerate(records)]
            designs, failures = design_axes(
                wanted, dt, [_stage_options(options, chain) for chain in stages], progress)
            for axis, new in enumerate(designs):
                if new is not None:
                    stages[axis].append(new)
                    stage_rounds[axis].append(index)
        results.append(RoundResult(index=index, experiments=measurement.experiments,
                                   tracking_error=errors, satisfied=satisfied.copy(),
                                   designs=tuple(designs), failures=tuple(failures),
                                   identifications=identify_axes(records, dt),
                                   spectra=spectra))
        if np.all(satisfied) or index == rounds or (not verify and index == rounds - 1):
            break
    if not any(new is not None for new in results[-1].designs):
        best = _best_round(results)
        if best < len(results) - 1:
            stages, stage_rounds = in_loop[best]
            results = results[:best] + [_not_kept(results[best], results[best + 1:])]
    verified = not any(new is not None for new in results[-1].designs)
    return IterationResult(rounds=tuple(results), stages=tuple(tuple(c) for c in stages),
                           stage_rounds=tuple(tuple(r) for r in stage_rounds),
                           satisfied=bool(np.all(results[-1].satisfied)) and verified,
                           verified=verified, spec=spec, cross_coupling=coupling,
                           source=provider.source, compensator=stage_compensator(stages))
