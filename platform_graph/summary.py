"""What a graph run measured: RMS acceleration error against G_D per phase, timing, CPU."""

from dataclasses import dataclass
import os
from pathlib import Path

import numpy as np

from hinf_accel import two_dof
from parallel_platform.model import HEAVE


def desired_response(reference, period, bandwidth):
    """``reference`` (n,) filtered by the desired response ``G_D`` (zero-order hold, from rest).

    Parameters
    ----------
    reference : numpy.ndarray, shape (n,)
        Reference acceleration per control period [m/s^2].
    period : float
        Control period [s].
    bandwidth : float
        ``G_D`` bandwidth [rad/s] (the design file's ``desired_bandwidth``).
    """
    column = np.asarray(reference, dtype=float)[:, np.newaxis]
    return two_dof.desired_acceleration(column, period, [bandwidth])[:, 0]


@dataclass(frozen=True)
class PhaseWindow:
    """A stretch of a run with one compensator state, in stamps [ns]."""

    name: str
    start: int
    stop: int


def rms_errors(reference, measured, period, bandwidth, windows, axis=HEAVE):
    """RMS of measured minus ``G_D``-filtered reference per window, one axis.

    ``reference`` maps each command stamp to the user reference that command
    was computed from, ``measured`` each IMU sample stamp to the measured
    endplate acceleration. Sample ``t_k`` of the measurement describes the
    instant ``t_k``, and so does ``G_D`` applied to the references up to
    command ``k`` (the alignment of `platform_apps.step_test`): both are joined
    on their stamps.

    Parameters
    ----------
    reference, measured : dict
        ``{stamp_ns: numpy.ndarray (6,)}``.
    period : float
        Control period [s].
    bandwidth : float
        ``G_D`` bandwidth of the axis [rad/s].
    windows : sequence of PhaseWindow
    axis : int
        0..5; heave by default.

    Returns
    -------
    dict
        ``{window name: RMS [m/s^2 or rad/s^2]}``; NaN for a window with no samples.
    """
    stamps = np.array(sorted(reference), dtype=np.int64)
    if not stamps.size:
        return {window.name: float('nan') for window in windows}
    values = np.array([reference[stamp][axis] for stamp in stamps])
    desired = dict(zip(stamps.tolist(), desired_response(values, period, bandwidth)))
    result = {}
    for window in windows:
        errors = [measured[stamp][axis] - desired[stamp] for stamp in sorted(measured)
                  if window.start <= stamp < window.stop and stamp in desired]
        result[window.name] = float(np.sqrt(np.mean(np.square(errors)))) if errors \
            else float('nan')
    return result


def save_record(path, reference, measured, windows):
    """Write the recorded streams as ``.npz``: stamps [ns] and (n, 6) values, and the windows."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    reference_stamps = np.array(sorted(reference), dtype=np.int64)
    measured_stamps = np.array(sorted(measured), dtype=np.int64)
    np.savez(path, reference_stamps=reference_stamps,
             reference=np.array([reference[stamp] for stamp in reference_stamps]).reshape(-1, 6),
             measured_stamps=measured_stamps,
             measured=np.array([measured[stamp] for stamp in measured_stamps]).reshape(-1, 6),
             window_names=np.array([window.name for window in windows]),
             windows=np.array([[window.start, window.stop] for window in windows],
                              dtype=np.int64).reshape(-1, 2))


def cpu_seconds(pid):
    """User plus system CPU time of a process so far [s] (Linux ``/proc``)."""
    with open(f'/proc/{pid}/stat', encoding='ascii') as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def descendant_pids(pid):
    """Every process started by ``pid`` and by its children, oldest first (Linux ``/proc``)."""
    children = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat', encoding='ascii') as stream:
                parent = int(stream.read().rsplit(')', 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(parent, []).append(int(entry))
    found, pending = [], [pid]
    while pending:
        for child in sorted(children.get(pending.pop(0), [])):
            found.append(child)
            pending.append(child)
    return found


def resident_mb(pid):
    """Resident memory of a process now [MiB] (Linux ``/proc``), NaN when unreadable."""
    try:
        with open(f'/proc/{pid}/status', encoding='ascii') as stream:
            for line in stream:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float('nan')
