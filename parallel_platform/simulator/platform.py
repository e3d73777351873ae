"""The simulated platform: closed-chain rigid dynamics plus what the rigid model misses."""

from collections import deque

import numpy as np
import pinocchio as pin

from parallel_platform.closed_chain import ClosedChainPlatform, LEG_DOF
from parallel_platform.config import ConfigError
from parallel_platform.dynamics import build_leg_chains
from parallel_platform.simulator.config import load_default_simulator_config
from parallel_platform.simulator.linearization import (dominant_transmission_mode, linearize,
                                                       oscillatory_modes)
from parallel_platform.simulator.records import EnergyBalance, ImuSample

#: Integration steps between constraint checks (one check costs about a third of a step).
CONSTRAINT_CHECK_INTERVAL = 10


def _cross(first, second):
    """Cross product of two 3-vectors (``numpy.cross`` is slow for single vectors)."""
    (ax, ay, az), (bx, by, bz) = first.tolist(), second.tolist()
    return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])


def _smoothed_coulomb(velocity, coulomb, viscous, smoothing):
    """Friction torque and its slope d/dw for scalar or array velocities.

    Coulomb friction is smoothed as ``F tanh(w / w_s)`` with ``w_s`` the
    ``smoothing_velocity``: a joint below ``w_s`` creeps instead of sticking.
    """
    ratio = np.tanh(velocity / smoothing)
    return (coulomb * ratio + viscous * velocity,
            coulomb * (1.0 - ratio * ratio) / smoothing + viscous)


class PlatformSimulator:
    """The simulated platform (the default "hardware").

    The rigid core is :class:`parallel_platform.closed_chain.ClosedChainPlatform`'s
    tree (free-flying endplate, six crank-universal-rod legs) closed by eighteen
    point constraints and solved by Pinocchio's ``constraintDynamics`` (its own
    Cholesky of the constrained system, not the controller's per-leg chains nor
    the closed-chain module's own KKT solve). On top of it:

    * a compliant transmission per actuator: a motor (inertia ``J_m``, the
      reflected rotor) driving the crank through a torsional spring-damper
      ``k (phi - theta) + c (phi_dot - theta_dot)``; the encoder reads the motor
      angle ``phi``. The structure vibrates on the springs and the motors, twice
      as heavy as the heave load they drive, move about half as much, so the
      encoder sees only part of the vibration (seed, section 3.6.2). Disabled,
      the transmission is rigid: the rotor inertia sits on the crank (as
      armature) and the encoder reads ``theta``;
    * Coulomb and viscous friction at the motors (or cranks), the universal joints
      and the spherical joints (on the rod-to-endplate relative angular velocity);
    * motor torque limits, an actuation delay, encoder quantisation;
    * an IMU on the endplate: specific force ``R_s^T (a_s - g)`` and angular
      velocity ``R_s^T w`` in the sensor frame, with noise and bias, at its own rate.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
        Geometry and inertias (``config/platform.yaml``).
    config : SimulatorConfig, optional
        ``config/simulator.yaml`` when omitted.
    position, rotation : numpy.ndarray, optional
        Initial endplate pose, at rest, held by the motors (home when omitted).

    Notes
    -----
    Time advances only through :meth:`step` (one integration step) and
    :meth:`advance`. Motor torque commands go in through :meth:`command` (or the
    argument of :meth:`step`) and act after the actuation delay; until the first
    command acts, the motors hold the initial pose.

    Integration: fixed-step semi-implicit (symplectic) Euler at ``rate``: the
    accelerations at ``(q_k, v_k)`` update the velocities, the new velocities
    update the positions on the configuration manifold (``pinocchio.integrate``).
    Motor friction is taken linearly implicit (its smoothed Coulomb slope would
    otherwise bound the step). Constraint drift is held down by Baumgarte terms in
    the constraint acceleration (see
    :class:`~parallel_platform.simulator.config.SimulatorConfig` for the choice of
    gains) and, should the position error still exceed ``projection_tolerance``
    at a check (every :data:`CONSTRAINT_CHECK_INTERVAL` steps), by projecting the
    legs back onto the constraints (Newton on the leg joints at fixed endplate
    pose, leg rates from the endplate twist). The largest violation seen is reported.

    Examples
    --------
    >>> from parallel_platform.model import load_default_platform
    >>> platform = load_default_platform()
    >>> simulator = PlatformSimulator(platform, load_default_simulator_config().ideal())
    >>> simulator.advance(0.01)
    >>> bool(abs(simulator.endplate_pose()[0][2] - platform.home_position[2]) < 1e-6)
    True
    """

    def __init__(self, platform, config=None, position=None, rotation=None):
        self.brake_engaged = False
        self.platform = platform
        self.config = config = config or load_default_simulator_config()
        self.timestep = 1.0 / config.rate
        self.compliant = config.transmission.enabled
        # The rotor inertia goes into the Pinocchio model as armature (seen by
        # constraintDynamics and crba alike), never through ClosedChainPlatform's
        # own addition, which constraintDynamics would not see.
        self.chain = ClosedChainPlatform(platform, build_leg_chains(platform),
                                         include_rotor_inertia=False)
        self.model = self.chain.model
        self.data = self.chain.data
        self.motor_inertia = (config.transmission.motor_inertia
                              if config.transmission.motor_inertia is not None
                              else platform.actuator.rotor_inertia)
        armature = np.zeros(self.model.nv)
        if not self.compliant:
            armature[self.chain.actuator_velocity_indices] = self.motor_inertia
        self.model.armature = armature
        if self.compliant and self.motor_inertia <= 0.0:
            raise ConfigError('simulator.transmission.motor_inertia: must be > 0 with a '
                              'compliant transmission (the platform rotor_inertia is 0)')
        self._build_constraints()
        leg_count = len(platform.legs)
        self.actuator_indices = self.chain.actuator_velocity_indices
        self.universal_indices = np.concatenate([self.actuator_indices + 1,
                                                 self.actuator_indices + 2])
        self.leg_slices = self.chain.leg_velocity_slices
        self.delay_steps = int(round(config.delay * config.rate)) if config.delay_enabled else 0
        self.imu_interval = int(round(config.rate / config.imu.rate))
        self.encoder_resolution = 2.0 * np.pi / config.encoder_counts_per_revolution
        self.torque_limit = platform.actuator.torque_limit
        self.stiffness = 0.0
        self.damping = 0.0
        self._leg_count = leg_count
        self._zero_torques = np.zeros(self.model.nv)
        if self.compliant:
            transmission = config.transmission
            self._set_transmission(transmission.stiffness or 1e4, 0.0)
            self.reset(position, rotation)
            if transmission.target_mode_frequency is None:
                frequency = self._reference_frequency(transmission.stiffness)
                self._set_transmission(transmission.stiffness, 2.0 * transmission.damping_ratio
                                       * transmission.stiffness / frequency)
            else:
                self._tune_transmission(transmission.target_mode_frequency,
                                        transmission.damping_ratio)
        self.reset(position, rotation)

    # -- set-up ------------------------------------------------------------------------------

    def _build_constraints(self):
        model, chain = self.model, self.chain
        self.constraint_models = pin.StdVec_RigidConstraintModel()
        for tip, joint in zip(chain.rod_tip_frames, chain.endplate_joint_frames):
            tip_frame, joint_frame = model.frames[tip], model.frames[joint]
            constraint = pin.RigidConstraintModel(
                pin.ContactType.CONTACT_3D, model, tip_frame.parentJoint, tip_frame.placement,
                joint_frame.parentJoint, joint_frame.placement, pin.ReferenceFrame.LOCAL)
            constraint.m_baumgarte_parameters.Kd = 2.0 * self.config.baumgarte_alpha
            constraint.m_baumgarte_parameters.Kp = self.config.baumgarte_beta ** 2
            self.constraint_models.append(constraint)
        self.constraint_datas = pin.StdVec_RigidConstraintData()
        for constraint in self.constraint_models:
            self.constraint_datas.append(constraint.createData())
        pin.initConstraintDynamics(model, self.data, self.constraint_models,
                                   self.constraint_datas)
        # One proximal iteration with a negligible regularisation: an exact solve.
        self.proximal = pin.ProximalSettings(1e-12, 1e-12, 1)

    def _set_transmission(self, stiffness, damping):
        self.stiffness = float(stiffness)
        self.damping = float(damping)

    def _reference_frequency(self, stiffness):
        """Dominant-mode frequency for a given stiffness (damping does not enter |lambda|)."""
        self._set_transmission(stiffness, 0.0)
        return self.dominant_mode().frequency

    def _tune_transmission(self, target, damping_ratio):
        """Solve the stiffness so that the dominant mode sits at ``target`` [rad/s].

        One stiffness for all six transmissions, so that the dominant mode of
        the simulator linearised at home sits at the target: the transmission
        mode (one that winds the springs up) with the largest heave
        participation, motors at constant torque. The frequency goes as
        sqrt(k) up to the small geometric stiffness of the preloaded springs,
        so ``k <- k (target / omega)^2`` converges in two or three
        linearisations (about 0.1 s). The damping is ``c = 2 zeta k / target``.
        """
        stiffness = 1e4
        for _ in range(10):
            frequency = self._reference_frequency(stiffness)
            if abs(frequency / target - 1.0) < 1e-6:
                break
            stiffness *= (target / frequency) ** 2
        self._set_transmission(stiffness, 2.0 * damping_ratio * stiffness / target)

    # -- state -------------------------------------------------------------------------------

    def reset(self, position=None, rotation=None):
        """Put the endplate at rest at a pose, held by the motors; time and noise restart.

        The holding brakes are released (see :meth:`set_brake`).

        Home is an unstable equilibrium under constant motor torques (gravity's
        geometric stiffness is negative in five directions), so without a
        controller the platform slowly falls away from it.
        """
        position = self.platform.home_position if position is None else np.asarray(position)
        rotation = np.eye(3) if rotation is None else np.asarray(rotation)
        self.q = self.chain.configuration(position, rotation)
        self.v = np.zeros(self.model.nv)
        self.holding_torques = self.static_torques(self.q)
        crank = self.chain.actuator_angles(self.q)
        if self.compliant:
            self.motor_angles = crank + self.holding_torques / self.stiffness
        else:
            self.motor_angles = crank
        self.motor_velocities = np.zeros(self._leg_count)
        self.brake_engaged = False
        self.applied_torques = self.holding_torques.copy()
        self._pending = deque()
        self.step_count = 0
        self.time = 0.0
        self.actuator_work = 0.0
        self.max_constraint_violation = 0.0
        self.projection_count = 0
        self.rng = np.random.default_rng(self.config.seed)
        self.acceleration = np.zeros(6)
        self._evaluate()
        self._sample_imu()

    def static_torques(self, q):
        """Crank torques that hold configuration ``q`` at rest [N m], shape (6,).

        The endplate acceleration is affine in the crank torques; six unit
        torques and the unforced case give the map, solved for zero acceleration.
        """
        zero_velocity = np.zeros(self.model.nv)
        unforced = self._endplate_acceleration(q, zero_velocity, self._rigid_dynamics(
            q, zero_velocity, np.zeros(self.model.nv)))
        columns = []
        for index in self.actuator_indices:
            torques = np.zeros(self.model.nv)
            torques[index] = 1.0
            columns.append(self._endplate_acceleration(
                q, zero_velocity, self._rigid_dynamics(q, zero_velocity, torques)) - unforced)
        return np.linalg.solve(np.column_stack(columns), -unforced)

    def endplate_pose(self):
        """True endplate pose ``(position, rotation)``, base frame."""
        position, rotation, _ = self.chain.endplate_state(self.q, self.v)
        return position, rotation

    def endplate_twist(self):
        """True endplate twist ``[v, w]``, base-frame axes [m/s, rad/s]."""
        return self.chain.endplate_state(self.q, self.v)[2]

    def endplate_acceleration(self):
        """True classical endplate acceleration at :attr:`acceleration_time`, base frame.

        The acceleration at the start of the last integration step, under the
        torque applied during it [m/s^2, rad/s^2].
        """
        return self.acceleration.copy()

    def crank_angles(self):
        """True crank angles theta [rad], shape (6,)."""
        return self.chain.actuator_angles(self.q)

    def crank_velocities(self):
        """True crank rates [rad/s], shape (6,)."""
        return self.chain.actuator_velocities(self.v)

    def encoder_angles(self):
        """What the encoders read: motor-side angles, quantised [rad], shape (6,).

        With a rigid transmission the motor angle is the crank angle.
        """
        angles = self.motor_angles if self.compliant else self.chain.actuator_angles(self.q)
        if self.config.encoder_quantisation_enabled:
            resolution = self.encoder_resolution
            angles = np.round(angles / resolution) * resolution
        return np.array(angles, dtype=float)

    def imu_sample(self):
        """The latest IMU sample (:class:`ImuSample`)."""
        return self.latest_imu

    def constraint_violation(self):
        """Largest rod-tip to spherical-joint distance now [m]."""
        residual = self.chain.constraint_residual(self.q).reshape(-1, 3)
        return float(np.max(np.linalg.norm(residual, axis=1)))

    def energy(self):
        """:class:`EnergyBalance` of the current state."""
        kinetic = self.chain.kinetic_energy(self.q, self.v)
        elastic = 0.0
        if self.compliant:
            kinetic += 0.5 * self.motor_inertia * float(self.motor_velocities
                                                        @ self.motor_velocities)
            twist = self.motor_angles - self.chain.actuator_angles(self.q)
            elastic = 0.5 * self.stiffness * float(twist @ twist)
        return EnergyBalance(kinetic, self.chain.potential_energy(self.q), elastic,
                             self.actuator_work)

    # -- commands and time -------------------------------------------------------------------

    def set_brake(self, engaged):
        """Engage (True) or release (False) the six motor holding brakes, from now on.

        An ideal holding brake on each motor shaft. With the compliant
        transmission the motor shafts are held: their velocities are set to
        zero at engagement and stay zero, their angles stay fixed, whatever
        the motor torque (the brake takes it); the structure still moves on
        the transmission springs, which the brake does not hold. With a rigid
        transmission the actuator joints themselves are held; with all six
        held the closed chain has no mobility, so the whole platform is at
        rest: every velocity is set to zero and the configuration stays fixed
        (the endplate acceleration reads zero, the IMU gravity only). The
        brake engages instantly, at any speed: the drive supervisor engages
        it at rest, or where lowering is impossible. Released, the dynamics
        are exactly those without the brake.

        Parameters
        ----------
        engaged : bool
        """
        engaged = bool(engaged)
        if engaged and not self.brake_engaged:
            if self.compliant:
                self.motor_velocities = np.zeros(self._leg_count)
            else:
                self.v = np.zeros(self.model.nv)
        self.brake_engaged = engaged

    def command(self, motor_torques):
        """Give motor torques [N m]; they act from ``time + delay`` until the next command.

        Commands are clipped at the torque limit when it is enabled.
        """
        torques = np.array(motor_torques, dtype=float).reshape(self._leg_count)
        if self.config.torque_limit_enabled:
            torques = np.clip(torques, -self.torque_limit, self.torque_limit)
        self._pending.append((self.step_count + self.delay_steps, torques))

    def step(self, motor_torques=None):
        """Advance one integration step, after giving ``motor_torques`` if not None."""
        if motor_torques is not None:
            self.command(motor_torques)
        pending = self._pending
        while pending and pending[0][0] <= self.step_count:
            self.applied_torques = pending.popleft()[1]
        accelerations, motor_accelerations = self._evaluate()
        if self.brake_engaged:
            if self.compliant:
                motor_accelerations = np.zeros(self._leg_count)
            else:
                accelerations = np.zeros(self.model.nv)
                self.acceleration = np.zeros(6)
        if self.step_count % self.imu_interval == 0:
            self._sample_imu()
        dt = self.timestep
        self.v = self.v + dt * accelerations
        self.q = pin.integrate(self.model, self.q, dt * self.v)
        if self.compliant:
            self.motor_velocities = self.motor_velocities + dt * motor_accelerations
            step = dt * self.motor_velocities
            self.motor_angles = self.motor_angles + step
        else:
            step = dt * self.v[self.actuator_indices]
        self.actuator_work += float(self.applied_torques @ step)
        self.step_count += 1
        self.time = self.step_count * dt
        if self.step_count % CONSTRAINT_CHECK_INTERVAL == 0:
            violation = self.constraint_violation()
            self.max_constraint_violation = max(self.max_constraint_violation, violation)
            if violation > self.config.projection_tolerance:
                self._project()

    def advance(self, duration, motor_torques=None):
        """Advance by ``duration`` [s] (rounded to whole steps), commanding first if given."""
        if motor_torques is not None:
            self.command(motor_torques)
        for _ in range(int(round(duration * self.config.rate))):
            self.step()

    # -- dynamics ----------------------------------------------------------------------------

    def _rigid_dynamics(self, q, v, tree_torques):
        return pin.constraintDynamics(self.model, self.data, q, v, tree_torques,
                                      self.constraint_models, self.constraint_datas,
                                      self.proximal)

    def _endplate_acceleration(self, q, v, accelerations, rotation=None):
        """Classical endplate acceleration in base-frame axes from the tree accelerations."""
        if rotation is None:
            rotation = pin.Quaternion(q[3:7]).toRotationMatrix()
        linear = accelerations[:3] + _cross(v[3:6], v[:3])
        return np.concatenate([rotation @ linear, rotation @ accelerations[3:6]])

    def _friction_torques(self, q, v, rotation):
        """Passive-joint friction as tree torques (universal axes, spherical joints)."""
        friction = self.config.friction
        torques = np.zeros(self.model.nv)
        smoothing = friction.smoothing_velocity
        universal = friction.universal
        if universal.coulomb or universal.viscous:
            torques[self.universal_indices] = -_smoothed_coulomb(
                v[self.universal_indices], universal.coulomb, universal.viscous, smoothing)[0]
        spherical = friction.spherical
        if spherical.coulomb or spherical.viscous:
            # World angular Jacobian columns of the leg joints: each rod turns with the
            # sum of its three columns times the leg rates.
            angular = pin.computeJointJacobians(self.model, self.data, q)[3:, 6:]
            legs = self._leg_count
            rod_rates = (angular * v[6:]).reshape(3, legs, LEG_DOF).sum(axis=2)
            relative = rod_rates - (rotation @ v[3:6])[:, None]
            speed = np.sqrt((relative * relative).sum(axis=0))
            scale = np.tanh(speed / smoothing) / np.maximum(speed, 1e-12 * smoothing)
            moment = (spherical.coulomb * scale + spherical.viscous) * relative
            # -moment on each rod, +moment on the endplate.
            torques[6:] -= (angular * np.repeat(moment, LEG_DOF, axis=1)).sum(axis=0)
            torques[3:6] += rotation.T @ moment.sum(axis=1)
        return torques

    def _evaluate(self):
        """Accelerations of the tree and the motors at the current state and applied torque."""
        q, v = self.q, self.v
        rotation = pin.Quaternion(q[3:7]).toRotationMatrix()
        self._rotation = rotation
        friction = self.config.friction
        tree = (self._friction_torques(q, v, rotation) if friction.enabled
                else self._zero_torques.copy())
        motor_accelerations = None
        actuator_friction = friction.actuator if friction.enabled else None
        if self.compliant:
            crank_rates = v[self.actuator_indices]
            transmitted = (self.stiffness * (self.motor_angles - q[7::LEG_DOF])
                           + self.damping * (self.motor_velocities - crank_rates))
            tree[self.actuator_indices] += transmitted
            net = self.applied_torques - transmitted
            inertia = self.motor_inertia
            if actuator_friction is not None:
                force, slope = _smoothed_coulomb(self.motor_velocities,
                                                 actuator_friction.coulomb,
                                                 actuator_friction.viscous,
                                                 self.config.friction.smoothing_velocity)
                net = net - force
                # Linearly implicit in the motor's own friction: stable at any slope.
                inertia = inertia + self.timestep * slope
            motor_accelerations = net / inertia
        else:
            tree[self.actuator_indices] += self.applied_torques
            if actuator_friction is not None:
                tree[self.actuator_indices] -= _smoothed_coulomb(
                    v[self.actuator_indices], actuator_friction.coulomb,
                    actuator_friction.viscous, self.config.friction.smoothing_velocity)[0]
        accelerations = self._rigid_dynamics(q, v, tree)
        self.acceleration = self._endplate_acceleration(q, v, accelerations, rotation)
        self.acceleration_time = self.time
        return accelerations, motor_accelerations

    def _project(self):
        """Legs back onto the constraints at the current endplate pose and twist."""
        position, rotation, twist = self.chain.endplate_state(self.q, self.v)
        self.q = self.chain.configuration(position, rotation, initial_legs=self.q[7:])
        self.v = self.chain.velocity(self.q, twist)
        self.projection_count += 1

    # -- sensors -----------------------------------------------------------------------------

    def _sample_imu(self):
        imu = self.config.imu
        rotation = self._rotation
        angular_velocity = rotation @ self.v[3:6]
        linear, angular = self.acceleration[:3], self.acceleration[3:]
        lever = rotation @ imu.mounting_position
        point = (linear + _cross(angular, lever)
                 + _cross(angular_velocity, _cross(angular_velocity, lever)))
        sensor = rotation @ imu.mounting_rotation
        specific_force = sensor.T @ (point - self.platform.gravity)
        rate = sensor.T @ angular_velocity
        if imu.bias_enabled:
            specific_force = specific_force + imu.accelerometer_bias
            rate = rate + imu.gyroscope_bias
        if imu.noise_enabled:
            specific_force = specific_force + self.rng.normal(0.0, imu.accelerometer_noise, 3)
            rate = rate + self.rng.normal(0.0, imu.gyroscope_noise, 3)
        self.latest_imu = ImuSample(self.time, specific_force, rate)

    # -- linearisation -----------------------------------------------------------------------

    def linearized_plant(self, position=None, rotation=None, clamp_motors=False, step=1e-6):
        """The simulator linearised about rest at a pose: ``x_dot = A x + B u``, ``y = C x``.

        See :func:`parallel_platform.simulator.linearization.linearize` for the
        state, input and output, and the parameters.

        Returns
        -------
        LinearizedPlant
            With n = 24 states (compliant) or 12 (rigid or clamped).
        """
        return linearize(self, position, rotation, clamp_motors, step)

    def linearized_dynamics(self, position=None, rotation=None, clamp_motors=False,
                            step=1e-6):
        """State matrix ``A`` of :meth:`linearized_plant`, shape (n, n)."""
        return self.linearized_plant(position, rotation, clamp_motors, step).state_matrix

    def modes(self, position=None, rotation=None, clamp_motors=False):
        """Oscillatory modes of :meth:`linearized_plant`, lowest frequency first."""
        return oscillatory_modes(self.linearized_plant(position, rotation, clamp_motors))

    def dominant_mode(self, position=None, rotation=None, clamp_motors=False):
        """The transmission mode with the largest heave participation (the seed's vibration).

        See :func:`parallel_platform.simulator.linearization.dominant_transmission_mode`.

        Returns
        -------
        Mode or None
            None when the linearised simulator has no oscillatory transmission
            mode (rigid transmission).
        """
        return dominant_transmission_mode(self.modes(position, rotation, clamp_motors),
                                          clamp_motors)
