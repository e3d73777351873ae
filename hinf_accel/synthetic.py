"""Synthetic flexible acceleration plant for tests and offline studies."""

import dataclasses

import control
import numpy as np


@dataclasses.dataclass(frozen=True)
class AxisTruth:
    """True dynamics of one synthetic axis.

    Attributes
    ----------
    gain : float
        DC gain (dimensionless).
    natural_frequency : float
        Dominant structural mode, rad/s.
    damping_ratio : float
        Damping of that mode.
    lag_time_constant : float
        First-order lag, s.
    extra_mode_frequency : float or None
        Optional unmodelled second mode, rad/s (unit DC gain factor).
    extra_mode_damping : float
        Damping of the optional mode.
    """

    gain: float = 1.0
    natural_frequency: float = 100.0
    damping_ratio: float = 0.05
    lag_time_constant: float = 0.004
    extra_mode_frequency: float = None
    extra_mode_damping: float = 0.05

    def transfer_function(self):
        """Continuous-time transfer function of the axis (without delay)."""
        wn = self.natural_frequency
        system = control.tf([self.gain * wn ** 2],
                            np.polymul([1.0, 2.0 * self.damping_ratio * wn, wn ** 2],
                                       [self.lag_time_constant, 1.0]))
        if self.extra_mode_frequency is not None:
            w2 = self.extra_mode_frequency
            system = system * control.tf(
                [w2 ** 2], [1.0, 2.0 * self.extra_mode_damping * w2, w2 ** 2])
        return system


class SyntheticPlatform:
    """Sampled six-axis flexible acceleration plant with delay and noise.

    Each axis is the zero-order-hold discretisation of an `AxisTruth`,
    preceded by an input delay of `delay_samples` samples, with white
    Gaussian measurement noise of standard deviation `noise_std` (m/s^2 or
    rad/s^2) and a constant input coupling matrix.

    Parameters
    ----------
    axes : sequence of AxisTruth, optional
        One entry per axis; six default axes otherwise.
    dt : float, optional
        Sampling period, s.
    delay_samples : int, optional
        Whole-sample input delay (actuation / computation).
    noise_std : float or sequence of float, optional
        Measurement noise standard deviation per axis.
    coupling : array_like, shape (axes, axes), optional
        Off-diagonal input coupling added to the identity.
    seed : int, optional
        Seed of the noise generator; every call of `run` restarts it, so runs
        are reproducible.
    """

    def __init__(self, axes=None, dt=1e-3, delay_samples=1, noise_std=0.02,
                 coupling=None, seed=0):
        self.axes = tuple(axes) if axes is not None else tuple(AxisTruth() for _ in range(6))
        self.dt = float(dt)
        self.delay_samples = int(delay_samples)
        count = len(self.axes)
        self.noise_std = np.broadcast_to(np.asarray(noise_std, dtype=float), (count,)).copy()
        self.coupling = np.eye(count) + (np.zeros((count, count)) if coupling is None
                                         else np.asarray(coupling, dtype=float))
        self.seed = seed
        self._discrete = [control.ss(control.c2d(control.ss(axis.transfer_function()),
                                                 self.dt, method='zoh'))
                          for axis in self.axes]

    def run(self, reference, dt=None, compensator=None):
        """Simulate a record from rest.

        Parameters
        ----------
        reference : array_like, shape (n, axes)
            Reference acceleration per sample (to the plant directly, or to the
            compensator when one is given).
        dt : float, optional
            Must equal the plant's sampling period if given.
        compensator : object, optional
            Anything with ``step(reference, measured, measurement_fresh)``
            returning the command for all axes (e.g. an
            `hinf_accel.compensator.AccelerationCompensator`).  It is called
            once per sample with the latest measurement.

        Returns
        -------
        ndarray, shape (n, axes)
            Measured acceleration, with noise.
        """
        if dt is not None and abs(dt - self.dt) > 1e-12 * self.dt:
            raise ValueError(f'plant runs at dt={self.dt}, asked for {dt}')
        reference = np.atleast_2d(np.asarray(reference, dtype=float))
        count = len(self.axes)
        if reference.shape[1] != count:
            raise ValueError(f'reference must have {count} columns')
        rng = np.random.default_rng(self.seed)
        noise = rng.standard_normal(reference.shape) * self.noise_std
        if compensator is None:
            return self._run_open(reference) + noise
        return self._run_with(reference, noise, compensator)

    def _stacked(self):
        """Block-diagonal state-space matrices of all axes, coupling included."""
        a = [np.asarray(system.A) for system in self._discrete]
        b = [np.asarray(system.B) for system in self._discrete]
        c = [np.asarray(system.C) for system in self._discrete]
        if any(np.any(np.asarray(system.D) != 0.0) for system in self._discrete):
            raise RuntimeError('zero-order-hold model unexpectedly has feedthrough')
        sizes = [m.shape[0] for m in a]
        total = sum(sizes)
        a_all = np.zeros((total, total))
        b_all = np.zeros((total, len(a)))
        c_all = np.zeros((len(a), total))
        offset = 0
        for axis, size in enumerate(sizes):
            block = slice(offset, offset + size)
            a_all[block, block] = a[axis]
            b_all[block, axis] = b[axis][:, 0]
            c_all[axis, block] = c[axis][0]
            offset += size
        return a_all, b_all @ self.coupling, c_all

    def _run_open(self, reference):
        delayed = np.zeros_like(reference)
        delayed[self.delay_samples:] = reference[:reference.shape[0] - self.delay_samples]
        inputs = delayed @ self.coupling.T
        output = np.empty_like(reference)
        for axis, system in enumerate(self._discrete):
            response = control.forced_response(system, U=inputs[:, axis])
            output[:, axis] = np.ravel(response.outputs)
        return output

    def _run_with(self, reference, noise, compensator):
        a_all, b_all, c_all = self._stacked()
        state = np.zeros(a_all.shape[0])
        pending = [np.zeros(reference.shape[1]) for _ in range(self.delay_samples)]
        measured = np.empty_like(reference)
        for k in range(reference.shape[0]):
            # No feedthrough: the measurement of sample k precedes the command.
            measured[k] = c_all @ state + noise[k]
            command = np.asarray(compensator.step(reference[k], measured[k], True),
                                 dtype=float)
            pending.append(command)
            state = a_all @ state + b_all @ pending.pop(0)
        return measured
