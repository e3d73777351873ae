"""The simulated platform as the plant ``G`` of section 4: reference in, measured out."""

import copy
import dataclasses

import numpy as np

from hinf_accel.acceleration_loop import (AccelerationLoop, AccelerationLoopSettings,
                                          ANCHOR_FREQUENCY, COMPLEMENT_FREQUENCY,
                                          VelocityCorrectedTare)
from parallel_platform.control import check_reference, DesiredState, pose_error
from parallel_platform.control_config import build_controller, load_default_dynamic_control_config
from parallel_platform.lockstep import control_substeps, run_lockstep
from parallel_platform.measurement import ImuMeasurement
from parallel_platform.model import load_default_platform
from parallel_platform.reference import ReferenceIntegrator, ReferenceIntegratorConfig
from parallel_platform.simulator import load_default_simulator_config, PlatformSimulator


@dataclasses.dataclass(frozen=True)
class PlantSettings:
    """How the simulated platform is wrapped as a plant (see `SimulatedPlatformPlant`, Notes).

    Attributes
    ----------
    anchor_frequency : float
        Natural frequency of the pull of the controller's pose reference
        towards the integral of the user reference, rad/s; 0 disables it.
    complement_frequency : float
        Corner of the compensator's complementary measurement, rad/s (see
        `hinf_accel.acceleration_loop.AccelerationLoopSettings`).
    angular_filter_frequency : float
        Corner of the second-order Butterworth low-pass on the differentiated
        gyro rate, rad/s.
    rest_time : float
        Time at rest under dynamic control before the record starts, s.  The
        accelerometer is tared over its last 80 % (the first 0.2 s hold the
        controller's start-up transient, a few mm/s^2; what remains of it in
        the window is removed by `hinf_accel.acceleration_loop.VelocityCorrectedTare`);
        averaging 800 samples of 0.02 m/s^2 noise leaves about 0.7 mm/s^2 of
        offset, which the complementary measurement keeps out of the pose.
    tare_accelerometer : bool
        Remove the accelerometer offset measured at rest.
    check_workspace : bool
        Reject (raise `parallel_platform.control.ReferenceRejected`) a pose
        reference outside the workspace.
    """

    anchor_frequency: float = ANCHOR_FREQUENCY
    complement_frequency: float = COMPLEMENT_FREQUENCY
    angular_filter_frequency: float = 300.0
    rest_time: float = 1.0
    tare_accelerometer: bool = True
    check_workspace: bool = True


@dataclasses.dataclass(frozen=True)
class PlantRecord:
    """Time series of one `SimulatedPlatformPlant.run_record`, one row per control period.

    Attributes
    ----------
    time : ndarray, shape (n,)
        Control instants ``t_k`` from the start of the record, s.
    reference : ndarray, shape (n, 6)
        User reference acceleration ``r`` [m/s^2, rad/s^2], base-frame axes.
    loop_reference : ndarray, shape (n, 6)
        ``r + alpha``: the reference of the outermost loop (the compensator's,
        or the dynamic controller's without one).
    command : ndarray, shape (n, 6)
        ``u``: acceleration reference of the dynamic controller.
    measured : ndarray, shape (n, 6)
        ``y``: measured acceleration available at ``t_k``.
    loop_measured : ndarray, shape (n, 6)
        ``y'``: the complementary measurement the compensator received
        (`hinf_accel.acceleration_loop.AccelerationLoop`).
    measurement_time : ndarray, shape (n,)
        Instant that ``measured[k]`` describes, s (``t_k - dt`` at 1 kHz).
    fresh : ndarray of bool, shape (n,)
        Freshness flag given with ``measured[k]``.
    true_acceleration : ndarray, shape (n, 6)
        The simulator's true classical endplate acceleration at ``t_k``.
    pose_offset : ndarray, shape (n, 6)
        True endplate pose from home ``[p - p_home, log(R)]`` [m, rad].
    reference_pose_offset : ndarray, shape (n, 6)
        Pose given to the dynamic controller, from home.
    motor_torques : ndarray, shape (n, 6)
        Torques sent [N m].
    accelerometer_offset : ndarray, shape (3,)
        Offset removed by the tare, sensor frame [m/s^2].
    dt : float
        Control period, s.
    """

    time: np.ndarray
    reference: np.ndarray
    loop_reference: np.ndarray
    command: np.ndarray
    measured: np.ndarray
    loop_measured: np.ndarray
    measurement_time: np.ndarray
    fresh: np.ndarray
    true_acceleration: np.ndarray
    pose_offset: np.ndarray
    reference_pose_offset: np.ndarray
    motor_torques: np.ndarray
    accelerometer_offset: np.ndarray
    dt: float


class SimulatedPlatformPlant:
    """The dynamically controlled simulated platform, reference acceleration in, measured out.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel, optional
        ``config/platform.yaml`` by default.
    simulator_config : parallel_platform.simulator.SimulatorConfig, optional
        ``config/simulator.yaml`` by default.
    control_config : parallel_platform.control_config.DynamicControlConfig, optional
        ``config/dynamic_control.yaml`` by default.
    settings : PlantSettings, optional
        Anchor, angular filter, rest and tare.
    start_position, start_rotation : array_like, optional
        Pose at rest at the start of every run (home by default).

    Notes
    -----
    `run` has the interface of `hinf_accel.synthetic.SyntheticPlatform.run`
    (``reference (N, 6) -> measured (N, 6)``, optionally with a compensator
    in the loop), but behind it is the whole dynamically controlled platform
    of the seed's section 3: `parallel_platform.simulator.PlatformSimulator`
    (compliant transmissions, friction, actuation delay, encoder
    quantisation, a noisy, biased IMU) driven in lockstep
    (`parallel_platform.lockstep.run_lockstep`) by the resolved acceleration
    controller of ``config/dynamic_control.yaml``.  No ROS.

    One control period ``k``::

        r_k                          user reference acceleration (row k of `reference`)
        r'_k = r_k + alpha_k         alpha_k: slow anchor, see below
        u_k  = K_hat(r'_k, y'_k)     compensator (u_k = r'_k without one); y' below
        DesiredState(p_k, R_k, v_k, u_k)   u integrated online (ReferenceIntegrator)
        dynamic controller -> motor torques -> simulator over [t_k, t_k+1)
        y_k+1 <- IMU sample of t_k   (what the compensator sees at the next period)

    The measurement ``y`` (`parallel_platform.measurement.ImuMeasurement`):

    * linear axes: the IMU specific force, less the accelerometer offset
      found at rest before the record (a tare, as any real accelerometer
      gets), turned into the base frame with the forward-kinematics
      orientation of the controller (not the simulator's true pose) and
      with gravity removed;
    * angular axes: the gyro rate in the base frame (same orientation),
      differentiated by a backward difference and low-passed by a
      second-order Butterworth filter (`PlantSettings.angular_filter_frequency`,
      300 rad/s: a backward difference of gyro noise of 0.002 rad/s at 1 kHz
      alone is 2.8 rad/s^2 RMS; filtered it is about 0.17 rad/s^2).  The
      filter is part of the plant that identification sees.

    ``y_k`` passed to the compensator at period ``k`` (and returned as
    ``measured[k]``) is the latest IMU sample at that instant, the one of
    ``t_k-1``; the fresh flag is true when it is newer than the one of the
    previous period (always, with the IMU at the control rate).

    Keeping the pose at the reference: the period from ``r'`` to the pose
    reference is `hinf_accel.acceleration_loop.AccelerationLoop`, the one
    the feedback node runs.  The pose given to the dynamic controller is the
    integral of its acceleration reference ``u`` (so that eq. 3's PD terms
    never fight the compensator), and ``alpha`` pulls that integral towards
    the integral of the user reference ``r`` (critically damped at
    `PlantSettings.anchor_frequency`, 0.5 rad/s), added to the compensator's
    reference.  The compensator receives ``y'``: the IMU above
    `PlantSettings.complement_frequency` (5 rad/s), its own command below,
    so that the loop's equilibrium is the reference pose whatever bias the
    tare leaves (with ``y`` alone it is ``b / w^2`` off, 4 mm per mm/s^2).
    Without a compensator ``u = r`` and ``alpha`` is exactly zero, so
    identification records are unaffected; with one, ``alpha`` is the slow
    correction of ``double integral (u - r)``, a few hundredths of a m/s^2
    in the step test.  (The identification excitation is washed out before
    it reaches the plant: `hinf_accel.axis_experiments.washout`.)

    Every run starts from the same state (simulator reset, fresh controller,
    the simulator's seeded noise generator restarted), so runs are
    deterministic.

    Examples
    --------
    >>> import numpy as np
    >>> plant = SimulatedPlatformPlant()
    >>> measured = plant.run(np.zeros((50, 6)))
    >>> measured.shape
    (50, 6)
    """

    def __init__(self, platform=None, simulator_config=None, control_config=None,
                 settings=None, start_position=None, start_rotation=None):
        self.platform = platform or load_default_platform()
        self.simulator_config = simulator_config or load_default_simulator_config()
        self.control_config = control_config or load_default_dynamic_control_config()
        self.settings = settings or PlantSettings()
        self.start_position = (self.platform.home_position.copy() if start_position is None
                               else np.asarray(start_position, dtype=float))
        self.start_rotation = (np.eye(3) if start_rotation is None
                               else np.asarray(start_rotation, dtype=float))
        control_substeps(self.control_config.period, self.simulator_config.rate)
        self._simulator = None

    def __getstate__(self):
        state = dict(self.__dict__)
        state['_simulator'] = None    # Pinocchio models are rebuilt where they are needed
        return state

    @property
    def dt(self):
        """Control period, s."""
        return float(self.control_config.period)

    def simulator(self):
        """The `PlatformSimulator` (built on first use, transmission tuned at home)."""
        if self._simulator is None:
            self._simulator = PlatformSimulator(self.platform, self.simulator_config)
        return self._simulator

    def dominant_mode(self):
        """The simulator's dominant (heave) transmission mode at home (`Mode` or None)."""
        return self.simulator().dominant_mode()

    def with_start(self, position, rotation=None):
        """A copy of this plant that starts every run at rest at another pose."""
        other = copy.copy(self)
        other.start_position = np.asarray(position, dtype=float)
        other.start_rotation = (np.eye(3) if rotation is None
                                else np.asarray(rotation, dtype=float))
        return other

    def run(self, reference, dt=None, compensator=None):
        """Run a reference acceleration record from rest; return the measured acceleration.

        Parameters
        ----------
        reference : array_like, shape (n, 6)
            User reference acceleration per control period [m/s^2, rad/s^2],
            base-frame axes (surge, sway, heave, roll, pitch, yaw).
        dt : float, optional
            Must equal the control period if given.
        compensator : object, optional
            Anything with ``step(reference, measured, measurement_fresh)``
            (an `hinf_accel.compensator.AccelerationCompensator`); called once
            per period, its output is the dynamic controller's acceleration
            reference.

        Returns
        -------
        ndarray, shape (n, 6)
            ``measured``: what the compensator received at each period.

        Raises
        ------
        parallel_platform.control.ReferenceRejected
            If the pose reference leaves the workspace.
        """
        return self.run_record(reference, dt, compensator).measured

    def run_record(self, reference, dt=None, compensator=None):
        """As `run`, returning the whole `PlantRecord`."""
        period = self.dt
        if dt is not None and abs(dt - period) > 1e-12 * period:
            raise ValueError(f'plant runs at dt={period}, asked for {dt}')
        reference = np.atleast_2d(np.asarray(reference, dtype=float))
        if reference.ndim != 2 or reference.shape[1] != 6:
            raise ValueError(f'reference must have shape (n, 6), got {reference.shape}')
        simulator = self.simulator()
        simulator.reset(self.start_position, self.start_rotation)
        controller = build_controller(self.platform, self.control_config)
        controller.reset(simulator.encoder_angles(), self.start_position, self.start_rotation)
        measurement = ImuMeasurement.from_simulator_config(
            self.simulator_config, self.platform.gravity, self.settings.angular_filter_frequency)
        rest = _AtRest(DesiredState(self.start_position, self.start_rotation),
                       VelocityCorrectedTare(measurement, 1.0 / self.simulator_config.imu.rate),
                       self.settings,
                       int(round(self.settings.rest_time / period)))
        run_lockstep(simulator, controller, rest.periods, rest)
        online = _OnlineLoop(self, simulator, measurement, reference, compensator,
                             rest.finish(simulator.time))
        run_lockstep(simulator, controller, len(reference), online)
        return PlantRecord(time=np.arange(len(reference)) * period, reference=reference.copy(),
                           accelerometer_offset=measurement.offset.copy(), dt=period,
                           **online.series)


class _AtRest:
    """`run_lockstep` hook: hold the start pose, tare the accelerometer over the last 80 %."""

    def __init__(self, hold, tare, settings, periods):
        self.hold, self.tare, self.settings, self.periods = hold, tare, settings, periods
        self.measurement = tare.measurement
        self.tare_from = periods // 5
        self.last_time = -np.inf
        self.latest = np.zeros(6)
        self.sample = self.rotation = None

    def desired(self, index, angles):
        return self.hold

    def observe(self, index, output, outcome):
        sample = self.sample = outcome.imu
        self.rotation = output.rotation
        if sample.time > self.last_time:
            self.last_time = sample.time
            if self.settings.tare_accelerometer and index >= self.tare_from:
                self.tare.collect(sample.specific_force, output.rotation, output.position)
            self.latest = self.measurement.update(sample.specific_force, sample.angular_velocity,
                                                  output.rotation)

    def finish(self, now):
        """Apply the tare; the latest measurement, its time from ``now`` [s] and sample time."""
        if self.settings.tare_accelerometer and self.periods:
            self.tare.finish()
            self.latest[:3] = self.measurement.linear(
                self.sample.specific_force, self.sample.angular_velocity, self.rotation)
        return self.latest, self.last_time - now, self.last_time


class _OnlineLoop:
    """`run_lockstep` hook of one record: the user reference integrated, one `AccelerationLoop`.

    Period ``k``: the loop's step on the integrated user reference and ``y_k``
    gives ``u_k`` and the pose reference, checked against the workspace;
    after the period, the IMU sample of ``t_k`` becomes ``y_{k+1}``.
    """

    NAMES = ('loop_reference', 'command', 'measured', 'loop_measured', 'true_acceleration',
             'pose_offset',
             'reference_pose_offset', 'motor_torques')

    def __init__(self, plant, simulator, measurement, reference, compensator, latest):
        self.plant, self.simulator, self.measurement = plant, simulator, measurement
        self.reference, self.compensator = reference, compensator
        self.latest, self.latest_time, self.last_time = latest
        period = plant.dt
        integrator_config = ReferenceIntegratorConfig(period)
        self.user = ReferenceIntegrator(integrator_config, plant.start_position,
                                        plant.start_rotation)
        self.loop = AccelerationLoop(compensator, AccelerationLoopSettings(
            period, plant.settings.anchor_frequency, plant.settings.complement_frequency),
            plant.start_position, plant.start_rotation)
        count = len(reference)
        self.series = {name: np.zeros((count, 6)) for name in self.NAMES}
        self.series['measurement_time'] = np.zeros(count)
        self.series['fresh'] = np.zeros(count, dtype=bool)
        self.fresh = True
        self.start_time = simulator.time

    def desired(self, k, angles):
        plant, series, user, loop = self.plant, self.series, self.user, self.loop
        command = loop.step(user.position, user.rotation, user.twist, self.reference[k],
                            self.latest, self.fresh)
        series['measured'][k] = self.latest
        series['measurement_time'][k] = self.latest_time
        series['fresh'][k] = self.fresh
        series['loop_reference'][k] = loop.loop_reference
        series['loop_measured'][k] = loop.measurement
        series['command'][k] = command
        user.step(self.reference[k])
        desired = loop.desired
        if plant.settings.check_workspace:
            check_reference(plant.platform, desired)
        home = plant.platform.home_position
        series['reference_pose_offset'][k] = pose_error(desired.position, desired.rotation,
                                                        home, np.eye(3))
        position, rotation = self.simulator.endplate_pose()
        series['pose_offset'][k] = pose_error(position, rotation, home, np.eye(3))
        return desired

    def observe(self, k, output, outcome):
        self.series['motor_torques'][k] = output.actuator_torques
        self.series['true_acceleration'][k] = outcome.true_acceleration
        sample = outcome.imu
        self.fresh = sample.time > self.last_time
        if self.fresh:
            self.last_time = sample.time
            self.latest = self.measurement.update(sample.specific_force,
                                                  sample.angular_velocity, output.rotation)
            self.latest_time = sample.time - self.start_time
