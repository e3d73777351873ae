"""The seed's Figure 10: the +-5 m/s^2 heave step test with and without acceleration feedback."""

import dataclasses

import numpy as np

from hinf_accel import two_dof
from hinf_accel.design_file import default_design_path, DesignFile, load_design
from hinf_accel.platform_plant import SimulatedPlatformPlant
from parallel_platform.model import AXIS_NAMES, HEAVE
from parallel_platform.trajectories import heave_step_accelerations
from platform_apps import step_runs
from platform_apps.plotting import headless_pyplot

#: Band around the dominant mode in which the vibration is measured, as
#: fractions of its frequency.
VIBRATION_BAND = (0.7, 1.3)


@dataclasses.dataclass(frozen=True)
class StepTestResult:
    """Records and metrics of the step test.

    Attributes
    ----------
    records : dict
        ``'dynamic'`` and ``'feedback'``: `hinf_accel.platform_plant.PlantRecord`.
    time : ndarray, shape (n,)
        Instants the aligned series describe, s (0 at the first step).
    measured : dict
        Aligned measured acceleration per case, shape (n, 6).
    desired : ndarray, shape (n, 6)
        ``G_D``-filtered reference, aligned.
    reference : ndarray, shape (n, 6)
        The reference, aligned.
    metrics : dict
        Per case (``'dynamic'``, ``'feedback'``) the figures of `step_test`
        (Notes), plus ``'rms_ratio'`` and ``'vibration_reduction_db'``.
    mode_frequency : float
        Dominant mode of the simulator, rad/s.
    desired_bandwidth : float
        Heave ``G_D`` bandwidth, rad/s.
    design_created : str
        Time stamp of the design file.
    """

    records: dict
    time: np.ndarray
    measured: dict
    desired: np.ndarray
    reference: np.ndarray
    metrics: dict
    mode_frequency: float
    desired_bandwidth: float
    design_created: str


def band_power_db(signal_, dt, band):
    """Mean square of ``signal_`` within ``band`` (rad/s), dB re 1 unit^2.

    Hann-windowed periodogram with the window's power normalised, so that a
    sine of amplitude ``a`` inside the band gives ``10 log10(a^2 / 2)``.
    """
    signal_ = np.asarray(signal_, dtype=float)
    window = np.hanning(signal_.size)
    spectrum = np.fft.rfft((signal_ - signal_.mean()) * window)
    omega = 2.0 * np.pi * np.fft.rfftfreq(signal_.size, dt)
    inside = (omega >= band[0]) & (omega <= band[1])
    normalisation = signal_.size ** 2 * np.mean(window ** 2)
    power = 2.0 * np.sum(np.abs(spectrum[inside]) ** 2) / normalisation
    return float(10.0 * np.log10(max(power, 1e-300)))


def _case_metrics(measured, desired, dt, band):
    error = measured[:, HEAVE] - desired[:, HEAVE]
    heave_rms = np.sqrt(np.mean(measured[:, HEAVE] ** 2))
    others = np.sqrt(np.mean(measured ** 2, axis=0)) / heave_rms
    return {'rms_error': float(np.sqrt(np.mean(error ** 2))),
            'peak_error': float(np.max(np.abs(error))),
            'vibration_db': band_power_db(error, dt, band),
            'cross_axis': {name: float(others[axis]) for axis, name in enumerate(AXIS_NAMES)
                           if axis != HEAVE},
            'max_cross_axis': float(np.max(np.delete(others, HEAVE)))}


def step_test(plant=None, design_file=None, levels=step_runs.FIGURE7_LEVELS,
              durations=step_runs.FIGURE7_DURATIONS):
    """Run the step test with and without acceleration feedback.

    Parameters
    ----------
    plant : hinf_accel.platform_plant.SimulatedPlatformPlant, optional
        Default: the YAML files of ``config/``.  Its start pose is replaced
        by the centred start of the motion.
    design_file : str, os.PathLike or hinf_accel.design_file.DesignFile, optional
        Default: `default_design_path`.
    levels, durations : sequence of float, optional
        Heave acceleration steps [m/s^2] and their durations [s].

    Returns
    -------
    StepTestResult

    Notes
    -----
    The reference of Figure 7 (+5 m/s^2 heave for 0.2 s, then -5 m/s^2 for
    0.2 s, centred on home) runs twice on the simulated platform: under
    dynamic control alone, and with the H-infinity compensator of the design
    file in the loop. Both are judged against the desired response: the
    reference filtered by the heave ``G_D`` of the design (eq. 9, 100 rad/s).

    Metrics, from the first step to the end of the record, with the measured
    acceleration aligned to the instant it describes (the IMU sample available
    at ``t_k`` is the one of ``t_k-1``):

    * ``rms_error``: RMS of measured minus ``G_D``-filtered reference, heave;
    * ``vibration_db``: power of that error in the band 0.7-1.3 times the
      simulator's dominant mode (Hann-windowed periodogram, i.e. the mean
      square of the band-limited error), in dB re 1 (m/s^2)^2;
    * ``cross_axis``: RMS of each of the five other measured axes over the RMS
      of the measured heave (m/s^2 and rad/s^2 compared as numbers, as the
      seed's "influence of the cross terms").
    """
    plant = plant or SimulatedPlatformPlant()
    if design_file is None:
        design_file = default_design_path()
    if not isinstance(design_file, DesignFile):
        design_file = load_design(design_file)
    dt = plant.dt
    if abs(design_file.dt - dt) > 1e-12:
        raise ValueError(f'design is for dt={design_file.dt}, the plant runs at {dt}')
    start = step_runs.centred_start(plant.platform, levels, durations)
    plant = plant.with_start(start)
    reference = heave_step_accelerations(levels, durations, 1.0 / dt,
                                         rest_before=step_runs.REST_BEFORE,
                                         rest_after=step_runs.REST_AFTER)
    bandwidths = [float(chain[-1].raw['desired_bandwidth']) if chain
                  else two_dof.DESIRED_BANDWIDTH for chain in design_file.axes]
    records = {'dynamic': plant.run_record(reference),
               'feedback': plant.run_record(reference, compensator=design_file.compensator())}
    mode = plant.dominant_mode()
    mode_frequency = mode.frequency if mode is not None else two_dof.DESIRED_BANDWIDTH
    band = (VIBRATION_BAND[0] * mode_frequency, VIBRATION_BAND[1] * mode_frequency)
    first_step = int(round(step_runs.REST_BEFORE / dt))
    desired = two_dof.desired_acceleration(reference, dt, bandwidths)
    measured, metrics = {}, {}
    for name, record in records.items():
        shift = int(round(np.median(record.time - record.measurement_time) / dt))
        aligned = record.measured[shift:]
        measured[name] = aligned[first_step:]
        count = len(aligned)
        metrics[name] = _case_metrics(aligned[first_step:], desired[first_step:count], dt, band)
    count = min(len(value) for value in measured.values())
    measured = {name: value[:count] for name, value in measured.items()}
    metrics['rms_ratio'] = metrics['dynamic']['rms_error'] / metrics['feedback']['rms_error']
    metrics['vibration_reduction_db'] = (metrics['dynamic']['vibration_db']
                                         - metrics['feedback']['vibration_db'])
    return StepTestResult(records=records, time=np.arange(count) * dt, measured=measured,
                          desired=desired[first_step:first_step + count],
                          reference=reference[first_step:first_step + count],
                          metrics=metrics, mode_frequency=float(mode_frequency),
                          desired_bandwidth=float(bandwidths[HEAVE]),
                          design_created=design_file.created)


def plot_figure10(result, path):
    """Heave acceleration with and without feedback over the reference and ``G_D`` reference."""
    plt = headless_pyplot()
    figure, (top, middle, bottom) = plt.subplots(3, 1, figsize=(7.5, 9.0), sharex=True)
    time = result.time
    metrics = result.metrics
    for axes in (top, middle):
        axes.plot(time, result.reference[:, HEAVE], 'k:', linewidth=0.8, label='reference')
        axes.plot(time, result.desired[:, HEAVE], 'k--', linewidth=1.0,
                  label=f'G_D reference ({result.desired_bandwidth:.0f} rad/s)')
        axes.set_ylabel('heave acceleration [m/s^2]')
        axes.grid(True, alpha=0.3)
    top.plot(time, result.measured['dynamic'][:, HEAVE], color='C0',
             label=f'dynamic control alone (RMS error {metrics["dynamic"]["rms_error"]:.3f})')
    top.set_title('Figure 7 again: IMU acceleration, dynamic control alone', fontsize=10)
    middle.plot(time, result.measured['feedback'][:, HEAVE], color='C1',
                label=f'with H-infinity feedback (RMS error '
                      f'{metrics["feedback"]["rms_error"]:.3f})')
    middle.set_title(f'Figure 10: with acceleration feedback (RMS error / '
                     f'{metrics["rms_ratio"]:.1f}, vibration near the mode '
                     f'-{metrics["vibration_reduction_db"]:.1f} dB)', fontsize=10)
    for axes in (top, middle):
        axes.legend(loc='upper right', fontsize=7)
    for axis, name in enumerate(AXIS_NAMES):
        if axis == HEAVE:
            continue
        bottom.plot(time, result.measured['feedback'][:, axis], linewidth=0.7,
                    label=f'{name} ({100 * metrics["feedback"]["cross_axis"][name]:.1f} %)')
    bottom.set_ylabel('other axes [m/s^2, rad/s^2]')
    bottom.set_xlabel('time from the first step [s]')
    bottom.set_title('Cross-axis response with feedback (RMS / RMS of heave)', fontsize=10)
    bottom.grid(True, alpha=0.3)
    bottom.legend(loc='upper right', fontsize=7, ncol=3)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def metrics_table(result):
    """The Figure 10 metrics as plain text."""
    metrics = result.metrics
    low, high = (fraction * result.mode_frequency for fraction in VIBRATION_BAND)
    header = (f'{"figure 10":<10} {"case":<10} {"RMS err vs G_D":>15} {"peak err":>9} '
              f'{"vib. " + f"{low:.0f}-{high:.0f} rad/s":>20} {"max cross-axis":>15}')
    lines = [header, '-' * len(header)]
    for name in ('dynamic', 'feedback'):
        case = metrics[name]
        lines.append(f'{"":<10} {name:<10} {case["rms_error"]:>9.3f} m/s^2 '
                     f'{case["peak_error"]:>9.3f} {case["vibration_db"]:>17.1f} dB '
                     f'{100 * case["max_cross_axis"]:>13.1f} %')
    lines.append(f'{"":<10} RMS error ratio {metrics["rms_ratio"]:.1f}x, vibration '
                 f'{metrics["vibration_reduction_db"]:.1f} dB lower with feedback '
                 f'(design of {result.design_created})')
    return '\n'.join(lines)
