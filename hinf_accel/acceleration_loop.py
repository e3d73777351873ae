"""One period of the acceleration feedback: anchor, measurement complement, compensator, pose.

`AccelerationLoop` is what the feedback node, the offline plant and a loop host run per control
period; the pose reference of the dynamic controller is the integral of its output.
"""

import dataclasses

import numpy as np

from parallel_platform.reference import (anchor_terms, ReferenceIntegrator,
                                         ReferenceIntegratorConfig)

#: Natural frequency of the anchor of the integrated command to the reference pose [rad/s].
ANCHOR_FREQUENCY = 0.5
#: Corner below which the measurement is the command instead of the IMU [rad/s].
COMPLEMENT_FREQUENCY = 5.0


@dataclasses.dataclass(frozen=True)
class AccelerationLoopSettings:
    """Settings of `AccelerationLoop`.

    Attributes
    ----------
    period : float
        Control period [s].
    anchor_frequency : float
        Natural frequency ``w`` of the critically damped pull of the
        integrated command towards the reference pose [rad/s]; 0: none.
    complement_frequency : float
        Corner ``W`` of the complementary measurement [rad/s]: the
        compensator sees the IMU above it and the command below it; 0: the
        IMU at every frequency (the loop then holds ``y = r`` at DC, and a
        residual accelerometer bias ``b`` moves the pose by ``b / w^2``).
    """

    period: float
    anchor_frequency: float = ANCHOR_FREQUENCY
    complement_frequency: float = COMPLEMENT_FREQUENCY

    def __post_init__(self):
        if not (np.isfinite(self.period) and self.period > 0.0):
            raise ValueError(f'period: must be positive, got {self.period!r}')
        for name in ('anchor_frequency', 'complement_frequency'):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0.0 <= value < np.pi / self.period):
                raise ValueError(f'{name}: must be in [0, {np.pi / self.period:.4g}) rad/s, '
                                 f'got {value!r}')


class VelocityCorrectedTare:
    """The accelerometer tare at rest, less the mean acceleration of its window.

    At rest the specific force is ``R^T (a - g)`` plus the bias; a tare that
    takes the mean of ``f + R^T g`` as the bias also takes the mean of ``a``
    over its window, which is not zero while the platform settles after the
    controller starts (3.0 mm/s^2 of heave over 0.2-1.0 s on the simulated
    platform, whose bias is 50 mm/s^2; the noise adds 0.7 mm/s^2 RMS).  That
    mean is the velocity change over the window divided by its length, and
    the forward kinematics knows the velocity at both ends: the slope of a
    straight line through its positions over the first and the last
    fortieth of the window (its differentiated velocity is too noisy with
    quantised encoders: 0.7 mm/s RMS in surge at rest).

    Parameters
    ----------
    measurement : parallel_platform.measurement.ImuMeasurement
        Whose ``offset`` the tare sets.
    period : float
        Sample period [s].
    """

    def __init__(self, measurement, period):
        self.measurement = measurement
        self.period = float(period)
        self.positions = []
        self.rotation = None

    def collect(self, specific_force, rotation, position):
        """One sample at rest.

        Parameters
        ----------
        specific_force : numpy.ndarray, shape (3,)
            [m/s^2], sensor frame.
        rotation : numpy.ndarray, shape (3, 3)
            Forward-kinematics orientation at the sample (endplate to base).
        position : numpy.ndarray, shape (3,)
            Forward-kinematics position of the endplate origin [m], base frame.
        """
        self.measurement.collect_tare(specific_force, rotation)
        self.positions.append(np.array(position, dtype=float))
        self.rotation = np.asarray(rotation, dtype=float)

    def finish(self):
        """Set and return the offset: the window's mean less its mean acceleration [m/s^2]."""
        self.measurement.finish_tare()
        count = len(self.positions)
        block = max(2, count // 40)
        if count >= 2 * block:
            positions = np.array(self.positions)
            times = np.arange(block) * self.period
            start = np.polyfit(times, positions[:block], 1)[0]
            end = np.polyfit(times, positions[-block:], 1)[0]
            mean_acceleration = (end - start) / ((count - block) * self.period)
            sensor = self.rotation @ self.measurement.mounting_rotation
            self.measurement.offset = self.measurement.offset - sensor.T @ mean_acceleration
        self.positions = []
        return self.measurement.offset


class AccelerationLoop:
    """The 2-DOF compensator between the user reference and the dynamic controller, one period.

    Parameters
    ----------
    compensator : hinf_accel.compensator.AccelerationCompensator or None
        ``K_hat`` per axis; None: pass-through (``u = r'``).
    settings : AccelerationLoopSettings
    position : numpy.ndarray, shape (3,)
        Start of the integrated command (the controller's pose reference) [m], base frame.
    rotation : numpy.ndarray, shape (3, 3), optional
        Its orientation (identity when omitted).

    Notes
    -----
    Per period ``k``, with the reference pose, twist and acceleration ``r_k``
    and the measured acceleration ``y_k`` (the IMU sample of ``t_k-1``)::

        r'_k = r_k + w^2 e_k + 2 w (v_k - v_c,k)        anchor of the integrated command c
        b_k  = b_k-1 + (1 - exp(-W T)) (y_k - u_k-1 - b_k-1)
        y'_k = y_k - b_k                                 complementary measurement
        u_k  = K_hat(r'_k, y'_k)                         (u_k = r'_k before the tare)
        c    <- integral of u_k (pose and twist)         the dynamic controller's reference

    ``b`` is ``y - u`` low-passed at ``W``, so ``y' = HP y + LP u``: the
    IMU above ``W``, the command below it.  Below the band of the
    acceleration loop the dynamic controller makes the platform follow the
    integrated command exactly (its pose loop), so there ``u`` *is* the
    platform's acceleration, while an accelerometer's DC content is its
    bias.  With ``y`` alone the compensator's gain of 120-155 at DC
    holds ``y = r'``, i.e. the true acceleration ``r' - b``, and the anchor
    settles at a pose ``b / w^2`` off the reference (4 mm per mm/s^2 at
    0.5 rad/s; the drift of issue #18).  With ``y'`` the loop's DC
    equation is ``u = r'``, the anchor's equilibrium is the reference pose
    whatever the bias, and the loop gain is unchanged wherever ``G`` is 1
    (``G`` being the plant from ``u`` to ``y``): ``y' - G u = LP (1 - G) u
    + HP b``.  A washout of the correction instead would cut the loop gain
    of ~120 and move its low crossover up by that factor.

    The anchor sits in the compensator's reference (added to ``u`` it would
    be rejected as a disturbance by the acceleration loop); with the
    complement its pose pull acts on the platform at ``w``.
    """

    def __init__(self, compensator, settings, position, rotation=None):
        self.compensator = compensator
        self.settings = settings
        self._complement_gain = 1.0 - np.exp(-settings.complement_frequency * settings.period)
        self.reset(position, rotation)

    def reset(self, position, rotation=None):
        """Restart at rest at a pose: no bias estimate, no previous command."""
        self.commanded = ReferenceIntegrator(ReferenceIntegratorConfig(self.settings.period),
                                             position, rotation)
        self.bias = np.zeros(6)
        self.previous_command = None
        self.loop_reference = np.zeros(6)
        self.measurement = np.zeros(6)
        self.desired = None

    def enable(self):
        """Switch the compensator on (bumpless)."""
        if self.compensator is not None:
            self.compensator.enable()

    def disable(self):
        """Switch the compensator off (fading to the reference)."""
        if self.compensator is not None:
            self.compensator.disable()

    def step(self, position, rotation, twist, acceleration, measured=None, fresh=True):
        """One period: the command ``u`` to the dynamic controller.

        Parameters
        ----------
        position, rotation, twist : numpy.ndarray
            Reference pose (base frame) and twist ``[v, w]`` [m, -, m/s, rad/s].
        acceleration : numpy.ndarray, shape (6,)
            Reference acceleration ``r`` [m/s^2, rad/s^2], base-frame axes.
        measured : numpy.ndarray, shape (6,), optional
            Measured acceleration ``y`` (tared); None until the tare is done
            (the command is then ``r'``).
        fresh : bool, optional
            Whether ``measured`` is a new sample (see
            `hinf_accel.compensator.AxisCompensator.step`).

        Returns
        -------
        numpy.ndarray, shape (6,)
            ``u`` [m/s^2, rad/s^2].  `desired` is the dynamic controller's
            reference of this period (the integrated command at its start,
            with ``u``); `commanded` has advanced to the next period.
        """
        frequency = self.settings.anchor_frequency
        loop_reference = np.asarray(acceleration, dtype=float)
        if frequency > 0.0:
            pull, damping = anchor_terms(frequency, position, rotation, twist, self.commanded)
            loop_reference = loop_reference + pull + damping
        if measured is None:
            command = loop_reference.copy()
            self.measurement = np.zeros(6)
        else:
            measured = np.asarray(measured, dtype=float)
            if fresh and self.previous_command is not None:
                self.bias = self.bias + self._complement_gain * (
                    measured - self.previous_command - self.bias)
            self.measurement = measured - self.bias
            command = loop_reference.copy() if self.compensator is None else np.asarray(
                self.compensator.step(loop_reference, self.measurement, fresh), dtype=float)
            self.previous_command = command
        self.loop_reference = loop_reference
        self.desired = self.commanded.step(command)
        return command
