"""The CiA 402 back end: six servo drives in cyclic synchronous torque mode over CANopen.

`Cia402Hardware` is the loop's `HardwareInterface` on python-canopen (`BaseNode402`, its
PDOs, SDO, NMT, EMCY, heartbeat) and python-can. ``configure`` brings each drive up by SDO
(mode 10, rated and maximum torque, the PDO mapping written and read back, SYNC period,
heartbeat, RPDO deadline); every period ``read`` sends the SYNC and collects the TPDOs,
``write`` sends one RPDO per drive (controlword, target torque, brake), the controlword
moving the 402 state machine one step towards the state the drive supervisor is in.
"""

import math
import threading

import canopen
from canopen.profiles.p402 import BaseNode402, OperationMode, State402
import numpy as np

from parallel_platform.config import ConfigError
from parallel_platform.drive.state import DriveState
from parallel_platform.hardware.cia402_config import BRAKE_BIT, check_bus_rate, PDO_LAYOUT
from parallel_platform.hardware.interface import (HardwareError, HardwareInterface,
                                                  HardwareReading)

#: Controlword that holds each state (the CiA 402 device-control commands that lead into it).
HOLD_CONTROLWORDS = {'OPERATION ENABLED': 0x0F, 'SWITCHED ON': 0x07,
                     'READY TO SWITCH ON': 0x06, 'SWITCH ON DISABLED': 0x00}
#: The way up to Operation Enabled, one transition a SYNC cycle.
_UPWARDS = {'SWITCH ON DISABLED': 'READY TO SWITCH ON', 'READY TO SWITCH ON': 'SWITCHED ON',
            'SWITCHED ON': 'OPERATION ENABLED'}
#: Statusword states in which the drive applies no torque because of a fault.
FAULT_STATES = ('FAULT', 'FAULT REACTION ACTIVE')
#: Controlword bit 7: fault reset (on its rising edge).
FAULT_RESET = 0x80
#: SYNC cycles a drive may take to leave Fault after the Fault Reset.
RESET_CYCLES = 3
#: EMCY code of a drive's RPDO deadline monitoring (its command watchdog).
EMCY_RPDO_TIMEOUT = 0x8250
#: Seconds a lockstep read waits for the TPDOs of its SYNC (wall time, never reached
#: unless a drive is silent).
LOCKSTEP_RESPONSE_TIMEOUT = 1.0


def decode_statusword(statusword):
    """The CiA 402 state of a statusword (python-canopen's masks), or 'UNKNOWN'."""
    for state, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return state
    return 'UNKNOWN'


def target_state(drive_state, torques):
    """The 402 state the drives are to be in for the drive supervisor's state and output.

    Operation Enabled while the supervisor follows commands or servoes a stop, and while
    it still holds a torque (the holding torque while the brakes close); once the torque is
    zero and the brakes hold: Ready to Switch On (Shutdown, 0x06) at rest, Switch On
    Disabled (Disable Voltage, 0x00) after a fault.
    """
    if drive_state in (DriveState.ENABLED, DriveState.STOPPING) or np.any(torques):
        return 'OPERATION ENABLED'
    if drive_state is DriveState.FAULT:
        return 'SWITCH ON DISABLED'
    return 'READY TO SWITCH ON'


def next_controlword(state, target):
    """The controlword one transition from ``state`` towards ``target`` (CiA 402).

    Upwards one step per cycle (Shutdown 0x06, Switch On 0x07, Enable Operation 0x0F),
    downwards directly (Disable Operation 0x07, Shutdown 0x06, Disable Voltage 0x00). A
    drive in Fault gets 0x00: only `Cia402Hardware.reset_fault` sends the reset.
    """
    if state == target:
        return HOLD_CONTROLWORDS[state]
    if state in FAULT_STATES or state in ('NOT READY TO SWITCH ON', 'UNKNOWN',
                                          'QUICK STOP ACTIVE'):
        return 0x00
    order = ('SWITCH ON DISABLED', 'READY TO SWITCH ON', 'SWITCHED ON', 'OPERATION ENABLED')
    if order.index(target) > order.index(state):
        return HOLD_CONTROLWORDS[_UPWARDS[state]]
    return State402.TRANSITIONTABLE[(state, target)]


class Cia402Hardware(HardwareInterface):
    """Six CiA 402 drives in cyclic synchronous torque (mode 10) as the loop's hardware.

    Parameters
    ----------
    config : parallel_platform.hardware.cia402_config.Cia402Config
    period : float
        Control period [s]: the SYNC period.
    command_timeout : float
        The drives' RPDO deadline (their command watchdog, 0x1400:05 in whole ms, rounded
        up) and the oldest TPDO accepted [s].
    torque_limit : float, optional
        The supervisor's torque limit at the crank [N m]: also each drive's maximum torque
        (0x6072), and no command is ever rounded past it.
    lockstep : bool
        Wait for each SYNC's TPDOs up to `LOCKSTEP_RESPONSE_TIMEOUT` (else the config's
        ``response_timeout``).
    imu_source : callable, optional
        The newest IMU sample (an `ImuSample` or None): the bus carries none.
    simulation : parallel_platform.hardware.cia402_sim.SimulatedDrives, optional
        Simulated drives to start on the bus at `configure` (their IMU and true state).
    bus : can.BusABC, optional
        A python-can bus to use instead of opening the config's.

    Notes
    -----
    The drives follow the state of the `MotorDrive` given to :meth:`follow`. A drive in
    Fault (statusword bit 3), an EMCY, a heartbeat older than ``heartbeat_timeout``, a
    heartbeat that is not Operational, or a TPDO older than ``command_timeout`` latches the
    reading's ``fault`` (``<kind>_node<id>``), first one wins, until :meth:`reset_fault`.
    """

    def __init__(self, config, period, command_timeout=0.005, torque_limit=None,
                 lockstep=False, imu_source=None, simulation=None, bus=None):
        self.config = config
        self.period = float(period)
        self.command_timeout = float(command_timeout)
        self.torque_limit = torque_limit
        self.response_timeout = (LOCKSTEP_RESPONSE_TIMEOUT if lockstep
                                 else config.response_timeout)
        self.simulation = simulation
        self.imu_source = imu_source
        if simulation is not None:
            self.imu_source = imu_source or simulation.newest_imu
            self.true_state = simulation.true_state
        self.bus = bus
        self.network = None
        self.nodes = []
        self.supervisor = None
        self.bus_load = None
        self.condition = threading.Condition()
        count = len(config.node_ids)
        self.statuswords = np.zeros(count, dtype=np.int64)
        self.torque_values = np.zeros(count, dtype=np.int64)
        self.positions = np.zeros(count, dtype=np.int64)
        self.velocity_values = np.zeros(count, dtype=np.int64)
        self.answered = np.zeros((count, 2), dtype=np.int64)     # SYNC index per TPDO
        self.answered_at = np.full((count, 2), -math.inf)        # its SYNC's time [s]
        self.heartbeat_at = np.full(count, -math.inf)
        self.heartbeat_state = np.full(count, 5)
        self.emcy = []
        self.sync_index = 0
        self.sync_time = 0.0
        self.active = False
        self.fault = ''
        self.fault_detail = ''
        self.resetting = False
        self.brake = True
        self.last_imu_time = -math.inf
        self.controlwords = np.zeros(count, dtype=np.int64)
        self.resetting_cycles = np.zeros(count, dtype=np.int64)

    def follow(self, supervisor):
        """Drive the 402 state machine from ``supervisor`` (a `MotorDrive`)'s state."""
        self.supervisor = supervisor

    # -- lifecycle ---------------------------------------------------------------------------

    def configure(self):
        """Check the bus carries the rate, open it and bring every drive up by SDO.

        Raises
        ------
        HardwareError
            In one line: the rate, a drive that does not answer, is no CiA 402 drive,
            lacks mode 10 or does not read back its configuration.
        """
        try:
            self.bus_load = check_bus_rate(self.config, 1.0 / self.period)
        except ConfigError as error:
            raise HardwareError(str(error)) from None
        if self.simulation is not None:
            self.simulation.clock = lambda: self.sync_time
            self.simulation.connect()
        try:
            self._configure()
        except Exception:
            self.close()
            raise

    def _configure(self):
        config = self.config
        self.network = network = canopen.Network(self.bus)
        network.NOTIFIER_CYCLE = 0.05           # a prompt close
        if self.bus is None:
            network.connect(interface=config.interface, channel=config.channel,
                            bitrate=config.bitrate)
        else:
            network.connect()
        for index, node_id in enumerate(config.node_ids):
            node = BaseNode402(node_id, str(config.eds_file))
            node.sdo.RESPONSE_TIMEOUT = config.sdo_timeout
            network.add_node(node)
            self.nodes.append(node)
            try:
                node.nmt.state = 'PRE-OPERATIONAL'
                self._bring_up(index, node)
            except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as error:
                raise HardwareError(f'cia402: node {node_id}: {error}') from None

    def _bring_up(self, index, node):
        config = self.config
        name = f'cia402: node {node.id}'
        device = node.sdo[0x1000].raw
        if device & 0xFFFF != 402:
            raise HardwareError(f'{name}: device type 0x{device:08X} is no CiA 402 drive')
        if not node.sdo[0x6502].raw & OperationMode.SUPPORTED['CYCLIC SYNCHRONOUS TORQUE']:
            raise HardwareError(f'{name}: no cyclic synchronous torque mode (0x6502)')
        node.sdo[0x6060].raw = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE
        rated = int(round(config.rated_torque[index] * 1000.0))
        node.sdo[0x6076].raw = rated
        limit = 65535 if self.torque_limit is None else min(65535, int(math.floor(
            self.torque_limit / config.torque_quantum()[index] + 1e-9)))
        node.sdo[0x6072].raw = limit
        node.sdo[0x1006].raw = int(round(self.period * 1e6))
        node.sdo[0x1017].raw = int(round(config.heartbeat_period * 1e3))
        deadline = int(math.ceil(self.command_timeout * 1e3 - 1e-9))
        maps = {'rx': node.rpdo, 'tx': node.tpdo}
        for kind, pdos in maps.items():
            for number in pdos.map:
                pdos.map[number].cob_id = pdos.map[number].predefined_cob_id
                pdos.map[number].trans_type = 255 if kind == 'rx' else 1
                pdos.map[number].enabled = False
        numbers = {'rx': 0, 'tx': 0}
        for label, kind, base, objects in PDO_LAYOUT:
            numbers[kind] += 1
            pdo = maps[kind].map[numbers[kind]]
            pdo.clear()
            for object_index, subindex, bits in objects:
                pdo.add_variable(object_index, subindex, bits)
            pdo.cob_id = base + node.id
            pdo.trans_type = 255 if kind == 'rx' else 1
            pdo.event_timer = deadline if kind == 'rx' else None
            pdo.enabled = True
        node.pdo.save()
        node.setup_pdos(upload=True)             # the mapping read back from the drive
        numbers = {'rx': 0, 'tx': 0}
        for label, kind, base, objects in PDO_LAYOUT:
            numbers[kind] += 1
            pdo = maps[kind].map[numbers[kind]]
            mapped = tuple((var.index, var.subindex, var.length) for var in pdo.map)
            if not pdo.enabled or mapped != objects or pdo.cob_id != base + node.id:
                raise HardwareError(f'{name}: {label} reads back as {mapped} at 0x{pdo.cob_id:X}'
                                    f', not {objects}: the drive refused the mapping')
            if kind == 'tx':
                pdo.add_callback(lambda pdo, i=index, n=numbers['tx'] - 1:
                                 self._on_tpdo(i, n, pdo))
        for index_, expected in ((0x6061, OperationMode.CYCLIC_SYNCHRONOUS_TORQUE),
                                 (0x6076, rated), (0x6072, limit)):
            value = node.sdo[index_].raw
            if value != expected:
                raise HardwareError(f'{name}: 0x{index_:04X} reads {value}, not {expected}')
        self.statuswords[index] = node.sdo[0x6041].raw
        self.network.subscribe(0x700 + node.id, self._on_heartbeat)
        node.emcy.add_callback(lambda entry, i=index: self._on_emcy(i, entry))
        if decode_statusword(int(self.statuswords[index])) in FAULT_STATES:
            self._latch('drive_fault', index, f'in Fault at start-up (statusword '
                        f'0x{int(self.statuswords[index]):04X})')

    def activate(self):
        """NMT Start: the drives send their TPDOs on each SYNC from now on."""
        for node in self.nodes:
            node.nmt.state = 'OPERATIONAL'
        with self.condition:
            self.heartbeat_at[:] = self.sync_time
            self.answered_at[:] = self.sync_time
        self.active = True

    def deactivate(self):
        """Quick Stop for a drive still in Operation Enabled, then Disable Voltage, brakes on."""
        if not self.active:
            return
        for controlword in (0x02, 0x00):
            for index, node in enumerate(self.nodes):
                state = decode_statusword(int(self.statuswords[index]))
                if controlword == 0x02 and state != 'OPERATION ENABLED':
                    continue
                self._send(index, controlword, 0, True)
        for node in self.nodes:
            node.nmt.state = 'PRE-OPERATIONAL'
        self.active = False

    def close(self):
        """Close the bus (and the simulated drives)."""
        if self.network is not None:
            self.network.disconnect()
            self.network = None
        if self.simulation is not None:
            self.simulation.close()

    # -- callbacks (the bus's notifier thread) ------------------------------------------------

    def _on_tpdo(self, index, number, pdo):
        with self.condition:
            if number == 0:
                self.statuswords[index] = pdo.map[0].raw
                self.torque_values[index] = pdo.map[1].raw
            else:
                self.positions[index] = pdo.map[0].raw
                self.velocity_values[index] = pdo.map[1].raw
            self.answered[index, number] = self.sync_index
            self.answered_at[index, number] = self.sync_time
            self.condition.notify_all()

    def _on_heartbeat(self, can_id, data, timestamp):
        index = self.config.node_ids.index(can_id - 0x700)
        with self.condition:
            self.heartbeat_at[index] = self.sync_time
            self.heartbeat_state[index] = data[0] & 0x7F

    def _on_emcy(self, index, entry):
        if entry.code & 0xFF00:
            with self.condition:
                self.emcy.append((index, entry.code))

    # -- the period ----------------------------------------------------------------------------

    def _latch(self, kind, index, detail):
        if not self.fault:
            self.fault = f'{kind}_node{self.config.node_ids[index]}'
            self.fault_detail = f'node {self.config.node_ids[index]}: {detail}'

    def read(self, time):
        condition = self.condition
        with condition:
            waiting = [index for index in range(len(self.nodes))
                       if self.answered[index].min() >= self.sync_index]
            self.sync_index += 1
            self.sync_time = float(time)
        self.network.sync.transmit()
        with condition:
            sync = self.sync_index
            condition.wait_for(lambda: all(self.answered[index].min() >= sync
                                           for index in waiting), self.response_timeout)
            statuswords = self.statuswords.copy()
            torques = self.config.torques(self.torque_values)
            angles = self.config.angles(self.positions)
            velocities = self.config.velocities(self.velocity_values)
            emcy, self.emcy = self.emcy, []
            answered_at = self.answered_at.copy()
            heartbeat_at = self.heartbeat_at.copy()
            heartbeat_state = self.heartbeat_state.copy()
        self._check(time, statuswords, emcy, answered_at, heartbeat_at, heartbeat_state)
        imu = None
        if self.imu_source is not None:
            sample = self.imu_source()
            if sample is not None and sample.time > self.last_imu_time:
                self.last_imu_time = sample.time
                imu = sample
        states = [decode_statusword(int(word)) for word in statuswords]
        brake = self.brake or any(state != 'OPERATION ENABLED' for state in states)
        return HardwareReading(float(time), angles, velocities, imu, torques, brake, self.fault)

    def _check(self, time, statuswords, emcy, answered_at, heartbeat_at, heartbeat_state):
        """Latch the first fault of this reading (see the class notes for the order)."""
        for index, code in emcy:
            if code == EMCY_RPDO_TIMEOUT:
                self._latch('command_timeout', index, 'RPDO deadline expired (EMCY 0x8250)')
        for index, word in enumerate(statuswords):
            # A drive being reset may still answer Fault for RESET_CYCLES SYNCs.
            if (decode_statusword(int(word)) in FAULT_STATES
                    and not self.resetting_cycles[index]):
                self._latch('drive_fault', index, f'statusword 0x{int(word):04X}')
        self.resetting_cycles = np.maximum(self.resetting_cycles - 1, 0)
        for index, code in emcy:
            self._latch('emcy', index, f'EMCY 0x{code:04X}')
        if not self.active:
            return
        for index in range(len(self.nodes)):
            if time - heartbeat_at[index] > self.config.heartbeat_timeout + 1e-9:
                self._latch('heartbeat_lost', index, f'no heartbeat for '
                            f'{time - heartbeat_at[index]:.3f} s')
            elif heartbeat_state[index] != 5:
                self._latch('nmt_state', index, f'heartbeat NMT state {heartbeat_state[index]}')
            age = time - answered_at[index].min()
            if age > self.command_timeout + 1e-9:
                self._latch('tpdo_stale', index, f'TPDO {age * 1e3:.1f} ms old')

    def write(self, torques, brake, time):
        supervisor = self.supervisor
        torques = np.asarray(torques, dtype=float)
        state = supervisor.state if supervisor is not None else DriveState.DISABLED
        target = target_state(state, torques)
        values = self.config.permille(torques, self.torque_limit)
        self.brake = bool(brake)
        resetting, self.resetting = self.resetting, False
        for index in range(len(self.nodes)):
            current = decode_statusword(int(self.statuswords[index]))
            if resetting and current in FAULT_STATES:
                controlword = FAULT_RESET
                self.resetting_cycles[index] = RESET_CYCLES
            else:
                controlword = next_controlword(current, target)
            self._send(index, controlword, int(values[index]), self.brake)

    def _send(self, index, controlword, torque, brake):
        pdo = self.nodes[index].rpdo.map[1]
        pdo.map[0].raw = controlword
        pdo.map[1].raw = torque
        pdo.map[2].raw = BRAKE_BIT if brake else 0
        self.controlwords[index] = controlword
        pdo.transmit()

    def reset_fault(self):
        """Clear the latched fault; the next write sends Fault Reset to drives in Fault."""
        with self.condition:
            self.fault = ''
            self.fault_detail = ''
            self.emcy = []
            self.heartbeat_at[:] = np.maximum(self.heartbeat_at, self.sync_time)
            self.answered_at[:] = np.maximum(self.answered_at, self.sync_time)
        self.resetting = True


def build_cia402_hardware(config, platform, period, simulator_config=None, position=None,
                          command_timeout=0.005, torque_limit=None, lockstep=False):
    """The `Cia402Hardware` of ``config``, with its simulated drives if it asks for them.

    Parameters
    ----------
    config : parallel_platform.hardware.cia402_config.Cia402Config
    platform : parallel_platform.model.PlatformModel
    period : float
        Control period [s].
    simulator_config, position
        The simulated platform the simulated drives wrap (see `SimulatedDrives`).
    command_timeout, torque_limit, lockstep
        See `Cia402Hardware`.
    """
    simulation = None
    if config.simulated_drives:
        from parallel_platform.hardware.cia402_sim import SimulatedDrives
        simulation = SimulatedDrives(platform, period, config, simulator_config, position)
    return Cia402Hardware(config, period, command_timeout, torque_limit, lockstep,
                          simulation=simulation)
