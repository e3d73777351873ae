"""How the drive stops: the stop servo in joint space, braking in place, the holding torque."""

import math

import numpy as np

from parallel_platform.drive.limits import NUMBER_OF_ACTUATORS
from parallel_platform.drive.state import DriveState
from parallel_platform.kinematics import KinematicsError, solve

#: Round-off allowance on time comparisons [s]: a message exactly one timeout old is fresh.
TIME_EPSILON = 1e-9


class StoppingDrive:
    """The stopping half of :class:`parallel_platform.drive.supervisor.MotorDrive`.

    The controlled stop to the park pose and the emergency stop (the stop
    reference and the computed-torque servo that follows it), braking where
    the platform is, and what they share with the supervision of the enabled
    state: the input freshness, the latched fault, forward kinematics of the
    measured angles and the holding torque. MotorDrive, its only subclass,
    sets up the state these methods use (its ``__init__``) and decides when to
    stop; its class notes describe the stops.
    """

    # -- the timing of a stop ----------------------------------------------------------------

    @property
    def settling_time(self):
        """Settling allowance of the stop servo after its reference: ``4 / omega_n`` [s]."""
        return 4.0 / self.limits.stop_natural_frequency

    def deceleration_bound(self, lower=True):
        """Longest deceleration phase of a stop [s] (see :attr:`deceleration_phase_end`).

        ``velocity_limit`` over the stop's deceleration (``stop_deceleration``
        when lowering, ``emergency_deceleration`` otherwise) plus
        :attr:`settling_time`.
        """
        limits = self.limits
        rate = limits.stop_deceleration if lower else limits.emergency_deceleration
        return limits.velocity_limit / rate + self.settling_time

    @property
    def deceleration_phase_end(self):
        """End of the running stop's deceleration phase on the caller's clock [s], or None.

        The reference has come down to ``lowering_speed`` (to rest for an
        emergency stop) plus :attr:`settling_time`; from then on no crank may
        move faster than ``park_speed`` (else the drive brakes). The phase
        lasts at most :meth:`deceleration_bound`.
        """
        if self._state is not DriveState.STOPPING or self._stop is None:
            return None
        return self._stop['phase_end']

    # -- stopping ----------------------------------------------------------------------------

    def _begin_stop(self, now, fault, reason, lower):
        """Start a controlled stop (``lower``: to the park pose; else an emergency stop)."""
        if fault is not None:
            self._latch(now, fault)
        if not self._joint_state_fresh(now):
            self.counters['joint_state_timeouts'] += 1
            return self._brake_now(now, fault or 'joint_state_stale',
                                   f'{reason}; {self._stale_message(now)}')
        if self._stop is None or self._state is not DriveState.STOPPING:
            self.counters['controlled_stops'] += 1
            self._stop = {
                'started': now, 'lower': lower, 'engaging': False,
                'angles': self._angles.copy(),
                'velocities': np.clip(self._velocities, -self.limits.velocity_limit,
                                      self.limits.velocity_limit),
                'acceleration': np.zeros(NUMBER_OF_ACTUATORS), 'phase_end': None,
                'time': now}
        else:
            self._stop['lower'] = self._stop['lower'] and lower
        self._state = DriveState.STOPPING
        goal = 'lowering to the park pose' if self._stop['lower'] else 'stopping in place'
        self._reason = f'{reason}: {goal}'
        self._update_stopping(now)

    def _update_stopping(self, now):
        stop, limits = self._stop, self.limits
        if stop['engaging']:
            self._target = self._braked_target(now)
            return
        if not self._joint_state_fresh(now):
            self.counters['joint_state_timeouts'] += 1
            return self._brake_now(now, 'joint_state_stale', self._stale_message(now))
        angles, velocities = self._angles, self._velocities
        if now - stop['started'] > limits.stop_timeout:
            self.counters['stop_timeouts'] += 1
            return self._brake_now(now, 'stop_timeout', f'stop not finished within '
                                   f'{limits.stop_timeout:g} s')
        if self._outside(angles, self._lower, self._upper).any():
            self.counters['hard_limit_hits'] += 1
            return self._brake_now(now, 'hard_limit', self._limit_message(angles, 'hard'))
        speed = float(np.max(np.abs(velocities)))
        decelerating = now - stop['started'] <= self.deceleration_bound(stop['lower'])
        if speed > limits.velocity_limit * (2.0 if decelerating else 1.0):
            self.counters['velocity_limit_hits'] += 1
            return self._brake_now(now, 'velocity_limit', f'crank speed {speed:.3f} rad/s '
                                   f'above the limit {limits.velocity_limit:g} rad/s while '
                                   'stopping')
        if (stop['phase_end'] is not None and now >= stop['phase_end']
                and speed > limits.park_speed):
            self.counters['velocity_limit_hits'] += 1
            return self._brake_now(now, 'park_speed', f'crank speed {speed:.3f} rad/s above the '
                                   f'park speed {limits.park_speed:g} rad/s after the '
                                   'deceleration phase')
        error = float(np.max(np.abs(angles - stop['angles'])))
        if error > limits.stop_tracking_limit:
            self.counters['tracking_faults'] += 1
            return self._brake_now(now, 'stop_tracking', f'crank {math.degrees(error):.2f} deg '
                                   f'from the stop reference (limit '
                                   f'{math.degrees(limits.stop_tracking_limit):g} deg)')
        self._advance_reference(now, stop)
        torques = self._servo(now, stop, angles, velocities)
        if torques is None:
            return self._brake_now(now, 'forward_kinematics',
                                   'forward kinematics fails on the measured angles while '
                                   'stopping (inconsistent joint reading)')
        self._target = torques
        goal = limits.park_angles if stop['lower'] else stop['angles']
        arrived = (not np.any(stop['velocities']) and np.array_equal(stop['angles'], goal)
                   and np.max(np.abs(angles - goal)) <= limits.park_tolerance
                   and speed <= limits.rest_velocity)
        if arrived:
            holding = self._refresh_holding(now, angles)
            self._holding = torques if holding is None else holding
            stop['engaging'] = True
            self._brake = True
            self._brake_since = now
            self._reason += '; at rest, engaging the brake'

    def _advance_reference(self, now, stop):
        """The stop reference from its last instant to ``now`` (at most 10 periods at once)."""
        limits = self.limits
        dt = min(now - stop['time'], 10.0 * self.period)
        if dt <= 0.0:
            return
        stop['time'] = now
        velocity = stop['velocities']
        if stop['lower']:
            error = limits.park_angles - stop['angles']
            span = float(np.max(np.abs(error)))
            speed = min(limits.lowering_speed,
                        math.sqrt(2.0 * limits.park_acceleration * span))
            desired = error * (speed / span) if span > 0.0 else np.zeros_like(error)
            cruise = limits.lowering_speed
            fast = float(np.max(np.abs(velocity))) > cruise
            rate = limits.stop_deceleration if fast else limits.park_acceleration
        else:
            desired = np.zeros_like(velocity)
            cruise = 0.0
            rate = limits.emergency_deceleration
        step = rate * dt
        new_velocity = velocity + np.clip(desired - velocity, -step, step)
        stop['acceleration'] = (new_velocity - velocity) / dt
        stop['angles'] = stop['angles'] + 0.5 * dt * (velocity + new_velocity)
        stop['velocities'] = new_velocity
        if stop['phase_end'] is None and np.max(np.abs(new_velocity)) <= cruise:
            stop['phase_end'] = now + self.settling_time
        if stop['lower']:
            remaining = float(np.max(np.abs(limits.park_angles - stop['angles'])))
            if remaining <= 1e-4 and np.max(np.abs(new_velocity)) <= 2.0 * step:
                stop['angles'] = limits.park_angles.copy()
                stop['velocities'] = np.zeros(NUMBER_OF_ACTUATORS)

    def _servo(self, now, stop, angles, velocities):
        """Computed torque in joint space at the measured state; None if FK fails."""
        pose = self._forward_kinematics(angles)
        if pose is None:
            return None
        position, rotation, jacobian = pose
        crank_acceleration = (stop['acceleration']
                              + self._velocity_gain * (stop['velocities'] - velocities)
                              + self._position_gain * (stop['angles'] - angles))
        try:
            twist = solve(jacobian, velocities)
            acceleration = solve(jacobian, crank_acceleration)
        except KinematicsError:
            self.counters['kinematics_failures'] += 1
            return None
        torques = self.dynamics.actuator_torques(position, rotation, twist,
                                                 acceleration).actuator_torques
        if (self._holding_time is None
                or now - self._holding_time >= self.limits.holding_update_period):
            self._refresh_holding(now, angles, pose)
        return torques

    def _finish_stop(self):
        lower = self._stop['lower']
        if self._fault is not None:
            self._state = DriveState.FAULT
            place = 'parked' if lower else 'braked in place'
            self._reason += f'; {place}, reset required'
        else:
            self._state = DriveState.PARKED if lower else DriveState.BRAKED
            self._reason += '; parked' if lower else '; braked'
        self._stop = None

    def _brake_now(self, now, fault, reason):
        """Brake where the platform is, holding the gravity torque of the last good state."""
        self._latch(now, fault)
        self.counters['brake_stops'] += 1
        if fault != 'forward_kinematics' and self._angles is not None:
            self._refresh_holding(now, self._angles)
        if self._holding_time is None:
            self._holding = self._torques.copy()  # nothing better known: keep the output
        self._state = DriveState.FAULT
        self._stop = None
        if not self._brake or now - self._brake_since >= self.limits.brake_engage_time:
            self._brake_since = now
        self._reason = f'{reason}; braked where it is'
        self._target = self._braked_target(now)

    def _braked_target(self, now):
        self._brake = True
        if now - self._brake_since < self.limits.brake_engage_time:
            return self._holding
        return np.zeros(NUMBER_OF_ACTUATORS)

    # -- helpers -----------------------------------------------------------------------------

    def _latch(self, now, fault):
        if self._fault is None:
            self._fault = fault
            self._fault_time = now

    # A time from the caller's future means its clock stepped back: every later reading is
    # refused as older than the last, so the last one must not count as fresh (it would hold
    # the supervision on a frozen reading while the platform moves).

    def _joint_state_fresh(self, now):
        return (self._joint_time is not None
                and -TIME_EPSILON <= now - self._joint_time
                <= self.limits.joint_state_timeout + TIME_EPSILON)

    def _command_fresh(self, now):
        return (self._command_time is not None
                and -TIME_EPSILON <= now - self._command_time
                <= self.limits.command_timeout + TIME_EPSILON)

    def _stale_message(self, now):
        if self._joint_time is None:
            return 'no valid joint state received'
        if now < self._joint_time - TIME_EPSILON:
            return (f'the clock stepped back {1e3 * (self._joint_time - now):.1f} ms behind the '
                    'last joint state')
        return (f'no valid joint state for {1e3 * (now - self._joint_time):.1f} ms (timeout '
                f'{1e3 * self.limits.joint_state_timeout:g} ms)')

    def _limit_message(self, angles, kind):
        lower, upper = ((self._lower, self._upper) if kind == 'hard'
                        else (self._soft_lower, self._soft_upper))
        index = int(np.argmax(np.maximum(lower - angles, angles - upper)))
        return (f'crank {index} at {math.degrees(angles[index]):.2f} deg beyond its {kind} '
                f'limit [{math.degrees(lower):g}, {math.degrees(upper):g}] deg')

    @staticmethod
    def _outside(angles, lower, upper):
        return (angles < lower) | (angles > upper)

    def _forward_kinematics(self, angles):
        """(position, rotation, S) of measured angles, warm-started; None if it fails."""
        try:
            position, rotation, jacobian, _ = self.kinematics.forward_kinematics(
                angles, *self._guess)
        except KinematicsError:
            try:  # the warm start may be far off after a jump: retry from home once
                position, rotation, jacobian, _ = self.kinematics.forward_kinematics(
                    angles, self.platform.home_position, np.eye(3))
            except KinematicsError:
                self.counters['kinematics_failures'] += 1
                return None
        self._guess = (position, rotation)
        return position, rotation, jacobian

    def _refresh_holding(self, now, angles, pose=None):
        """Gravity torque at ``angles`` into the holding torque; None if FK fails."""
        pose = pose or self._forward_kinematics(angles)
        if pose is None:
            return None
        position, rotation, _ = pose
        zero = np.zeros(6)
        self._holding = self.dynamics.actuator_torques(position, rotation, zero,
                                                       zero).actuator_torques
        self._holding_time = now
        return self._holding
