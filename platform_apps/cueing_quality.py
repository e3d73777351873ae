"""Motion cueing quality on the simulated platform: scenario agreement, OMCT-style response."""

import argparse
import concurrent.futures
from dataclasses import dataclass
import math
from pathlib import Path
import sys
import time

import numpy as np
import pinocchio as pin

from parallel_platform.driving import scenarios as scenario_files
from parallel_platform.driving.cueing import ClassicalWashout
from parallel_platform.driving.cueing_config import load_cueing_config
from parallel_platform.driving.motion import STANDARD_GRAVITY
from parallel_platform.model import AXIS_NAMES

#: ICAO 9625 objective motion cueing test frequencies [rad/s].
OMCT_FREQUENCIES = (0.100, 0.158, 0.251, 0.398, 0.631, 1.000, 1.585, 2.512, 3.981, 6.310,
                    10.000, 15.850)
#: Multi-sine amplitude per frequency: m/s^2 of specific force, rad/s of rate. Small, so
#: that the washout stays linear (no clip; tilt rate below the limit) and the compared
#: response is the one of the linear chain.
DEFAULT_AMPLITUDES = (0.15, 0.15, 0.3, math.radians(1.0), math.radians(1.0),
                      math.radians(1.0))
#: Largest lag searched for the delay estimate [s].
MAX_LAG = 0.5
#: Vehicle signals with an RMS (about rest) below this carry no cue to compare
#: (m/s^2 for specific force, rad/s for rates).
SIGNAL_FLOOR = (0.05, 0.05, 0.05, 0.005, 0.005, 0.005)


@dataclass(frozen=True)
class ChainRecord:
    """Vehicle motion, cueing reference and platform response, aligned, one row per period.

    Attributes
    ----------
    time : numpy.ndarray, shape (n,)
        [s] from the start of the motion.
    vehicle : numpy.ndarray, shape (n, 6)
        Vehicle specific force less the 1 g of rest and angular velocity,
        vehicle frame [m/s^2, rad/s].
    cue : numpy.ndarray, shape (n, 6)
        The same quantities of the washout's reference motion, endplate frame:
        ``R^T (a - g)`` less the 1 g of rest, and ``R^T w``.
    platform : numpy.ndarray, shape (n, 6)
        The same measured on the simulated platform: the IMU's acceleration
        (as the acceleration loop sees it) turned into specific force in the
        endplate frame with the true orientation, and the true rate.
    """

    time: np.ndarray
    vehicle: np.ndarray
    cue: np.ndarray
    platform: np.ndarray


def _specific_force_in_endplate(acceleration, rotations, gravity):
    """``R^T (a - g)`` per row, less the ``[0, 0, |g|]`` of rest [m/s^2]."""
    force = np.einsum('nji,nj->ni', rotations, acceleration - gravity)
    force[:, 2] -= np.linalg.norm(gravity)
    return force


def _body_rates(rotations, dt):
    """Angular velocity in the body frame from successive rotations (forward difference)."""
    rates = np.zeros((len(rotations), 3))
    for k in range(len(rotations) - 1):
        rates[k] = rotations[k].T @ pin.log3(rotations[k + 1] @ rotations[k].T) / dt
    rates[-1] = rates[-2]
    return rates


def run_chain(specific_force, angular_velocity, preset='road_car', plant=None,
              feedback=True, design_file=None):
    """Vehicle motion through washout, acceleration feedback and the simulated platform.

    Parameters
    ----------
    specific_force, angular_velocity : numpy.ndarray, shape (n, 3)
        Vehicle motion sampled at the plant's control period, vehicle frame.
    preset : str
        Cueing preset of ``config/cueing.yaml``.
    plant : hinf_accel.platform_plant.SimulatedPlatformPlant, optional
    feedback : bool
        With the H-infinity compensator of ``config/acceleration_feedback.yaml``.
    design_file : path, optional
        Another design file.

    Returns
    -------
    ChainRecord
    """
    from hinf_accel.design_file import default_design_path, load_design
    from hinf_accel.platform_plant import SimulatedPlatformPlant

    plant = plant or SimulatedPlatformPlant()
    dt = plant.dt
    platform = plant.platform
    washout = ClassicalWashout(platform, load_cueing_config(preset=preset), dt)
    references = [washout.step(f, w) for f, w in zip(specific_force, angular_velocity)]
    acceleration = np.array([reference.acceleration for reference in references])
    compensator = None
    if feedback:
        compensator = load_design(design_file or default_design_path()).compensator()
    record = plant.run_record(acceleration, compensator=compensator)
    gravity = platform.gravity
    shift = int(round(np.median(record.time - record.measurement_time) / dt))
    count = len(acceleration) - shift
    rotations = np.array([pin.exp3(offset[3:]) for offset in record.pose_offset])
    measured = record.measured[shift:shift + count, :3]
    platform_force = _specific_force_in_endplate(measured, rotations[:count], gravity)
    platform_rates = _body_rates(rotations, dt)[:count]
    cue_rotations = np.array([reference.rotation for reference in references])[:count]
    cue_force = _specific_force_in_endplate(acceleration[:count, :3], cue_rotations, gravity)
    cue_rates = np.einsum('nji,nj->ni', cue_rotations,
                          np.array([reference.twist[3:] for reference in references])[:count])
    vehicle = np.hstack([specific_force[:count] - [0.0, 0.0, STANDARD_GRAVITY],
                         angular_velocity[:count]])
    return ChainRecord(time=np.arange(count) * dt, vehicle=vehicle,
                       cue=np.hstack([cue_force, cue_rates]),
                       platform=np.hstack([platform_force, platform_rates]))


# -- time-domain metrics -----------------------------------------------------------------------


def agreement(vehicle, platform, dt, floor):
    """Correlation, normalised average absolute difference and delay of one axis.

    Parameters
    ----------
    vehicle, platform : numpy.ndarray, shape (n,)
        The vehicle's and the platform's signal (same units, same instants).
    dt : float
        Sample period [s].
    floor : float
        Vehicle RMS below which the axis carries no cue (all NaN).

    Returns
    -------
    dict
        ``correlation`` (Pearson, -1..1), ``naad`` (``sum |p - v| / sum |v|``:
        0 for a perfect cue, 1 for none) and ``delay`` (lag of the platform
        behind the vehicle maximising their cross-correlation within
        +-``MAX_LAG`` [s]).
    """
    if np.sqrt(np.mean(vehicle ** 2)) < floor:
        return {'correlation': math.nan, 'naad': math.nan, 'delay': math.nan}
    v = vehicle - vehicle.mean()
    p = platform - platform.mean()
    denominator = np.sqrt(np.sum(v ** 2) * np.sum(p ** 2))
    correlation = float(np.sum(v * p) / denominator) if denominator > 0.0 else math.nan
    naad = float(np.sum(np.abs(platform - vehicle)) / np.sum(np.abs(vehicle)))
    lags = int(round(MAX_LAG / dt))
    full = np.correlate(p, v, mode='full')          # index n-1 is lag zero
    middle = len(v) - 1
    shifts = np.arange(-lags, lags + 1)
    window = full[middle - lags:middle + lags + 1] / (len(v) - np.abs(shifts))   # unbiased
    delay = shifts[int(np.argmax(window))] * dt
    return {'correlation': correlation, 'naad': naad, 'delay': float(delay)}


def scenario_quality(name, preset='road_car', feedback=True, tail=2.0, max_duration=None):
    """Run one scenario through the chain and compare per axis.

    Returns
    -------
    dict
        ``name``, ``record`` (:class:`ChainRecord`); per axis name the
        :func:`agreement` dicts of ``platform`` and ``cue`` against the
        vehicle, and ``tracking``: the platform against the cue (what the
        acceleration loop is answerable for).
    """
    scenario = scenario_files.resolve_scenario(name)
    duration = scenario.duration + tail if max_duration is None else max_duration
    from hinf_accel.platform_plant import SimulatedPlatformPlant
    plant = SimulatedPlatformPlant()
    _, force, rate = scenario.resample(plant.dt, duration)
    record = run_chain(force, rate, preset, plant, feedback)
    result = {'name': scenario.name, 'record': record, 'platform': {}, 'cue': {},
              'tracking': {}}
    for axis, axis_name in enumerate(AXIS_NAMES):
        for key in ('platform', 'cue'):
            result[key][axis_name] = agreement(record.vehicle[:, axis],
                                               getattr(record, key)[:, axis], plant.dt,
                                               SIGNAL_FLOOR[axis])
        result['tracking'][axis_name] = agreement(record.cue[:, axis],
                                                  record.platform[:, axis], plant.dt,
                                                  SIGNAL_FLOOR[axis])
    return result


# -- frequency response ------------------------------------------------------------------------


def omct_harmonics(base_frequency, frequencies=OMCT_FREQUENCIES):
    """Nearest harmonic ``k >= 1`` of ``base_frequency`` to each test frequency.

    Returns
    -------
    list of (float, int)
        ``(nominal frequency, harmonic)`` for the frequencies that have a
        harmonic within 30 %, first nominal frequency kept per harmonic.
    """
    chosen, used = [], set()
    for frequency in frequencies:
        harmonic = max(1, int(round(frequency / base_frequency)))
        if abs(harmonic * base_frequency - frequency) > 0.3 * frequency or harmonic in used:
            continue
        used.add(harmonic)
        chosen.append((frequency, harmonic))
    return chosen


def frequency_response(axis, record_time=4.0 * math.pi, settle_time=2.0, amplitude=None,
                       preset='road_car', feedback=True):
    """Gain and phase of cueing -> feedback -> dynamics -> platform on one axis (OMCT style).

    The input is a multi-sine (Schroeder phases) on ``axis`` of the vehicle
    motion, every component a harmonic of ``2 pi / record_time``; after
    ``settle_time`` one whole period is analysed by DFT, so each harmonic is
    read without leakage. Output: the platform's specific force (linear
    axes, tilt included) or rate (angular axes) on the same axis.

    Returns
    -------
    dict
        ``axis``, ``nominal`` and ``frequency`` [rad/s], ``gain`` and
        ``phase_deg`` of the whole chain, ``cue_gain`` and ``cue_phase_deg``
        of the washout alone.
    """
    from hinf_accel.platform_plant import SimulatedPlatformPlant
    plant = SimulatedPlatformPlant()
    dt = plant.dt
    base = 2.0 * math.pi / record_time
    harmonics = omct_harmonics(base)
    amplitude = DEFAULT_AMPLITUDES[axis] if amplitude is None else amplitude
    samples = int(round(record_time / dt))
    settle = int(round(settle_time / dt))
    time_ = np.arange(settle + samples) * dt
    count = len(harmonics)
    excitation = np.zeros_like(time_)
    for index, (_, harmonic) in enumerate(harmonics):
        phase = -math.pi * index * (index + 1) / count          # Schroeder
        excitation += amplitude * np.sin(harmonic * base * time_ + phase)
    ramp = np.clip(time_ / 1.0, 0.0, 1.0)                       # start without a jump
    excitation *= ramp
    force = np.tile([0.0, 0.0, STANDARD_GRAVITY], (len(time_), 1))
    rate = np.zeros((len(time_), 3))
    if axis < 3:
        force[:, axis] += excitation
    else:
        rate[:, axis - 3] = excitation
    record = run_chain(force, rate, preset, plant, feedback)
    window = slice(settle, settle + samples)
    if record.time.size < settle + samples:
        window = slice(record.time.size - samples, record.time.size)
    spectra = {key: np.fft.rfft(values[window, axis])
               for key, values in (('vehicle', record.vehicle), ('platform', record.platform),
                                   ('cue', record.cue))}
    bins = [harmonic for _, harmonic in harmonics]
    chain = spectra['platform'][bins] / spectra['vehicle'][bins]
    cue = spectra['cue'][bins] / spectra['vehicle'][bins]
    return {'axis': AXIS_NAMES[axis], 'nominal': [nominal for nominal, _ in harmonics],
            'frequency': [harmonic * base for _, harmonic in harmonics],
            'gain': np.abs(chain).tolist(), 'phase_deg': np.degrees(np.angle(chain)).tolist(),
            'cue_gain': np.abs(cue).tolist(), 'cue_phase_deg': np.degrees(np.angle(cue)).tolist()}


# -- report --------------------------------------------------------------------------------------


def _format(value, spec):
    return '-' if value is None or not math.isfinite(value) else format(value, spec)


def _format_delay(delay):
    """Delay in ms; ``>=500`` when the search hit its bound (no clear lag)."""
    if not math.isfinite(delay):
        return '-'
    if abs(delay) >= MAX_LAG - 1e-9:
        return f'{"<=-" if delay < 0 else ">="}{1e3 * MAX_LAG:.0f}'
    return f'{1e3 * delay:.0f}'


def agreement_table(results):
    """Per scenario and axis: the platform against the vehicle, the cue, and the cue tracking."""
    header = (f'{"scenario":<12} {"axis":<6} | {"platform vs vehicle":^22} | '
              f'{"cue vs vehicle":^22} | {"platform vs cue":^22}')
    columns = f'{"":<12} {"":<6} |' + f' {"corr":>6} {"NAAD":>6} {"ms":>6}  |' * 3
    lines = [header, columns, '-' * len(columns)]
    for result in results:
        for axis_name in AXIS_NAMES:
            cells = []
            for key in ('platform', 'cue', 'tracking'):
                metrics = result[key][axis_name]
                cells.append(f' {_format(metrics["correlation"], ".3f"):>6} '
                             f'{_format(metrics["naad"], ".3f"):>6} '
                             f'{_format_delay(metrics["delay"]):>6}  |')
            if not math.isfinite(result['platform'][axis_name]['correlation']):
                continue
            lines.append(f'{result["name"]:<12} {axis_name:<6} |' + ''.join(cells))
    return '\n'.join(lines)


def frequency_table(responses):
    """Gain and phase per axis and frequency, whole chain and washout alone."""
    lines = []
    for response in responses:
        lines.append(f'{response["axis"]}: OMCT nominal [rad/s] -> tested [rad/s]: '
                     'gain, phase [deg] of the chain (washout alone)')
        for nominal, frequency, gain, phase, cue_gain, cue_phase in zip(
                response['nominal'], response['frequency'], response['gain'],
                response['phase_deg'], response['cue_gain'], response['cue_phase_deg']):
            lines.append(f'  {nominal:7.3f} -> {frequency:7.3f}: {gain:6.3f} {phase:7.1f}   '
                         f'({cue_gain:6.3f} {cue_phase:7.1f})')
    return '\n'.join(lines)


def plot_scenario(result, path):
    """Vehicle, cue and platform signals of one scenario, six panels."""
    from platform_apps.plotting import headless_pyplot
    plt = headless_pyplot()
    record = result['record']
    figure, axes = plt.subplots(3, 2, figsize=(11.0, 8.0), sharex=True)
    units = ('m/s^2',) * 3 + ('rad/s',) * 3
    for axis, (name, unit) in enumerate(zip(AXIS_NAMES, units)):
        panel = axes[axis % 3, axis // 3]
        panel.plot(record.time, record.vehicle[:, axis], 'k', linewidth=1.0, label='vehicle')
        panel.plot(record.time, record.cue[:, axis], 'C0--', linewidth=0.9, label='washout cue')
        panel.plot(record.time, record.platform[:, axis], 'C1', linewidth=0.7,
                   label='platform (IMU, feedback on)')
        metrics = result['platform'][name]
        title = f'{name} {"specific force" if axis < 3 else "rate"}'
        if math.isfinite(metrics['correlation']):
            title += (f': r {metrics["correlation"]:.2f}, NAAD {metrics["naad"]:.2f}, '
                      f'delay {1e3 * metrics["delay"]:.0f} ms')
        panel.set_title(title, fontsize=9)
        panel.set_ylabel(f'[{unit}]')
        panel.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc='upper right')
    for panel in axes[-1]:
        panel.set_xlabel('time [s]')
    figure.suptitle(f'Scenario {result["name"]}: vehicle vs platform (specific force less 1 g '
                    'of rest, endplate frame)', fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_frequency_responses(responses, path):
    """Bode-style gain and phase per axis at the OMCT frequencies."""
    from platform_apps.plotting import headless_pyplot
    plt = headless_pyplot()
    figure, axes = plt.subplots(2, 1, figsize=(8.0, 7.0), sharex=True)
    for index, response in enumerate(responses):
        colour = f'C{index}'
        axes[0].semilogx(response['frequency'], response['gain'], 'o-', color=colour,
                         label=f'{response["axis"]} chain')
        axes[0].semilogx(response['frequency'], response['cue_gain'], ':', color=colour)
        axes[1].semilogx(response['frequency'], response['phase_deg'], 'o-', color=colour)
        axes[1].semilogx(response['frequency'], response['cue_phase_deg'], ':', color=colour)
    axes[0].set_ylabel('gain [-]')
    axes[1].set_ylabel('phase [deg]')
    axes[1].set_xlabel('frequency [rad/s]')
    axes[0].set_title('cueing -> feedback -> dynamics -> platform (dotted: washout alone)',
                      fontsize=10)
    axes[0].legend(fontsize=7)
    for panel in axes:
        panel.grid(True, which='both', alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def _job(kind, argument, options):
    if kind == 'scenario':
        return kind, scenario_quality(argument, options['preset'], options['feedback'],
                                      max_duration=options['max_duration'])
    return kind, frequency_response(argument, options['record_time'], options['settle_time'],
                                    preset=options['preset'], feedback=options['feedback'])


def build_parser():
    parser = argparse.ArgumentParser(
        prog='cueing_quality',
        description='Cueing quality on the simulated platform with acceleration feedback: '
                    'per-axis correlation, NAAD and delay on scenarios, and the OMCT-style '
                    'frequency response of the whole chain. ROS-free.')
    parser.add_argument('--preset', default='road_car', help='cueing preset (config/cueing.yaml)')
    parser.add_argument('--scenarios', nargs='*', default=list(scenario_files.BUILT_IN),
                        help='built-in names or scenario files')
    parser.add_argument('--axes', nargs='*', default=list(AXIS_NAMES), choices=AXIS_NAMES,
                        help='axes of the frequency response')
    parser.add_argument('--record-time', type=float, default=4.0 * math.pi,
                        help='multi-sine period [s]; its harmonics approximate the OMCT '
                             'frequencies (4 pi s: 0.5 rad/s steps)')
    parser.add_argument('--settle-time', type=float, default=2.0, help='[s] before analysis')
    parser.add_argument('--max-duration', type=float, default=None,
                        help='cut every scenario to this many seconds')
    parser.add_argument('--no-feedback', action='store_true',
                        help='dynamic control alone (no H-infinity compensator)')
    parser.add_argument('--jobs', type=int, default=2, help='worker processes')
    parser.add_argument('--out', default='out/cueing', help='folder for the PNG plots')
    return parser


def main(argv=None):
    """Run the scenarios and frequency responses, print the tables, write the plots."""
    arguments = build_parser().parse_args(argv)
    options = {'preset': arguments.preset, 'feedback': not arguments.no_feedback,
               'record_time': arguments.record_time, 'settle_time': arguments.settle_time,
               'max_duration': arguments.max_duration}
    jobs = [('scenario', name) for name in arguments.scenarios]
    jobs += [('frequency', AXIS_NAMES.index(name)) for name in arguments.axes]
    started = time.monotonic()
    if arguments.jobs > 1 and len(jobs) > 1:
        with concurrent.futures.ProcessPoolExecutor(max_workers=arguments.jobs) as pool:
            futures = [pool.submit(_job, kind, argument, options) for kind, argument in jobs]
            outputs = [future.result() for future in futures]
    else:
        outputs = [_job(kind, argument, options) for kind, argument in jobs]
    scenario_results = [value for kind, value in outputs if kind == 'scenario']
    responses = [value for kind, value in outputs if kind == 'frequency']
    out = Path(arguments.out)
    out.mkdir(parents=True, exist_ok=True)
    feedback = 'with' if options['feedback'] else 'without'
    print(f'cueing preset {arguments.preset}, {feedback} acceleration feedback')
    if scenario_results:
        print(agreement_table(scenario_results))
        for result in scenario_results:
            plot_scenario(result, out / f'scenario_{result["name"]}.png')
    if responses:
        print(frequency_table(responses))
        plot_frequency_responses(responses, out / 'frequency_response.png')
    print(f'plots in {out}/ ({time.monotonic() - started:.0f} s)')
    return {'scenarios': scenario_results, 'frequency': responses}


if __name__ == '__main__':
    main(sys.argv[1:])
