"""The loop's stages, ROS-free: acceleration feedback and dynamic control of one period.

Each is the algorithm of its node (`platform_nodes.acceleration_feedback_node`,
`platform_nodes.dynamics_control_node`) as one call per period with values handed in
memory; the drive stage is `parallel_platform.drive.MotorDrive` itself.
"""

import numpy as np

from hinf_accel.acceleration_loop import (AccelerationLoop, AccelerationLoopSettings,
                                          ANCHOR_FREQUENCY, COMPLEMENT_FREQUENCY,
                                          VelocityCorrectedTare)
from parallel_platform.control import DesiredState
from parallel_platform.kinematics import KinematicsError


class FeedbackStage:
    """The 2-DOF compensator between the reference and the dynamic controller, per period.

    Parameters
    ----------
    compensator : hinf_accel.compensator.AccelerationCompensator
    measurement : parallel_platform.measurement.ImuMeasurement
    period : float
        Control period [s].
    anchor_frequency : float
        Pull of the integrated command towards the reference pose [rad/s] (the
        feedback node's ``anchor_frequency``).
    tare_time, tare_skip : float
        The accelerometer tare: from ``tare_skip`` to ``tare_time`` after the first IMU
        sample the platform is at rest and the reference passes through [s].
    complement_frequency : float
        Below it the compensator sees its own command instead of the IMU [rad/s] (the
        feedback node's ``complement_frequency``).

    Notes
    -----
    As the feedback node and `hinf_accel.platform_plant.SimulatedPlatformPlant` run it:
    the tare is `hinf_accel.acceleration_loop.VelocityCorrectedTare`, the period
    `hinf_accel.acceleration_loop.AccelerationLoop` (anchor, complementary
    measurement, ``u_k = K_hat(r'_k, y'_k)``, ``u_k`` integrated on SE(3) into the pose
    and twist reference of the controller) with ``y`` the newest IMU measurement (base
    frame, the forward-kinematics orientation of its instant).
    """

    def __init__(self, compensator, measurement, period, anchor_frequency=ANCHOR_FREQUENCY,
                 tare_time=1.0, tare_skip=0.2, complement_frequency=COMPLEMENT_FREQUENCY):
        self.compensator = compensator
        self.measurement = measurement
        self.period = period
        self.tare = VelocityCorrectedTare(measurement, period)
        self.loop_settings = AccelerationLoopSettings(period, float(anchor_frequency),
                                                      float(complement_frequency))
        self.tare_time = float(tare_time)
        self.tare_skip = float(tare_skip)
        self.tared = self.tare_time == 0.0
        self.first_imu_time = None
        self.latest = np.zeros(6)
        self.have_measurement = False
        self.loop = None
        self.loop_reference = np.zeros(6)

    def observe(self, sample, rotation, position):
        """Turn a new IMU sample (sensor frame) into the measurement ``y`` (base frame).

        ``rotation`` and ``position`` are the forward-kinematics pose of the sample's
        instant (the tare uses the position's velocity change, see `VelocityCorrectedTare`).
        """
        measurement = self.measurement
        if self.first_imu_time is None:
            self.first_imu_time = sample.time
        since = sample.time - self.first_imu_time
        force, rate = sample.specific_force, sample.angular_velocity
        if not self.tared:
            if since >= self.tare_skip:
                self.tare.collect(force, rotation, position)
            if since + 1e-12 >= self.tare_time - self.period:
                self.tare.finish()
                self.tared = True
                self.latest = measurement.update(force, rate, rotation)
                self.latest[:3] = measurement.linear(force, rate, rotation)
            else:
                self.latest = measurement.update(force, rate, rotation)
        else:
            self.latest = measurement.update(force, rate, rotation)
        self.have_measurement = True
        return self.latest

    def step(self, reference, fresh):
        """The command ``u`` of this period and the controller's reference (`DesiredState`).

        Parameters
        ----------
        reference : DesiredState
            The user reference at this period's instant.
        fresh : bool
            A new IMU sample came in this period.
        """
        if self.loop is None:
            self.loop = AccelerationLoop(self.compensator, self.loop_settings,
                                         reference.position, reference.rotation)
        measured = self.latest if self.tared and self.have_measurement else None
        command = self.loop.step(reference.position, reference.rotation, reference.twist,
                                 reference.acceleration, measured, fresh)
        self.loop_reference = self.loop.loop_reference
        return command, self.loop.desired

    def enable(self):
        """Fade the correction in (bumpless)."""
        self.compensator.enable()

    def disable(self):
        """Fade the correction out: the reference passes through."""
        self.compensator.disable()

    def status(self):
        """``(enabled, blend)`` of the compensator."""
        stages = self.compensator.stages()
        blend = max((getattr(stage, 'blend', 0.0) for stage in stages), default=0.0)
        return any(getattr(stage, 'enabled', False) for stage in stages), float(blend)


class ControlStage:
    """Workspace guard, resolved acceleration control and the forward-kinematics hold.

    Parameters
    ----------
    controller : parallel_platform.control.ResolvedAccelerationController
    guard : parallel_platform.guards.WorkspaceGuard
    kinematics_hold : parallel_platform.guards.ForwardKinematicsHold
    platform : parallel_platform.model.PlatformModel
    initial_position : numpy.ndarray, shape (3,)
        Endplate position at rest at start, the forward-kinematics guess [m].
    """

    def __init__(self, controller, guard, kinematics_hold, platform, initial_position):
        self.controller = controller
        self.guard = guard
        self.kinematics_hold = kinematics_hold
        self.platform = platform
        self.initial_position = np.asarray(initial_position, dtype=float)
        self.started = False
        self.periods_since_last = 1     # periods since the previous step (skips add)
        self.last_output = None
        self.last_desired = None
        self.counters = {'kinematics_failures': 0, 'rejected_references': 0,
                         'clipped_references': 0}
        self.last_error = ''
        # The guard's one-time check of its fast box (3^6 poses through the inverse
        # kinematics, about a second) happens here, at start-up, never in a period.
        self.guard.well_inside(DesiredState(self.initial_position, np.eye(3)))

    def guarded(self, desired):
        """``(reference, clipped, reason)``: the desired state inside the workspace."""
        if self.guard.well_inside(desired):
            guarded, clipped, reason = desired, False, ''
        else:
            guarded, clipped, reason = self.guard.clip_reference(desired)
        if guarded is None:
            # Not a pose at all: hold the last good reference at rest.
            self.counters['rejected_references'] += 1
            held = self.last_desired or DesiredState(self.initial_position, np.eye(3))
            guarded = DesiredState(held.position, held.rotation)
        elif clipped:
            self.counters['clipped_references'] += 1
        if clipped:
            self.last_error = f'reference clipped to the workspace: {reason}'
        else:
            self.last_desired = guarded
        return guarded, clipped, reason

    def step(self, angles, desired):
        """``(output, stop_reason)``: the control output (None: no torque this period).

        ``stop_reason`` is not empty when forward kinematics failed for longer than the
        hold allows: the drive must stop the platform.
        """
        if not self.started:
            self.controller.reset(angles, self.initial_position, np.eye(3))
            self.started = True
        elif self.periods_since_last > 1:
            # After skipped periods the encoders moved over several periods: the backward
            # difference must span them, not one (a velocity n times too large kicks).
            differentiator = self.controller.differentiator
            if differentiator.previous is not None:
                differentiator.previous = angles - (angles - differentiator.previous) \
                    / self.periods_since_last
        self.periods_since_last = 1
        reference, _, _ = self.guarded(desired)
        try:
            output = self.controller.update(angles, reference)
        except KinematicsError as error:
            decision = self.kinematics_hold.update(False, error=str(error))
            self.counters['kinematics_failures'] += 1
            self.last_error = decision.reason
            if decision.request_stop or self.last_output is None:
                return None, decision.reason if decision.request_stop else ''
            return self.last_output, ''
        self.kinematics_hold.update(True, output)
        self.last_output = output
        return output, ''
