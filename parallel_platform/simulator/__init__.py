"""The simulated platform (the default "hardware") and its configuration.

:class:`PlatformSimulator` integrates the closed-chain rigid dynamics plus a
compliant transmission, friction, torque limits, delay, encoders and an IMU;
``config/simulator.yaml`` configures it.
"""

from parallel_platform.simulator.config import (FrictionConfig, ImuConfig, JointFriction,
                                                load_default_simulator_config,
                                                load_simulator_config, simulator_config_from_dict,
                                                SimulatorConfig, TransmissionConfig)
from parallel_platform.simulator.platform import CONSTRAINT_CHECK_INTERVAL, PlatformSimulator
from parallel_platform.simulator.records import EnergyBalance, ImuSample, LinearizedPlant, Mode

__all__ = [
    'CONSTRAINT_CHECK_INTERVAL', 'EnergyBalance', 'FrictionConfig', 'ImuConfig', 'ImuSample',
    'JointFriction', 'LinearizedPlant', 'load_default_simulator_config', 'load_simulator_config',
    'Mode', 'PlatformSimulator', 'simulator_config_from_dict', 'SimulatorConfig',
    'TransmissionConfig',
]
