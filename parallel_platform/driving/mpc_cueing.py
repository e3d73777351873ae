"""Model-predictive motion cueing: perceived motion optimised over a horizon, washout fallback."""

import math
import time

import numpy as np
import pinocchio as pin

from parallel_platform.config import ConfigError
from parallel_platform.control import DesiredState
from parallel_platform.driving.cueing import (check_excursion_box, ClassicalWashout,
                                              platform_reference)
from parallel_platform.driving.mpc_channels import (admissible_acceleration, Channel,
                                                    Coordinate, Perception)
from parallel_platform.driving.vestibular import CANAL, OTOLITH
from parallel_platform.kinematics import KinematicsError, PlatformKinematics

#: The MPC's coordinates, in the order of its acceleration vector: translation,
#: the tilt parts of roll and pitch, yaw.
COORDINATES = ('surge', 'sway', 'heave', 'roll_tilt', 'pitch_tilt', 'yaw')
#: Channels: name and the indices of their coordinates in COORDINATES.
CHANNELS = (('surge_pitch', (0, 4)), ('sway_roll', (1, 3)), ('heave', (2,)), ('yaw', (5,)))
#: Plan instants [cueing periods ahead] whose poses are checked by inverse kinematics.
CHECKED_PLAN_STEPS = (1, 10, 50)


class SolverFailure(RuntimeError):
    """A QP solve that returned no usable solution."""


def daqp_solver():
    """The QP solver chosen by ``bench/bench_mpc_cueing.py``: DAQP, warm-started.

    Returns
    -------
    callable
        ``solve(hessian, gradient, matrix, upper, lower_bounds, upper_bounds,
        start) -> solution``, raising :class:`SolverFailure`.
    """
    import daqp

    def solve(hessian, gradient, matrix, upper, lower_bounds, upper_bounds, start):
        upper_all = np.concatenate([upper_bounds, upper])
        lower_all = np.concatenate([lower_bounds, np.full(len(upper), -1e30)])
        sense = np.zeros(len(upper_all), dtype=np.int32)
        solution, _, exit_flag, _ = daqp.solve(hessian, gradient, matrix, upper_all,
                                               lower_all, sense, primal_start=start)
        if exit_flag < 1 or not np.all(np.isfinite(solution)):
            raise SolverFailure(f'DAQP exit flag {exit_flag}')
        return np.asarray(solution)

    return solve


class MpcCueing:
    """Model-predictive cueing of perceived specific force and rotation, in four channels.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    config : parallel_platform.driving.cueing_config.MpcConfig
    washout_config : parallel_platform.driving.cueing_config.CueingConfig
        The classical washout it runs beside itself: the roll and pitch
        rotation (rate) parts come from it, and it is the fallback.
    period : float
        Step period [s] (the control period); the cueing period must be a
        whole number of them.
    solver : callable, optional
        As :func:`daqp_solver` returns (the default).

    Raises
    ------
    parallel_platform.config.ConfigError
        If the box does not pass the inverse-kinematics checks at its
        corners, or leaves no room for tilt beside the washout's rotation.

    Notes
    -----
    Channels (decoupled as the linearised physics is: surge-pitch and
    sway-roll couple only through tilt coordination): surge with the pitch
    tilt, sway with the roll tilt, heave, yaw. Each is a linear model of
    double integrators (accelerations held over a cueing period) and the
    vestibular models of its perceived outputs: the otolith on ``a_x - g
    pitch`` (``a_y + g roll``, ``a_z``), the canals on the tilt and yaw
    rates. The cost is the perceived error against the vehicle's perceived
    signals plus a pull to neutral; constraints: the pose box, speeds, the
    tilt-rate limit, accelerations and the braking chord ``|q + (v_max /
    a_max) q'| <= box`` (so that the platform can always stop inside its
    box), softened by one slack per channel. The reference is the
    vehicle's signal held over the horizon (live) or its future (preview,
    :meth:`step` with ``future``). The roll and pitch rotation parts are
    the washout's rate channel, unchanged, bounded by its guarantee.

    A solve that fails, is made late (``fault``) or misses ``deadline``
    plays the shifted previous plan; after ``misses_before_fade`` misses in
    a row the output fades to a critically damped tracker of the washout
    over ``fade_time``, and back once solves succeed again. Whatever the
    source, every period's accelerations pass a safety filter
    (:func:`parallel_platform.driving.mpc_channels.admissible_acceleration`),
    and the pose, twist and acceleration are integrated from them, so they
    are consistent and stay in the box at every sample.
    """

    def __init__(self, platform, config, washout_config, period, solver=None):
        self.platform = platform
        self.config = config
        self.period = float(period)
        self.washout = ClassicalWashout(platform, washout_config, period)
        self.gravity = self.washout.gravity
        self.kinematics = PlatformKinematics(platform)
        self.cueing_period = 1.0 / config.rate_hz
        substeps = self.cueing_period / self.period
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ConfigError(f'cueing.mpc_presets.{config.name}.rate_hz: the cueing period '
                              f'{self.cueing_period} s is not a whole number of control periods '
                              f'of {self.period} s')
        self.substeps = int(round(substeps))
        self.steps_ahead = int(round(config.horizon_s * config.rate_hz))
        rotation_part = self.washout.bounds[3:5].copy()
        if washout_config.tilt.enabled:
            rotation_part -= washout_config.tilt.max_tilt
        tilt_box = config.rotation_box[:2] - rotation_part
        name = f'cueing.mpc_presets.{config.name}'
        if np.any(tilt_box <= 0.0):
            raise ConfigError(f'{name}.box.rotation_deg: no room for tilt beside the washout '
                              f'rotation part ({np.degrees(rotation_part).round(2).tolist()} deg)')
        check_excursion_box(self.kinematics, np.concatenate([config.translation_box,
                                                             config.rotation_box]),
                            config.workspace, name)
        self.coordinates = (
            [Coordinate(COORDINATES[axis], config.translation_box[axis],
                        config.max_velocity[axis], config.max_acceleration[axis])
             for axis in range(3)]
            + [Coordinate(COORDINATES[3 + axis], tilt_box[axis], config.tilt_rate_limit,
                          config.tilt_max_acceleration) for axis in range(2)]
            + [Coordinate('yaw', config.rotation_box[2], config.yaw_max_velocity,
                          config.yaw_max_acceleration)])
        self.live_channels = self._build_channels(config.weights.trust_time)
        self._preview_channels = None
        self.channels = self.live_channels
        self.solve = solver or daqp_solver()
        self.fault = None
        self.reset()

    @property
    def preview_channels(self):
        """The channels with the reference trusted over the whole horizon (built on first use)."""
        if self._preview_channels is None:
            self._preview_channels = self._build_channels(np.full(4, math.inf))
        return self._preview_channels

    def _build_channels(self, trust_time):
        config, g = self.config, self.gravity
        weights = config.weights
        h, steps = self.cueing_period, self.steps_ahead

        def channel(name, indices, perceptions):
            trust = trust_time[[entry[0] for entry in CHANNELS].index(name)]
            coordinates = [self.coordinates[index] for index in indices]
            return Channel(name, coordinates, perceptions, h, steps,
                           [weights.position[index] for index in indices],
                           [weights.velocity[index] for index in indices],
                           [weights.acceleration[index] for index in indices], trust)

        force, rotation = weights.specific_force, weights.rotation
        return [
            channel('surge_pitch', (0, 4), [
                Perception('surge', OTOLITH, (0.0, -g), (0.0, 0.0), (1.0, 0.0), force),
                Perception('pitch', CANAL, (0.0, 0.0), (0.0, 1.0), (0.0, 0.0), rotation)]),
            channel('sway_roll', (1, 3), [
                Perception('sway', OTOLITH, (0.0, g), (0.0, 0.0), (1.0, 0.0), force),
                Perception('roll', CANAL, (0.0, 0.0), (0.0, 1.0), (0.0, 0.0), rotation)]),
            channel('heave', (2,), [Perception('heave', OTOLITH, (0.0,), (0.0,), (1.0,),
                                               force)]),
            channel('yaw', (5,), [Perception('yaw', CANAL, (0.0,), (1.0,), (0.0,),
                                             rotation)])]

    def reset(self):
        """Neutral: home at rest, every model state zero, no plan, no fallback."""
        self.washout.reset()
        self._position = np.zeros(6)
        self._velocity = np.zeros(6)
        self._acceleration = np.zeros(6)
        self._states = [np.zeros(channel.state_size) for channel in self.channels]
        self._references = [[np.zeros(channel.reference_state_size(index))
                             for index in range(len(channel.perceptions))]
                            for channel in self.channels]
        self._solutions = [None] * len(self.channels)
        self._plan = None
        self._plan_index = 0
        self.fade_weight = 0.0
        self.misses = 0
        self.successes = 0
        self.steps = 0
        self.samples = 0
        self.counters = {'solves': 0, 'failed': 0, 'late': 0, 'pose_rejected': 0,
                         'shifted_plan': 0, 'fallback_samples': 0, 'filtered': 0}
        self.solve_times = []
        self.input_limited_steps = 0
        self.tilt_rate_limited_steps = 0
        self.smallest_crank_margin = math.inf

    def neutral_state(self):
        """The home pose at rest, as a ``DesiredState``."""
        return DesiredState(self.platform.home_position.copy(), np.eye(3))

    # -- one step ------------------------------------------------------------------------------

    def step(self, specific_force, angular_velocity, future=None):
        """Advance one control period and return the platform reference for its start.

        Parameters
        ----------
        specific_force, angular_velocity : array_like, shape (3,)
            Vehicle motion now, as :meth:`ClassicalWashout.step` takes it.
        future : numpy.ndarray, shape (m, 6), optional
            Preview: the vehicle's specific force and angular velocity at
            this instant and every cueing period after it (``m`` >= 1; the
            horizon beyond ``m`` holds the last row). Without it the
            current motion is held over the horizon.

        Returns
        -------
        parallel_platform.control.DesiredState
            Base frame, pose, twist and acceleration consistent as the
            washout's are.
        """
        specific_force = np.asarray(specific_force, dtype=float).reshape(3)
        angular_velocity = np.asarray(angular_velocity, dtype=float).reshape(3)
        if not (np.all(np.isfinite(specific_force)) and np.all(np.isfinite(angular_velocity))):
            raise ValueError('vehicle motion contains a non-finite number')
        self.washout.step(specific_force, angular_velocity)
        parts = self.washout.parts
        if self.steps % self.substeps == 0:
            self._cueing_sample(specific_force, angular_velocity, parts, future)
        reference = self._reference(parts)
        dt = self.period
        self._position += self._velocity * dt + 0.5 * self._acceleration * dt * dt
        self._velocity += self._acceleration * dt
        self.steps += 1
        return reference

    def step_motion(self, motion, future=None):
        """:meth:`step` with a :class:`parallel_platform.driving.motion.VehicleMotion`."""
        return self.step(motion.specific_force, motion.angular_velocity, future)

    def _external(self, force, rate, parts):
        """Per channel and perception, the external signal the platform's part must match."""
        g = self.gravity
        rotation, rotation_rate = parts.coordinates[3:5], parts.rates[3:5]
        return [[force[..., 0] + g * rotation[1], rate[..., 1] - rotation_rate[1]],
                [force[..., 1] - g * rotation[0], rate[..., 0] - rotation_rate[0]],
                [force[..., 2] - g], [rate[..., 2]]]

    def _cueing_sample(self, force, rate, parts, future):
        self.samples += 1
        for state, (_, indices) in zip(self._states, CHANNELS):
            for offset, index in enumerate(indices):
                state[2 * offset] = self._position[index]
                state[2 * offset + 1] = self._velocity[index]
        now = self._external(force, rate, parts)
        if future is None:
            self.channels = self.live_channels
            horizon = [[np.atleast_1d(value) for value in values] for values in now]
        else:
            self.channels = self.preview_channels
            rows = np.asarray(future, dtype=float)
            index = np.minimum(np.arange(self.steps_ahead), len(rows) - 1)
            horizon = self._external(rows[index, :3], rows[index, 3:], parts)
        fault = self.fault(self.samples - 1) if self.fault is not None else None
        started = time.perf_counter()
        plan, solutions = None, []
        try:
            if fault == 'fail':
                raise SolverFailure('injected solver failure')
            for channel, state, references, signals, previous in zip(
                    self.channels, self._states, self._references, horizon, self._solutions):
                qp = channel.qp(state, list(zip(references, signals)))
                solutions.append(self.solve(*qp, previous))
            plan = self._combine(solutions)
            self._check_plan(plan, parts)
        except SolverFailure:
            self.counters['failed'] += 1
            plan = None
        except KinematicsError:
            self.counters['pose_rejected'] += 1
            plan = None
        elapsed = time.perf_counter() - started
        self.counters['solves'] += 1
        self.solve_times.append(elapsed)
        if plan is not None and (fault == 'late' or elapsed > self.config.deadline):
            self.counters['late'] += 1
            plan = None
        if plan is not None:
            self._plan, self._plan_index = plan, 0
            self._solutions = solutions
            self.misses, self.successes = 0, self.successes + 1
        else:
            self._plan_index += 1
            self.misses += 1
            if self.misses >= self.config.fallback.misses_before_fade:
                self.successes = 0        # a single late solve does not restart the recovery
            self.counters['shifted_plan'] += 1
        self._acceleration = self._filtered(self._blended(parts), parts)
        for channel_index, (channel, (_, indices)) in enumerate(zip(self.channels, CHANNELS)):
            self._states[channel_index] = channel.advance(self._states[channel_index],
                                                          self._acceleration[list(indices)])
            for number, value in enumerate(now[channel_index]):
                self._references[channel_index][number] = channel._reference_maps[
                    number].advance(self._references[channel_index][number], float(value))

    def _combine(self, solutions):
        plan = np.zeros((self.steps_ahead, 6))
        for channel, solution, (_, indices) in zip(self.channels, solutions, CHANNELS):
            plan[:, list(indices)] = channel.plan(solution)
        return plan

    def _check_plan(self, plan, parts):
        """Raise KinematicsError unless the planned poses are inside the crank limits."""
        h = self.cueing_period
        lower, upper = self.platform.actuator.angle_limits
        margin = self.config.workspace.crank_angle_margin
        for k in CHECKED_PLAN_STEPS:
            # q_k = q_0 + k h v_0 + h^2 sum_{j<k} (k - j - 1/2) a_j (accelerations held)
            weights = (k - np.arange(k) - 0.5) * h * h
            position = self._position + k * h * self._velocity + weights @ plan[:k]
            angles = self._angles(position, parts)
            if np.any(angles < lower + margin) or np.any(angles > upper - margin):
                raise KinematicsError(f'planned pose {k} periods ahead within the '
                                      'crank-angle margin')

    def _angles(self, position, parts):
        euler = np.array([position[3] + parts.coordinates[3], position[4] + parts.coordinates[4],
                          position[5]])
        return self.kinematics.crank_angles(self.platform.home_position + position[:3],
                                            pin.rpy.rpyToMatrix(*euler))

    def _blended(self, parts):
        """The period's wanted accelerations: plan, washout tracker, or a blend of the two."""
        plan = self._plan
        if plan is not None and self._plan_index < len(plan):
            planned = plan[self._plan_index]
        else:
            planned = np.zeros(6)        # plan exhausted: the safety filter brakes
        fallback = self.config.fallback
        rate = self.cueing_period / fallback.fade_time
        if self.misses >= fallback.misses_before_fade:
            self.fade_weight = min(1.0, self.fade_weight + rate)
        elif self.misses == 0 and self.successes >= fallback.recover_after:
            self.fade_weight = max(0.0, self.fade_weight - rate)
        if self.fade_weight == 0.0:
            return planned
        self.counters['fallback_samples'] += 1
        target = np.concatenate([parts.coordinates[:3], parts.tilt, parts.coordinates[5:]])
        target_rate = np.concatenate([parts.rates[:3], parts.tilt_rate, parts.rates[5:]])
        target_acceleration = np.concatenate([parts.accelerations[:3], parts.tilt_acceleration,
                                              parts.accelerations[5:]])
        omega = fallback.tracking_frequency
        tracker = (target_acceleration + omega ** 2 * (target - self._position)
                   + 2.0 * omega * (target_rate - self._velocity))
        return (1.0 - self.fade_weight) * planned + self.fade_weight * tracker

    def _filtered(self, wanted, parts):
        result = np.empty(6)
        for index, coordinate in enumerate(self.coordinates):
            low, high = admissible_acceleration(self._position[index], self._velocity[index],
                                                coordinate, self.cueing_period)
            result[index] = min(max(wanted[index], low), high)
            if abs(result[index] - wanted[index]) > 1e-9 * max(1.0, abs(wanted[index])):
                self.counters['filtered'] += 1
                if index in (3, 4):
                    self.tilt_rate_limited_steps += 1
                else:
                    self.input_limited_steps += 1
        return result

    def _reference(self, parts):
        coordinates = self._position.copy()
        rates = self._velocity.copy()
        accelerations = self._acceleration.copy()
        coordinates[3:5] += parts.coordinates[3:5]
        rates[3:5] += parts.rates[3:5]
        accelerations[3:5] += parts.accelerations[3:5]
        reference, margin = platform_reference(self.platform, self.kinematics, coordinates,
                                               rates, accelerations, 'MPC cueing')
        self.smallest_crank_margin = min(self.smallest_crank_margin, margin)
        return reference

    @property
    def tilt_rates(self):
        """Current tilt-part rates ``[roll, pitch]`` [rad/s]."""
        return self._velocity[3:5].copy()

    @property
    def coordinates_now(self):
        """Current MPC coordinates ``(position, velocity)``, each shape (6,) (tilt parts only)."""
        return self._position.copy(), self._velocity.copy()
