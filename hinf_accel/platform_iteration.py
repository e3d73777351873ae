"""The design iteration on the simulated platform: single-axis M-sequence experiments per round."""

import dataclasses

from hinf_accel import axis_experiments, iteration
from hinf_accel.design import PLATFORM_DESIGN_OPTIONS
from parallel_platform.model import AXIS_NAMES

#: Welch segment of the spec check: 2048 samples, about one period of the
#: default M-sequence (255 chips of 8 ms), i.e. 3.1 rad/s bins with 7
#: averages over 8 s.  The identification's default (512 samples here)
#: starts at 12 rad/s, and on surge and sway its first coherent bins are at
#: 37 rad/s: their whole G_D band (13 rad/s) would go unchecked.
TRACKING_NPERSEG = 2048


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
        See `hinf_accel.axis_experiments.washout`, rad/s.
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


class SingleAxisExperiments:
    """Measurement provider of `hinf_accel.iteration.iterate`: one experiment per axis.

    Each round excites one axis at a time with a washed-out M-sequence
    (`hinf_accel.axis_experiments.single_axis_experiments`), the compensator
    of the stages so far in the loop; the record of an axis is its own
    experiment.

    Parameters
    ----------
    plant : hinf_accel.platform_plant.SimulatedPlatformPlant
        The plant.
    settings : ExperimentSettings, optional
        The experiments.
    jobs : int, optional
        Experiments run in parallel processes (results do not depend on it).
    """

    axes = len(AXIS_NAMES)
    nperseg = TRACKING_NPERSEG

    def __init__(self, plant, settings=ExperimentSettings(), jobs=1):
        self.plant = plant
        self.settings = settings
        self.jobs = jobs
        # The same segment in seconds (the same bins) at any rate.
        self.nperseg = max(256, int(round(TRACKING_NPERSEG * 1e-3 / plant.dt)))
        self.source = {'plant': 'parallel_platform simulator (config/simulator.yaml, '
                                'config/dynamic_control.yaml)',
                       'plant_settings': dataclasses.asdict(plant.settings),
                       'excitation': settings.as_dict()}

    def measure(self, compensator=None, progress=None):
        """Run the six experiments; `hinf_accel.iteration.Measurement` of them.

        Parameters
        ----------
        compensator : hinf_accel.compensator.AccelerationCompensator, optional
            In the loop (a fresh copy per experiment).
        progress : callable, optional
            Called with the axis name after each experiment.

        Raises
        ------
        parallel_platform.control.ReferenceRejected
            If an experiment leaves the workspace.
        """
        settings = self.settings
        experiments = axis_experiments.single_axis_experiments(
            self.plant, settings.duration, settings.amplitudes, settings.hold_samples,
            settle_time=settings.settle_time, lead_time=settings.lead_time,
            washout_frequency=settings.washout_frequency, compensator=compensator,
            jobs=self.jobs, progress=progress)
        return iteration.Measurement(
            records=tuple(experiments.record(axis) for axis in range(len(AXIS_NAMES))),
            dt=self.plant.dt, experiments=experiments,
            cross_coupling=experiments.cross_coupling() if compensator is None else None)


def iterate_on_platform(plant, rounds=2, spec=iteration.DEFAULT_SPEC,
                        settings=ExperimentSettings(), options=PLATFORM_DESIGN_OPTIONS, jobs=1,
                        progress=None, verify=True):
    """`hinf_accel.iteration.iterate` with `SingleAxisExperiments` on ``plant``.

    Parameters
    ----------
    plant : hinf_accel.platform_plant.SimulatedPlatformPlant
        The plant.
    rounds, spec, progress, verify
        See `hinf_accel.iteration.iterate`.
    settings : ExperimentSettings, optional
        The experiments.
    options : hinf_accel.design.DesignOptions, optional
        Design settings.
    jobs : int, optional
        Experiments run in parallel processes.

    Returns
    -------
    hinf_accel.iteration.IterationResult

    Raises
    ------
    parallel_platform.control.ReferenceRejected
        If an experiment under dynamic control alone (round 0) leaves the
        workspace: the excitation is too large for the platform.
    """
    return iteration.iterate(SingleAxisExperiments(plant, settings, jobs), rounds, spec,
                             options, progress, verify)
