"""The one lockstep runner: a controller and the simulator in one process, period by period.

Timing of one control period ``k`` (the simulator rate a whole multiple of
the control rate): the encoders are read at ``t_k``; the controller computes
the motor torques from them and the reference at ``t_k``; the torques go to
the simulator (acting from ``t_k`` plus its actuation delay), which
integrates to ``t_{k+1}``; its first step evaluates the acceleration at
``t_k``, and the IMU sample of ``t_k`` is the latest at the end of the period.
"""

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from parallel_platform.measurement import imu_acceleration_in_base
from parallel_platform.trajectories import check_trajectory


def control_substeps(period, simulator_rate):
    """Simulator steps per control period.

    Parameters
    ----------
    period : float
        Control period [s].
    simulator_rate : float
        Simulator step rate [Hz].

    Raises
    ------
    ValueError
        If the simulator rate is not a whole multiple (at least 1) of the control rate.
    """
    substeps = period * simulator_rate
    if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
        raise ValueError(f'simulator rate {simulator_rate} Hz is not a multiple of '
                         f'the control rate {1.0 / period} Hz')
    return int(round(substeps))


@dataclass(frozen=True)
class PeriodOutcome:
    """What one control period of the simulator gave.

    Attributes
    ----------
    true_acceleration : numpy.ndarray, shape (6,)
        The simulator's classical endplate acceleration at ``t_k`` under the
        torque acting from ``t_k``, base-frame axes [m/s^2, rad/s^2].
    applied_torques : numpy.ndarray, shape (6,)
        Torques acting on the motors during the period's first step [N m].
    imu : parallel_platform.simulator.ImuSample
        The latest IMU sample at the end of the period.
    """

    true_acceleration: np.ndarray
    applied_torques: np.ndarray
    imu: object


class LockstepHook(Protocol):
    """What runs online around the controller in `run_lockstep`."""

    def desired(self, index, angles):
        """The controller's reference (`DesiredState`) for period ``index``.

        Called with the encoder angles just read; may read (never change)
        the simulator, e.g. to record its true state.
        """

    def observe(self, index, output, outcome):
        """After the period: the controller's `ControlOutput` and the `PeriodOutcome`."""


def run_lockstep(simulator, controller, periods, hook):
    """Run ``periods`` control periods of a controller against the simulator.

    Parameters
    ----------
    simulator : parallel_platform.simulator.PlatformSimulator
        Its current state is the start.
    controller : parallel_platform.control.ResolvedAccelerationController or JointPDController
        Anything with ``period`` and ``update(angles, DesiredState) -> ControlOutput``.
    periods : int
        Number of control periods.
    hook : LockstepHook
        The online part: the reference of each period (e.g. a sampled
        trajectory, or a compensator and an integrator), and what is recorded.

    Raises
    ------
    ValueError
        If the simulator rate is not a multiple of the control rate.
    """
    substeps = control_substeps(controller.period, simulator.config.rate)
    for index in range(periods):
        angles = simulator.encoder_angles()
        output = controller.update(angles, hook.desired(index, angles))
        simulator.command(output.actuator_torques)
        simulator.step()
        acceleration = simulator.acceleration.copy()
        applied = simulator.applied_torques.copy()
        for _ in range(substeps - 1):
            simulator.step()
        hook.observe(index, output, PeriodOutcome(acceleration, applied, simulator.imu_sample()))


@dataclass(frozen=True)
class ClosedLoopRecord:
    """Time series of one closed-loop run, one row per control period.

    Poses are base frame; twists ``[v, w]`` and accelerations ``[dv/dt, dw/dt]``
    base-frame axes (README, "Conventions").

    Attributes
    ----------
    time : numpy.ndarray, shape (n,)
        Control instants ``t_k`` [s].
    reference_position, reference_rotation, reference_twist, reference_acceleration
        The reference at ``t_k``: (n, 3), (n, 3, 3), (n, 6), (n, 6).
    measured_angles : numpy.ndarray, shape (n, 6)
        Encoder angles read at ``t_k`` [rad].
    crank_angles : numpy.ndarray, shape (n, 6)
        True crank angles at ``t_k`` [rad].
    fk_position, fk_rotation, fk_twist
        The controller's forward-kinematics pose and eq. 2 twist at ``t_k``.
    true_position, true_rotation, true_twist
        The simulator's endplate state at ``t_k``.
    true_acceleration : numpy.ndarray, shape (n, 6)
        True classical acceleration at ``t_k``, under the torque acting from ``t_k``.
    imu_time : numpy.ndarray, shape (n,)
        Instant of the latest IMU sample at the end of period ``k`` [s].
    imu_specific_force, imu_angular_velocity : numpy.ndarray, shape (n, 3)
        That sample, sensor frame [m/s^2, rad/s].
    motor_torques : numpy.ndarray, shape (n, 6)
        Torques the controller sent (after its limit) [N m].
    applied_torques : numpy.ndarray, shape (n, 6)
        Torques acting on the motors during the first step of period ``k`` [N m].
    commanded_acceleration : numpy.ndarray, shape (n, 6)
        x_hat_ddot_E of eq. 3 (zero for the PD controller).
    max_constraint_violation : float
        Largest loop-closure error of the simulator during the run [m].
    """

    time: np.ndarray
    reference_position: np.ndarray
    reference_rotation: np.ndarray
    reference_twist: np.ndarray
    reference_acceleration: np.ndarray
    measured_angles: np.ndarray
    crank_angles: np.ndarray
    fk_position: np.ndarray
    fk_rotation: np.ndarray
    fk_twist: np.ndarray
    true_position: np.ndarray
    true_rotation: np.ndarray
    true_twist: np.ndarray
    true_acceleration: np.ndarray
    imu_time: np.ndarray
    imu_specific_force: np.ndarray
    imu_angular_velocity: np.ndarray
    motor_torques: np.ndarray
    applied_torques: np.ndarray
    commanded_acceleration: np.ndarray
    max_constraint_violation: float

    def imu_acceleration(self, simulator_config, gravity):
        """IMU-measured endplate linear acceleration in the base frame, gravity removed.

        Uses the forward-kinematics orientation, as the real machine must
        (:func:`parallel_platform.measurement.imu_acceleration_in_base`), shape (n, 3) [m/s^2].
        """
        imu = simulator_config.imu
        return imu_acceleration_in_base(self.imu_specific_force, self.imu_angular_velocity,
                                        self.fk_rotation, imu.mounting_rotation, gravity,
                                        imu.mounting_position,
                                        float(self.time[1] - self.time[0]))


class _TrajectoryRecorder:
    """`LockstepHook` following a sampled trajectory and recording a `ClosedLoopRecord`."""

    SIX = ('measured_angles', 'crank_angles', 'fk_twist', 'true_twist', 'true_acceleration',
           'motor_torques', 'applied_torques', 'commanded_acceleration')
    THREE = ('fk_position', 'true_position', 'imu_specific_force', 'imu_angular_velocity')

    def __init__(self, simulator, reference):
        self.simulator = simulator
        self.reference = reference
        count = len(reference)
        self.series = {name: np.zeros((count, 6)) for name in self.SIX}
        self.series.update({name: np.zeros((count, 3)) for name in self.THREE})
        self.series.update({name: np.zeros((count, 3, 3))
                            for name in ('fk_rotation', 'true_rotation')})
        self.series['imu_time'] = np.zeros(count)

    def desired(self, index, angles):
        series, simulator = self.series, self.simulator
        position, rotation = simulator.endplate_pose()
        series['measured_angles'][index] = angles
        series['crank_angles'][index] = simulator.crank_angles()
        series['true_position'][index] = position
        series['true_rotation'][index] = rotation
        series['true_twist'][index] = simulator.endplate_twist()
        return self.reference.state(index)

    def observe(self, index, output, outcome):
        series = self.series
        series['fk_position'][index] = output.position
        series['fk_rotation'][index] = output.rotation
        series['fk_twist'][index] = output.twist
        series['motor_torques'][index] = output.actuator_torques
        series['commanded_acceleration'][index] = output.commanded_acceleration
        series['true_acceleration'][index] = outcome.true_acceleration
        series['applied_torques'][index] = outcome.applied_torques
        series['imu_time'][index] = outcome.imu.time
        series['imu_specific_force'][index] = outcome.imu.specific_force
        series['imu_angular_velocity'][index] = outcome.imu.angular_velocity

    def record(self):
        reference = self.reference
        return ClosedLoopRecord(
            time=reference.time.copy(), reference_position=reference.position.copy(),
            reference_rotation=reference.rotation.copy(), reference_twist=reference.twist.copy(),
            reference_acceleration=reference.acceleration.copy(),
            max_constraint_violation=self.simulator.max_constraint_violation, **self.series)


def run_closed_loop(simulator, controller, reference, reset_controller=True, check=True):
    """Run a controller against the simulator along a sampled reference (`run_lockstep`).

    Parameters
    ----------
    simulator : parallel_platform.simulator.PlatformSimulator
        Its state is the start (usually at rest at the reference's first pose).
    controller : ResolvedAccelerationController or JointPDController
        Anything with ``period``, ``reset(angles, position, rotation)`` and
        ``update(angles, DesiredState) -> ControlOutput``.
    reference : parallel_platform.trajectories.ReferenceTrajectory
        Sampled at the control period.
    reset_controller : bool
        Reset the controller on the first encoder reading (and the
        reference's first pose as the forward-kinematics guess).
    check : bool
        Reject the whole reference first if any sample leaves the workspace
        (`parallel_platform.trajectories.check_trajectory`).

    Returns
    -------
    ClosedLoopRecord

    Raises
    ------
    ValueError
        If the periods do not match or the simulator rate is not a multiple
        of the control rate.
    parallel_platform.control.ReferenceRejected
        If ``check`` and the reference leaves the workspace.
    parallel_platform.kinematics.KinematicsError
        If the controller's forward kinematics fails.
    """
    period = controller.period
    if abs(reference.period - period) > 1e-12:
        raise ValueError(f'reference period {reference.period} s differs from the control '
                         f'period {period} s')
    control_substeps(period, simulator.config.rate)
    if check:
        check_trajectory(simulator.platform, reference)
    if reset_controller:
        controller.reset(simulator.encoder_angles(), reference.position[0],
                         reference.rotation[0])
    recorder = _TrajectoryRecorder(simulator, reference)
    run_lockstep(simulator, controller, len(reference), recorder)
    return recorder.record()
