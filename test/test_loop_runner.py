"""The real-time runner on a virtual clock: overruns counted, a stall caught by the hardware.

The loop's real-time runner (`platform_loop.loop.run_realtime`) with the real stages, the
real drive supervisor and the simulated hardware, on a virtual steady clock that advances
only by sleeping (and by the stalls injected through the exchange), so that every figure
is exact. Speed on the wall clock is the bench's (bench/bench_graph.py), not a test's.
"""

import numpy as np
import pytest

from parallel_platform.drive import load_default_drive_limits
from platform_loop import exchange as ex
from platform_loop.loop import run_realtime, STATUS_NAMES
from platform_loop.process import build_loop

PERIOD_NS = 1_000_000


class VirtualClock:
    """A steady clock that moves only when slept on."""

    def __init__(self):
        self.now = 10_000_000_000

    def __call__(self):
        return self.now

    def sleep_until(self, deadline):
        self.now = max(self.now, int(deadline))


@pytest.fixture(scope='module')
def stalled_run(platform):
    """Home at rest; enabled at 0.3 s; a 3 ms stall at 0.6 s, a 20 ms one at 0.9 s (the
    simulated drives' watchdog: 10 ms)."""
    exchange = ex.Exchange()
    try:
        loop = build_loop({'rate_hz': 1000.0, 'mode': 'realtime', 'executor': 'fused'},
                          exchange)
        header = exchange.header
        clock = VirtualClock()
        events = {300: lambda: exchange.post_request(ex.REQUEST_ENABLE),
                  600: lambda: header.__setitem__(ex.H_INJECT_STALL_US, 3000),
                  900: lambda: header.__setitem__(ex.H_INJECT_STALL_US, 20000)}
        done = set()

        def stop():
            index = (clock.now - 10_000_000_000) // PERIOD_NS
            stamp = int(header[ex.H_ORIGIN_NS]) + int(index) * PERIOD_NS
            newest = exchange.newest_reference_stamp()
            if newest is None or stamp > newest:
                exchange.write_reference(stamp, platform.home_position, [0, 0, 0, 1],
                                         np.zeros(6), np.zeros(6))
            for at, event in events.items():
                if index >= at and at not in done:
                    done.add(at)
                    event()
            return index >= 1300

        run_realtime(loop, stop, clock=clock, sleep=clock.sleep_until)
        records, _, _ = exchange.records_since(0)
        values, texts = exchange.read_status()
        loop.control.controller.inverse_dynamics.close()
        yield records, dict(zip(STATUS_NAMES, values)), texts
    finally:
        exchange.close()


def _column(records, name):
    return records[:, ex.RECORD_SLICES[name]]


def test_a_short_stall_skips_whole_periods_and_is_counted(stalled_run):
    records, status, _ = stalled_run
    periods = _column(records, 'period')[:, 0].astype(int)
    gaps = np.diff(periods)
    # 3 ms late: that period misses its deadline, the next two are skipped, none run twice.
    assert np.all(gaps >= 1)
    assert gaps[(periods[:-1] >= 590) & (periods[:-1] < 700)].tolist().count(3) == 1
    assert np.all(gaps[(periods[:-1] < 899)] <= 3)
    enabled = ex.DRIVE_STATES.index('enabled')
    state = _column(records, 'drive_state')[:, 0]
    after_short = (periods > 603) & (periods < 900)
    assert np.all(state[after_short] == enabled)
    assert not np.any(_column(records, 'hardware_fault')[periods < 900])


def test_a_stall_past_the_command_timeout_brakes_in_the_hardware_and_nothing_jumps(
        stalled_run):
    records, status, texts = stalled_run
    periods = _column(records, 'period')[:, 0].astype(int)
    # 20 ms late: 19 periods skipped, 2 for the short stall.
    assert status['skipped_periods'] == 2 + 19
    assert status['deadline_misses'] == 2
    after = periods > 910
    assert np.all(_column(records, 'hardware_fault')[after, 0] == 1.0)
    assert np.all(_column(records, 'brake')[after, 0] == 1.0)
    fault = ex.DRIVE_STATES.index('fault')
    assert _column(records, 'drive_state')[-1, 0] == fault
    assert texts[1] == 'hardware_command_timeout'
    # The output never jumps: at most the torque-rate limit times the time between records.
    limits = load_default_drive_limits()
    torques = _column(records, 'motor_torques')
    steps = np.abs(np.diff(torques, axis=0)).max(axis=1)
    elapsed = np.minimum(np.diff(periods), 1) * 1e-3
    assert np.all(steps <= limits.torque_rate_limit * elapsed + 1e-9)
    # The brakes hold the platform where it was.
    true_z = _column(records, 'true_position')[:, 2]
    valid = _column(records, 'true_valid')[:, 0] == 1.0
    held = true_z[valid & after]
    assert held.size and np.ptp(held) < 1e-3
