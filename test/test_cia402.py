"""The CiA 402 back end against simulated drives on a python-can virtual bus (no hardware).

The real loop (`platform_loop.process.build_loop` with ``hardware: cia402``) runs period by
period in lockstep; a third bus on the channel records every frame, which the tests decode
with struct from the standard's layouts (CiA 301 PDO mapping entries, the CiA 402 statusword bits).
"""

import math
import struct
import time

import can
import numpy as np
import pytest
import yaml

from parallel_platform.config import default_config_dir
from parallel_platform.drive import DriveState
from parallel_platform.hardware.cia402 import (decode_statusword, FAULT_RESET,
                                               next_controlword)
from parallel_platform.hardware.cia402_sim import STATUSWORDS
from platform_loop import exchange as ex
from platform_loop.process import build_loop

RATE = 250.0
PERIOD = 1.0 / RATE
NODES = (1, 2, 3, 4, 5, 6)
#: The torque-rate limit of these runs [N m/s]: 100 N m a period, below the 147 N m that
#: holds each crank at rest, so that it binds.
RATE_LIMIT = 2.5e4
#: One per mille of the 12 N m rated motor torque through 32:1, at the crank [N m].
QUANTUM = 12.0 * 32.0 / 1000.0


def _write_configs(tmp_path, channel):
    document = yaml.safe_load((default_config_dir() / 'cia402.yaml').read_text())
    document['cia402']['channel'] = channel
    document['cia402']['sdo_timeout'] = 2.0        # a loaded machine answers late
    (tmp_path / 'cia402.yaml').write_text(yaml.safe_dump(document))
    drive = yaml.safe_load((default_config_dir() / 'drive.yaml').read_text())
    drive['drive']['torque_rate_limit'] = RATE_LIMIT
    (tmp_path / 'drive.yaml').write_text(yaml.safe_dump(drive))


class Rig:
    """The loop on the CiA 402 back end, its simulated drives and a bus recorder."""

    def __init__(self, tmp_path, channel, rate=RATE):
        _write_configs(tmp_path, channel)
        self.recorder = can.Bus(interface='virtual', channel=channel)
        self.exchange = ex.Exchange()
        settings = {'rate_hz': rate, 'mode': 'lockstep', 'feedback': False,
                    'executor': 'fused', 'hardware': 'cia402', 'enable_on_start': True,
                    'hardware_command_timeout_s': 0.005,
                    'cia402_file': str(tmp_path / 'cia402.yaml'),
                    'drive_file': str(tmp_path / 'drive.yaml')}
        self.loop = None
        try:
            self.loop = build_loop(settings, self.exchange)
        except Exception:
            self.close()
            raise
        self.hardware = self.loop.hardware
        self.simulation = self.hardware.simulation
        self.index = 0

    def run(self, periods):
        """Run ``periods`` periods; the drive outputs of each."""
        outputs = []
        for _ in range(periods):
            self.loop.run_period(self.index)
            outputs.append(self.loop.output)
            self.index += 1
        return outputs

    def drain(self):
        """Every frame recorded since the last drain, as (COB-ID, bytes)."""
        frames = []
        while True:
            message = self.recorder.recv(0.0)
            if message is None:
                return frames
            frames.append((message.arbitration_id, bytes(message.data)))

    def close(self):
        if self.loop is not None:
            self.loop.control.controller.inverse_dynamics.close()
            self.loop.hardware.deactivate()
            self.loop.hardware.close()
        self.recorder.shutdown()
        self.exchange.close(unlink=True)


@pytest.fixture
def rig(tmp_path, request):
    rig = Rig(tmp_path, f'h22-{request.node.name}')
    yield rig
    rig.close()


@pytest.fixture(scope='module')
def shared_rig(tmp_path_factory):
    """One rig for the fault cases, each ending in a reset through the service."""
    rig = Rig(tmp_path_factory.mktemp('cia402'), 'h22-faults')
    yield rig
    rig.close()


def _controlwords(frames, node):
    return [struct.unpack_from('<H', data)[0] for cob, data in frames if cob == 0x200 + node]


def _statuswords(frames, node):
    return [struct.unpack_from('<H', data)[0] for cob, data in frames if cob == 0x180 + node]


def _targets(frames):
    """Target torques of every RPDO cycle [N m, crank], shape (cycles, 6)."""
    rows = {}
    for cob, data in frames:
        if 0x201 <= cob <= 0x206:
            rows.setdefault(cob - 0x201, []).append(struct.unpack_from('<h', data, 2)[0])
    count = min(len(values) for values in rows.values())
    return np.array([rows[i][:count] for i in range(6)]).T * QUANTUM


# -- the standard's tables -------------------------------------------------------------------

#: CiA 402 (IEC 61800-7-201), the statusword: bits (mask, value) of each state.
STANDARD_STATES = {
    'NOT READY TO SWITCH ON': (0b0100_1111, 0b0000_0000),
    'SWITCH ON DISABLED': (0b0100_1111, 0b0100_0000),
    'READY TO SWITCH ON': (0b0110_1111, 0b0010_0001),
    'SWITCHED ON': (0b0110_1111, 0b0010_0011),
    'OPERATION ENABLED': (0b0110_1111, 0b0010_0111),
    'QUICK STOP ACTIVE': (0b0110_1111, 0b0000_0111),
    'FAULT REACTION ACTIVE': (0b0100_1111, 0b0000_1111),
    'FAULT': (0b0100_1111, 0b0000_1000),
}


def test_statusword_decoding_of_every_state():
    """Every state of the statusword decodes from its bits whatever the other bits hold."""
    rng = np.random.default_rng(402)
    for state, (mask, value) in STANDARD_STATES.items():
        for free in rng.integers(0, 1 << 16, size=50):
            word = (int(free) & ~mask & 0xFFFF) | value
            assert decode_statusword(word) == state, (state, hex(word))
        assert decode_statusword(STATUSWORDS[state]) == state
    assert decode_statusword(0b0000_0001) == 'UNKNOWN'


def test_controlword_path_to_operation_enabled_and_back():
    """Shutdown 0x06, Switch On 0x07, Enable Operation 0x0F up; Disable Voltage 0x00 down."""
    path, state = [], 'SWITCH ON DISABLED'
    after = {0x06: 'READY TO SWITCH ON', 0x07: 'SWITCHED ON', 0x0F: 'OPERATION ENABLED'}
    while state != 'OPERATION ENABLED':
        word = next_controlword(state, 'OPERATION ENABLED')
        path.append(word)
        state = after[word]
    assert path == [0x06, 0x07, 0x0F]
    assert next_controlword('OPERATION ENABLED', 'SWITCH ON DISABLED') == 0x00
    assert next_controlword('OPERATION ENABLED', 'READY TO SWITCH ON') == 0x06
    assert next_controlword('FAULT', 'OPERATION ENABLED') == 0x00     # no reset by itself


def test_bring_up_frame_by_frame(rig):
    """From Switch On Disabled to Operation Enabled, controlword and statusword as on the bus."""
    _assert_pdo_mapping(rig)
    outputs = rig.run(40)
    assert outputs[-1].state is DriveState.ENABLED
    frames = rig.drain()
    first_enabled = next(k for k, out in enumerate(outputs) if out.state is DriveState.ENABLED)
    for node in NODES:
        words = _controlwords(frames, node)
        status = [decode_statusword(word) for word in _statuswords(frames, node)]
        assert len(words) == len(status) == 40
        # Disabled: Shutdown, held; then Switch On, then Enable Operation, held.
        assert words[:first_enabled] == [0x06] * first_enabled
        assert words[first_enabled:first_enabled + 2] == [0x07, 0x0F]
        assert set(words[first_enabled + 2:]) == {0x0F}
        # The statusword of SYNC k answers the controlword written at k - 1.
        assert status[0] == 'SWITCH ON DISABLED'
        assert set(status[1:first_enabled + 1]) == {'READY TO SWITCH ON'}
        assert status[first_enabled + 1] == 'SWITCHED ON'
        assert set(status[first_enabled + 2:]) == {'OPERATION ENABLED'}
    # SYNC (0x80, no data) once a period, first on the bus in each cycle.
    syncs = [k for k, (cob, _) in enumerate(frames) if cob == 0x80]
    assert len(syncs) == 40


def _upload(drive, index, subindex):
    return int.from_bytes(drive.node.sdo.upload(index, subindex), 'little', signed=False)


def _assert_pdo_mapping(rig):
    """What the drives hold after bring-up: CiA 301 mapping entries (index, sub, bits)."""
    for node in NODES:
        drive = rig.simulation.drive(node)
        rpdo = [_upload(drive, 0x1600, k) for k in range(1, 1 + _upload(drive, 0x1600, 0))]
        tpdo1 = [_upload(drive, 0x1A00, k) for k in range(1, 1 + _upload(drive, 0x1A00, 0))]
        tpdo2 = [_upload(drive, 0x1A01, k) for k in range(1, 1 + _upload(drive, 0x1A01, 0))]
        assert rpdo == [0x60400010, 0x60710010, 0x60FE0120]
        assert tpdo1 == [0x60410010, 0x60770010]
        assert tpdo2 == [0x60640020, 0x606C0020]
        assert _upload(drive, 0x1400, 1) == 0x200 + node          # valid (bit 31 clear)
        assert _upload(drive, 0x1800, 1) & 0x7FFFFFFF == 0x180 + node
        assert not _upload(drive, 0x1800, 1) & 0x80000000
        assert _upload(drive, 0x1801, 1) & 0x7FFFFFFF == 0x280 + node
        assert _upload(drive, 0x1400, 2) == 255                   # applied on reception
        assert _upload(drive, 0x1800, 2) == 1                     # every SYNC
        assert _upload(drive, 0x1400, 5) == 5                     # RPDO deadline [ms]
        assert _upload(drive, 0x1401, 1) & 0x80000000             # the others off
        assert _upload(drive, 0x1802, 1) & 0x80000000
        assert _upload(drive, 0x6060, 0) == 10                    # CST
        assert _upload(drive, 0x6076, 0) == 12000                 # rated torque [mN m]
        assert _upload(drive, 0x6072, 0) == math.floor(1200.0 / QUANTUM)  # per mille
        assert _upload(drive, 0x1006, 0) == 4000                  # SYNC period [us]
        assert _upload(drive, 0x1017, 0) == 20                    # heartbeat [ms]


def _enable(rig):
    """Enable through the service (refused until the platform has rested), at most 1 s."""
    for _ in range(int(RATE)):
        if rig.loop.output.state is DriveState.ENABLED:
            rig.run(5)
            return
        if rig.index % 5 == 0:
            rig.exchange.post_request(ex.REQUEST_ENABLE)
        rig.run(1)
    raise AssertionError(f'not enabled: {rig.loop.output.reason}')


def _assert_braked_within_limits(rig, before, after, targets, fault):
    limits = rig.loop.drive.limits
    outputs = [before] + after
    assert after[-1].state is DriveState.FAULT
    assert after[-1].fault == f'hardware_{fault}'
    assert after[-1].brake and not np.any(after[-1].torques)
    # What the drives received: inside the torque limit, and per period within the rate
    # limit plus one per mille (the bus carries whole per mille).
    assert np.max(np.abs(targets)) <= limits.torque_limit
    steps = np.max(np.abs(np.diff(targets, axis=0)))
    assert RATE_LIMIT * PERIOD - QUANTUM <= steps <= RATE_LIMIT * PERIOD + QUANTUM + 1e-9
    assert np.max(np.abs(np.diff([out.torques for out in outputs], axis=0))) \
        <= RATE_LIMIT * PERIOD + 1e-9
    # The supervisor braked at once: no lowering (the brake is on from the fault).
    first = next(k for k, out in enumerate(after) if out.state is not DriveState.ENABLED)
    assert after[first].state is DriveState.FAULT and after[first].brake
    return first


@pytest.mark.parametrize('kind, fault', [
    ('fault', 'drive_fault_node3'), ('emcy', 'emcy_node3'),
    ('heartbeat', 'heartbeat_lost_node3'), ('frozen', 'tpdo_stale_node3'),
    ('silence', 'tpdo_stale_node3')])
def test_a_drive_fault_brakes_within_the_limits(shared_rig, kind, fault):
    """Each fault of one drive: braked in place, limits held, latched until ~/reset."""
    rig = shared_rig
    _enable(rig)
    before = rig.loop.output
    rig.drain()
    drive = rig.simulation.drive(3)
    drive.inject(kind)
    after = rig.run(28)
    frames = rig.drain()
    first = _assert_braked_within_limits(rig, before, after, _targets(frames), fault)
    if kind == 'heartbeat':
        # Found once the newest heartbeat is heartbeat_timeout old (60 ms, 15 periods).
        assert 10 <= first <= 16
    elif kind in ('frozen', 'silence'):
        assert first == 1                      # 8 ms old > the 5 ms command timeout
    else:
        assert first == 0                      # in the SYNC's answer
    # The drives themselves (a silent one still listens): Disable Voltage after the stop.
    states = [drive.state for drive in rig.simulation.drives]
    assert states[2] == ('FAULT' if kind == 'fault' else 'SWITCH ON DISABLED')
    assert {state for k, state in enumerate(states) if k != 2} == {'SWITCH ON DISABLED'}
    # Latched: nothing but the service resets it, whatever the drive does meanwhile.
    drive.clear()
    rig.run(10)
    assert rig.loop.output.fault == f'hardware_{fault}'
    assert rig.hardware.fault == fault
    assert FAULT_RESET not in _controlwords(rig.drain(), 3)
    sequence = rig.exchange.post_request(ex.REQUEST_RESET)
    rig.run(4)
    ok, message = rig.exchange.acknowledgement(sequence)
    assert ok, message
    words = _controlwords(rig.drain(), 3)
    assert words[:2] == ([FAULT_RESET, 0x06] if kind == 'fault' else [0x06, 0x06])
    assert rig.loop.output.state in (DriveState.BRAKED, DriveState.DISABLED)
    assert rig.hardware.fault == ''
    rig.run(2)
    assert {decode_statusword(int(word)) for word in rig.hardware.statuswords} \
        == {'READY TO SWITCH ON'}


def test_a_stalled_writer_trips_the_drives_watchdog(rig):
    """SYNCs without RPDOs (the control thread stalled): each drive faults on its deadline."""
    rig.run(35)
    for k in range(2):
        rig.hardware.read((rig.index + k) * PERIOD)        # no write in between
    rig.index += 2
    after = rig.run(12)
    assert after[-1].state is DriveState.FAULT
    assert after[-1].fault == 'hardware_command_timeout_node1'
    assert {decode_statusword(int(word)) for word in rig.hardware.statuswords} == {'FAULT'}


def test_leaving_with_the_drives_enabled_quick_stops_them(rig):
    """deactivate() with drives in Operation Enabled: Quick Stop (0x02), Disable Voltage."""
    rig.run(40)
    assert rig.loop.output.state is DriveState.ENABLED
    rig.drain()
    rig.hardware.deactivate()
    frames = rig.drain()
    for node in NODES:
        assert _controlwords(frames, node) == [0x02, 0x00]
        # NMT: enter pre-operational (0x80) for this node.
        assert (0x000, bytes([0x80, node])) in frames
    # The drives take the frames in their own thread: wait for them, 2 s at most.
    for _ in range(200):
        if {drive.state for drive in rig.simulation.drives} == {'SWITCH ON DISABLED'}:
            break
        time.sleep(0.01)
    assert {drive.state for drive in rig.simulation.drives} == {'SWITCH ON DISABLED'}
    assert all(drive.brake() for drive in rig.simulation.drives)
