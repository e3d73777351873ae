"""The CiA 402 back end's configuration (``config/cia402.yaml``), its scaling and bus timing.

Scaling: position actual (0x6064) and velocity actual (0x606C) in encoder increments of the
motor, torques (0x6071, 0x6077) in per mille of the motor's rated torque (0x6076), all turned
into crank radians and crank N m through the gear ratio. Bus timing: worst-case bits of
classic CAN frames (bit stuffing included) and the bus load of one SYNC cycle.
"""

from dataclasses import dataclass
import math
from pathlib import Path

import numpy as np

from parallel_platform.config import (ConfigError, default_config_dir, FieldReader,
                                      load_config_file)

#: Drives (one per leg).
NUMBER_OF_DRIVES = 6
#: The PDOs of one drive: (name, direction, COB-ID base, mapped objects (index, subindex,
#: bits)). RPDO1: the command; TPDO1: state and torque; TPDO2: position and velocity.
PDO_LAYOUT = (
    ('rpdo1', 'rx', 0x200, ((0x6040, 0, 16), (0x6071, 0, 16), (0x60FE, 1, 32))),
    ('tpdo1', 'tx', 0x180, ((0x6041, 0, 16), (0x6077, 0, 16))),
    ('tpdo2', 'tx', 0x280, ((0x6064, 0, 32), (0x606C, 0, 32))),
)
#: Bit 0 of 0x60FE:01 (digital outputs, physical outputs): "set brake" (CiA 402).
BRAKE_BIT = 0x1


@dataclass(frozen=True)
class Cia402Config:
    """The drives, the bus and the scaling (``config/cia402.yaml``); SI units, crank side.

    Attributes
    ----------
    interface, channel : str
        The python-can interface and channel.
    bitrate : int
        Bit rate of the bus [bit/s].
    max_bus_load : float
        Largest worst-case bus load accepted at start-up [fraction of the bit rate].
    simulated_drives : bool
        Start six simulated drives on the (virtual) bus.
    eds_file : pathlib.Path
        The drives' EDS or DCF.
    node_ids : tuple of int
        Node id of each leg's drive.
    counts_per_revolution, velocity_counts_per_revolution, gear_ratio, direction,
    zero_angle, rated_torque : numpy.ndarray, shape (6,)
        Position increments per motor revolution, velocity units per motor revolution per
        second, motor revolutions per crank revolution, the crank's sense (+1 or -1), the crank
        angle at position 0 [rad] and the motor's rated torque [N m].
    heartbeat_period, heartbeat_timeout, response_timeout, sdo_timeout : float
        Heartbeat producer time, the time after which a silent drive is lost, the longest
        wait for a SYNC's TPDOs in real time, and one SDO transfer's time-out [s].
    """

    interface: str
    channel: str
    bitrate: int
    max_bus_load: float
    simulated_drives: bool
    eds_file: Path
    node_ids: tuple
    counts_per_revolution: np.ndarray
    velocity_counts_per_revolution: np.ndarray
    gear_ratio: np.ndarray
    direction: np.ndarray
    zero_angle: np.ndarray
    rated_torque: np.ndarray
    heartbeat_period: float
    heartbeat_timeout: float
    response_timeout: float
    sdo_timeout: float

    # -- scaling (vectors of six; the drive's integers are what the bus carries) --------------

    def angles(self, counts):
        """Crank angles [rad] of position actual values [increments]."""
        return self.zero_angle + self.direction * (2.0 * math.pi) * np.asarray(
            counts, dtype=float) / (self.counts_per_revolution * self.gear_ratio)

    def counts(self, angles):
        """Position values [increments, int64] of crank ``angles`` [rad] (nearest)."""
        scaled = (np.asarray(angles, dtype=float) - self.zero_angle) * self.direction * (
            self.counts_per_revolution * self.gear_ratio) / (2.0 * math.pi)
        return np.rint(scaled).astype(np.int64)

    def velocities(self, values):
        """Crank rates [rad/s] of velocity actual values [units]."""
        return self.direction * (2.0 * math.pi) * np.asarray(values, dtype=float) / (
            self.velocity_counts_per_revolution * self.gear_ratio)

    def velocity_values(self, rates):
        """Velocity values [units, int64] of crank ``rates`` [rad/s] (nearest)."""
        return np.rint(np.asarray(rates, dtype=float) * self.direction * (
            self.velocity_counts_per_revolution * self.gear_ratio)
            / (2.0 * math.pi)).astype(np.int64)

    def torque_quantum(self):
        """One per mille of rated torque at the crank [N m], per drive."""
        return self.rated_torque * self.gear_ratio / 1000.0

    def torques(self, permille):
        """Crank torques [N m] of torque values [per mille of rated torque]."""
        return self.direction * np.asarray(permille, dtype=float) * self.torque_quantum()

    def permille(self, torques, limit=None):
        """Torque values [per mille, int64] of crank ``torques`` [N m].

        Nearest, but never beyond ``limit`` [N m] (the drive supervisor's torque limit): the
        value is then the largest whole per mille inside it.
        """
        quantum = self.torque_quantum()
        values = np.rint(np.asarray(torques, dtype=float) * self.direction / quantum)
        if limit is not None:
            bound = np.floor(limit / quantum + 1e-9)
            values = np.clip(values, -bound, bound)
        return np.clip(values, -32768, 32767).astype(np.int64)


def cia402_config_from_dict(document, source='<dict>'):
    """Build a `Cia402Config` from the parsed YAML (``{'cia402': {...}}``).

    Raises
    ------
    ConfigError
        ``"<source>: cia402.<key>: <what is wrong>"`` for a missing, unknown or
        out-of-range field.
    """
    try:
        return _build(document, source)
    except ConfigError as error:
        raise ConfigError(f'{source}: {error}') from None


def _build(document, source):
    if not isinstance(document, dict) or 'cia402' not in document:
        raise ConfigError('cia402: missing (the file must hold a cia402 mapping)')
    reader = FieldReader(document['cia402'], 'cia402')
    reader.reject_unknown({
        'interface', 'channel', 'bitrate', 'max_bus_load', 'simulated_drives', 'eds_file',
        'node_ids', 'counts_per_revolution', 'velocity_counts_per_revolution', 'gear_ratio',
        'direction', 'zero_angle_deg', 'rated_torque', 'heartbeat_period',
        'heartbeat_timeout', 'response_timeout', 'sdo_timeout'})
    interface = reader.mapping.get('interface', 'virtual')
    channel = reader.mapping.get('channel', 'parallel_platform')
    for key, value in (('interface', interface), ('channel', channel)):
        if not isinstance(value, str) or not value:
            raise ConfigError(f'{reader.name(key)}: expected a non-empty string, got {value!r}')
    bitrate = reader.integer('bitrate', 1000000, minimum=10000)
    if bitrate > 1000000:
        raise ConfigError(f'{reader.name("bitrate")}: classic CAN runs at most 1000000 bit/s, '
                          f'got {bitrate}')
    load = reader.number('max_bus_load', 0.7, strictly_positive=True, maximum=1.0)
    simulated = reader.flag('simulated_drives', False)
    if simulated and interface != 'virtual':
        raise ConfigError(f'{reader.name("simulated_drives")}: simulated drives run on the '
                          f"'virtual' interface only, got interface {interface!r}")
    eds = reader.mapping.get('eds_file', '')
    if not isinstance(eds, str):
        raise ConfigError(f'{reader.name("eds_file")}: expected a path, got {eds!r}')
    eds_path = Path(eds) if eds else default_config_dir() / 'cia402_drive.eds'
    if not eds_path.is_file():
        raise ConfigError(f'{reader.name("eds_file")}: no such file: {eds_path}')
    ids = reader.vector('node_ids', NUMBER_OF_DRIVES, [1, 2, 3, 4, 5, 6], minimum=1)
    if np.any(ids > 127) or np.any(ids != np.round(ids)) or len(set(ids)) != len(ids):
        raise ConfigError(f'{reader.name("node_ids")}: six different integers 1-127, '
                          f'got {reader.mapping.get("node_ids")!r}')

    def per_drive(key, default, low, high):
        values = reader.number_or_vector(key, NUMBER_OF_DRIVES, default)
        if np.any(values < low) or np.any(values > high):
            raise ConfigError(f'{reader.name(key)}: every entry must be in [{low:g}, '
                              f'{high:g}], got {reader.mapping.get(key)!r}')
        return values
    direction = per_drive('direction', 1, -1, 1)
    if np.any(np.abs(direction) != 1.0):
        raise ConfigError(f'{reader.name("direction")}: +1 or -1 per drive, got '
                          f'{reader.mapping.get("direction")!r}')
    heartbeat = reader.number('heartbeat_period', 0.02, minimum=0.001, maximum=65.535)
    timeout = reader.number('heartbeat_timeout', 3.0 * heartbeat, maximum=60.0)
    if timeout <= heartbeat:
        raise ConfigError(f'{reader.name("heartbeat_timeout")}: must be longer than the '
                          f'heartbeat_period {heartbeat:g} s, got {timeout:g}')
    return Cia402Config(
        interface=interface, channel=channel, bitrate=bitrate, max_bus_load=load,
        simulated_drives=simulated, eds_file=eds_path, node_ids=tuple(int(i) for i in ids),
        counts_per_revolution=per_drive('counts_per_revolution', 131072, 1, 2 ** 31),
        velocity_counts_per_revolution=per_drive('velocity_counts_per_revolution', 131072,
                                                 1e-3, 2 ** 31),
        gear_ratio=per_drive('gear_ratio', 32.0, 1e-3, 1e4), direction=direction,
        zero_angle=np.radians(per_drive('zero_angle_deg', 0.0, -180.0, 180.0)),
        rated_torque=per_drive('rated_torque', 12.0, 1e-3, 4.0e6),
        heartbeat_period=heartbeat, heartbeat_timeout=timeout,
        response_timeout=reader.number('response_timeout', 0.002, minimum=1e-4, maximum=1.0),
        sdo_timeout=reader.number('sdo_timeout', 0.5, minimum=0.01, maximum=10.0))


def load_cia402_config(path):
    """Load ``config/cia402.yaml`` or a file of its layout (see `cia402_config_from_dict`)."""
    return load_config_file(path, 'CiA 402', cia402_config_from_dict)


def load_default_cia402_config():
    """The configuration of ``config/cia402.yaml``."""
    return load_cia402_config(default_config_dir() / 'cia402.yaml')


# -- bus timing -------------------------------------------------------------------------------

def frame_bits(data_bytes):
    """Worst-case length of one classic CAN data frame, 11-bit identifier [bits].

    34 + 8 n bits from the start of frame to the end of the CRC are stuffed (at worst one
    stuff bit after every four bits, the first included), 13 bits follow unstuffed (CRC
    delimiter, ACK slot and delimiter, end of frame, interframe space): Davis, Burns, Bril
    and Lukkien, *Controller Area Network (CAN) schedulability analysis: refuted, revisited
    and revised*, Real-Time Systems 35 (2007), eq. (2). 135 bits for 8 data bytes.
    """
    stuffed = 34 + 8 * int(data_bytes)
    return stuffed + (stuffed - 1) // 4 + 13


def cycle_frames(drives=NUMBER_OF_DRIVES):
    """The frames of one SYNC cycle as ``(name, data bytes)``: the SYNC, then each PDO."""
    frames = [('sync', 0)]
    for name, _, _, objects in PDO_LAYOUT:
        frames += [(name, sum(bits for _, _, bits in objects) // 8)] * drives
    return frames


@dataclass(frozen=True)
class BusLoad:
    """The bus time of the back end at one SYNC rate.

    Attributes
    ----------
    frames_per_cycle : int
    bits_per_cycle : int
        Worst-case bits of one SYNC cycle (the SYNC, every RPDO and TPDO).
    cycle_time : float
        Bus time of one cycle at the bit rate [s].
    heartbeat_bits_per_second : float
    load : float
        Worst-case bits per second over the bit rate, heartbeats included [-].
    """

    frames_per_cycle: int
    bits_per_cycle: int
    cycle_time: float
    heartbeat_bits_per_second: float
    load: float

    def largest_rate(self, bitrate, max_load):
        """The largest SYNC rate [Hz] whose load stays at ``max_load``."""
        return (max_load * bitrate - self.heartbeat_bits_per_second) / self.bits_per_cycle


def bus_load(rate, bitrate, heartbeat_period, drives=NUMBER_OF_DRIVES):
    """The worst-case `BusLoad` of ``drives`` drives at a SYNC ``rate`` [Hz]."""
    frames = cycle_frames(drives)
    bits = sum(frame_bits(size) for _, size in frames)
    heartbeat = drives * frame_bits(1) / heartbeat_period
    return BusLoad(len(frames), bits, bits / bitrate, heartbeat,
                   (bits * rate + heartbeat) / bitrate)


def check_bus_rate(config, rate):
    """Refuse a loop ``rate`` [Hz] the bus cannot carry: a ConfigError in one line."""
    load = bus_load(rate, config.bitrate, config.heartbeat_period, len(config.node_ids))
    if load.load > config.max_bus_load:
        largest = load.largest_rate(config.bitrate, config.max_bus_load)
        raise ConfigError(
            f'cia402: {rate:g} Hz needs {100 * load.load:.0f} % of the {config.bitrate / 1e6:g}'
            f' Mbit/s bus ({load.frames_per_cycle} frames, {load.bits_per_cycle} bits per SYNC '
            f'at worst); at most {100 * config.max_bus_load:.0f} % (max_bus_load) allows '
            f'{largest:.0f} Hz: set rate_hz to at most that')
    return load
