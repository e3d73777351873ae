"""Stability of the compensated loop of a design file: poles and margins, as a table.

``python -m platform_apps.loop_stability [--design PATH]`` linearises the
simulated platform at the design's rate with its compensators in the loop
(`hinf_accel.full_loop`) and prints the spectral radius, the per-loop gain and
phase margins and the disk margins.
"""

import argparse
import dataclasses
from pathlib import Path
import sys

import numpy as np

from hinf_accel import full_loop
from hinf_accel.design_file import default_design_path, DesignFileError, load_design
from hinf_accel.platform_plant import SimulatedPlatformPlant
from parallel_platform.control_config import load_default_dynamic_control_config
from parallel_platform.model import AXIS_NAMES
from parallel_platform.simulator import load_default_simulator_config


def plant_at_rate(rate):
    """The simulated platform with controller, encoders and IMU at ``rate`` [Hz].

    As ``hinf_design --rate-hz`` runs it: the IMU is sampled once a control
    period; at the configured rate, the configured platform.
    """
    control = load_default_dynamic_control_config()
    if abs(rate - control.rate) < 1e-9 * rate:
        return SimulatedPlatformPlant()
    simulator = load_default_simulator_config()
    simulator = dataclasses.replace(simulator, imu=dataclasses.replace(simulator.imu, rate=rate))
    return SimulatedPlatformPlant(simulator_config=simulator,
                                  control_config=dataclasses.replace(control, rate=rate))


def design_stability(design, plant=None):
    """The linearised loop and its margins for a loaded design.

    Parameters
    ----------
    design : hinf_accel.design_file.DesignFile
    plant : hinf_accel.platform_plant.SimulatedPlatformPlant, optional
        At the design's rate by default (`plant_at_rate`).

    Returns
    -------
    tuple of (hinf_accel.full_loop.FullLoop, hinf_accel.full_loop.LoopMargins)
    """
    plant = plant or plant_at_rate(1.0 / design.dt)
    parts = full_loop.loop_parts(plant)
    stages = [[stage.discrete for stage in chain] for chain in design.axes]
    return full_loop.assemble(parts, stages), full_loop.loop_margins(parts, stages)


def stability_table(loop, margins, rate, designed=None):
    """Markdown table of the margins and a line on the poles.

    Parameters
    ----------
    loop : hinf_accel.full_loop.FullLoop
    margins : hinf_accel.full_loop.LoopMargins
    rate : float
        Control rate [Hz], for the heading.
    designed : sequence of bool, optional
        Per axis, whether it has a compensator (those without say so).

    Returns
    -------
    str
    """
    lines = ['| axis (the others closed) | gain margin | phase margin | crossover [rad/s] '
             '| disk margin |', '| --- | ---: | ---: | ---: | ---: |']
    for index, name in enumerate(AXIS_NAMES):
        if designed is not None and not designed[index]:
            lines.append(f'| {name} | no compensator | | | |')
            continue
        gain = margins.gain_margin[index]
        lines.append(f'| {name} | {gain:.2f} ({20.0 * np.log10(gain):.1f} dB) '
                     f'| {margins.phase_margin[index]:.1f} deg '
                     f'| {margins.crossover_frequency[index]:.0f} '
                     f'| {margins.disk_margin[index]:.3f} |')
    lines.append(f'| all six at once (disk, AB13MD) | {margins.coupled_disk_gain_margin:.2f} dB '
                 f'| {margins.coupled_disk_phase_margin:.1f} deg | '
                 f'| {margins.coupled_disk_margin:.3f} |')
    poles = loop.poles
    nonzero = poles[np.abs(poles) > 1e-12].astype(complex)
    continuous = np.log(nonzero) * rate
    lines.append('')
    lines.append(f'At {rate:g} Hz: {loop.loop_states} states, spectral radius '
                 f'{loop.spectral_radius:.5f}, slowest decay {-continuous.real.max():.2f} 1/s.')
    return '\n'.join(lines)


def main(argv=None):
    """Print the stability table of a design file; exit 1 if its loop is unstable."""
    parser = argparse.ArgumentParser(prog='loop_stability', description=__doc__.splitlines()[0])
    parser.add_argument('--design', type=Path, default=None,
                        help='design file (default: config/acceleration_feedback.yaml)')
    arguments = parser.parse_args(argv)
    path = arguments.design or default_design_path()
    try:
        design = load_design(path)
    except (OSError, DesignFileError) as error:
        print(f'loop_stability: {error}', file=sys.stderr)
        return 2
    loop, margins = design_stability(design)
    print(stability_table(loop, margins, 1.0 / design.dt, [bool(chain) for chain in design.axes]))
    return 0 if loop.spectral_radius < 1.0 else 1


if __name__ == '__main__':
    sys.exit(main())
