"""Online reference integrator: an acceleration reference becomes a consistent pose and twist.

The pose and twist references follow from the reference acceleration by integration on SE(3)
(`ReferenceIntegrator`), optionally anchored to a pose reference (`anchor_acceleration`).
"""

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from parallel_platform.control import DesiredState, pose_error


def anchor_terms(frequency, position, rotation, twist, integrator):
    """The two terms of the anchor ``alpha = w^2 e + 2 w (v - v_i)``: the pull and its damping.

    ``e`` is the pose error of the integrator's pose against ``(position,
    rotation)`` (base-frame axes) and ``v - v_i`` the twist error: added to the
    acceleration the integrator integrates, ``alpha`` makes its pose follow
    the target below ``w`` (critically damped) and lets the acceleration pass
    through above it.  The terms come separately so that each caller keeps
    its order of summation (and the committed design's numbers, to the bit).

    Parameters
    ----------
    frequency : float
        Natural frequency ``w`` of the pull [rad/s].
    position, rotation, twist : numpy.ndarray
        Target pose (base frame) and twist ``[v, w]`` [m, -, m/s, rad/s].
    integrator : ReferenceIntegrator
        The integrator pulled.

    Returns
    -------
    tuple of numpy.ndarray, shape (6,)
        ``w^2 e`` and ``2 w (v - v_i)`` [m/s^2, rad/s^2].
    """
    return (frequency ** 2 * pose_error(position, rotation, integrator.position,
                                        integrator.rotation),
            2.0 * frequency * (twist - integrator.twist))


def anchor_acceleration(frequency, position, rotation, twist, integrator):
    """The anchor ``alpha`` of `anchor_terms`, summed [m/s^2, rad/s^2], shape (6,)."""
    pull, damping = anchor_terms(frequency, position, rotation, twist, integrator)
    return pull + damping


@dataclass(frozen=True)
class ReferenceIntegratorConfig:
    """Settings of :class:`ReferenceIntegrator`.

    Attributes
    ----------
    period : float
        Integration step, the control period [s].
    anchor_frequency : float
        Natural frequency of the pull towards the pose reference [rad/s];
        zero to integrate freely.
    """

    period: float
    anchor_frequency: float = 0.0


class ReferenceIntegrator:
    """Integrates a classical endplate acceleration into pose and twist, on SE(3).

    Parameters
    ----------
    config : ReferenceIntegratorConfig
    position : numpy.ndarray, shape (3,)
        Starting endplate position [m], base frame.
    rotation : numpy.ndarray, shape (3, 3)
        Starting orientation.

    Notes
    -----
    The seed's dynamically controlled platform G has the reference
    *acceleration* as its input (section 4.2): the pose and velocity
    references of eq. 3 must follow from it, otherwise the PD terms of eq. 3
    would fight every acceleration correction that the H-infinity loop adds.
    This integrator produces them. The optional anchor pulls the integrated
    pose towards a pose reference (e.g. a driving simulator's washout output)
    through a critically damped second-order loop that is much slower than
    the acceleration loop, so that integration drift never leaves the
    workspace while the acceleration passes through unchanged above the
    anchor bandwidth.

    With a constant acceleration over a step the update is exact for the
    linear part (``p += v h + a h^2 / 2``) and for a rotation about a fixed
    axis (``R = exp((w h + dw h^2 / 2)) R``).
    """

    def __init__(self, config, position, rotation=None):
        self.config = config
        self.reset(position, rotation)

    def reset(self, position, rotation=None, twist=None):
        """Restart at a pose (identity orientation when omitted), at rest unless ``twist``."""
        self.position = np.array(position, dtype=float)
        self.rotation = np.eye(3) if rotation is None else np.array(rotation, dtype=float)
        self.twist = np.zeros(6) if twist is None else np.array(twist, dtype=float)

    def state(self, acceleration):
        """The reference for this instant: current pose and twist with ``acceleration``."""
        return DesiredState(self.position.copy(), self.rotation.copy(), self.twist.copy(),
                            np.asarray(acceleration, dtype=float).copy())

    def step(self, acceleration, anchor=None):
        """Emit the reference for this period and advance one period.

        Parameters
        ----------
        acceleration : numpy.ndarray, shape (6,)
            Reference acceleration held over this period [m/s^2, rad/s^2].
        anchor : DesiredState, optional
            Pose (and twist) reference to pull towards; used only when the
            anchor frequency is positive.

        Returns
        -------
        DesiredState
            The reference at the start of the period; its acceleration
            includes the anchor correction, so pose, twist and acceleration
            stay mutually consistent.
        """
        acceleration = np.asarray(acceleration, dtype=float)
        frequency = self.config.anchor_frequency
        if anchor is not None and frequency > 0.0:
            pull, damping = anchor_terms(frequency, anchor.position, anchor.rotation,
                                         anchor.twist, self)
            acceleration = acceleration + pull + damping
        reference = self.state(acceleration)
        h = self.config.period
        self.position = self.position + self.twist[:3] * h + 0.5 * acceleration[:3] * h * h
        self.rotation = pin.exp3(self.twist[3:] * h + 0.5 * acceleration[3:] * h * h) \
            @ self.rotation
        self.twist = self.twist + acceleration * h
        return reference
