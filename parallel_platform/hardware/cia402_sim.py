"""Simulated CiA 402 drives: six canopen local nodes on one simulated platform.

Each drive is a `canopen.LocalNode` of the drives' EDS on a python-can bus (the ``virtual``
interface in one process, or SocketCAN ``vcan0``) with the device side of the 402 state
machine, cyclic synchronous torque, SYNC-triggered TPDOs, RPDO deadline monitoring, a
heartbeat and faults a test injects. Their clock is the SYNC: every SYNC the shared
`SimulatedHardware` integrates the physics to the SYNC's instant with the torques the
drives apply, and the drives answer with statusword, torque, position and velocity.
"""

import math
import threading

import canopen
import numpy as np

from parallel_platform.hardware.cia402_config import BRAKE_BIT
from parallel_platform.hardware.simulated import SimulatedHardware

#: Statusword of each device state (the CiA 402 state bits, plus bit 4 voltage enabled
#: where the power stage is on and bit 9 remote).
STATUSWORDS = {
    'NOT READY TO SWITCH ON': 0x0200, 'SWITCH ON DISABLED': 0x0240,
    'READY TO SWITCH ON': 0x0231, 'SWITCHED ON': 0x0233, 'OPERATION ENABLED': 0x0237,
    'QUICK STOP ACTIVE': 0x0217, 'FAULT REACTION ACTIVE': 0x021F, 'FAULT': 0x0208}
#: Statusword bit 7: warning (an EMCY without a fault is active).
WARNING_BIT = 0x0080
#: EMCY codes (CiA 301 / 402): continuous over-current, excess device temperature, RPDO
#: time-out (deadline monitoring).
EMCY_OVERCURRENT, EMCY_TEMPERATURE, EMCY_RPDO_TIMEOUT = 0x2310, 0x4210, 0x8250
#: Faults a test injects into one drive (see `SimulatedDrive.inject`).
INJECTIONS = ('fault', 'emcy', 'silence', 'heartbeat', 'frozen')


def device_transition(state, controlword):
    """The device state after ``controlword`` in ``state`` (CiA 402 device control).

    The fault reset (a rising edge of bit 7) is handled by the caller; quick stop option
    code 2 (stop, then Switch On Disabled) is assumed.
    """
    command = controlword & 0x8F
    shutdown = controlword & 0x87 == 0x06
    disable_voltage = controlword & 0x82 == 0x00
    quick_stop = controlword & 0x86 == 0x02
    if state in ('FAULT', 'FAULT REACTION ACTIVE', 'NOT READY TO SWITCH ON'):
        return state
    if state == 'QUICK STOP ACTIVE':
        return 'SWITCH ON DISABLED' if disable_voltage else state
    if disable_voltage or quick_stop:
        return 'QUICK STOP ACTIVE' if (quick_stop and state == 'OPERATION ENABLED') \
            else 'SWITCH ON DISABLED'
    if shutdown:
        return 'READY TO SWITCH ON'
    if command == 0x07:
        return {'READY TO SWITCH ON': 'SWITCHED ON', 'SWITCHED ON': 'SWITCHED ON',
                'OPERATION ENABLED': 'SWITCHED ON'}.get(state, state)
    if command == 0x0F:
        return {'READY TO SWITCH ON': 'SWITCHED ON', 'SWITCHED ON': 'OPERATION ENABLED',
                'OPERATION ENABLED': 'OPERATION ENABLED'}.get(state, state)
    return state


class _SyncClockTask:
    """A periodic message (a heartbeat) sent on the drives' SYNC clock, not the wall clock."""

    def __init__(self, network, can_id, data, period):
        self.network, self.can_id, self.period = network, can_id, float(period)
        self.data = bytes(data or b'')
        self.due = network.now + self.period

    def fire_until(self, now):
        while self.due <= now + 1e-9:
            if not self.network.muted(self.can_id):
                self.network.send_message(self.can_id, self.data)
            self.due += self.period

    def update(self, data):
        self.data = bytes(data)

    def stop(self):
        if self in self.network.tasks:
            self.network.tasks.remove(self)


class _SyncClockNetwork(canopen.Network):
    """The drives' side of the bus: their periodic messages run on the SYNC clock."""

    def __init__(self):
        super().__init__()
        self.tasks = []
        self.now = 0.0
        self.muted = lambda can_id: False

    def send_periodic(self, can_id, data, period, remote=False):
        task = _SyncClockTask(self, can_id, data, period)
        self.tasks.append(task)
        return task

    def advance(self, now):
        """Move the clock to ``now`` [s], sending the periodic messages due until then."""
        self.now = now
        for task in list(self.tasks):
            task.fire_until(now)


class SimulatedDrive:
    """One simulated CiA 402 drive (device side) as a canopen local node.

    Parameters
    ----------
    node_id : int
    eds_file : str or pathlib.Path
    index : int
        Its leg (actuator) on the shared platform.
    """

    def __init__(self, node_id, eds_file, index):
        self.node = canopen.LocalNode(node_id, canopen.import_od(str(eds_file), node_id))
        self.index = index
        self.state = 'SWITCH ON DISABLED'
        self.controlword = 0
        self.target = 0
        self.outputs = BRAKE_BIT
        self.injected = set()
        self.warning = False
        self.error_code = 0
        self.last_rpdo = None
        self.rpdo = None
        self.deadline = 0.0
        self.max_torque = 0
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)

    # -- faults a test injects -------------------------------------------------------------

    def inject(self, kind):
        """Inject a fault: 'fault' (Fault state, EMCY), 'emcy' (a warning only), 'silence'
        (no frame at all), 'heartbeat' (no heartbeat), 'frozen' (no position TPDO)."""
        if kind not in INJECTIONS:
            raise ValueError(f'inject: one of {", ".join(INJECTIONS)}, got {kind!r}')
        if kind == 'fault':
            self.enter_fault(EMCY_OVERCURRENT)
        elif kind == 'emcy':
            self.warning = True
            self.node.emcy.send(EMCY_TEMPERATURE, 0x09)
        else:
            self.injected.add(kind)

    def clear(self):
        """Remove the injected silence, heartbeat loss or frozen TPDO (not a latched Fault)."""
        self.injected.clear()
        self.warning = False

    def enter_fault(self, code):
        """The drive's own fault: torque off, Fault Reaction Active, EMCY ``code``."""
        if self.state not in ('FAULT', 'FAULT REACTION ACTIVE'):
            self.state = 'FAULT REACTION ACTIVE'
            self.error_code = code
            self.node.emcy.send(code, 0x01)

    # -- the object dictionary ------------------------------------------------------------

    def statusword(self):
        return STATUSWORDS[self.state] | (WARNING_BIT if self.warning else 0)

    def _on_read(self, index, subindex, od):
        if index == 0x6041:
            return self.statusword()
        if index == 0x6061:
            return self.node.sdo[0x6060].raw
        if index == 0x603F:
            return self.error_code
        return None

    def _on_write(self, index, subindex, od, data):
        if index == 0x6040:
            self.command(int.from_bytes(bytes(data), 'little'))

    def command(self, controlword):
        """Take a controlword (from the RPDO or by SDO): the device's transitions."""
        rising_reset = controlword & 0x80 and not self.controlword & 0x80
        self.controlword = controlword
        if rising_reset and self.state == 'FAULT':
            self.state = 'SWITCH ON DISABLED'
            self.error_code = 0
            self.node.emcy.reset()
            return
        self.state = device_transition(self.state, controlword)

    def operational(self):
        return self.node.nmt.state == 'OPERATIONAL'

    def start_pdos(self):
        """Read the PDO configuration the master wrote (on NMT start) and subscribe the RPDO."""
        self.node.tpdo.read()
        self.node.rpdo.read()
        self.rpdo = self.node.rpdo[1]
        self.deadline = (self.rpdo.event_timer or 0) * 1e-3
        self.max_torque = int(self.node.sdo[0x6072].raw)
        self.rpdo.add_callback(self._on_rpdo)

    def _on_rpdo(self, pdo):
        if not self.operational():
            return
        self.last_rpdo = self.network_time()
        self.command(pdo[0x6040].raw)
        self.target = int(pdo[0x6071].raw)
        self.outputs = int(pdo.map[2].raw)

    def network_time(self):
        return self.node.network.now

    def applied_permille(self, max_torque):
        """The torque the drive applies [per mille]: the target in Operation Enabled, else 0."""
        if self.state != 'OPERATION ENABLED':
            return 0
        return int(np.clip(self.target, -max_torque, max_torque))

    def brake(self):
        """The drive's holding brake: engaged unless Operation Enabled and not commanded."""
        return self.state != 'OPERATION ENABLED' or bool(self.outputs & BRAKE_BIT)

    def transmit(self, statusword, torque, position, velocity):
        """The SYNC's TPDOs (those the injected faults leave)."""
        if 'silence' in self.injected:
            return
        tpdo1, tpdo2 = self.node.tpdo[1], self.node.tpdo[2]
        tpdo1.map[0].raw = statusword
        tpdo1.map[1].raw = torque
        tpdo1.transmit()
        if 'frozen' in self.injected:
            return
        tpdo2.map[0].raw = position
        tpdo2.map[1].raw = velocity
        tpdo2.transmit()


class SimulatedDrives:
    """Six simulated CiA 402 drives on the bus, each one actuator of one simulated platform.

    Parameters
    ----------
    platform : parallel_platform.model.PlatformModel
    period : float
        The SYNC period [s] (the loop's): the physics advances one period per SYNC.
    config : parallel_platform.hardware.cia402_config.Cia402Config
        Node ids, scaling, the bus (interface, channel) and the EDS.
    simulator_config : parallel_platform.simulator.SimulatorConfig, optional
    position : numpy.ndarray, optional
        Start pose of the endplate (home when omitted).
    clock : callable, optional
        The instant of the SYNC being answered [s] (the master's time, as a synchronised
        drive clock would give it); without it, one period per SYNC received.

    Notes
    -----
    On each SYNC, in the order a drive does it: the RPDO deadline (0x1400:05) is checked,
    the physics is integrated to the SYNC's instant with the torques applied since the
    previous SYNC (so a target torque acts from its reception, as RPDO transmission type
    255 makes it act; the simulator's own actuation delay still applies), the heartbeats
    due are sent, and each operational drive sends its TPDOs sampled at that instant. One
    brake holds the simulated platform: it is engaged while any drive's brake is (the
    simulator has a single brake for all six cranks).
    """

    def __init__(self, platform, period, config, simulator_config=None, position=None,
                 clock=None):
        self.config = config
        self.period = float(period)
        self.clock = clock
        self.hardware = SimulatedHardware(platform, period, simulator_config,
                                          position=position, command_timeout=math.inf)
        self.drives = [SimulatedDrive(node_id, config.eds_file, index)
                       for index, node_id in enumerate(config.node_ids)]
        self.network = _SyncClockNetwork()
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.muted = self._muted
        self.lock = threading.Lock()
        self.time = 0.0
        self.syncs = 0
        self.imu = None
        self.connected = False

    def _muted(self, can_id):
        for drive in self.drives:
            if can_id == 0x700 + drive.node.id:
                return bool(drive.injected & {'silence', 'heartbeat'})
        return False

    def connect(self, bus=None):
        """Put the drives on the bus (python-can ``bus``, else the config's) and boot them."""
        config = self.config
        if bus is None:
            self.network.connect(interface=config.interface, channel=config.channel,
                                 bitrate=config.bitrate)
        else:
            self.network.bus = bus
            self.network.connect()
        for drive in self.drives:
            self.network.add_node(drive.node)
        self.network.subscribe(0x80, self._on_sync)
        self.network.subscribe(0, self._on_nmt)
        for drive in self.drives:
            drive.node.nmt.send_command(0x81)       # reset: the boot-up message
            drive.node.nmt.send_command(0x80)       # pre-operational, heartbeat from 0x1017
        self.connected = True

    def close(self):
        if self.connected:
            self.network.disconnect()
            self.connected = False

    def drive(self, node_id):
        """The `SimulatedDrive` of ``node_id``."""
        return next(drive for drive in self.drives if drive.node.id == node_id)

    def _on_nmt(self, can_id, data, timestamp):
        command, target = data[0], data[1]
        for drive in self.drives:
            if target in (0, drive.node.id) and command == 0x01 and drive.rpdo is None:
                drive.start_pdos()

    def _on_sync(self, can_id, data, timestamp):
        config = self.config
        with self.lock:
            now = self.clock() if self.clock is not None else self.time + self.period
            for drive in self.drives:
                if (drive.deadline > 0.0 and drive.operational()
                        and drive.last_rpdo is not None and drive.state == 'OPERATION ENABLED'
                        and now - drive.last_rpdo > drive.deadline + 1e-9):
                    drive.enter_fault(EMCY_RPDO_TIMEOUT)
            permille = np.array([drive.applied_permille(drive.max_torque)
                                 for drive in self.drives])
            brake = any(drive.brake() for drive in self.drives)
            self.hardware.write(config.torques(permille), brake, self.time)
            reading = self.hardware.read(now)
            self.time = now
            self.syncs += 1
            if reading.imu is not None:
                self.imu = reading.imu
            counts = config.counts(reading.angles)
            velocity = config.velocity_values(reading.velocities)
            torque = config.permille(reading.applied_torques)
            self.network.advance(now)
            for drive in self.drives:
                if drive.state == 'FAULT REACTION ACTIVE':
                    status = drive.statusword()
                    drive.state = 'FAULT'
                elif drive.state == 'QUICK STOP ACTIVE':
                    status = drive.statusword()
                    drive.state = 'SWITCH ON DISABLED'
                else:
                    status = drive.statusword()
                if drive.operational() and drive.rpdo is not None:
                    drive.transmit(status, int(torque[drive.index]),
                                   int(counts[drive.index]), int(velocity[drive.index]))

    def newest_imu(self):
        """The IMU sample of the newest SYNC (the simulated platform's; None before one)."""
        with self.lock:
            return self.imu

    def true_state(self):
        """The simulated platform's true endplate ``(position, rotation, twist)``."""
        with self.lock:
            return self.hardware.true_state()
