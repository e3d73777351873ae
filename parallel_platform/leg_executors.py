"""Fast leg executors: all legs in one Pinocchio model, and a shared-memory process pool."""

import collections
import math
import mmap
import multiprocessing
from multiprocessing import shared_memory
import os
import select
import time
import weakref

import numpy as np
import pinocchio as pin

from parallel_platform.dynamics import build_leg_chains, InverseDynamicsResult
from parallel_platform.kinematics import KinematicsError, PlatformKinematics, solve, TWO_PI
from parallel_platform.leg_chain import LegStepResult, UNIVERSAL_JOINT_LIMIT
from parallel_platform.processes import single_threaded_children

LEG_NQ = 7
LEG_NV = 6
_SINE_OF_UNIVERSAL_LIMIT = math.sin(UNIVERSAL_JOINT_LIMIT)


try:  # numpy's batched LAPACK inverse without np.linalg.inv's Python-level checks
    from numpy.linalg import _umath_linalg

    def _batched_inverse(matrices):
        return _umath_linalg.inv(matrices, signature='d->d')
except (ImportError, AttributeError):  # pragma: no cover
    _batched_inverse = np.linalg.inv


# _NEGATIVE_SKEW @ p is skew(-p), the matrix of -p x (.).
_NEGATIVE_SKEW = np.zeros((3, 3, 3))
for _row, _column, _axis, _sign in ((0, 1, 2, 1.0), (0, 2, 1, -1.0), (1, 0, 2, -1.0),
                                    (1, 2, 0, 1.0), (2, 0, 1, 1.0), (2, 1, 0, -1.0)):
    _NEGATIVE_SKEW[_row, _column, _axis] = _sign


class StackedLegResults:
    """The per-leg results of one cycle as a sequence of :class:`LegStepResult`.

    Built lazily from the stacked arrays of a fused evaluation (one object per
    cycle instead of six named tuples); indexing gives leg ``i``'s result as
    views into those arrays.
    """

    __slots__ = ('inverse_jacobians', 'joint_torques', 'configurations', 'joint_velocities',
                 'joint_accelerations')

    def __init__(self, inverse_jacobians, joint_torques, configurations, joint_velocities,
                 joint_accelerations):
        self.inverse_jacobians = inverse_jacobians
        self.joint_torques = joint_torques
        self.configurations = configurations
        self.joint_velocities = joint_velocities
        self.joint_accelerations = joint_accelerations

    def __len__(self):
        return len(self.joint_torques)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return tuple(self[i] for i in range(len(self))[index])
        return LegStepResult(self.inverse_jacobians[index], self.joint_torques[index],
                             self.configurations[index], self.joint_velocities[index],
                             self.joint_accelerations[index])

    def __iter__(self):
        return (self[i] for i in range(len(self)))


def combine_stacked(inverse_jacobians, joint_torques, joint_accelerations, rotor_inertia):
    """Seed steps 5-6 on stacked arrays: S, W and ``tau_1 = S^-T sum_i G_i^T tau_i``.

    Parameters
    ----------
    inverse_jacobians : numpy.ndarray, shape (6, 6, 6)
        G_i per leg (leg, joint, twist component).
    joint_torques, joint_accelerations : numpy.ndarray, shape (6, 6)
        tau_i [N m] and theta_ddot_i [rad/s^2] per leg.
    rotor_inertia : float
        Reflected rotor inertia of each actuator [kg m^2].

    Returns
    -------
    torques, actuator_jacobian, actuator_accelerations : numpy.ndarray
        tau_1 (6,) [N m], S (6, 6) and theta_ddot_1 (6,) [rad/s^2].
    """
    actuator_jacobian = inverse_jacobians[:, 0, :].copy()
    actuator_accelerations = joint_accelerations[:, 0].copy()
    generalized_force = joint_torques.reshape(-1) @ inverse_jacobians.reshape(-1, 6)
    torques = solve(actuator_jacobian.T, generalized_force)
    torques += rotor_inertia * actuator_accelerations
    if not np.maximum.reduce(np.abs(torques)) < math.inf:  # non-finite: a singular G_i
        raise KinematicsError('singular configuration: Jacobian not invertible')
    return torques, actuator_jacobian, actuator_accelerations


class FusedLegModel:
    """A subset of the leg chains as subtrees of one Pinocchio model.

    One ``computeJointJacobians``, one ``computeJointJacobiansTimeVariation``
    and one ``rnea`` serve all the legs of the subset; the closed-form leg
    configurations and the 6x6 inverses are vectorised over the legs. The
    joints, placements and inertias are copied from the per-leg
    :class:`~parallel_platform.leg_chain.LegChain` models, so the numbers are
    those of :meth:`LegChain.step` to rounding.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    kinematics : parallel_platform.kinematics.PlatformKinematics
    leg_chains : sequence of parallel_platform.leg_chain.LegChain
        All six chains (only those in ``leg_indices`` are used).
    leg_indices : sequence of int
        Legs of this subset, ascending.

    Notes
    -----
    Configuration of the fused model: leg ``k`` of the subset occupies
    ``q[7 k: 7 k + 7]`` and ``v[6 k: 6 k + 6]`` in the leg chain's own order.
    """

    def __init__(self, platform, kinematics, leg_chains, leg_indices):
        self.leg_indices = np.array(leg_indices, dtype=int)
        count = len(self.leg_indices)
        self.count = count
        model = pin.Model()
        model.name = 'legs_' + '_'.join(str(i) for i in self.leg_indices)
        model.gravity = pin.Motion(platform.gravity, np.zeros(3))
        tip_transposed, rod_home = [], []
        for index in self.leg_indices:
            chain = leg_chains[index]
            ids = {0: 0}
            for joint in range(1, chain.model.njoints):
                ids[joint] = model.addJoint(ids[chain.model.parents[joint]],
                                            chain.model.joints[joint],
                                            chain.model.jointPlacements[joint],
                                            f'{chain.model.names[joint]}_{index}')
                model.appendBodyToJoint(ids[joint], chain.model.inertias[joint],
                                        pin.SE3.Identity())
            tip_transposed.append(chain.tip_attitude_in_crank.T)
            rod_home.append(chain.model.jointPlacements[chain.spherical_joint].rotation.T)
        if model.nq != LEG_NQ * count or model.nv != LEG_NV * count:
            raise ValueError('leg chains must have nq = 7 and nv = 6')
        self.model = model
        self.data = model.createData()
        self.crank_length = platform.crank_length
        self.rod_length = platform.rod_length
        self._attitudes_transposed = kinematics._attitudes_transposed[self.leg_indices]
        self._tip_transposed = np.array(tip_transposed)
        self._rod_home = np.array(rod_home)
        # Heading of the universal frame's z axis (horizontal) in the crank frame [rad].
        self._tip_heading = np.array([math.atan2(tip[2, 1], tip[2, 0])
                                      for tip in self._tip_transposed])
        self._rod_frame = np.zeros((count, 3, 3))
        self._kinematics = kinematics
        self._configuration = np.empty((count, LEG_NQ))
        self._shift = np.eye(6)

    def configuration(self, position, rotation, joints, crank_angles):
        """Stacked leg configurations theta_i (closed form, eq. 1), shape (k, 7).

        Parameters
        ----------
        position, rotation
            Endplate pose in the base frame.
        joints : numpy.ndarray, shape (k, 3)
            Spherical-joint centres in each leg's actuator frame [m].
        crank_angles : numpy.ndarray, shape (k,)
            Assembly-branch crank angles at that pose [rad].

        Raises
        ------
        KinematicsError
            If a universal joint comes within 5 deg of its singularity.
        """
        cosines, sines = np.cos(crank_angles), np.sin(crank_angles)
        # Rod from crank tip to spherical joint, actuator frame [m].
        rod = joints.copy()
        rod[:, 0] -= self.crank_length * cosines
        rod[:, 1] -= self.crank_length * sines
        unit = rod * (1.0 / self.rod_length)
        axial = unit[:, 2]  # sin of the second universal angle (first axis = actuator axis)
        if not np.maximum.reduce(np.abs(axial)) <= _SINE_OF_UNIVERSAL_LIMIT:
            leg = self.leg_indices[int(np.argmax(np.abs(axial)))]
            raise KinematicsError(f'leg {leg}: universal joint near its singularity')
        second = np.arcsin(axial)
        # First universal angle: heading of the rod about the actuator axis, from the
        # crank and the universal frame's zero heading.
        first = np.arctan2(rod[:, 1], rod[:, 0]) - crank_angles - self._tip_heading
        if not np.maximum.reduce(np.abs(first)) <= math.pi:
            first -= TWO_PI * np.rint(first * (1.0 / TWO_PI))
        # Rod frame (universal_2) in the actuator frame, as rows: x = (u - sin b z) / cos b,
        # y = (z x u) / cos b, z = rod direction, with u the actuator axis.
        cos_second = np.cos(second)
        scaled = unit[:, :2] * (1.0 / cos_second)[:, None]
        frame = self._rod_frame
        frame[:, 2, :] = unit
        frame[:, 0, :2] = scaled * (-axial)[:, None]
        frame[:, 0, 2] = cos_second
        frame[:, 1, 0] = scaled[:, 1]
        frame[:, 1, 1] = -scaled[:, 0]
        # Spherical joint rotation: (its parent frame at identity)^T R.
        spherical = self._rod_home @ frame @ (self._attitudes_transposed @ rotation)
        q = self._configuration
        q[:, 0] = crank_angles
        q[:, 1] = first
        q[:, 2] = second
        _quaternions_into(spherical, q[:, 3:])
        return q

    def inverse_jacobians(self, position, q):
        """G_i = J_i^-1 for every leg at the stacked configuration ``q``, shape (k, 6, 6).

        ``J_i`` is the endplate-frame Jacobian in base-frame axes
        (``LOCAL_WORLD_ALIGNED``), shifted from Pinocchio's world-frame joint
        Jacobians to the endplate origin ``position`` [m]; :meth:`dynamics`
        then works at that position.
        """
        world = pin.computeJointJacobians(self.model, self.data, q.reshape(-1))
        # Spatial velocity at the world origin to [velocity of the endplate origin, w].
        shift = self._shift
        shift[:3, 3:] = _NEGATIVE_SKEW @ position
        return _batched_inverse(shift @ world.reshape(6, self.count, LEG_NV).transpose(1, 0, 2))

    def dynamics(self, q, inverse_jacobians, twist, acceleration):
        """Joint motion (eq. 4, 5) and RNEA torques of every leg of the subset.

        Evaluated at the endplate position of the last :meth:`inverse_jacobians`.

        Parameters
        ----------
        q : numpy.ndarray, shape (k, 7)
            Stacked leg configurations.
        inverse_jacobians : numpy.ndarray, shape (k, 6, 6)
            G_i from :meth:`inverse_jacobians`.
        twist, acceleration : numpy.ndarray, shape (6,)
            Endplate twist [m/s, rad/s] and commanded classical acceleration
            [m/s^2, rad/s^2], base-frame axes.

        Returns
        -------
        joint_torques, joint_velocities, joint_accelerations : numpy.ndarray, shape (k, 6)
        """
        velocities = inverse_jacobians @ twist
        velocity = velocities.reshape(-1)
        configuration = q.reshape(-1)
        world_rate = pin.computeJointJacobiansTimeVariation(self.model, self.data,
                                                            configuration, velocity)
        # dJ_w theta_dot per leg: drift of the spatial velocity at the world origin; shifted
        # to the endplate origin it is a_p - w x v, so the classical drift adds w x v.
        spatial = (world_rate.reshape(6, self.count, LEG_NV).transpose(1, 0, 2)
                   @ velocities[:, :, None])[:, :, 0]
        vx, vy, vz, wx, wy, wz = twist.tolist()
        target = acceleration - (wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx,
                                 0.0, 0.0, 0.0)
        accelerations = (inverse_jacobians
                         @ (target - spatial @ self._shift.T)[:, :, None])[:, :, 0]
        torques = pin.rnea(self.model, self.data, configuration, velocity,
                           accelerations.reshape(-1))
        return torques.reshape(self.count, LEG_NV), velocities, accelerations

    def evaluate(self, position, rotation, twist, acceleration, joints, crank_angles):
        """All of seed step 4 for the subset: (G, tau, q, theta_dot, theta_ddot), stacked."""
        q = self.configuration(position, rotation, joints, crank_angles)
        inverse_jacobians = self.inverse_jacobians(position, q)
        torques, velocities, accelerations = self.dynamics(q, inverse_jacobians, twist,
                                                           acceleration)
        return inverse_jacobians, torques, q.copy(), velocities, accelerations


# Flattened rotation (row major) to (4 w x, 4 w y, 4 w z, trace) of its quaternion.
_QUATERNION_TERMS = np.zeros((9, 4))
_QUATERNION_TERMS[[7, 2, 3], [0, 1, 2]] = 1.0
_QUATERNION_TERMS[[5, 6, 1], [0, 1, 2]] = -1.0
_QUATERNION_TERMS[[0, 4, 8], 3] = 1.0
_QUATERNION_OFFSET = np.array([0.0, 0.0, 0.0, 1.0])


def _quaternions_into(rotations, out):
    """Unit quaternions (x, y, z, w) of stacked rotations into ``out`` (k, 4).

    Eigen's (and so Pinocchio's) formula for a positive trace, ``t = trace + 1``:
    ``(R21 - R12, R02 - R20, R10 - R01, t) / (2 sqrt(t))``; rotations of 120 deg
    or more (never reached by a spherical joint in the workspace) go through
    :class:`pinocchio.Quaternion` one by one.
    """
    terms = rotations.reshape(-1, 9) @ _QUATERNION_TERMS + _QUATERNION_OFFSET
    if np.minimum.reduce(terms[:, 3]) > 1.0:
        out[...] = terms * (0.5 / np.sqrt(terms[:, 3]))[:, None]
        return
    for row, rotation in zip(out, rotations):
        row[:] = pin.Quaternion(rotation).coeffs()


class _LegForwardKinematics:
    """Forward kinematics that keeps its last pose's per-leg data for the dynamics."""

    def __init__(self, kinematics):
        self.kinematics = kinematics
        self.pose = None
        self.joints = None
        self.crank_angles = None

    def solve(self, angles, initial_position, initial_rotation, tolerance, max_iterations):
        position, rotation, joints, crank, iterations = (
            self.kinematics.forward_kinematics_with_legs(
                angles, initial_position, initial_rotation, tolerance, max_iterations))
        self.pose, self.joints, self.crank_angles = (position, rotation), joints, crank
        return position, rotation, joints, crank, iterations

    def legs_at(self, position, rotation):
        """Joint centres and crank angles at the pose: from the last solve when it is this pose.

        The hand-over is by identity of the pose arrays (the controller passes
        the very arrays forward kinematics returned) and happens once.
        """
        pose = self.pose
        if pose is not None and pose[0] is position and pose[1] is rotation:
            self.pose = None
            return self.joints, self.crank_angles
        joints = self.kinematics.leg_joints(position, rotation)
        return joints, self.kinematics.crank_angles_of_joints(joints)


class FusedLegExecutor:
    """All six legs in one Pinocchio model, with forward kinematics handing over its leg data.

    Use as ``VirtualCutInverseDynamics(platform, FusedLegExecutor(platform))``;
    :class:`~parallel_platform.control.ResolvedAccelerationController` then
    also takes its :meth:`forward_kinematics`, whose last pose's crank angles,
    joint centres and leg Jacobians the next :meth:`inverse_dynamics` at that
    pose reuses.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    """

    name = 'fused'

    def __init__(self, platform):
        self.platform = platform
        self.kinematics = PlatformKinematics(platform)
        self.leg_chains = build_leg_chains(platform, self.kinematics)
        self.model = FusedLegModel(platform, self.kinematics, self.leg_chains,
                                   range(len(platform.legs)))
        self.rotor_inertia = platform.actuator.rotor_inertia
        self._jacobian_pose = None
        self._jacobians = None
        self.cycles = 0

    def forward_kinematics(self, angles, initial_position, initial_rotation, tolerance=1e-10,
                           max_iterations=20):
        """As :meth:`PlatformKinematics.forward_kinematics`; S from the leg Jacobians.

        The returned S is gathered from the first rows of the ``G_i`` at the
        converged pose, which the following :meth:`inverse_dynamics` at that
        pose reuses (equal to the closed-form S to rounding).
        """
        position, rotation, joints, crank, iterations = (
            self.kinematics.forward_kinematics_with_legs(
                np.asarray(angles, dtype=float), initial_position, initial_rotation,
                tolerance, max_iterations))
        model = self.model
        self._jacobians = model.inverse_jacobians(
            position, model.configuration(position, rotation, joints, crank))
        self._jacobian_pose = (position, rotation)
        return position, rotation, self._jacobians[:, 0, :].copy(), iterations

    def inverse_dynamics(self, position, rotation, twist, acceleration):
        """The whole virtual-cut inverse dynamics (seed steps 4-6) for one cycle.

        Arguments as for
        :meth:`~parallel_platform.dynamics.VirtualCutInverseDynamics.actuator_torques`.

        Returns
        -------
        parallel_platform.dynamics.InverseDynamicsResult
        """
        model = self.model
        pose = self._jacobian_pose
        if pose is not None and pose[0] is position and pose[1] is rotation:
            self._jacobian_pose = None
            q = model._configuration
            inverse_jacobians = self._jacobians
        else:
            self._jacobian_pose = None  # the configuration buffer is about to change
            joints = self.kinematics.leg_joints(position, rotation)
            q = model.configuration(position, rotation, joints,
                                    self.kinematics.crank_angles_of_joints(joints))
            inverse_jacobians = model.inverse_jacobians(position, q)
        torques, velocities, accelerations = model.dynamics(q, inverse_jacobians, twist,
                                                            acceleration)
        actuator_torques, jacobian, actuator_accelerations = combine_stacked(
            inverse_jacobians, torques, accelerations, self.rotor_inertia)
        self.cycles += 1
        return InverseDynamicsResult(actuator_torques, jacobian, actuator_accelerations,
                                     StackedLegResults(inverse_jacobians, torques, q.copy(),
                                                       velocities, accelerations))

    def map(self, position, rotation, twist, acceleration):
        """The six :class:`LegStepResult` for one cycle (the generic executor interface)."""
        return list(self.inverse_dynamics(position, rotation, twist, acceleration).legs)

    def status(self):
        """Diagnostics: ``{'name', 'cycles'}``."""
        return {'name': self.name, 'cycles': self.cycles}

    def close(self):
        """Nothing to release."""


# -- shared-memory process pool ---------------------------------------------------------------

# Control words (int64) at the start of each worker's block.
_SEQUENCE, _DONE, _SLEEPING, _STOP, _READY, _FAILED, _DISPATCH_NS, _TAKEN = range(8)
_CONTROL_WORDS = 8
_LONGEST_PERIOD_NS = 20_000_000  # slower cycles are not predicted
_INPUT_FIXED = 3 + 9 + 6 + 6  # position, rotation, twist, acceleration


def _block_layout(count):
    """Float offsets of one worker's block: input, then output, for ``count`` legs."""
    sizes = {'state': _INPUT_FIXED, 'joints': 3 * count, 'crank': count,
             'inverse_jacobians': 36 * count, 'torques': 6 * count, 'q': 7 * count,
             'velocities': 6 * count, 'accelerations': 6 * count}
    layout, offset = {}, _CONTROL_WORDS
    for name, size in sizes.items():
        layout[name] = (offset, offset + size)
        offset += size
    return layout, offset


class _WorkerBlock:
    """Typed numpy views on one worker's shared block (parent or worker side)."""

    def __init__(self, buffer, count):
        layout, size = _block_layout(count)
        self.control = np.ndarray((_CONTROL_WORDS,), np.int64, buffer)
        floats = np.ndarray((size,), np.float64, buffer)
        self.state = floats[slice(*layout['state'])]
        self.joints = floats[slice(*layout['joints'])].reshape(count, 3)
        self.crank = floats[slice(*layout['crank'])]
        start, _ = layout['inverse_jacobians']
        _, stop = layout['accelerations']
        self.output = floats[start:stop]
        self.inverse_jacobians = floats[slice(*layout['inverse_jacobians'])].reshape(count, 6, 6)
        self.torques = floats[slice(*layout['torques'])].reshape(count, 6)
        self.q = floats[slice(*layout['q'])].reshape(count, 7)
        self.velocities = floats[slice(*layout['velocities'])].reshape(count, 6)
        self.accelerations = floats[slice(*layout['accelerations'])].reshape(count, 6)


def _block_bytes(count):
    return 8 * _block_layout(count)[1]


def _worker_main(platform, leg_indices, shm_name, wake_reader, policy):
    """Worker process: own the fused model of ``leg_indices``, serve cycles until told to stop.

    Waiting policy (``policy`` dict, seconds): after a cycle, sleep on the
    wake pipe until ``wake_margin`` before the next dispatch is due (the last
    one plus the median of the last nine intervals, for periods under
    20 ms: a periodic control loop); then spin
    on the sequence counter (pure spin for ``spin_pure``, then spin with
    ``sched_yield`` up to ``spin_window``); then sleep on the pipe with a
    back-off doubling from 1 ms up to ``max_sleep``. The parent writes the
    pipe only when the worker says it sleeps: at the start of each cycle's
    forward kinematics (a heads-up some 40 us before the dispatch) and at the
    dispatch. End of file on the pipe means the parent is gone: exit.
    """
    kinematics = PlatformKinematics(platform)
    model = FusedLegModel(platform, kinematics, build_leg_chains(platform, kinematics),
                          leg_indices)
    descriptor = os.open('/dev/shm/' + shm_name.lstrip('/'), os.O_RDWR)
    try:
        buffer = mmap.mmap(descriptor, _block_bytes(len(leg_indices)))
    finally:
        os.close(descriptor)
    block = _WorkerBlock(buffer, len(leg_indices))
    control = block.control
    wake = wake_reader.fileno()
    os.set_blocking(wake, False)
    margin_ns = int(policy['wake_margin'] * 1e9)
    spin_pure_ns = int(policy['spin_pure'] * 1e9)
    spin_window_ns = int(policy['spin_window'] * 1e9)
    max_sleep = policy['max_sleep']
    seen = int(control[_SEQUENCE])
    control[_READY] = os.getpid()
    last_dispatch = 0
    intervals = collections.deque(maxlen=9)  # between recent dispatches [ns]
    clock = time.monotonic_ns

    def sleep(timeout_s):
        """Sleep on the wake pipe; False when the parent has gone."""
        control[_SLEEPING] = 1
        try:
            if control[_SEQUENCE] != seen or control[_STOP]:
                return True
            if select.select([wake], [], [], max(0.0, timeout_s))[0]:
                try:
                    if not os.read(wake, 4096):
                        return False
                except BlockingIOError:
                    pass
            return True
        finally:
            control[_SLEEPING] = 0

    while not control[_STOP]:
        if control[_SEQUENCE] == seen:
            now = clock()
            if len(intervals) >= 5:  # periodic cycles: sleep until just before the next one
                period = sorted(intervals)[len(intervals) // 2]
                if period < _LONGEST_PERIOD_NS:
                    wake_at = last_dispatch + period - margin_ns
                    if wake_at - now > 50_000 and not sleep((wake_at - now) * 1e-9):
                        return
            start = clock()
            while control[_SEQUENCE] == seen and not control[_STOP]:
                elapsed = clock() - start
                if elapsed > spin_window_ns:
                    break
                if elapsed > spin_pure_ns:
                    os.sched_yield()
            backoff = 1e-3
            while control[_SEQUENCE] == seen and not control[_STOP]:
                if not sleep(backoff):
                    return
                backoff = min(2.0 * backoff, max_sleep)
            continue
        sequence = int(control[_SEQUENCE])
        if sequence < 0:  # a probe of the handshake alone
            seen = sequence
            control[_DONE] = sequence
            continue
        dispatched_at = int(control[_DISPATCH_NS])
        if last_dispatch:
            intervals.append(dispatched_at - last_dispatch)
        last_dispatch = dispatched_at
        state = block.state.copy()
        joints, crank = block.joints.copy(), block.crank.copy()
        seen = sequence
        if control[_SEQUENCE] != sequence:
            continue  # inputs overwritten while copying: this cycle was given up on
        control[_TAKEN] = sequence
        try:
            inverse_jacobians, torques, q, velocities, accelerations = model.evaluate(
                state[:3], state[3:12].reshape(3, 3), state[12:18], state[18:24],
                joints, crank)
        except (KinematicsError, np.linalg.LinAlgError):
            control[_FAILED] = sequence
            control[_DONE] = sequence
            continue
        block.inverse_jacobians[...] = inverse_jacobians
        block.torques[...] = torques
        block.q[...] = q
        block.velocities[...] = velocities
        block.accelerations[...] = accelerations
        control[_DONE] = sequence


class _Worker:
    """Parent-side handle of one worker process and its shared block."""

    def __init__(self, context, platform, leg_indices, policy):
        self.leg_indices = tuple(int(i) for i in leg_indices)
        self.count = len(self.leg_indices)
        self.memory = shared_memory.SharedMemory(create=True, size=_block_bytes(self.count))
        self.block = _WorkerBlock(self.memory.buf, self.count)
        self.block.control[:] = 0
        self.context, self.platform, self.policy = context, platform, policy
        self.process = None
        self.poller = None
        self.wake_writer = None
        self.dispatched = 0
        self.retry_at = 0.0
        self.window_given = self.window_served = 0
        self.benched_until = 0  # cycle count before which the worker is not used

    def start(self):
        """Start (or restart) the process; it is usable once ``ready``."""
        control = self.block.control
        control[_READY] = 0
        control[_STOP] = 0
        control[_SLEEPING] = 0
        reader, writer = self.context.Pipe(duplex=False)
        self.process = self.context.Process(
            target=_worker_main, name=f'leg_worker_{"_".join(map(str, self.leg_indices))}',
            args=(self.platform, self.leg_indices, self.memory.name, reader, self.policy),
            daemon=True)
        with single_threaded_children():
            self.process.start()
        reader.close()
        self.wake_writer = writer
        self.poller = select.poll()
        self.poller.register(self.process.sentinel, select.POLLIN)

    @property
    def ready(self):
        return bool(self.process is not None
                    and self.block.control[_READY] == self.process.pid)

    def alive(self):
        """False once the process has exited (non-blocking, via its sentinel)."""
        return self.process is not None and not self.poller.poll(0)

    def wake(self):
        """Write the wake pipe if the worker sleeps on it."""
        if self.block.control[_SLEEPING]:
            try:
                os.write(self.wake_writer.fileno(), b'\0')
            except OSError:
                pass  # full of wake-ups already, or the worker has gone (the join sees it)

    def dispatch(self, sequence, state=None, joints=None, crank=None):
        """Publish the inputs, then the sequence number; wake the worker if it sleeps."""
        block = self.block
        if state is not None:
            block.state[...] = state
            block.joints[...] = joints
            block.crank[...] = crank
        block.control[_DISPATCH_NS] = time.monotonic_ns()
        block.control[_SEQUENCE] = sequence
        self.dispatched = sequence
        self.wake()

    def stop(self, timeout=2.0):
        """Ask the process to stop, then terminate and kill it if it does not."""
        if self.process is None:
            return
        self.block.control[_STOP] = 1
        try:
            os.write(self.wake_writer.fileno(), b'\0')
        except OSError:
            pass
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout)
        self.process.close()
        self.wake_writer.close()
        self.process = None

    def release(self):
        self.block = None
        self.memory.close()
        self.memory.unlink()


def _close_workers(workers):
    for worker in workers:
        try:
            worker.stop()
        finally:
            worker.release()


class SharedMemoryPoolLegExecutor:
    """Persistent worker processes over shared memory; the parent computes its own share.

    The legs are split between the parent and ``workers`` processes, each
    owning a :class:`FusedLegModel` of its legs, built once. Per cycle the
    parent writes the endplate state (and the forward-kinematics leg data) to
    each worker's shared block and bumps its sequence counter (one dispatch),
    computes its own legs, then waits for each worker's done counter to reach
    that sequence (one join) and copies its outputs. Outputs are accepted only
    for the sequence just dispatched, so no torque is computed from stale data.

    A worker that has died (checked through its process sentinel while
    waiting), fails, or has not answered within ``join_timeout`` has its legs
    computed by the parent in that cycle, counted in :meth:`status`; a dead
    worker is restarted at once (the new process is used once it says it is
    ready, until then the parent computes its legs).

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    workers : int, optional
        Worker processes; ``os.cpu_count() - 1`` (at least 1, at most 5) when omitted.
    start_method : str
        ``'forkserver'`` (default): workers are forked from a single-threaded
        server process started by fork+exec, never from the caller, so
        starting or restarting them beside rclpy/DDS threads is safe.
    join_timeout : float
        Longest wait for a live worker that has started the cycle before the
        parent computes its legs [s].
    steal_unstarted : bool
        When the parent has finished its own share and a worker has not yet
        taken the cycle (descheduled on a loaded machine, or still waking),
        compute its legs in the parent instead of waiting (default True).
        False makes the parent wait up to ``join_timeout`` in any case.
    wake_margin, spin_pure, spin_window, max_sleep : float
        Worker waiting policy [s] (see :func:`_worker_main`).
    ready_timeout : float
        Longest wait at start-up for the workers to build their models [s].
    max_restarts : int
        Restarts of dead workers over the pool's life; beyond that the parent
        computes their legs (a worker that keeps dying must not cost a restart
        every cycle).
    bench_window, bench_cycles : int
        A worker whose share was done by the parent in more than 3/4 of the
        last ``bench_window`` cycles it was given (a loaded machine: it is not
        scheduled in time) is neither woken nor dispatched for the next
        ``bench_cycles`` cycles; with no worker in use the parent runs all legs
        in one fused model, so the pool then costs what the fused executor
        does instead of two half-size evaluations plus the handshake.

    Notes
    -----
    Create the pool before ``rclpy.init()`` (the forkserver is then launched
    from a process without DDS threads; later restarts go through it). The
    shared blocks are ``multiprocessing.shared_memory`` segments created and
    unlinked by the parent; the workers map them by name through ``/dev/shm``
    without registering them with a resource tracker, so a worker's exit never
    unlinks them. Workers exit when the parent's wake pipe reaches end of file
    (the parent died) or on :meth:`close`. The counters rely on aligned 8-byte
    stores being atomic and ordered (x86-64 and the Python interpreter's own
    ordering).
    """

    name = 'pool'

    def __init__(self, platform, workers=None, start_method='forkserver', join_timeout=5e-4,
                 wake_margin=2.5e-4, spin_pure=2e-5, spin_window=4e-4, max_sleep=2e-2,
                 ready_timeout=60.0, steal_unstarted=True, max_restarts=20,
                 bench_window=200, bench_cycles=2000):
        leg_count = len(platform.legs)
        if workers is None:
            workers = max(1, min(leg_count - 1, (os.cpu_count() or 2) - 1))
        if not 1 <= workers < leg_count:
            raise ValueError(f'workers must be in 1..{leg_count - 1}, got {workers}')
        self.platform = platform
        self.kinematics = PlatformKinematics(platform)
        self.leg_chains = build_leg_chains(platform, self.kinematics)
        self.rotor_inertia = platform.actuator.rotor_inertia
        shares = np.array_split(np.arange(leg_count), workers + 1)
        self.parent_legs = shares[0]
        self.parent_model = FusedLegModel(platform, self.kinematics, self.leg_chains,
                                          self.parent_legs)
        # Models of the workers' legs, for the cycles the parent computes them.
        self.fallback_models = [FusedLegModel(platform, self.kinematics, self.leg_chains, share)
                                for share in shares[1:]]
        # All legs at once, for the cycles in which no worker is used.
        self.all_legs_model = FusedLegModel(platform, self.kinematics, self.leg_chains,
                                            range(leg_count))
        self.bench_window, self.bench_cycles = bench_window, bench_cycles
        self.join_timeout_ns = int(join_timeout * 1e9)
        self.steal_unstarted = steal_unstarted
        self.max_restarts = max_restarts
        policy = {'wake_margin': wake_margin, 'spin_pure': spin_pure,
                  'spin_window': spin_window, 'max_sleep': max_sleep}
        context = multiprocessing.get_context(start_method)
        if start_method == 'forkserver':  # restarts fork with the modules already imported
            context.set_forkserver_preload(['parallel_platform.leg_executors'])
        self.workers = []
        self._finalizer = weakref.finalize(self, _close_workers, self.workers)
        for share in shares[1:]:
            self.workers.append(_Worker(context, platform, share, policy))
        for worker in self.workers:
            worker.start()
        self._wait_ready(ready_timeout)
        self._legs = _LegForwardKinematics(self.kinematics)
        self._sequence = 0
        self._leg_count = leg_count
        self._inverse_jacobians = np.empty((leg_count, 6, 6))
        self._torques = np.empty((leg_count, 6))
        self._q = np.empty((leg_count, 7))
        self._velocities = np.empty((leg_count, 6))
        self._accelerations = np.empty((leg_count, 6))
        self._state = np.empty(_INPUT_FIXED)
        self.counters = {'cycles': 0, 'worker_cycles': 0, 'restarts': 0, 'fallbacks': 0,
                         'benched': 0, 'benchings': 0,
                         'fallbacks_dead': 0, 'fallbacks_late': 0, 'fallbacks_not_started': 0,
                         'fallbacks_not_ready': 0, 'fallbacks_failed': 0}
        self.last_fallback = None
        self.last_start_error = None

    def _wait_ready(self, timeout):
        deadline = time.monotonic() + timeout
        while not all(worker.ready for worker in self.workers):
            for worker in self.workers:
                if not worker.ready and not worker.alive():
                    self.close()
                    raise RuntimeError(f'leg worker {worker.leg_indices} exited at start-up')
            if time.monotonic() > deadline:
                self.close()
                raise RuntimeError('leg workers did not start in time')
            time.sleep(1e-3)

    def forward_kinematics(self, angles, initial_position, initial_rotation, tolerance=1e-10,
                           max_iterations=20):
        """As :meth:`PlatformKinematics.forward_kinematics`, keeping the leg data for the pool.

        Also wakes sleeping workers, so that they spin by the time of the dispatch.
        """
        cycle = self.counters['cycles']
        for worker in self.workers:
            if cycle >= worker.benched_until:
                worker.wake()
        position, rotation, joints, crank, iterations = self._legs.solve(
            np.asarray(angles, dtype=float), initial_position, initial_rotation, tolerance,
            max_iterations)
        jacobian = self.kinematics.actuator_jacobian(position, rotation, crank)
        return position, rotation, jacobian, iterations

    def inverse_dynamics(self, position, rotation, twist, acceleration):
        """Virtual-cut inverse dynamics (seed steps 4-6): parent and workers in parallel.

        Arguments and result as for :meth:`FusedLegExecutor.inverse_dynamics`.
        """
        joints, crank = self._legs.legs_at(position, rotation)
        self._sequence += 1
        sequence = self._sequence
        state = self._state
        state[:3] = position
        state[3:12] = rotation.reshape(-1)
        state[12:18] = twist
        state[18:] = acceleration
        cycle = self.counters['cycles']
        dispatched = []
        for worker in self.workers:
            if cycle < worker.benched_until:
                self.counters['benched'] += 1
            elif worker.ready:
                legs = worker.leg_indices
                worker.dispatch(sequence, state, joints[legs[0]:legs[-1] + 1],
                                crank[legs[0]:legs[-1] + 1])
                dispatched.append(worker)
            else:
                self._fallback('not_ready', worker)
                self._tend(worker)
        if not dispatched:
            self._store(range(self._leg_count), self.all_legs_model.evaluate(
                position, rotation, twist, acceleration, joints, crank))
        else:
            own = self.parent_model.evaluate(position, rotation, twist, acceleration,
                                             joints[self.parent_legs], crank[self.parent_legs])
            self._store(self.parent_model.leg_indices, own)
            for index, worker in enumerate(self.workers):
                if worker not in dispatched:
                    model = self.fallback_models[index]
                    self._store(model.leg_indices, model.evaluate(
                        position, rotation, twist, acceleration, joints[model.leg_indices],
                        crank[model.leg_indices]))
                elif self._join(worker, sequence):
                    self._copy(worker)
                    self.counters['worker_cycles'] += 1
                    self._score(worker, True)
                else:
                    self._score(worker, False)
                    model = self.fallback_models[index]
                    self._store(model.leg_indices, model.evaluate(
                        position, rotation, twist, acceleration, joints[model.leg_indices],
                        crank[model.leg_indices]))
        actuator_torques, jacobian, actuator_accelerations = combine_stacked(
            self._inverse_jacobians, self._torques, self._accelerations, self.rotor_inertia)
        self.counters['cycles'] += 1
        return InverseDynamicsResult(actuator_torques, jacobian, actuator_accelerations,
                                     StackedLegResults(self._inverse_jacobians.copy(),
                                                       self._torques.copy(), self._q.copy(),
                                                       self._velocities.copy(),
                                                       self._accelerations.copy()))

    def _store(self, legs, evaluated):
        inverse_jacobians, torques, q, velocities, accelerations = evaluated
        first, last = legs[0], legs[-1] + 1
        self._inverse_jacobians[first:last] = inverse_jacobians
        self._torques[first:last] = torques
        self._q[first:last] = q
        self._velocities[first:last] = velocities
        self._accelerations[first:last] = accelerations

    def _copy(self, worker):
        block = worker.block
        first, last = worker.leg_indices[0], worker.leg_indices[-1] + 1
        self._inverse_jacobians[first:last] = block.inverse_jacobians
        self._torques[first:last] = block.torques
        self._q[first:last] = block.q
        self._velocities[first:last] = block.velocities
        self._accelerations[first:last] = block.accelerations
        # The worker only writes outputs for a later sequence, which is not yet dispatched.

    def _join(self, worker, sequence):
        """Wait for ``worker`` to finish ``sequence``; False if it must be computed here."""
        control = worker.block.control
        if control[_DONE] == sequence:
            return self._accept(worker, sequence)
        if self.steal_unstarted and control[_TAKEN] != sequence:
            # Not even started while the parent did its own share (descheduled, or asleep):
            # cheaper to compute its legs here than to wait for it to be scheduled.
            if not worker.alive():
                self._fallback('dead', worker)
                self._restart(worker)
            else:
                self._fallback('not_started', worker)
            return False
        start = time.monotonic_ns()
        check_every = 50_000
        next_check = start + check_every
        while control[_DONE] != sequence:
            now = time.monotonic_ns()
            if now - start > 20_000:
                os.sched_yield()  # let the worker run if it shares this core
            if now >= next_check:
                if not worker.alive():
                    self._fallback('dead', worker)
                    self._restart(worker)
                    return False
                if now - start > self.join_timeout_ns:
                    self._fallback('late', worker)
                    return False
                next_check = now + check_every
        return self._accept(worker, sequence)

    def _accept(self, worker, sequence):
        if worker.block.control[_FAILED] == sequence:
            self._fallback('failed', worker)
            return False
        return True

    def _fallback(self, reason, worker):
        self.counters['fallbacks'] += 1
        self.counters['fallbacks_' + reason] += 1
        self.last_fallback = {'reason': reason, 'legs': worker.leg_indices,
                              'cycle': self.counters['cycles']}

    def _score(self, worker, served):
        """Count a dispatched share; bench a worker that seldom gets to run in time."""
        worker.window_given += 1
        worker.window_served += served
        if worker.window_given >= self.bench_window:
            if 4 * worker.window_served < worker.window_given:
                worker.benched_until = self.counters['cycles'] + 1 + self.bench_cycles
                self.counters['benchings'] += 1
            worker.window_given = worker.window_served = 0

    def _tend(self, worker):
        """A worker that is not ready: restart it if it has died, else let it start."""
        if worker.process is None:
            if time.monotonic() >= worker.retry_at:
                self._restart(worker)
        elif not worker.alive():
            self._restart(worker)

    def _restart(self, worker):
        """Replace a dead worker (about 1 ms through the forkserver), at most ``max_restarts``."""
        if worker.process is not None:
            worker.process.join(1.0)  # it has exited: the forkserver reaps it
            worker.process.close()
            worker.wake_writer.close()
            worker.process = None
        if self.counters['restarts'] >= self.max_restarts:
            worker.retry_at = math.inf  # gave up: the parent computes these legs from now on
            return
        self.counters['restarts'] += 1
        try:
            worker.start()
        except Exception as error:  # e.g. the forkserver is gone; try again in a second
            worker.process = None
            worker.retry_at = time.monotonic() + 1.0
            self.last_start_error = repr(error)

    def map(self, position, rotation, twist, acceleration):
        """The six :class:`LegStepResult` for one cycle (the generic executor interface)."""
        return list(self.inverse_dynamics(position, rotation, twist, acceleration).legs)

    def dispatch_round_trip(self):
        """One dispatch and join with empty work per worker; the elapsed time [s].

        Measures only the shared-memory handshake (the worker sees a sequence
        whose input it does not evaluate: the 'probe' writes no output).
        """
        start = time.perf_counter_ns()
        self._sequence += 1
        for worker in self.workers:
            worker.dispatch(-self._sequence)
        begun = time.monotonic_ns()
        for worker in self.workers:
            while worker.block.control[_DONE] != -self._sequence:
                waited = time.monotonic_ns() - begun
                if waited > 100_000_000:
                    break
                if waited > 20_000:
                    os.sched_yield()  # let a worker that shares this core run
        return (time.perf_counter_ns() - start) * 1e-9

    def status(self):
        """Diagnostics for the node to publish.

        Returns
        -------
        dict
            ``cycles``; ``worker_cycles`` (worker shares accepted);
            ``fallbacks`` (worker shares computed by the parent) and per reason
            ``fallbacks_not_started`` (worker not running yet when the parent
            finished its share), ``fallbacks_late`` (started, not done within
            ``join_timeout``), ``fallbacks_dead``, ``fallbacks_not_ready``
            (restarting), ``fallbacks_failed`` (the worker's legs raised);
            ``restarts``; ``benched`` (worker shares not offered because the
            worker was benched) and ``benchings``; ``workers`` (legs, pid,
            ready, benched); ``parent_legs``;
            ``last_fallback`` (reason, legs, cycle) and ``last_start_error``.
        """
        status = {'name': self.name, **self.counters,
                  'workers': [{'legs': list(w.leg_indices),
                               'pid': None if w.process is None else w.process.pid,
                               'ready': w.ready,
                               'benched': self.counters['cycles'] < w.benched_until}
                              for w in self.workers],
                  'parent_legs': [int(i) for i in self.parent_legs],
                  'last_fallback': self.last_fallback,
                  'last_start_error': self.last_start_error}
        return status

    def close(self):
        """Stop the workers and unlink the shared memory (idempotent)."""
        self._finalizer()


def select_fastest_executor(platform, candidates=('serial', 'fused', 'pool'), cycles=200,
                            **pool_options):
    """Build each candidate executor, time it, keep the fastest and close the others.

    The trial runs the whole control cycle (forward kinematics from the
    encoder angles, eq. 3, inverse dynamics) of a
    :class:`~parallel_platform.control.ResolvedAccelerationController` along
    a short smooth trajectory, the candidates interleaved cycle by cycle.

    Returns
    -------
    executor : object
        The fastest executor, with its ``selection`` attribute set to the report.
    report : dict
        ``{'chosen': name, 'trial_median_us': {name: median}, 'cycles': cycles}``.
    """
    from parallel_platform.control import (ControlGains, DesiredState,
                                           ResolvedAccelerationController)
    from parallel_platform.dynamics import make_leg_executor, VirtualCutInverseDynamics
    kinematics = PlatformKinematics(platform)
    executors, controllers = {}, {}
    try:
        for name in candidates:
            executors[name] = (make_leg_executor(name, platform, **pool_options)
                               if name == 'pool' else make_leg_executor(name, platform))
            controllers[name] = ResolvedAccelerationController(
                platform, ControlGains.uniform(25.0), 1e-3,
                inverse_dynamics=VirtualCutInverseDynamics(platform, executors[name]))
        references, angles = [], []
        for step in range(cycles):
            t = step * 1e-3
            offset = np.array([0.05 * math.sin(2.0 * t), 0.04 * math.sin(1.5 * t),
                               0.05 * math.sin(3.0 * t)])
            rotation = pin.exp3(np.array([0.1 * math.sin(1.3 * t), 0.08 * math.sin(2.1 * t),
                                          0.1 * math.sin(0.9 * t)]))
            references.append(DesiredState(platform.home_position + offset, rotation))
            angles.append(kinematics.crank_angles(platform.home_position + offset, rotation))
        for controller in controllers.values():
            controller.reset(angles[0], references[0].position, references[0].rotation)
        samples = {name: [] for name in candidates}
        for reference, measured in zip(references, angles):
            for name, controller in controllers.items():
                start = time.perf_counter_ns()
                controller.update(measured, reference)
                samples[name].append(time.perf_counter_ns() - start)
        medians = {name: float(np.median(values[cycles // 4:])) * 1e-3
                   for name, values in samples.items()}
        chosen = min(medians, key=medians.get)
    except BaseException:
        for executor in executors.values():
            executor.close()
        raise
    for name, executor in executors.items():
        if name != chosen:
            executor.close()
    report = {'chosen': chosen, 'trial_median_us': medians, 'cycles': cycles}
    executors[chosen].selection = report
    return executors[chosen], report


def build_dynamic_controller(platform, config, executor='auto', **pool_options):
    """The resolved acceleration controller of ``config`` on the leg executor ``executor``.

    What :func:`parallel_platform.closed_loop.build_controller` builds for
    ``kind='dynamic'``, with the legs run by the executor of that name (see
    :data:`parallel_platform.dynamics.LEG_EXECUTORS`) or an executor object.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    config : parallel_platform.closed_loop.DynamicControlConfig
    executor : str or object
        ``'auto'`` (default: the fastest of serial, fused and pool by a short
        timed trial), ``'serial'``, ``'fused'``, ``'pool'``, ``'pickle_pool'``.
    **pool_options
        For the pool (``workers``, ``join_timeout``, ...).

    Returns
    -------
    parallel_platform.control.ResolvedAccelerationController
        ``controller.inverse_dynamics.executor`` has ``name``, ``status()``
        and ``close()``, and after ``'auto'`` ``selection`` (the trial report).
        Close it (``controller.inverse_dynamics.close()``) on shutdown.
    """
    from parallel_platform.control import ResolvedAccelerationController
    from parallel_platform.dynamics import make_leg_executor, VirtualCutInverseDynamics
    if isinstance(executor, str):
        executor = (make_leg_executor(executor, platform, **pool_options)
                    if executor in ('pool', 'auto') else make_leg_executor(executor, platform))
    try:
        return ResolvedAccelerationController(
            platform, config.gains, config.period,
            inverse_dynamics=VirtualCutInverseDynamics(platform, executor),
            evaluate_dynamics_at=config.evaluate_dynamics_at,
            velocity_cutoff_frequency=config.velocity_cutoff_frequency)
    except BaseException:
        executor.close()
        raise


__all__ = ['FusedLegExecutor', 'FusedLegModel', 'SharedMemoryPoolLegExecutor',
           'StackedLegResults', 'build_dynamic_controller', 'combine_stacked',
           'select_fastest_executor']
