"""Platform model of a 6-RUS rotary parallel platform, loaded from YAML."""

from dataclasses import dataclass
import math

import numpy as np

from parallel_platform.config import (ConfigError, default_config_dir, FieldReader,
                                      load_config_file)

NUMBER_OF_LEGS = 6

#: The six platform axes, in the order of every 6-vector of the package:
#: translations along and rotations about the base frame's x, y, z.
AXIS_NAMES = ('surge', 'sway', 'heave', 'roll', 'pitch', 'yaw')
#: Index of heave in `AXIS_NAMES`.
HEAVE = AXIS_NAMES.index('heave')


@dataclass(frozen=True)
class RigidBodyInertia:
    """Mass properties of one rigid body.

    Attributes
    ----------
    mass : float
        Mass [kg].
    center_of_mass : numpy.ndarray, shape (3,)
        Centre of mass in the body frame [m].
    rotational_inertia : numpy.ndarray, shape (3, 3)
        Rotational inertia about the centre of mass, in body-frame axes [kg m^2].
    """

    mass: float
    center_of_mass: np.ndarray
    rotational_inertia: np.ndarray

    def combined_with(self, other):
        """Return the inertia of this body rigidly joined to ``other`` (same frame)."""
        mass = self.mass + other.mass
        com = (self.mass * self.center_of_mass + other.mass * other.center_of_mass) / mass
        inertia = np.zeros((3, 3))
        for body in (self, other):
            offset = body.center_of_mass - com
            inertia += body.rotational_inertia + body.mass * (
                offset @ offset * np.eye(3) - np.outer(offset, offset))
        return RigidBodyInertia(mass, com, inertia)


@dataclass(frozen=True)
class LegGeometry:
    """Geometry of one R-U-S leg, in the base frame unless stated.

    Attributes
    ----------
    pivot : numpy.ndarray, shape (3,)
        Point on the actuator axis where the crank is mounted [m].
    axis : numpy.ndarray, shape (3,)
        Unit vector of the actuator axis; positive rotation is right-handed about it.
    crank_zero_direction : numpy.ndarray, shape (3,)
        Unit vector, perpendicular to ``axis``, along the crank at actuator angle zero.
    endplate_joint : numpy.ndarray, shape (3,)
        Centre of the spherical joint in the endplate frame [m].
    """

    pivot: np.ndarray
    axis: np.ndarray
    crank_zero_direction: np.ndarray
    endplate_joint: np.ndarray

    @property
    def crank_quarter_direction(self):
        """Unit vector along the crank at actuator angle +90 deg (``axis x zero``)."""
        return np.cross(self.axis, self.crank_zero_direction)


@dataclass(frozen=True)
class ActuatorSpec:
    """Rotary actuator (servo motor with gearbox), reflected to the crank side.

    Attributes
    ----------
    torque_limit : float
        Peak output torque [N m].
    velocity_limit : float
        Peak output speed [rad/s].
    angle_limits : tuple of float
        Lower and upper crank angle [rad].
    rotor_inertia : float
        Rotor and gearbox inertia reflected to the output shaft [kg m^2].
    """

    torque_limit: float
    velocity_limit: float
    angle_limits: tuple
    rotor_inertia: float


@dataclass(frozen=True)
class PlatformModel:
    """Rigid-body model of the whole platform.

    Frames: the base frame is fixed to the floor, z up; the endplate frame is
    fixed to the endplate with its origin at the centre of the spherical
    joints. The crank frame has its origin on the actuator axis at ``pivot``,
    x along the crank and z along the actuator axis. The rod frame has its
    origin at the universal-joint centre and z along the rod towards the
    spherical joint.

    Attributes
    ----------
    legs : tuple of LegGeometry
        The six legs, in joint order.
    crank_length, rod_length : float
        Actuator axis to universal joint, and universal to spherical joint [m].
    crank, rod, endplate, payload : RigidBodyInertia
        Mass properties in the crank, rod, endplate and endplate frame.
    actuator : ActuatorSpec
        The actuators (all six alike).
    gravity : numpy.ndarray, shape (3,)
        Gravitational acceleration in the base frame [m/s^2].
    home_position : numpy.ndarray, shape (3,)
        Endplate origin at home, base frame [m]; the home orientation is identity.
    workspace_translation : float
        Half range of surge, sway and heave about home that the design must reach [m].
    workspace_rotation : float
        Half range of roll, pitch and yaw about home that the design must reach [rad].
    """

    legs: tuple
    crank_length: float
    rod_length: float
    crank: RigidBodyInertia
    rod: RigidBodyInertia
    endplate: RigidBodyInertia
    payload: RigidBodyInertia
    actuator: ActuatorSpec
    gravity: np.ndarray
    home_position: np.ndarray
    workspace_translation: float
    workspace_rotation: float

    @property
    def moving_platform(self):
        """Endplate and payload together, in the endplate frame."""
        return self.endplate.combined_with(self.payload)


def _unit(vector, field):
    norm = np.linalg.norm(vector)
    if norm < 1e-9:
        raise ConfigError(f'{field}: must not be the zero vector')
    return vector / norm


def _inertia(reader):
    field = reader.field
    mass = reader.number('mass', minimum=0.0)
    com = reader.vector('center_of_mass', 3, default=None)
    moments = reader.vector('inertia', 6, default=None)
    ixx, iyy, izz, ixy, ixz, iyz = moments
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    eigenvalues = np.linalg.eigvalsh(inertia)
    if eigenvalues.min() < -1e-12:
        raise ConfigError(f'{field}.inertia: not positive semi-definite '
                          f'(eigenvalues {eigenvalues.round(6).tolist()})')
    principal = np.sort(eigenvalues)
    if principal[0] + principal[1] < principal[2] - 1e-9:
        raise ConfigError(f'{field}.inertia: violates the triangle inequality of a rigid body')
    return RigidBodyInertia(mass, com, inertia)


def platform_from_dict(document, source='platform'):
    """Build a :class:`PlatformModel` from a parsed YAML document.

    Parameters
    ----------
    document : dict
        Parsed YAML with a top-level ``platform`` mapping.
    source : str
        Name used at the start of error messages.

    Returns
    -------
    PlatformModel

    Raises
    ------
    ConfigError
        If a field is missing, of the wrong type, or physically invalid; the
        message names the field, e.g. ``platform.legs[2].axis``.
    """
    if not isinstance(document, dict) or not isinstance(document.get('platform'), dict):
        raise ConfigError(f'{source}: expected a top-level mapping "platform"')
    root = FieldReader(document['platform'], 'platform')
    field = root.field
    legs_node = root.mapping.get('legs')
    if not isinstance(legs_node, list) or len(legs_node) != NUMBER_OF_LEGS:
        raise ConfigError(f'{field}.legs: expected a list of {NUMBER_OF_LEGS} legs, '
                          f'got {legs_node!r:.80}')
    legs = []
    for index, leg_node in enumerate(legs_node):
        leg = FieldReader(leg_node, f'{field}.legs[{index}]')
        axis = _unit(leg.vector('axis', 3, default=None), leg.name('axis'))
        zero = _unit(leg.vector('crank_zero_direction', 3, default=None),
                     leg.name('crank_zero_direction'))
        if abs(axis @ zero) > 1e-6:
            raise ConfigError(f'{leg.name("crank_zero_direction")}: must be perpendicular to '
                              f'axis (dot product {axis @ zero:.3g})')
        zero = _unit(zero - (axis @ zero) * axis, leg.name('crank_zero_direction'))
        legs.append(LegGeometry(
            pivot=leg.vector('pivot', 3, default=None), axis=axis, crank_zero_direction=zero,
            endplate_joint=leg.vector('endplate_joint', 3, default=None)))
    crank, rod = root.section('crank'), root.section('rod')
    actuator_node, workspace = root.section('actuator'), root.section('workspace')
    angle_limits = actuator_node.vector('angle_limits_deg', 2, default=None)
    if not angle_limits[0] < angle_limits[1]:
        raise ConfigError(f'{field}.actuator.angle_limits_deg: lower must be below upper')
    actuator = ActuatorSpec(
        torque_limit=actuator_node.number('torque_limit', strictly_positive=True),
        velocity_limit=actuator_node.number('velocity_limit', strictly_positive=True),
        angle_limits=tuple(np.deg2rad(angle_limits)),
        rotor_inertia=actuator_node.number('rotor_inertia', minimum=0.0))
    model = PlatformModel(
        legs=tuple(legs),
        crank_length=crank.number('length', strictly_positive=True),
        rod_length=rod.number('length', strictly_positive=True),
        crank=_inertia(crank), rod=_inertia(rod),
        endplate=_inertia(root.section('endplate')), payload=_inertia(root.section('payload')),
        actuator=actuator,
        gravity=root.vector('gravity', 3, default=None),
        home_position=root.vector('home_position', 3, default=None),
        workspace_translation=workspace.number('translation', minimum=0.0),
        workspace_rotation=np.deg2rad(workspace.number('rotation_deg', minimum=0.0)))
    if model.moving_platform.mass <= 0.0:
        raise ConfigError(f'{field}.endplate.mass: endplate and payload must have mass')
    _check_home_reachable(model)
    return model


def _check_home_reachable(model):
    for index, leg in enumerate(model.legs):
        joint = model.home_position + leg.endplate_joint
        offset = joint - leg.pivot
        radial = offset - (offset @ leg.axis) * leg.axis
        reach = np.linalg.norm(radial)
        # The universal joint circles the axis at crank_length; the rod must span the gap.
        nearest = math.hypot(reach - model.crank_length, offset @ leg.axis)
        farthest = math.hypot(reach + model.crank_length, offset @ leg.axis)
        if not nearest < model.rod_length < farthest:
            raise ConfigError(f'platform.legs[{index}]: home pose not reachable: rod length '
                              f'{model.rod_length} m outside ({nearest:.3f}, {farthest:.3f}) m')


def load_platform(path):
    """Load a :class:`PlatformModel` from a YAML file.

    Parameters
    ----------
    path : str or pathlib.Path
        File such as ``config/platform.yaml``.

    Returns
    -------
    PlatformModel

    Raises
    ------
    ConfigError
        If the file cannot be parsed or a field is invalid (the message names it).
    """
    return load_config_file(path, 'platform', platform_from_dict)


def load_default_platform():
    """Load ``platform.yaml`` from :func:`default_config_dir`."""
    return load_platform(default_config_dir() / 'platform.yaml')
