"""The design settings at another control rate, scaled from those made for 1 kHz.

The experiments, ``G_D``, the fixed filters of the 2-DOF structure and the
tracking spec were chosen at 1 kHz.  At a rate ``f`` the loop's delay (one
period between sample and command) grows by ``1 kHz / f``, so what is a
frequency of the loop scales by ``s = f / 1 kHz`` and what is a time stays:
the M-sequence chip stays 8 ms long (the same excitation spectrum), the
spec's Welch segment keeps its length in seconds (the same bins), and
``G_D``, the sensor filter, the feed-forward pole and the spec's band move
by ``s``.  ``W_T`` (its pole at the Nyquist frequency) and ``W_S`` (its
bandwidth searched) follow from the data at any rate.
"""

import dataclasses

from hinf_accel import two_dof
from hinf_accel.design import PLATFORM_DESIGN_OPTIONS
from hinf_accel.iteration import DEFAULT_SPEC
from hinf_accel.platform_iteration import ExperimentSettings

#: The rate the settings were made for [Hz].
REFERENCE_RATE = 1000.0

#: The feed-forward filter's extra pole at the reference rate [rad/s].
REFERENCE_FEEDFORWARD = 10.0 * two_dof.DESIRED_BANDWIDTH


def rate_scale(rate):
    """``s = rate / 1 kHz``, at most 1 (faster rates keep the 1 kHz settings).

    Raises
    ------
    ValueError
        If ``rate`` is not positive.
    """
    if not rate > 0.0:
        raise ValueError(f'rate must be positive, got {rate}')
    return min(1.0, float(rate) / REFERENCE_RATE)


def scaled_settings(rate, settings=ExperimentSettings(), spec=DEFAULT_SPEC,
                    options=PLATFORM_DESIGN_OPTIONS):
    """Experiments, spec and design options for ``rate`` [Hz].

    Parameters
    ----------
    rate : float
        Control rate [Hz].
    settings : hinf_accel.platform_iteration.ExperimentSettings, optional
    spec : hinf_accel.iteration.IterationSpec, optional
    options : hinf_accel.design.DesignOptions, optional
        Those of 1 kHz.

    Returns
    -------
    tuple of (ExperimentSettings, IterationSpec, DesignOptions)
        Unchanged at 1 kHz and above.

    Examples
    --------
    >>> settings, spec, options = scaled_settings(500.0)
    >>> settings.hold_samples, spec.band, options.desired_bandwidth
    (4, (1.0, 75.0), 50.0)
    """
    scale = rate_scale(rate)
    if scale == 1.0:
        return settings, spec, options
    chip = settings.hold_samples / REFERENCE_RATE
    settings = dataclasses.replace(settings, hold_samples=max(1, int(round(chip * rate))))
    spec = dataclasses.replace(spec, band=(spec.band[0], spec.band[1] * scale))
    feedforward = options.feedforward_frequency or REFERENCE_FEEDFORWARD
    options = dataclasses.replace(options, desired_bandwidth=options.desired_bandwidth * scale,
                                  filter_pole=options.filter_pole * scale,
                                  feedforward_frequency=feedforward * scale)
    return settings, spec, options
