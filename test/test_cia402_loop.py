"""The two back ends under the same loop: the seed's heave motion, a stall and its reset.

The real loop (`platform_loop.process.build_loop`) runs in lockstep at 250 Hz without the
compensator, once on `SimulatedHardware` and once on `Cia402Hardware` with its simulated
drives (the same simulated platform, the same IMU noise), fed the seed's heave profile
sample by sample; the heave RMS error of the IMU against the ``G_D``-filtered reference
must agree within 10 % (the issue's criterion), the bus's whole-per-mille torques and
whole-increment encoders being all that differs. A stalled writer trips each back end's
own watchdog, and one ``~/reset`` clears it on both.
"""

import numpy as np
import pinocchio as pin
import pytest
import yaml

from parallel_platform.config import default_config_dir
from parallel_platform.drive import DriveState
from parallel_platform.driving.profiles import make_profile
from parallel_platform.model import load_default_platform
from platform_graph.summary import desired_response
from platform_loop import exchange as ex
from platform_loop.process import build_loop

RATE = 250.0
PERIOD = 1.0 / RATE
#: Seconds of rest before the profile starts (the drive enables after 0.1 s at rest).
START = 0.5
#: Periods run: the rest, the profile's 1.5 s lead-in and its first heave steps.
PERIODS = int(2.8 * RATE)
#: G_D bandwidth of the heave axis in the committed design [rad/s].
BANDWIDTH = 100.0


def _cia402_file(tmp_path, channel):
    """config/cia402.yaml on a channel of its own (and SDO time-outs for a loaded machine)."""
    document = yaml.safe_load((default_config_dir() / 'cia402.yaml').read_text())
    document['cia402'].update(channel=channel, sdo_timeout=2.0)
    path = tmp_path / 'cia402.yaml'
    path.write_text(yaml.safe_dump(document))
    return str(path)


def _run(hardware, tmp_path):
    settings = {'rate_hz': RATE, 'mode': 'lockstep', 'feedback': False, 'executor': 'fused',
                'hardware': hardware, 'enable_on_start': True,
                'hardware_command_timeout_s': 0.01}
    if hardware == 'cia402':
        settings['cia402_file'] = _cia402_file(tmp_path, 'h22-loop')
    platform = load_default_platform()
    profile = make_profile('seed_steps', platform.home_position, RATE)
    exchange = ex.Exchange()
    loop = build_loop(settings, exchange)
    reference, heave = [], []
    try:
        for index in range(PERIODS):
            time = index * PERIOD
            state = profile.state_at(max(0.0, time - START))
            quaternion = pin.Quaternion(state.rotation).coeffs()        # x, y, z, w
            exchange.write_reference(int(round(time * 1e9)), state.position, quaternion,
                                     state.twist, state.acceleration)
            record = loop.run_period(index)
            reference.append(state.acceleration[2])
            heave.append(record[ex.RECORD_SLICES['imu_force']][2]
                         if record[ex.RECORD_SLICES['imu_fresh']][0] else np.nan)
        assert loop.output.fault is None, loop.output.reason
    finally:
        loop.control.controller.inverse_dynamics.close()
        loop.hardware.deactivate()
        loop.hardware.close()
        exchange.close(unlink=True)
    return np.array(reference), np.array(heave)


def _heave_error(reference, heave):
    """RMS of the IMU's heave acceleration against G_D of the reference, from the start."""
    # The IMU sample read at t_k is that of t_{k-1}: align it with the reference of k - 1.
    measured = heave[1:]
    desired = desired_response(reference, PERIOD, BANDWIDTH)[:-1]
    rest = slice(int(0.2 * RATE), int(START * RATE))
    offset = np.nanmean(measured[rest] - desired[rest])            # gravity and bias: tare
    window = slice(int(START * RATE), None)
    error = measured[window] - offset - desired[window]
    return float(np.sqrt(np.nanmean(np.square(error))))


def test_cia402_runs_the_seed_heave_motion_as_the_simulated_hardware(tmp_path):
    simulated = _heave_error(*_run('simulated', tmp_path))
    cia402 = _heave_error(*_run('cia402', tmp_path))
    print(f'heave RMS error against G_D at 250 Hz, no compensator: simulated hardware '
          f'{simulated:.4f}, CiA 402 drives {cia402:.4f} m/s^2 '
          f'({100 * (cia402 / simulated - 1):+.2f} %)')
    assert simulated > 0.1                 # the motion is there (dynamic control alone)
    assert abs(cia402 / simulated - 1.0) <= 0.10


@pytest.mark.parametrize('hardware, fault', [('simulated', 'hardware_command_timeout'),
                                             ('cia402', 'hardware_command_timeout_node1')])
def test_a_stall_brakes_and_the_service_resets_it_on_both_back_ends(tmp_path, hardware,
                                                                    fault):
    """The hardware's own watchdog after a stall of the writer, then one ~/reset clears it."""
    settings = {'rate_hz': RATE, 'mode': 'lockstep', 'feedback': False, 'executor': 'fused',
                'hardware': hardware, 'enable_on_start': True,
                'hardware_command_timeout_s': 0.01}
    settings['cia402_file'] = _cia402_file(tmp_path, 'h22-stall')
    exchange = ex.Exchange()
    loop = build_loop(settings, exchange)
    try:
        index = 0
        for index in range(40):
            loop.run_period(index)
        assert loop.output.state is DriveState.ENABLED
        # The writer stalls for four periods: the hardware is read, nothing is written.
        for index in range(40, 44):
            loop.hardware.read(index * PERIOD)
        for index in range(44, 60):
            loop.run_period(index)
        assert loop.output.state is DriveState.FAULT and loop.output.fault == fault
        sequence = exchange.post_request(ex.REQUEST_RESET)
        for index in range(60, 80):
            loop.run_period(index)
        ok, message = exchange.acknowledgement(sequence)
        assert ok, message
        assert loop.output.state in (DriveState.BRAKED, DriveState.DISABLED)
        assert loop.output.fault is None and loop.drive.counters['hardware_faults'] == 1
    finally:
        loop.control.controller.inverse_dynamics.close()
        loop.hardware.deactivate()
        loop.hardware.close()
        exchange.close(unlink=True)
