"""Vestibular models: otolith (specific force) and semicircular canals (angular velocity).

Linear, per axis, after Telban and Cardullo (2005), the models that their
and later model-predictive cueing algorithms optimise against; perceived
signals of the vehicle and of the platform are compared through the same
models (:mod:`parallel_platform.driving.perception_score`).
"""

from dataclasses import dataclass

import numpy as np
from scipy import signal


@dataclass(frozen=True)
class OtolithModel:
    """Otolith: perceived specific force over specific force, one axis.

    ``K (tau_a s + 1) / ((tau_l s + 1) (tau_s s + 1))``: the afferent
    response of Young and Meiry (1968) in the form and with the constants
    of Telban and Cardullo, *Motion cueing algorithm development:
    human-centered linear and nonlinear approaches*, NASA CR-2005-213747
    (2005), also used by Reid and Nahon's optimal algorithm.

    Attributes
    ----------
    gain : float
        ``K`` [-] (0.4: the DC gain; above 0.2 rad/s it is ``K tau_a / tau_l``).
    lead : float
        ``tau_a`` [s], 10 s.
    long : float
        ``tau_l`` [s], 5 s.
    short : float
        ``tau_s`` [s], 0.016 s.
    """

    gain: float = 0.4
    lead: float = 10.0
    long: float = 5.0
    short: float = 0.016

    def transfer_function(self):
        """Continuous ``(num, den)``, highest power of ``s`` first."""
        numerator = self.gain * np.array([self.lead, 1.0])
        return numerator, np.polymul([self.long, 1.0], [self.short, 1.0])


@dataclass(frozen=True)
class CanalModel:
    """Semicircular canals: perceived angular velocity over angular velocity, one axis.

    ``tau_l tau_a s^2 / ((tau_a s + 1) (tau_l s + 1) (tau_s s + 1))``: the
    torsion-pendulum cupula model (long and short time constants) with the
    adaptation term of Young and Oman, constants of Telban and Cardullo
    (2005, NASA CR-2005-213747); Reid and Nahon use the same without
    adaptation. Unit gain in its pass band (about 0.2 to 200 rad/s).

    Attributes
    ----------
    long : float
        ``tau_l`` [s], 5.73 s.
    short : float
        ``tau_s`` [s], 0.005 s.
    adaptation : float
        ``tau_a`` [s], 80 s.
    """

    long: float = 5.73
    short: float = 0.005
    adaptation: float = 80.0

    def transfer_function(self):
        """Continuous ``(num, den)``, highest power of ``s`` first."""
        numerator = np.array([self.long * self.adaptation, 0.0, 0.0])
        denominator = np.polymul(np.polymul([self.adaptation, 1.0], [self.long, 1.0]),
                                 [self.short, 1.0])
        return numerator, denominator


#: The models every score in this package uses.
OTOLITH = OtolithModel()
CANAL = CanalModel()


def state_space(model):
    """Continuous ``(A, B, C, D)`` of a model (controllable canonical form)."""
    return signal.tf2ss(*model.transfer_function())


def discrete_state_space(model, period):
    """Zero-order-hold ``(A, B, C, D)`` of a model at ``period`` [s]."""
    a, b, c, d, _ = signal.cont2discrete(state_space(model), period, method='zoh')
    return a, b, c, d


def frequency_response(model, frequencies):
    """Complex response at ``frequencies`` [rad/s] (``scipy.signal.freqs``)."""
    _, response = signal.freqs(*model.transfer_function(), worN=np.asarray(frequencies))
    return response


def perceive(model, values, period):
    """Perceived signal of sampled ``values`` (one column per axis), from rest.

    Parameters
    ----------
    model : OtolithModel or CanalModel
    values : numpy.ndarray, shape (n,) or (n, axes)
        Specific force less its value at rest [m/s^2], or angular velocity
        [rad/s], sampled every ``period``; held between samples.
    period : float
        [s].

    Returns
    -------
    numpy.ndarray, same shape
        The model's output, its state zero at the first sample.
    """
    values = np.asarray(values, dtype=float)
    a, b, c, d = discrete_state_space(model, period)
    columns = values.reshape(len(values), -1)
    output = np.empty_like(columns)
    for column in range(columns.shape[1]):
        _, response, _ = signal.dlsim((a, b, c, d, period), columns[:, column])
        output[:, column] = response[:, 0]
    return output.reshape(values.shape)
