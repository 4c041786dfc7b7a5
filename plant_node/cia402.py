"""CANopen CiA 402 servo drive in cyclic synchronous torque mode, with the ``canopen`` and
``python-can`` libraries — and an emulated drive (the simulated bench behind a CiA 402 object
dictionary) for tests and for trying the bridge without hardware.

Process data (the drive's default mapping; ``drive_object_dictionary`` builds it, a real drive's
EDS must map the same objects):

- RPDO1 (0x200 + id, synchronous): controlword 0x6040, target torque 0x6071, and, on the emulated
  drive only, the emulated load torque 0x2002;
- TPDO1 (0x180 + id, on SYNC): statusword 0x6041, torque actual 0x6077, modes display 0x6061;
- TPDO2 (0x280 + id, on SYNC): position actual 0x6064, velocity actual 0x606C (motor);
- TPDO3 (0x380 + id, on SYNC): load-side encoder position 0x2000 and velocity 0x2001.

Units: torques in per mille of the rated torque 0x6076 (mN*m); positions in increments,
``COUNTS_PER_REV`` per revolution; velocities in increments per second.

Each period the bridge writes RPDO1 and sends SYNC; on SYNC the drive applies the target torque it
holds (if OPERATION ENABLED), and answers with TPDO1-3.
"""
from __future__ import annotations

import math
import threading
import time

import canopen
from canopen.objectdictionary import (INTEGER8, INTEGER16, INTEGER32, UNSIGNED8, UNSIGNED16,
                                      UNSIGNED32, ODRecord, ODVariable)
from canopen.profiles.p402 import BaseNode402, State402

from backlash_control.errors import BacklashControlError
from backlash_control.params import PlantModel

from .backends import Measurement
from .model import ThreeInertiaPlant

#: ``can.interface`` of the two-process bus (:mod:`plant_node.udp_can`): with ``emulate``, the
#: emulated drive runs as a process of its own.
UDP_INTERFACE = 'backlash_udp'
COUNTS_PER_REV = 2 ** 20
COUNTS_PER_RAD = COUNTS_PER_REV / (2.0 * math.pi)
CST_MODE = 10      # modes of operation: cyclic synchronous torque
NAN3 = (math.nan, math.nan, math.nan)


class DriveError(BacklashControlError):
    """The drive did not reach a state, reported a fault, or cannot be reached on the bus."""


# --------------------------------------------------------------------------- object dictionary
def _var(index, sub, name, dtype, access='rw', default=0):
    v = ODVariable(name, index, sub)
    v.data_type = dtype
    v.access_type = access
    v.default = default
    return v


def _pdo_records(od, comm_index, map_index, cob_id, entries, trans_type=1):
    comm = ODRecord(f'PDO communication 0x{comm_index:04X}', comm_index)
    comm.add_member(_var(comm_index, 0, 'highest sub-index', UNSIGNED8, 'ro', 5))
    comm.add_member(_var(comm_index, 1, 'COB-ID', UNSIGNED32, 'rw', cob_id))
    comm.add_member(_var(comm_index, 2, 'transmission type', UNSIGNED8, 'rw', trans_type))
    comm.add_member(_var(comm_index, 3, 'inhibit time', UNSIGNED16, 'rw', 0))
    comm.add_member(_var(comm_index, 5, 'event timer', UNSIGNED16, 'rw', 0))
    od.add_object(comm)
    mapping = ODRecord(f'PDO mapping 0x{map_index:04X}', map_index)
    mapping.add_member(_var(map_index, 0, 'number of entries', UNSIGNED8, 'rw', len(entries)))
    for i in range(1, 9):
        value = 0
        if i <= len(entries):
            index, bits = entries[i - 1]
            value = (index << 16) | bits
        mapping.add_member(_var(map_index, i, f'entry {i}', UNSIGNED32, 'rw', value))
    od.add_object(mapping)


def drive_object_dictionary(node_id: int, rated_torque: float) -> canopen.ObjectDictionary:
    """The emulated drive's object dictionary (CiA 402, CST), rated torque in N*m."""
    od = canopen.ObjectDictionary()
    od.node_id = node_id
    for v in (_var(0x1000, 0, 'Device type', UNSIGNED32, 'ro', 0x00020192),
              _var(0x1001, 0, 'Error register', UNSIGNED8, 'ro', 0),
              _var(0x603F, 0, 'Error code', UNSIGNED16, 'ro', 0),
              _var(0x6040, 0, 'Controlword', UNSIGNED16, 'rw', 0),
              _var(0x6041, 0, 'Statusword', UNSIGNED16, 'ro', 0x0040),
              _var(0x6060, 0, 'Modes of operation', INTEGER8, 'rw', 0),
              _var(0x6061, 0, 'Modes of operation display', INTEGER8, 'ro', 0),
              _var(0x6064, 0, 'Position actual value', INTEGER32, 'ro', 0),
              _var(0x606C, 0, 'Velocity actual value', INTEGER32, 'ro', 0),
              _var(0x6071, 0, 'Target torque', INTEGER16, 'rw', 0),
              _var(0x6076, 0, 'Motor rated torque', UNSIGNED32, 'rw',
                   int(round(rated_torque * 1000))),
              _var(0x6077, 0, 'Torque actual value', INTEGER16, 'ro', 0),
              _var(0x6502, 0, 'Supported drive modes', UNSIGNED32, 'ro', 1 << (CST_MODE - 1)),
              _var(0x2000, 0, 'Load encoder position', INTEGER32, 'ro', 0),
              _var(0x2001, 0, 'Load encoder velocity', INTEGER32, 'ro', 0),
              _var(0x2002, 0, 'Emulated load torque', INTEGER16, 'rw', 0)):
        od.add_object(v)
    _pdo_records(od, 0x1400, 0x1600, 0x200 + node_id, [(0x6040, 16), (0x6071, 16),
                                                        (0x2002, 16)])
    _pdo_records(od, 0x1800, 0x1A00, 0x180 + node_id, [(0x6041, 16), (0x6077, 16),
                                                        (0x6061, 8)])
    _pdo_records(od, 0x1801, 0x1A01, 0x280 + node_id, [(0x6064, 32), (0x606C, 32)])
    _pdo_records(od, 0x1802, 0x1A02, 0x380 + node_id, [(0x2000, 32), (0x2001, 32)])
    for i in (1, 2, 3):   # unused PDOs disabled (bit 31)
        _pdo_records(od, 0x1400 + i, 0x1600 + i, 0x80000000 | (0x200 + 0x100 * i + node_id), [])
    _pdo_records(od, 0x1803, 0x1A03, 0x80000000 | (0x480 + node_id), [])
    return od


# --------------------------------------------------------------------------- emulated drive
class EmulatedDrive:
    """The simulated bench behind a CiA 402 drive's object dictionary (canopen ``LocalNode``).

    Implements the CiA 402 state machine on controlword writes, cyclic synchronous torque on SYNC
    (one period of the simulated bench per SYNC) and a fault that only a fault reset clears.
    """

    def __init__(self, network: canopen.Network, node_id: int, model: PlantModel,
                 period: float, substeps: int = 10, rigid_gear: bool = False):
        self.od = drive_object_dictionary(node_id, model.torque_limit)
        self.node = canopen.LocalNode(node_id, self.od)
        network.add_node(self.node)
        self.node.tpdo.read(from_od=True)
        self.node.rpdo.read(from_od=True)
        self.node.rpdo[1].add_callback(self._on_rpdo)
        network.subscribe(0x80, self._on_sync)
        self.plant = ThreeInertiaPlant(model, substeps=substeps, rigid_gear=rigid_gear)
        self.period = period
        self.rated = model.torque_limit
        self.state = 'SWITCH ON DISABLED'
        self.controlword = 0
        self.target = 0
        self.load = 0
        self.mode = 0
        self.fault_code = 0
        self.syncs = 0
        self._lock = threading.Lock()
        self.node.add_write_callback(self._on_sdo_write)
        self._publish_status()

    STATUS = {'SWITCH ON DISABLED': 0x0040, 'READY TO SWITCH ON': 0x0021,
              'SWITCHED ON': 0x0023, 'OPERATION ENABLED': 0x0027, 'QUICK STOP ACTIVE': 0x0007,
              'FAULT': 0x0008}

    def _on_sdo_write(self, index, subindex, od, data):
        if index == 0x6040:
            self._command(int.from_bytes(data, 'little'))
        elif index == 0x6060:
            self.mode = int.from_bytes(data, 'little', signed=True)
            self.node.tpdo[1]['Modes of operation display'].raw = self.mode
            self.node.set_data(0x6061, 0, data)

    def _on_rpdo(self, pdo_map) -> None:
        with self._lock:
            self._command(pdo_map['Controlword'].raw)
            self.target = pdo_map['Target torque'].raw
            self.load = pdo_map['Emulated load torque'].raw

    def _command(self, cw: int) -> None:
        """The CiA 402 state machine (transitions 2-12, 15, 16)."""
        previous, self.controlword = self.controlword, cw
        s = self.state
        if s == 'FAULT':
            if cw & 0x80 and not previous & 0x80:            # fault reset, rising edge
                self.state, self.fault_code = 'SWITCH ON DISABLED', 0
        elif cw & 0x02 == 0:                                # disable voltage
            self.state = 'SWITCH ON DISABLED'
        elif cw & 0x04 == 0:                                # quick stop
            if s == 'OPERATION ENABLED':
                self.state = 'QUICK STOP ACTIVE'
            elif s != 'QUICK STOP ACTIVE':
                self.state = 'SWITCH ON DISABLED'
        elif cw & 0x0F == 0x06:                             # shutdown
            if s in ('SWITCH ON DISABLED', 'SWITCHED ON', 'OPERATION ENABLED'):
                self.state = 'READY TO SWITCH ON'
        elif cw & 0x0F == 0x07:                             # switch on
            if s in ('READY TO SWITCH ON', 'OPERATION ENABLED'):
                self.state = 'SWITCHED ON'
        elif cw & 0x0F == 0x0F:                             # enable operation
            if s in ('SWITCHED ON', 'QUICK STOP ACTIVE'):
                self.state = 'OPERATION ENABLED'
        self._publish_status()

    def inject_fault(self, code: int = 0x7500) -> None:
        """Make the drive fault (for tests): torque off until a fault reset."""
        with self._lock:
            self.state, self.fault_code = 'FAULT', code
            self._publish_status()

    def _publish_status(self) -> None:
        sw = self.STATUS[self.state] | (0x0200 if self.state != 'FAULT' else 0)   # bit 9: remote
        self.node.tpdo[1]['Statusword'].raw = sw
        self.node.set_data(0x6041, 0, sw.to_bytes(2, 'little'))

    def _on_sync(self, can_id, data, timestamp) -> None:
        with self._lock:
            enabled = self.state == 'OPERATION ENABLED' and self.mode == CST_MODE
            torque = self.target * self.rated / 1000.0 if enabled else 0.0
            load = self.load * self.rated / 1000.0
            self.plant.advance(torque, load, self.period)
            s = self.plant.state()
            t = self.node.tpdo
            t[1]['Torque actual value'].raw = int(round(self.plant.applied_torque * 1000.0
                                                        / self.rated))
            t[1]['Modes of operation display'].raw = self.mode
            t[2]['Position actual value'].raw = _counts(s.theta_motor)
            t[2]['Velocity actual value'].raw = _counts(s.omega_motor)
            t[3]['Load encoder position'].raw = _counts(s.theta_load)
            t[3]['Load encoder velocity'].raw = _counts(s.omega_load)
            self.syncs += 1
        for i in (1, 2, 3):
            t[i].transmit()


def _counts(rad: float) -> int:
    return max(-2 ** 31, min(2 ** 31 - 1, int(round(rad * COUNTS_PER_RAD))))


# --------------------------------------------------------------------------- the bridge side
class Cia402Backend:
    """The bench through a CiA 402 drive: enable, then torque out and positions in, per SYNC.

    Parameters
    ----------
    model : PlantModel
        For the rated torque (= ``torque_limit``) and, with ``emulate``, the emulated bench.
    period : float
        Control period (s); one SYNC per period.
    interface, channel, bitrate, node_id :
        python-can bus and the drive's node id (``interface='socketcan', channel='can0'`` on a
        bench; ``'virtual'`` for the emulated drive).
    eds_file : str
        The drive's EDS; empty for the built-in dictionary of the emulated drive.
    emulate : bool
        Start the emulated drive on the same bus: in this process on the ``virtual`` bus, as a
        process of its own on ``backlash_udp`` (channel: this side's UDP port, 0 for any).
    """

    def __init__(self, model: PlantModel, period: float, interface: str = 'virtual',
                 channel: str = 'backlash_vcan', bitrate: int = 1_000_000, node_id: int = 1,
                 eds_file: str = '', emulate: bool = True, substeps: int = 10,
                 rigid_gear: bool = False, lockstep: bool = False, rt_priority: int = 0):
        self.period = float(period)
        self.lockstep = lockstep
        self._awaiting = False
        self.rated = model.torque_limit
        self.network = canopen.Network()
        self.emulator_network = None
        self.emulator = None
        self.emulator_process = None
        try:
            if interface == UDP_INTERFACE:
                from .udp_can import UdpLoopbackBus
                self.network = canopen.Network(UdpLoopbackBus(channel if not emulate else '0'))
                self.network.connect()
                if emulate:
                    self._start_emulator_process(model, node_id, substeps, rigid_gear,
                                                 rt_priority)
                    emulate = False
            else:
                self.network.connect(interface=interface, channel=channel, bitrate=bitrate,
                                     receive_own_messages=False)
            if emulate:
                self.emulator_network = canopen.Network()
                self.emulator_network.connect(interface=interface, channel=channel,
                                              bitrate=bitrate)
                self.emulator = EmulatedDrive(self.emulator_network, node_id, model, period,
                                              substeps, rigid_gear)
            od = eds_file or drive_object_dictionary(node_id, model.torque_limit)
            self.drive = BaseNode402(node_id, od)
            self.network.add_node(self.drive)
        except Exception as exc:  # noqa: BLE001 - python-can raises per interface
            self.close()
            raise DriveError(f'CiA 402: cannot open {interface} channel {channel!r}: {exc}') from None
        self.transitions: list[str] = []
        self._last = None

    def _start_emulator_process(self, model: PlantModel, node_id: int, substeps: int,
                                rigid_gear: bool, rt_priority: int) -> None:
        """The emulated drive as a process of its own on the UDP bus; wait for its hello."""
        import dataclasses
        import json
        import subprocess
        import sys
        bus = self.network.bus
        args = [sys.executable, '-m', 'plant_node.emulated_drive', '--peer', str(bus.port),
                '--node-id', str(node_id), '--period', repr(self.period),
                '--substeps', str(substeps), '--model',
                json.dumps(dataclasses.asdict(model)), '--rt-priority', str(rt_priority)]
        if rigid_gear:
            args.append('--rigid-gear')
        # stdin is its lifeline: when this process goes, the pipe closes and the drive exits.
        self.emulator_process = subprocess.Popen(args, stdin=subprocess.PIPE)
        if not bus.wait_for_peer(10.0):
            raise DriveError('CiA 402: the emulated drive process did not start within 10 s')

    # -------------------------------------------------------------- bring-up and shutdown
    def enable(self, timeout: float = 5.0) -> None:
        """NMT to operational, PDO mapping read from the drive, CST mode, OPERATION ENABLED."""
        d = self.drive
        try:
            d.nmt.state = 'PRE-OPERATIONAL'
            d.setup_402_state_machine(read_pdos=True)
            d.sdo[0x6060].raw = CST_MODE
            d.rpdo[1]['Target torque'].raw = 0
            # While the state machine runs, RPDO1 and SYNC go out periodically (canopen's
            # BaseNode402 expects that of synchronous PDOs); the cyclic exchange then sends both
            # itself, once per control period.
            d.rpdo[1].start(0.005)
            self.network.sync.start(0.005)
            d.nmt.state = 'OPERATIONAL'
            deadline = time.monotonic() + timeout
            for target in ('SWITCH ON DISABLED', 'READY TO SWITCH ON', 'SWITCHED ON',
                           'OPERATION ENABLED'):
                if d.state == 'FAULT':
                    d.reset_from_fault()
                while d.state != target:
                    if time.monotonic() > deadline:
                        raise DriveError(f'CiA 402: drive stuck in {d.state}, waiting for '
                                         f'{target}')
                    try:
                        d.state = target
                    except (RuntimeError, ValueError):
                        d.check_statusword(timeout=0.1)
                self.transitions.append(target)
        except DriveError:
            raise
        except Exception as exc:  # noqa: BLE001 - SDO timeouts, aborts, bus errors
            raise DriveError(f'CiA 402: bring-up failed: {type(exc).__name__}: {exc}') from None
        finally:
            self.network.sync.stop()
            d.rpdo[1].stop()

    @property
    def state(self) -> str:
        """The drive's CiA 402 state, from the last statusword."""
        return self.drive.state

    def reset(self) -> None:
        """After a fault or a quick stop: fault reset and back to OPERATION ENABLED."""
        if self.drive.state == 'FAULT':
            self._send(State402.CW_SWITCH_ON_DISABLED, 0.0, 0.0)
        self.enable()

    def close(self) -> None:
        """Torque off (disable voltage) and release the bus."""
        try:
            if getattr(self, 'drive', None) is not None and self.network.bus is not None:
                self._send(State402.CW_DISABLE_VOLTAGE, 0.0, 0.0)
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        for net in (self.network, self.emulator_network):
            if net is not None:
                try:
                    net.disconnect()
                except Exception:  # noqa: BLE001
                    pass
        proc = getattr(self, 'emulator_process', None)
        if proc is not None:
            proc.stdin.close()
            try:
                proc.wait(5.0)
            except Exception:  # noqa: BLE001 - it must not outlive the bridge
                proc.kill()

    # -------------------------------------------------------------- cyclic exchange
    def _send(self, controlword: int, torque: float, load: float) -> None:
        rp = self.drive.rpdo[1]
        rp['Controlword'].raw = controlword
        per_mille = max(-1000, min(1000, int(round(torque * 1000.0 / self.rated))))
        rp['Target torque'].raw = per_mille
        try:
            rp['Emulated load torque'].raw = max(-32768, min(32767, int(round(
                load * 1000.0 / self.rated))))
        except KeyError:
            pass
        rp.transmit()

    def write(self, motor_torque: float, load_torque: float, enabled: bool = True) -> None:
        """Target torque for the next period (load torque: emulated drive only), then SYNC.

        ``enabled=False`` sends the quick-stop controlword instead: the drive leaves OPERATION
        ENABLED for QUICK STOP ACTIVE and applies no torque until :meth:`reset`.
        """
        cw = State402.CW_OPERATION_ENABLED if enabled else State402.CW_QUICK_STOP
        last = self.drive.tpdo[3]
        with last.receive_condition:
            last.is_received = False           # the answer to this SYNC is the next TPDO3
        self._send(cw, motor_torque if enabled else 0.0, load_torque)
        self.network.sync.transmit()
        self._awaiting = True

    def read(self) -> Measurement:
        """Motor and load encoders and the torque actual; the gear side is not measured (NaN).

        In lockstep, waits for the drive's answer to the last SYNC (TPDO3 comes last).
        """
        if self.lockstep and self._awaiting:
            last = self.drive.tpdo[3]
            with last.receive_condition:
                if not last.is_received and not last.receive_condition.wait_for(
                        lambda: last.is_received, timeout=1.0):
                    raise DriveError('CiA 402: no TPDO from the drive within 1 s of SYNC')
            self._awaiting = False
        v = self.drive.tpdo_values
        tm = v.get(0x6077, 0) * self.rated / 1000.0
        pos = (v.get(0x6064, 0) / COUNTS_PER_RAD, math.nan, v.get(0x2000, 0) / COUNTS_PER_RAD)
        vel = (v.get(0x606C, 0) / COUNTS_PER_RAD, math.nan, v.get(0x2001, 0) / COUNTS_PER_RAD)
        return Measurement(pos, vel, (tm, math.nan, math.nan))

    def faulted(self) -> bool:
        return self.drive.state == 'FAULT'
