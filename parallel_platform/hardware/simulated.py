"""The simulated platform as the loop's hardware: physics on the hardware's own time line."""

import dataclasses

import numpy as np

from parallel_platform.hardware.interface import HardwareInterface, HardwareReading
from parallel_platform.lockstep import control_substeps
from parallel_platform.simulator import load_default_simulator_config, PlatformSimulator


class SimulatedHardware(HardwareInterface):
    """`PlatformSimulator` behind :class:`HardwareInterface`, with a drive's command watchdog.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    period : float
        Control period [s]; the simulator rate must be a whole multiple of its inverse.
    config : parallel_platform.simulator.SimulatorConfig, optional
        ``config/simulator.yaml`` when omitted. Its IMU is sampled once per control period.
    position, rotation : numpy.ndarray, optional
        Start pose of the endplate at rest (home when omitted).
    command_timeout : float
        The simulated drives' own command watchdog while their torque is on (brakes
        released) [s] (see `HardwareInterface`).

    Notes
    -----
    :meth:`read` at ``t_k`` integrates the physics from the previous reading to
    ``t_k`` with the torque last written (acting after the configured actuation
    delay, exactly as `parallel_platform.lockstep.run_lockstep` applies it), then
    reads the encoders and the IMU sample of ``t_{k-1}``, the newest complete one.
    So in lockstep one read-write pair is one period of the offline runner, and in
    real time a torque written before the next period's read acts as the offline
    runner's does; a late write acts from the read after it. After a stall of the
    caller (a read more than one period after the previous), the physics runs the
    missed periods on the last torque, and ``command_timeout`` after the last write
    the drives brake and report ``command_timeout`` until :meth:`reset_fault`.
    """

    def __init__(self, platform, period, config=None, position=None, rotation=None,
                 command_timeout=0.01):
        config = config or load_default_simulator_config()
        config = dataclasses.replace(config, imu=dataclasses.replace(config.imu,
                                                                     rate=1.0 / period))
        self.substeps = control_substeps(period, config.rate)
        self.period = period
        self.command_timeout = float(command_timeout)
        self.simulator = PlatformSimulator(platform, config, position=position,
                                           rotation=rotation)
        self.timestep = self.simulator.timestep
        self.fault = ''
        self.last_write = None
        self.last_imu_time = -np.inf

    def read(self, time):
        simulator = self.simulator
        steps = int(round((time - simulator.time) / self.timestep))
        for _ in range(steps):
            if (not self.fault and self.last_write is not None and not simulator.brake_engaged
                    and simulator.time - self.last_write > self.command_timeout + 1e-12):
                # The drives' fault reaction: torque off, brakes on.
                self.fault = 'command_timeout'
                simulator.command(np.zeros(6))
                simulator.set_brake(True)
            simulator.step()
        sample = simulator.imu_sample()
        imu = None
        if sample is not None and sample.time > self.last_imu_time:
            self.last_imu_time = sample.time
            imu = sample
        velocities = (simulator.motor_velocities if simulator.compliant
                      else simulator.crank_velocities())
        return HardwareReading(simulator.time, simulator.encoder_angles(),
                               np.array(velocities, dtype=float), imu,
                               simulator.applied_torques.copy(), simulator.brake_engaged,
                               self.fault)

    def write(self, torques, brake, time):
        if self.fault:
            return
        simulator = self.simulator
        if bool(brake) != simulator.brake_engaged:
            simulator.set_brake(bool(brake))
        simulator.command(torques)
        self.last_write = time

    def reset_fault(self):
        if self.fault:
            self.fault = ''
            self.last_write = None

    def true_state(self):
        """The simulator's true endplate ``(position, rotation, twist)`` (for evaluation)."""
        position, rotation = self.simulator.endplate_pose()
        return position, rotation, self.simulator.endplate_twist()
