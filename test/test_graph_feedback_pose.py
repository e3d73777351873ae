"""With the compensator on, the platform holds and reaches the reference pose (issue #18).

Through the lockstep ROS graph: the built-in hold, and an outside node's 30 mm heave rise.
Before the complementary measurement of `hinf_accel.acceleration_loop`, the pose climbed
about 5 mm/s from the tare on (+17 mm at 5 s) and the rise ended near 40 mm.
"""

import numpy as np
import yaml

from test_graph import _bringup, _OutsideDriver, DOMAIN_ID, REPO

HOME_Z = float(yaml.safe_load((REPO / 'config' / 'platform.yaml').read_text())
               ['platform']['home_position'][2])
TARE_END_S = 1.0            # acceleration_feedback tare_time_s: the compensator starts here


def _mean_over(states, column, window_s=0.5):
    """Means of a column over consecutive windows of ``window_s`` (the FK twist of
    quantised encoders is noisy sample by sample: 3.6 mm/s RMS in surge at rest)."""
    edges = np.arange(states[0, 0], states[-1, 0], window_s * 1e9)
    return np.array([states[(states[:, 0] >= start) & (states[:, 0] < start + window_s * 1e9),
                            column].mean() for start in edges[:-1]])


class _StateListener(_OutsideDriver):
    """Only listens to ``/platform/state`` (publishes references for no stamp)."""

    def __init__(self, domain_id):
        super().__init__(domain_id, heave=0.0, turn=0.0, axis=(0.0, 0.0, 1.0))

    def _on_clock(self, message):
        pass

    def _on_state(self, message):
        pose, twist = message.pose.pose.position, message.twist.twist.linear
        stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        self.states.append((stamp, pose.x, pose.y, pose.z, twist.x, twist.y, twist.z))


def test_hold_with_the_compensator_on_stays_at_home(tmp_path):
    listener = _StateListener(DOMAIN_ID)
    try:
        # The feedback node of the one-process-per-node graph (the rise below: the loop host).
        summary, _, logs, _ = _bringup(tmp_path, DOMAIN_ID, '--profile', 'hold', '--duration', '6',
                                       '--feedback', 'on', '--arrangement', 'nodes')
    finally:
        listener.close()
    states = np.array(listener.states)
    states = states[np.argsort(states[:, 0])]
    assert len(states) > 1000, logs           # /platform/state at 250 Hz or more
    after = states[states[:, 0] > TARE_END_S * 1e9]
    offset = after[:, 1:4] - [0.0, 0.0, HOME_Z]
    # Before the fix: +17 mm at 5 s, rising 3.6 mm/s.
    print(f'HOLD | largest offset from home {1e3 * np.max(np.abs(offset), axis=0)} mm')
    assert np.max(np.abs(offset)) < 1e-3, np.max(np.abs(offset), axis=0)
    for column in (4, 5, 6):
        assert np.max(np.abs(_mean_over(after, column))) < 1e-3
    assert summary['rms_error_feedback'] < 0.05, summary


def test_an_outside_node_raises_the_platform_30_mm_with_the_compensator_on(tmp_path):
    driver = _OutsideDriver(DOMAIN_ID, heave=0.03, turn=0.0, axis=(0.0, 0.0, 1.0))
    driver.home_z = HOME_Z
    try:
        summary, _, logs, _ = _bringup(tmp_path, DOMAIN_ID, '--profile', 'none',
                                       '--duration', '8', '--feedback', 'on')
    finally:
        driver.close()
    states = np.array(driver.states)
    states = states[np.argsort(states[:, 0])]
    assert len(states), logs
    # The rise ends at 2.2 s; the last 5 s of the run (from 4 s) hold the target.
    held = states[states[:, 0] > states[-1, 0] - 5e9]
    assert held[0, 0] > 3.9e9 and len(held) > 1000, logs
    height = held[:, 3] - HOME_Z
    after = states[states[:, 0] > 2.2e9]
    means = [1e3 * (after[(after[:, 0] >= t) & (after[:, 0] < t + 5e8), 3] - HOME_Z).mean()
             for t in np.arange(2.2e9, after[-1, 0], 5e8)]
    print(f'RISE | final {1e3 * height[-1]:.3f} mm, held {1e3 * height.min():.3f} to '
          f'{1e3 * height.max():.3f} mm | heave RMS {summary["rms_error_feedback"]:.3f} | '
          'after the rise, per 0.5 s: ' + ' '.join(f'{mean:.2f}' for mean in means))
    assert abs(height[-1] - 0.03) < 1e-3, height[-1]
    # Before the fix: 39.8 mm at the end of the rise, +6.3 to +13.4 mm over the target.
    assert np.max(np.abs(height - 0.03)) < 0.5e-3, (height.min(), height.max())
    assert np.max(np.abs(held[:, 1:3])) < 1e-3
    assert summary['rms_error_feedback'] < 0.1, summary
