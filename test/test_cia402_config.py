"""The CiA 402 configuration: scaling round trips, bus timing, field checks, rate refusal."""

import dataclasses
import math
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from parallel_platform.config import ConfigError, default_config_dir
from parallel_platform.hardware import HardwareError
from parallel_platform.hardware.cia402 import build_cia402_hardware
from parallel_platform.hardware.cia402_config import (bus_load, check_bus_rate,
                                                      cia402_config_from_dict, cycle_frames,
                                                      frame_bits, load_default_cia402_config)
from platform_loop import exchange as ex
from platform_loop.process import build_loop


def _document(**changes):
    document = yaml.safe_load((default_config_dir() / 'cia402.yaml').read_text())
    document['cia402'].update(changes)
    return document


def test_encoder_counts_round_trip():
    """2^17 increments x 32:1 are one crank turn; counts -> angle -> counts is exact."""
    config = cia402_config_from_dict(_document(direction=[1, -1, 1, -1, 1, -1],
                                               zero_angle_deg=[0, 10, -20, 0, 5, 0]))
    turn = 131072 * 32
    np.testing.assert_allclose(config.angles(np.full(6, turn)) - config.zero_angle,
                               config.direction * 2.0 * math.pi, rtol=0, atol=1e-12)
    rng = np.random.default_rng(22)
    counts = rng.integers(-turn // 4, turn // 4, size=(100, 6))
    for row in counts:
        np.testing.assert_array_equal(config.counts(config.angles(row)), row)
    angles = rng.uniform(-1.3, 1.3, size=(100, 6))
    for row in angles:
        # Nearest increment: within half a count of the angle.
        assert np.max(np.abs(config.angles(config.counts(row)) - row)) <= math.pi / turn
    np.testing.assert_array_equal(config.counts(np.radians([0, 10, -20, 0, 5, 0])), 0)


def test_velocity_and_torque_scaling():
    """Velocity in increments/s of the motor; torque in per mille of rated, at the crank."""
    config = load_default_cia402_config()
    # One motor revolution per second is 2 pi / 32 rad/s at the crank.
    np.testing.assert_allclose(config.velocities(np.full(6, 131072)), 2 * math.pi / 32)
    rates = np.linspace(-6.0, 6.0, 6)
    np.testing.assert_array_equal(config.velocity_values(config.velocities(
        config.velocity_values(rates))), config.velocity_values(rates))
    # 1000 per mille = the rated 12 N m through 32:1.
    np.testing.assert_allclose(config.torques(np.full(6, 1000)), 384.0)
    np.testing.assert_array_equal(config.permille(config.torques(np.arange(-3, 3) * 777)),
                                  np.arange(-3, 3) * 777)
    # Nearest, but never past the torque limit: 1200 N m is 3125 per mille exactly; one
    # N m short of it rounds to 3122.4 -> 3122, and 1200.1 N m stays at 3125.
    limit = 1200.0
    np.testing.assert_array_equal(config.permille(np.full(6, limit + 0.1), limit), 3125)
    np.testing.assert_array_equal(config.permille(np.full(6, -limit - 0.1), limit), -3125)
    assert np.max(np.abs(config.torques(config.permille(np.full(6, 1199.0), limit)))) <= limit


def test_frame_bits_and_the_cycle():
    """Worst-case frame lengths (Davis et al. 2007: 55 + 10 n bits) and one SYNC cycle."""
    assert [frame_bits(n) for n in range(9)] == [55 + 10 * n for n in range(9)]
    frames = cycle_frames()
    assert len(frames) == 19                       # SYNC + 6 RPDO + 12 TPDO
    assert sorted({size for _, size in frames}) == [0, 4, 8]
    load = bus_load(250.0, 1_000_000, 0.02)
    assert load.bits_per_cycle == 55 + 6 * (135 + 95 + 135)
    assert load.cycle_time == pytest.approx(2.245e-3)
    assert load.load == pytest.approx((2245 * 250 + 6 * 65 / 0.02) / 1e6)
    assert bus_load(1000.0, 1_000_000, 0.02).load > 2.0


def test_a_rate_the_bus_cannot_carry_is_refused():
    """1 kHz and 500 Hz are refused in one line naming the load and the largest rate."""
    config = load_default_cia402_config()
    # 70 % of 1 Mbit/s less six 1-byte heartbeats every 20 ms, over 2245 bits a cycle.
    largest = (0.7e6 - 6 * 65 / 0.02) / 2245
    assert f'{largest:.0f}' == '303'
    for rate in (1000.0, 500.0, 310.0):
        with pytest.raises(ConfigError) as error:
            check_bus_rate(config, rate)
        message = str(error.value)
        assert '\n' not in message and f'{rate:g} Hz' in message and '303 Hz' in message
    assert check_bus_rate(config, 300.0).load < 0.7          # 69 %: carried


def test_configure_refuses_the_rate_before_touching_the_bus():
    """The refusal comes from configure(), before any frame is sent."""
    config = dataclasses.replace(load_default_cia402_config(), channel='h22-refuse')
    recorder = can.Bus(interface='virtual', channel='h22-refuse')
    try:
        from parallel_platform.model import load_default_platform
        hardware = build_cia402_hardware(config, load_default_platform(), 0.001)
        with pytest.raises(HardwareError, match='1000 Hz needs 226 %'):
            hardware.configure()
        assert recorder.recv(0.05) is None
    finally:
        recorder.shutdown()


def test_the_loop_refuses_to_start_at_1_khz_on_cia402():
    """build_loop (the loop process) fails in one line at the default 1 kHz."""
    exchange = ex.Exchange()
    try:
        with pytest.raises(HardwareError) as error:
            build_loop({'rate_hz': 1000.0, 'mode': 'lockstep', 'feedback': False,
                        'executor': 'fused', 'hardware': 'cia402'}, exchange)
        assert 'max_bus_load' in str(error.value) and '\n' not in str(error.value)
    finally:
        exchange.close(unlink=True)


@pytest.mark.parametrize('changes, field', [
    ({'bitrate': 2_000_000}, 'cia402.bitrate'),
    ({'max_bus_load': 1.5}, 'cia402.max_bus_load'),
    ({'node_ids': [1, 2, 3, 4, 5, 5]}, 'cia402.node_ids'),
    ({'node_ids': [1, 2, 3, 4, 5, 200]}, 'cia402.node_ids'),
    ({'direction': [1, 1, 1, 1, 1, 0]}, 'cia402.direction'),
    ({'gear_ratio': -3.0}, 'cia402.gear_ratio'),
    ({'rated_torque': 0.0}, 'cia402.rated_torque'),
    ({'heartbeat_timeout': 0.01}, 'cia402.heartbeat_timeout'),
    ({'interface': 'socketcan'}, 'cia402.simulated_drives'),
    ({'eds_file': '/nonexistent.eds'}, 'cia402.eds_file'),
    ({'bitrat': 5}, 'cia402.bitrat'),
])
def test_bad_fields_are_named(changes, field):
    with pytest.raises(ConfigError, match=rf'^<dict>: {field}: '):
        cia402_config_from_dict(_document(**changes))


def _has_vcan0():
    return Path('/sys/class/net/vcan0').exists()


@pytest.mark.skipif(not _has_vcan0(), reason='no SocketCAN vcan0 on this machine '
                    '(ip link add dev vcan0 type vcan; ip link set up vcan0)')
def test_bring_up_on_vcan0():
    """The same bring-up on SocketCAN vcan0, the simulated drives on their own socket."""
    from parallel_platform.hardware.cia402_sim import SimulatedDrives
    from parallel_platform.model import load_default_platform
    config = dataclasses.replace(load_default_cia402_config(), interface='socketcan',
                                 channel='vcan0', simulated_drives=False)
    platform = load_default_platform()
    drives = SimulatedDrives(platform, 0.004, config)
    drives.connect()
    from parallel_platform.hardware.cia402 import Cia402Hardware
    hardware = Cia402Hardware(config, 0.004, lockstep=True, imu_source=drives.newest_imu)
    try:
        hardware.configure()
        hardware.activate()
        reading = hardware.read(0.0)
        assert reading.fault == ''
        np.testing.assert_allclose(reading.angles, drives.hardware.simulator.encoder_angles(),
                                   atol=2 * math.pi / (131072 * 32))
    finally:
        hardware.deactivate()
        hardware.close()
        drives.close()


def test_the_bringup_selects_the_back_end_by_a_parameter():
    """--hardware cia402 becomes the loop host's parameter; the default passes none."""
    from platform_graph.bringup import loop_host_arguments, parser
    chosen = loop_host_arguments(parser().parse_args(['--hardware', 'cia402',
                                                      '--rate-hz', '250']))
    assert '-p' in chosen and 'loop_host:hardware:=cia402' in chosen
    default = loop_host_arguments(parser().parse_args(['--rate-hz', '1000']))
    assert not any(argument.startswith('loop_host:hardware') for argument in default)
