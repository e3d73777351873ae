"""Scoring of any cueing algorithm by perceived motion: the vehicle's against the platform's."""

import math

import numpy as np

from parallel_platform.driving.vestibular import CANAL, OTOLITH, perceive

#: Largest lag searched for the delay estimate [s].
MAX_LAG = 0.5
#: Perception thresholds of the perceived signals (Reid and Nahon 1985): a perceived
#: specific force [m/s^2] or rotation [rad/s] beyond these is felt. A felt cue of the
#: opposite sign to the vehicle's perceived signal (or with none there) is a false cue.
THRESHOLDS = (0.17, 0.17, 0.17, math.radians(3.0), math.radians(3.0), math.radians(2.6))
#: Perceived vehicle signals with an RMS below this carry no cue to compare per axis
#: (m/s^2, rad/s).
SIGNAL_FLOOR = (0.05, 0.05, 0.05, 0.005, 0.005, 0.005)


def agreement(vehicle, platform, dt, floor):
    """Correlation, normalised average absolute difference and delay of one signal.

    Parameters
    ----------
    vehicle, platform : numpy.ndarray, shape (n,)
        The vehicle's and the platform's signal (same units, same instants).
    dt : float
        Sample period [s].
    floor : float
        Vehicle RMS below which the signal carries no cue (all NaN).

    Returns
    -------
    dict
        ``correlation`` (Pearson, -1..1), ``naad`` (``sum |p - v| / sum |v|``:
        0 for a perfect cue, 1 for none) and ``delay`` (lag of the platform
        behind the vehicle maximising their cross-correlation within
        +-``MAX_LAG`` [s]; of the signals about rest, summed plainly over
        the overlap: that peaks at the lag of a delayed copy, where the
        means removed or a division by the overlap's length would bias it).
    """
    if np.sqrt(np.mean(vehicle ** 2)) < floor:
        return {'correlation': math.nan, 'naad': math.nan, 'delay': math.nan}
    v = vehicle - vehicle.mean()
    p = platform - platform.mean()
    denominator = np.sqrt(np.sum(v ** 2) * np.sum(p ** 2))
    correlation = float(np.sum(v * p) / denominator) if denominator > 0.0 else math.nan
    naad = float(np.sum(np.abs(platform - vehicle)) / np.sum(np.abs(vehicle)))
    lags = int(round(MAX_LAG / dt))
    full = np.correlate(platform, vehicle, mode='full')     # index n-1 is lag zero
    middle = len(v) - 1
    shifts = np.arange(-lags, lags + 1)
    window = full[middle - lags:middle + lags + 1]
    delay = shifts[int(np.argmax(window))] * dt
    return {'correlation': correlation, 'naad': naad, 'delay': float(delay)}


def perceived(motion, period):
    """Perceived specific force and rotation of motion samples, shape (n, 6).

    ``motion`` holds specific force less its value at rest [m/s^2] and
    angular velocity [rad/s] per row, in the head frame (the vehicle's, or
    the endplate's for the platform).
    """
    motion = np.asarray(motion, dtype=float)
    return np.hstack([perceive(OTOLITH, motion[:, :3], period),
                      perceive(CANAL, motion[:, 3:], period)])


def false_cue_time(vehicle, platform, threshold, dt):
    """Time [s] the platform's perceived signal is felt with the wrong sign (or unmatched)."""
    felt = np.abs(platform) > threshold
    return float(np.count_nonzero(felt & (platform * vehicle <= 0.0)) * dt)


def _group(vehicle, platform, dt, floor):
    """RMS error, correlation and NAAD of several axes taken together, delay of the largest."""
    error = float(np.sqrt(np.mean(np.sum((platform - vehicle) ** 2, axis=1))))
    rms = np.sqrt(np.mean(vehicle ** 2, axis=0))
    if not np.any(rms >= floor):
        return {'rms_error': error, 'vehicle_rms': float(np.sqrt(np.sum(rms ** 2))),
                'correlation': math.nan, 'naad': math.nan, 'delay': math.nan}
    v = vehicle - vehicle.mean(axis=0)
    p = platform - platform.mean(axis=0)
    denominator = np.sqrt(np.sum(v ** 2) * np.sum(p ** 2))
    correlation = float(np.sum(v * p) / denominator) if denominator > 0.0 else math.nan
    naad = float(np.sum(np.abs(platform - vehicle)) / np.sum(np.abs(vehicle)))
    main = int(np.argmax(rms))
    delay = agreement(vehicle[:, main], platform[:, main], dt, 0.0)['delay']
    return {'rms_error': error, 'vehicle_rms': float(np.sqrt(np.sum(rms ** 2))),
            'correlation': correlation, 'naad': naad, 'delay': delay}


def perception_score(vehicle, platform, dt):
    """Score the platform's motion against the vehicle's through the vestibular models.

    Parameters
    ----------
    vehicle, platform : numpy.ndarray, shape (n, 6)
        Specific force less its value at rest [m/s^2] and angular velocity
        [rad/s], vehicle frame for the vehicle and endplate frame for the
        platform (the driver's head at the endplate origin, facing base +x),
        sampled every ``dt`` [s].

    Returns
    -------
    dict
        ``force`` and ``rotation``: the three axes together (perceived
        ``rms_error`` of the error vector, ``correlation`` and ``naad`` of
        the axes stacked, ``delay`` of the axis with most signal,
        ``vehicle_rms``, ``false_cue_s`` summed over the axes); ``axes``:
        per axis (surge, sway, heave, roll, pitch, yaw) the
        :func:`agreement` of the perceived signals plus ``rms_error`` and
        ``false_cue_s``; ``perceived_vehicle`` and ``perceived_platform``,
        shape (n, 6).
    """
    vehicle_perceived = perceived(vehicle, dt)
    platform_perceived = perceived(platform, dt)
    axes = []
    for axis in range(6):
        v, p = vehicle_perceived[:, axis], platform_perceived[:, axis]
        metrics = agreement(v, p, dt, SIGNAL_FLOOR[axis])
        metrics['rms_error'] = float(np.sqrt(np.mean((p - v) ** 2)))
        metrics['false_cue_s'] = false_cue_time(v, p, THRESHOLDS[axis], dt)
        axes.append(metrics)
    result = {'axes': axes, 'perceived_vehicle': vehicle_perceived,
              'perceived_platform': platform_perceived}
    for key, columns in (('force', slice(0, 3)), ('rotation', slice(3, 6))):
        group = _group(vehicle_perceived[:, columns], platform_perceived[:, columns], dt,
                       min(SIGNAL_FLOOR[columns]))
        group['false_cue_s'] = sum(metrics['false_cue_s'] for metrics in axes[columns])
        result[key] = group
    return result
