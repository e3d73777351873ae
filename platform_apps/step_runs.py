"""Heave acceleration steps from rest, centred on home: the runs of the seed's Figures 6, 7, 10."""

from dataclasses import dataclass

import numpy as np

from parallel_platform.control_config import build_controller, load_default_dynamic_control_config
from parallel_platform.lockstep import run_closed_loop
from parallel_platform.model import load_default_platform
from parallel_platform.simulator import load_default_simulator_config, PlatformSimulator
from parallel_platform.trajectories import vertical_acceleration_steps

FIGURE6_LEVELS = (10.0, -10.0)      # m/s^2
FIGURE6_DURATIONS = (0.1, 0.1)      # s
FIGURE7_LEVELS = (5.0, -5.0)
FIGURE7_DURATIONS = (0.2, 0.2)
REST_BEFORE = 0.3                   # s at rest under control before the first step
REST_AFTER = 0.5                    # s holding after the last step


@dataclass(frozen=True)
class ExperimentSetup:
    """What every experiment runs on.

    Attributes
    ----------
    platform : parallel_platform.model.PlatformModel
    simulator_config : parallel_platform.simulator.SimulatorConfig
    control_config : parallel_platform.control_config.DynamicControlConfig
    """

    platform: object
    simulator_config: object
    control_config: object

    @classmethod
    def default(cls):
        """The YAML files in ``config/``."""
        return cls(load_default_platform(), load_default_simulator_config(),
                   load_default_dynamic_control_config())


def centred_start(platform, levels, durations):
    """Start below home by half the travel of the acceleration steps."""
    velocity, height = 0.0, 0.0
    for level, duration in zip(levels, durations):
        height += velocity * duration + 0.5 * level * duration ** 2
        velocity += level * duration
    return platform.home_position - np.array([0.0, 0.0, 0.5 * height])


def run_step_experiment(setup, levels, durations, kind):
    """One heave acceleration-step run from rest; returns (record, start index, simulator)."""
    rate = setup.control_config.rate
    start = centred_start(setup.platform, levels, durations)
    reference = vertical_acceleration_steps(levels, durations, rate, start,
                                            rest_before=REST_BEFORE, rest_after=REST_AFTER)
    simulator = PlatformSimulator(setup.platform, setup.simulator_config, position=start)
    controller = build_controller(setup.platform, setup.control_config, kind)
    record = run_closed_loop(simulator, controller, reference)
    return record, int(round(REST_BEFORE * rate)), simulator
