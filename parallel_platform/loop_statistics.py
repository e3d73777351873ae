"""Loop timing statistics: periods, execution times, latencies and deadline misses."""

import numpy as np


class SampleWindow:
    """A ring of the last ``capacity`` samples of one quantity, with percentiles."""

    def __init__(self, capacity=100_000):
        self.values = np.zeros(capacity)
        self.count = 0

    def add(self, value):
        """Append one sample."""
        self.values[self.count % len(self.values)] = value
        self.count += 1

    def samples(self):
        """The stored samples (oldest first is not guaranteed)."""
        return self.values[:min(self.count, len(self.values))]

    def percentile(self, q):
        """The ``q``-th percentile of the stored samples (NaN when empty)."""
        samples = self.samples()
        return float(np.percentile(samples, q)) if samples.size else float('nan')

    def summary(self, scale=1.0):
        """``{'p50', 'p99', 'max'}`` times ``scale``."""
        samples = self.samples()
        if not samples.size:
            return {'p50': float('nan'), 'p99': float('nan'), 'max': float('nan')}
        p50, p99 = np.percentile(samples, [50, 99])
        return {'p50': float(p50) * scale, 'p99': float(p99) * scale,
                'max': float(samples.max()) * scale}


class LoopStatistics:
    """What a fixed-rate loop reports on ``/diagnostics``.

    Parameters
    ----------
    period : float
        The loop's nominal period [s].
    """

    def __init__(self, period):
        self.period = period
        self.cycles = 0
        self.deadline_misses = 0
        self.execution = SampleWindow()
        self.interval = SampleWindow()
        self.latency = SampleWindow()
        self._last_start = None

    def cycle(self, start, execution, missed=False):
        """Record one cycle that started at ``start`` [s] and ran ``execution`` [s]."""
        if self._last_start is not None:
            self.interval.add(start - self._last_start)
        self._last_start = start
        self.execution.add(execution)
        self.cycles += 1
        if missed:
            self.deadline_misses += 1

    def miss(self):
        """Count a deadline miss without a cycle (e.g. a sample that never got an answer)."""
        self.deadline_misses += 1

    @property
    def miss_fraction(self):
        """Deadline misses over cycles (0 before the first cycle)."""
        return self.deadline_misses / self.cycles if self.cycles else 0.0

    def rate(self):
        """Median loop rate [Hz] (NaN before two cycles)."""
        median = self.interval.percentile(50)
        return 1.0 / median if median and np.isfinite(median) and median > 0 else float('nan')

    def values(self):
        """Flat ``{key: number}`` for a diagnostic status (times in ms)."""
        execution = self.execution.summary(1e3)
        latency = self.latency.summary(1e3)
        return {'cycles': self.cycles, 'rate_hz': self.rate(),
                'deadline_misses': self.deadline_misses,
                'deadline_miss_fraction': self.miss_fraction,
                'execution_ms_p50': execution['p50'], 'execution_ms_p99': execution['p99'],
                'execution_ms_max': execution['max'],
                'latency_ms_p50': latency['p50'], 'latency_ms_p99': latency['p99'],
                'latency_ms_max': latency['max']}
