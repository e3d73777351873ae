"""The motor drive supervisor between the controller and the six motors (ROS-free)."""

import math

import numpy as np

from parallel_platform.config import ConfigError
from parallel_platform.drive.limits import load_default_drive_limits, NUMBER_OF_ACTUATORS
from parallel_platform.drive.state import COUNTER_NAMES, DriveOutput, DriveState
from parallel_platform.drive.stop import StoppingDrive
from parallel_platform.dynamics import VirtualCutInverseDynamics
from parallel_platform.kinematics import KinematicsError, PlatformKinematics
from parallel_platform.leg_executors import make_leg_executor


def _finite_vector(values, length):
    """``values`` as a float array of ``length`` finite numbers, or None.

    Only real numbers count: strings, booleans and objects are refused even
    where numpy could convert them.
    """
    try:
        raw = np.asarray(values)
    except (TypeError, ValueError):
        return None
    if raw.dtype.kind not in 'fiu':
        return None
    array = raw.astype(float)
    if array.shape != (length,) or not np.all(np.isfinite(array)):
        return None
    return array.copy()


def _finite_time(now):
    try:
        now = float(now)
    except (TypeError, ValueError):
        return None
    return now if math.isfinite(now) else None


class MotorDrive(StoppingDrive):
    """The drive supervisor between the controller and the six motors (ROS-free).

    The caller feeds it joint states (:meth:`joint_state`) and torque commands
    (:meth:`command`) as they arrive, calls :meth:`update` once per control
    period and sends :attr:`DriveOutput.torques` and :attr:`DriveOutput.brake`
    to the motors. ``now`` is always the caller's clock in seconds (ROS time in
    the node); the drive never reads a clock itself.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    limits : DriveLimits, optional
        ``config/drive.yaml`` when omitted.
    period : float
        Control period [s]: the rate :meth:`update` is meant to be called at;
        no call changes a torque by more than ``torque_rate_limit * period``.

    Notes
    -----
    States: DISABLED (start, and after resetting a fault that ended at the
    park pose) -> ENABLED (:meth:`enable`) -> STOPPING -> PARKED or BRAKED;
    any fault latches FAULT, which only :meth:`reset` leaves, to DISABLED or
    BRAKED and never into motion. Enabling again needs a fresh joint state,
    every crank inside the hard limits, and (``rearm``) valid commands
    arriving and the platform at rest for ``rearm_rest_time``.

    Outputs. In ENABLED the latest valid command, clipped at the torque limit.
    In every state the output moves from the previous one by at most
    ``torque_rate_limit * period`` (also into and out of a stop: no jumps).
    Whenever the brake is engaged (DISABLED, PARKED, BRAKED, FAULT) the target
    is zero torque: the brake holds the platform and the motors are
    unpowered. The torque reaches zero only ``brake_engage_time`` after the
    brake was commanded: until then the holding torque is kept, so that the
    platform never drops while the brake closes.

    Controlled stop (``disable``, the command watchdog, a crank moving outward
    in its soft zone, a crank faster than ``velocity_limit``, a controller's
    :meth:`request_stop`). The drive servoes the cranks itself, by computed
    torque in joint space: forward kinematics of the measured angles, then
    the virtual-cut inverse dynamics at that state for the crank acceleration
    ``a_ref + K_D (v_ref - v) + K_P (theta_ref - theta)`` (the endplate
    acceleration ``S^-1`` of it, the drift ``dS/dt x_dot`` neglected: the stop
    is slow). So the torque is the gravity torque of the current state plus
    what damps the motion. The reference starts at the measured angles and
    speeds (no torque step), decelerates at ``stop_deceleration`` down to
    ``park_speed`` (the deceleration phase, at most ``velocity_limit /
    stop_deceleration``, 0.1 s by default, plus the servo's settling of a
    few ``1 / stop_natural_frequency``), then moves every crank along a
    straight line in joint space to ``park_angles``, none faster than
    ``park_speed``, speeding up and slowing down at ``park_acceleration``.
    At the park pose and at rest the brake is engaged, the holding torque
    kept for ``brake_engage_time`` and ramped off: PARKED (or FAULT when a
    fault caused the stop).

    Emergency stop: the same servo, but the reference decelerates at
    ``emergency_deceleration`` to rest where it is (it does not lower: a
    person pressing the button wants the motion to end, not to go on to the
    park pose), then brakes: FAULT.

    Braking at once, where lowering is impossible or unsafe, holding the
    gravity torque of the last good state while the brake closes:

    * no valid joint state within ``joint_state_timeout`` (nothing to servo
      on; the holding torque is that of the last valid angles);
    * forward kinematics fails on the measured angles (an inconsistent
      reading: no pose, so no gravity torque; the holding torque is the one
      last computed, at most ``holding_update_period`` old);
    * a crank beyond a hard limit (the soft zone should have caught it);
    * during a stop: a crank faster than ``velocity_limit`` (twice it within
      :meth:`deceleration_bound` of the start, while the stop is still
      slowing the platform down), faster than ``park_speed`` after the
      deceleration phase, further than ``stop_tracking_limit`` from the stop
      reference, or a stop longer than ``stop_timeout``.

    A crank faster than ``velocity_limit`` while ENABLED is first checked
    by forward kinematics: a reading no pose explains (a jump of an encoder)
    brakes at once as ``forward_kinematics``; a real overspeed gets a
    controlled stop.

    Examples
    --------
    >>> from parallel_platform.model import load_default_platform
    >>> drive = MotorDrive(load_default_platform(), period=0.001)
    >>> drive.update(0.0).state
    <DriveState.DISABLED: 'disabled'>
    """

    def __init__(self, platform, limits=None, period=0.001):
        period = _finite_time(period)
        if period is None or period <= 0.0:
            raise ValueError(f'period must be a finite number > 0 s, got {period!r}')
        self.platform = platform
        self.limits = limits = limits or load_default_drive_limits(platform)
        self.period = period
        self.kinematics = PlatformKinematics(platform)
        self.dynamics = VirtualCutInverseDynamics(platform, make_leg_executor('fused', platform))
        #: Leave the holding-torque refresh to `maintain` (called after the output is sent).
        self.deferred_maintenance = False
        self._guess = (platform.home_position.copy(), np.eye(3))
        try:
            self.park_position, self.park_rotation, _, _ = self.kinematics.forward_kinematics(
                limits.park_angles, platform.home_position, np.eye(3))
        except KinematicsError as error:
            raise ConfigError(f'drive.park_angles: not a pose of this platform ({error})') \
                from error
        self.counters = dict.fromkeys(COUNTER_NAMES, 0)
        self._lower, self._upper = limits.position_limits
        self._soft_lower, self._soft_upper = limits.soft_limits
        self._position_gain = limits.stop_natural_frequency ** 2
        self._velocity_gain = 2.0 * limits.stop_damping_ratio * limits.stop_natural_frequency
        self._state = DriveState.DISABLED
        self._fault = None
        self._fault_time = None
        self._reason = 'disabled: not enabled since start-up'
        self._torques = np.zeros(NUMBER_OF_ACTUATORS)
        self._target = np.zeros(NUMBER_OF_ACTUATORS)
        self._brake = True
        self._brake_since = -math.inf
        self._holding = np.zeros(NUMBER_OF_ACTUATORS)
        self._holding_time = None
        self._command = None
        self._command_time = None
        self._angles = None
        self._velocities = None
        self._joint_time = None
        self._rest_since = None
        self._enabled_at = None
        self._stop = None
        self._output_time = None

    # -- properties --------------------------------------------------------------------------

    @property
    def state(self):
        """The current :class:`DriveState`."""
        return self._state

    @property
    def fault(self):
        """Name of the latched fault, or None."""
        return self._fault

    @property
    def fault_time(self):
        """Caller's clock when the fault was latched [s], or None."""
        return self._fault_time

    @property
    def reason(self):
        """Why the drive is in its state (human-readable)."""
        return self._reason

    def status(self, now):
        """Everything an operator needs to know why the drive is where it is, as a dict.

        Keys: ``state`` (str), ``fault`` (str or None), ``fault_time`` [s] or
        None, ``reason``, ``brake`` (bool), ``command_age`` and
        ``joint_state_age`` [s] (None before the first), then every counter.
        Meant for one ``/diagnostics`` status (values as key-value strings).
        """
        now = _finite_time(now)

        def age(stamp):
            return None if stamp is None or now is None else now - stamp
        result = {'state': self._state.value, 'fault': self._fault,
                  'fault_time': self._fault_time, 'reason': self._reason,
                  'brake': self._brake, 'command_age': age(self._command_time),
                  'joint_state_age': age(self._joint_time)}
        result.update(self.counters)
        return result

    # -- inputs ------------------------------------------------------------------------------

    def command(self, torques, now):
        """Take a torque command [N m], shape (6,); False (and counted) if invalid.

        Invalid: not six finite numbers, or a non-finite ``now``. An invalid
        command is dropped: the previous valid one stays in force until the
        command watchdog expires.
        """
        now = _finite_time(now)
        torques = _finite_vector(torques, NUMBER_OF_ACTUATORS)
        if torques is None or now is None:
            self.counters['commands_rejected'] += 1
            return False
        self._command = torques
        self._command_time = now
        self.counters['commands_accepted'] += 1
        return True

    def joint_state(self, angles, velocities, now):
        """Take encoder feedback; False (and counted) if invalid.

        Parameters
        ----------
        angles : array_like, shape (6,)
            Crank angles theta_1 [rad].
        velocities : array_like, shape (6,) or None
            Crank rates [rad/s]; None: backward difference of the angles.
        now : float
            Instant of the reading on the caller's clock [s]; a reading older
            than the previous one is rejected.
        """
        now = _finite_time(now)
        angles = _finite_vector(angles, NUMBER_OF_ACTUATORS)
        valid = now is not None and angles is not None and (
            self._joint_time is None or now >= self._joint_time)
        if valid and velocities is None:
            if self._joint_time is not None and now > self._joint_time:
                velocities = (angles - self._angles) / (now - self._joint_time)
            elif self._velocities is not None:
                velocities = self._velocities
            else:
                velocities = np.zeros(NUMBER_OF_ACTUATORS)
        if valid:
            velocities = _finite_vector(velocities, NUMBER_OF_ACTUATORS)
            valid = velocities is not None
        if not valid:
            self.counters['joint_states_rejected'] += 1
            return False
        self._angles, self._velocities, self._joint_time = angles, velocities, now
        if np.max(np.abs(velocities)) <= self.limits.rest_velocity:
            if self._rest_since is None:
                self._rest_since = now
        else:
            self._rest_since = None
        self.counters['joint_states_accepted'] += 1
        return True

    # -- operator and controller requests ----------------------------------------------------

    def enable(self, now):
        """Enable torque following from DISABLED, PARKED or BRAKED.

        Returns
        -------
        ok : bool
        message : str
            Why it was refused, or what happened.
        """
        now = _finite_time(now)
        ok, message = self._may_enable(now)
        if not ok:
            self.counters['enables_refused'] += 1
            return False, message
        if self._state is DriveState.ENABLED:
            return True, message
        self._state = DriveState.ENABLED
        self._enabled_at = now
        self._reason = 'enabled: following torque commands'
        self.counters['enables'] += 1
        return True, 'enabled'

    def _may_enable(self, now):
        limits = self.limits
        if now is None:
            return False, 'enable refused: time is not a finite number'
        if self._state is DriveState.ENABLED:
            return True, 'already enabled'
        if self._state is DriveState.FAULT:
            return False, f'enable refused: fault {self._fault} latched, reset first'
        if self._state is DriveState.STOPPING:
            return False, 'enable refused: a stop is in progress'
        if not self._joint_state_fresh(now):
            return False, 'enable refused: no fresh joint state'
        if self._outside(self._angles, self._lower, self._upper).any():
            return False, 'enable refused: a crank is beyond its hard limit'
        if limits.rearm_require_command and not self._command_fresh(now):
            return False, 'enable refused: no valid torque command within the command timeout'
        if self._rest_since is None or now - self._rest_since < limits.rearm_rest_time:
            return False, (f'enable refused: the platform must be at rest for '
                           f'{limits.rearm_rest_time:g} s first')
        if self._refresh_holding(now, self._angles) is None:
            return False, 'enable refused: forward kinematics fails on the joint state'
        return True, 'enabled'

    def disable(self, now, reason='operator disable'):
        """Controlled stop to the park pose (no fault); see the class notes.

        Returns
        -------
        ok : bool
        message : str
        """
        return self._request_lowering(now, 'disables', 'disable refused', None,
                                      f'disabled ({reason})', (True, 'already {}'))

    def emergency_stop(self, now, reason='emergency stop'):
        """Stop at ``emergency_deceleration`` where the platform is, brake, latch a fault.

        Returns
        -------
        ok : bool
        message : str
        """
        now = self._stop_time(now)
        self.counters['emergency_stops'] += 1
        if self._state is DriveState.ENABLED or (
                self._state is DriveState.STOPPING and not self._stop['engaging']):
            self._begin_stop(now, 'emergency_stop', f'emergency stop ({reason})', lower=False)
        else:
            self._latch(now, 'emergency_stop')
            if self._state is not DriveState.STOPPING:
                self._state = DriveState.FAULT
            self._reason = f'emergency stop ({reason}) while {self._state.value}: braked'
        return True, self._reason

    def _stop_time(self, now):
        """``now`` for a stop that must not be lost on a bad clock: the last reading's."""
        now = _finite_time(now)
        if now is None:
            now = self._joint_time if self._joint_time is not None else 0.0
        return now

    def hardware_fault(self, now, fault, reason):
        """The hardware's own fault reaction happened (e.g. its command watchdog braked).

        The drives have already braked, so no stop is servoed: the drive latches
        ``hardware_<fault>`` and brakes where the platform is (FAULT), from any state;
        only :meth:`reset` leaves it, as for its own faults.

        Returns
        -------
        ok : bool
        message : str
        """
        now = self._stop_time(now)
        self.counters['hardware_faults'] += 1
        if self._fault is None or self._state is not DriveState.FAULT:
            self._brake_now(now, f'hardware_{fault}', f'hardware fault: {reason}')
        return True, self._reason

    def request_stop(self, now, reason):
        """A controller's request for a controlled stop (e.g. forward kinematics lost).

        Latches the fault ``stop_requested``.

        Returns
        -------
        ok : bool
        message : str
        """
        return self._request_lowering(now, 'stop_requests', 'stop request refused',
                                      'stop_requested', f'controller asked to stop: {reason}',
                                      (False, 'not enabled ({})'))

    def _request_lowering(self, now, counter, refused, fault, reason, otherwise):
        """A stop to the park pose if enabled: :meth:`disable` and :meth:`request_stop`.

        Parameters
        ----------
        now : float
            Caller's clock [s]; the request is refused (and not counted) if
            it is not a finite number.
        counter : str
            Key of :attr:`counters` that counts the request.
        refused : str
            Start of the message that refuses it.
        fault : str or None
            Fault the stop latches (None: no fault).
        reason : str
            Why the drive stops, the start of :attr:`reason`.
        otherwise : tuple of (bool, str)
            The answer when the drive is neither enabled nor stopping; ``{}``
            in its message becomes the state.

        Returns
        -------
        ok : bool
        message : str
        """
        now = _finite_time(now)
        if now is None:
            return False, f'{refused}: time is not a finite number'
        self.counters[counter] += 1
        if self._state is DriveState.ENABLED:
            self._begin_stop(now, fault, reason, lower=True)
            return True, self._reason
        if self._state is DriveState.STOPPING:
            return True, 'already stopping'
        ok, message = otherwise
        return ok, message.format(self._state.value)

    def reset(self, now):
        """Operator reset: FAULT -> DISABLED (at the park pose) or BRAKED; never into motion.

        Returns
        -------
        ok : bool
        message : str
        """
        now = _finite_time(now)
        if self._state is not DriveState.FAULT:
            return False, f'nothing to reset: {self._state.value}'
        if now is None or now - self._brake_since < self.limits.brake_engage_time:
            return False, 'reset refused: the brake is still engaging'
        self.counters['resets'] += 1
        at_park = (self._joint_state_fresh(now) and np.max(np.abs(
            self._angles - self.limits.park_angles)) <= self.limits.park_tolerance)
        self._state = DriveState.DISABLED if at_park else DriveState.BRAKED
        cleared = self._fault
        self._fault = None
        self._fault_time = None
        self._reason = (f'reset after {cleared}: ' + ('disabled at the park pose' if at_park
                                                      else 'braked away from the park pose'))
        return True, self._reason

    # -- the control period ------------------------------------------------------------------

    def update(self, now):
        """One control period: supervise, then give the motor torques and brake.

        Call it once per control period in every state (a timer, not only on
        commands): the watchdogs, the stop servo and the brake hand-over run
        here. The torque-rate limit acts over the caller's time since the
        previous call, at most one period's worth per call (so a burst of
        calls never adds up to a jump, and a late call never allows one); the
        stop reference advances by the elapsed time, at most ten periods per
        call.

        Parameters
        ----------
        now : float
            Caller's clock [s].

        Returns
        -------
        DriveOutput
        """
        now = _finite_time(now)
        if now is None:
            raise ValueError('MotorDrive.update: now must be a finite number of seconds')
        if self._state is DriveState.ENABLED:
            self._update_enabled(now)
        elif self._state is DriveState.STOPPING:
            self._update_stopping(now)
        else:
            self._target = self._braked_target(now)
        elapsed = self.period if self._output_time is None else now - self._output_time
        self._output_time = now
        self._torques = self._limit(self._target, min(max(elapsed, 0.0), self.period))
        if (self._state is DriveState.STOPPING and self._stop['engaging']
                and not np.any(self._torques)):
            self._finish_stop()
        return DriveOutput(self._torques.copy(), self._brake, self._state, self._fault,
                           self._reason, self._fault_time)

    def _limit(self, target, elapsed):
        """Torque clip, then the rate limit over ``elapsed`` [s] from the previous output."""
        limits = self.limits
        clipped = np.clip(target, -limits.torque_limit, limits.torque_limit)
        if np.any(clipped != target):
            self.counters['torque_limit_clips'] += 1
        step = limits.torque_rate_limit * elapsed
        change = np.clip(clipped - self._torques, -step, step)
        if np.any(change != clipped - self._torques):
            self.counters['torque_rate_clips'] += 1
        result = self._torques + change
        # Round-off must never take the output past the limit.
        return np.clip(result, -limits.torque_limit, limits.torque_limit)

    def _update_enabled(self, now):
        limits = self.limits
        if not self._joint_state_fresh(now):
            self.counters['joint_state_timeouts'] += 1
            return self._brake_now(now, 'joint_state_stale', self._stale_message(now))
        angles, velocities = self._angles, self._velocities
        if self._outside(angles, self._lower, self._upper).any():
            self.counters['hard_limit_hits'] += 1
            return self._brake_now(now, 'hard_limit', self._limit_message(angles, 'hard'))
        speed = float(np.max(np.abs(velocities)))
        if speed > limits.velocity_limit:
            self.counters['velocity_limit_hits'] += 1
            if self._refresh_holding(now, angles) is None:
                # A jump no pose explains: the reading, not the platform, is at fault.
                return self._brake_now(now, 'forward_kinematics',
                                       f'crank speed {speed:.3f} rad/s and forward kinematics '
                                       'fails on the measured angles (inconsistent joint '
                                       'reading)')
            return self._begin_stop(now, 'velocity_limit',
                                    f'crank speed {speed:.3f} rad/s above the limit '
                                    f'{limits.velocity_limit:g} rad/s', lower=True)
        outward = (((angles < self._soft_lower) & (velocities < -limits.rest_velocity))
                   | ((angles > self._soft_upper) & (velocities > limits.rest_velocity)))
        if outward.any():
            self.counters['soft_limit_hits'] += 1
            return self._begin_stop(now, 'soft_limit', self._limit_message(angles, 'soft'),
                                    lower=True)
        if not self._command_fresh(now):
            self.counters['watchdog_trips'] += 1
            age = math.inf if self._command_time is None else now - self._command_time
            return self._begin_stop(
                now, 'command_timeout', f'no valid torque command for {1e3 * age:.1f} ms '
                f'(timeout {1e3 * limits.command_timeout:g} ms)', lower=True)
        if not self.deferred_maintenance and self.maintain(now):
            return
        self._brake = now - self._enabled_at < limits.brake_release_time
        self._target = self._command

    def maintain(self, now):
        """While enabled: refresh the holding torque when due (forward kinematics on the reading).

        Part of `update` unless ``deferred_maintenance`` is set; a node sets it and calls
        this after it has sent the period's output, so that the refresh (about 0.3 ms every
        ``holding_update_period``) never delays a torque. A reading no pose explains brakes
        (the next `update` sends it).

        Returns
        -------
        bool
            True if it braked.
        """
        if self._state is not DriveState.ENABLED or self._angles is None:
            return False
        if (self._holding_time is None
                or now - self._holding_time >= self.limits.holding_update_period):
            if self._refresh_holding(now, self._angles) is None:
                self._brake_now(now, 'forward_kinematics',
                                'forward kinematics fails on the measured angles '
                                '(inconsistent joint reading)')
                return True
        return False
