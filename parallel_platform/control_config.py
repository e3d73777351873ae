"""The dynamic controller from ``config/dynamic_control.yaml``: its settings and construction."""

from dataclasses import dataclass

import numpy as np

from parallel_platform.config import (ConfigError, default_config_dir, FieldReader,
                                      load_config_file)
from parallel_platform.control import (ControlGains, JointPDController,
                                       ResolvedAccelerationController)
from parallel_platform.dynamics import VirtualCutInverseDynamics


@dataclass(frozen=True)
class DynamicControlConfig:
    """Parameters of the dynamic controller (``config/dynamic_control.yaml``).

    Attributes
    ----------
    rate : float
        Control rate [Hz].
    natural_frequency : numpy.ndarray, shape (6,)
        omega_n of eq. 3 per axis [rad/s].
    damping_ratio : numpy.ndarray, shape (6,)
        zeta per axis [-].
    velocity_cutoff_frequency : float or None
        Low-pass corner on the differentiated encoder angles [Hz]; None: raw
        backward difference.
    evaluate_dynamics_at : str
        ``'measured'`` or ``'desired'`` (see
        :class:`~parallel_platform.control.ResolvedAccelerationController`).
    """

    rate: float = 1000.0
    natural_frequency: np.ndarray = None
    damping_ratio: np.ndarray = None
    velocity_cutoff_frequency: float = None
    evaluate_dynamics_at: str = 'measured'

    @property
    def period(self):
        """Control period [s]."""
        return 1.0 / self.rate

    @property
    def gains(self):
        """The :class:`~parallel_platform.control.ControlGains`."""
        return ControlGains(np.array(self.natural_frequency, dtype=float),
                            np.array(self.damping_ratio, dtype=float))


def dynamic_control_config_from_dict(document, source='dynamic_control'):
    """Build a :class:`DynamicControlConfig` from a parsed YAML document.

    Raises
    ------
    parallel_platform.config.ConfigError
        Naming the field, e.g. ``dynamic_control.natural_frequency``.
    """
    if not isinstance(document, dict) or not isinstance(document.get('dynamic_control'), dict):
        raise ConfigError(f'{source}: expected a top-level mapping "dynamic_control"')
    root = FieldReader(document['dynamic_control'], 'dynamic_control')
    root.reject_unknown({'rate', 'natural_frequency', 'damping_ratio',
                         'velocity_cutoff_frequency', 'evaluate_dynamics_at'})
    rate = root.number('rate', strictly_positive=True)
    cutoff = root.number('velocity_cutoff_frequency', None, strictly_positive=True,
                         optional=True)
    if cutoff is not None and cutoff >= 0.5 * rate:
        raise ConfigError(f'dynamic_control.velocity_cutoff_frequency: {cutoff} Hz is not '
                          f'below the Nyquist frequency {0.5 * rate} Hz')
    return DynamicControlConfig(
        rate=rate,
        natural_frequency=root.number_or_vector('natural_frequency', 6, strictly_positive=True),
        damping_ratio=root.number_or_vector('damping_ratio', 6, strictly_positive=True),
        velocity_cutoff_frequency=cutoff,
        evaluate_dynamics_at=root.choice('evaluate_dynamics_at', ('measured', 'desired'),
                                         'measured'))


def load_dynamic_control_config(path):
    """Load a :class:`DynamicControlConfig` from a YAML file."""
    return load_config_file(path, 'dynamic control', dynamic_control_config_from_dict)


def load_default_dynamic_control_config():
    """Load ``dynamic_control.yaml`` from :func:`parallel_platform.config.default_config_dir`."""
    return load_dynamic_control_config(default_config_dir() / 'dynamic_control.yaml')


def heave_inertia(platform):
    """Actuator-space inertia the heave motion sees at home, per actuator [kg m^2].

    Heave is an eigenvector of the actuator-space inertia at home (the
    platform is symmetric under 120 deg turns); this is its eigenvalue,
    motors included: the torque per actuator for a unit heave acceleration
    divided by the crank acceleration it causes.
    """
    dynamics = VirtualCutInverseDynamics(platform)
    home = (platform.home_position, np.eye(3), np.zeros(6))
    static = dynamics.actuator_torques(*home, np.zeros(6))
    heave = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    moving = dynamics.actuator_torques(*home, heave)
    crank_accelerations = static.actuator_jacobian @ heave
    return float(np.mean((moving.actuator_torques - static.actuator_torques)
                         / crank_accelerations))


def build_controller(platform, config, kind='dynamic'):
    """The dynamic controller, or the PD baseline with the same gains.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    config : DynamicControlConfig
    kind : {'dynamic', 'pd'}
        ``'pd'`` is :class:`~parallel_platform.control.JointPDController` (plain
        joint PD plus the home gravity torques, no feed-forward) with its
        per-joint inertia set to :func:`heave_inertia`: in heave, the axis of the
        seed's Figures 6 and 7, its closed-loop poles at home are then those of
        the dynamic controller (the heave ``omega_n``, ``zeta``), so the two
        differ only by what the model adds (acceleration feed-forward, the
        dynamics along the motion). Scaled by the diagonal of the actuator-space
        inertia instead (the class default, 155 kg m^2 against 19 kg m^2 in
        heave) the PD would be 2.9 times faster in heave than the dynamic
        controller and no longer "the same gains".

    Returns
    -------
    ResolvedAccelerationController or JointPDController
    """
    if kind == 'dynamic':
        return ResolvedAccelerationController(
            platform, config.gains, config.period,
            evaluate_dynamics_at=config.evaluate_dynamics_at,
            velocity_cutoff_frequency=config.velocity_cutoff_frequency)
    if kind == 'pd':
        controller = JointPDController(platform, config.gains, config.period,
                                       velocity_cutoff_frequency=config.velocity_cutoff_frequency)
        controller.joint_inertia = np.full(len(platform.legs), heave_inertia(platform))
        return controller
    raise ValueError(f"kind must be 'dynamic' or 'pd', got {kind!r}")
