"""CANopen CiA 402 servo drive in cyclic synchronous torque mode, the bridge side, with the
``canopen`` and ``python-can`` libraries.

The object dictionary and units are :mod:`plant_node.drive_dictionary`; the emulated drive (the
simulated bench behind that dictionary, for tests and for trying the bridge without hardware) is
:mod:`plant_node.emulated_drive`. Each period the bridge writes RPDO1 and sends SYNC; on SYNC the
drive applies the target torque it holds (if OPERATION ENABLED), and answers with TPDO1-3. Those
per-period frames go through :mod:`plant_node.pdo_codec` (one ``struct`` call per frame, built from
the mapping read from the drive) unless ``pdo_codec='canopen'`` or the mapping needs canopen's own
per-variable path.
"""
from __future__ import annotations

import math
import subprocess
import threading
import time
from typing import TYPE_CHECKING

import canopen
from canopen.pdo.base import PdoMap
from canopen.profiles.p402 import BaseNode402, State402

from backlash_control.core.model import PlantModel
from backlash_control.errors import BacklashControlError
from backlash_control.params.specs import PDO_CODECS

from .backends import Measurement, drive_id
from .can_bus import BusLoad, bus_load
from .drive_dictionary import (
    COUNTS_PER_RAD,
    CST_MODE,
    EMULATED_LOAD_TORQUE,
    RESOLUTION,
    UDP_INTERFACE,
    drive_object_dictionary,
)
from .pdo_codec import PdoCodec

if TYPE_CHECKING:
    from .udp_can import UdpLoopbackBus


class DriveError(BacklashControlError):
    """The drive did not reach a state, reported a fault, or cannot be reached on the bus."""


#: How long the bridge waits for the drive's answer to an SDO request (s).
SDO_TIMEOUT_S = 2.0


#: On the wall clock, how long (a fraction of the period) :meth:`Cia402Backend.read` waits for the
#: drive's answer to the last SYNC before it reads the answer before.
ANSWER_WAIT = 0.25


def _data_bytes(pdo_map) -> int:
    """The data bytes of one of canopen's PDO maps (its ``length`` is in bits)."""
    return (pdo_map.length + 7) // 8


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
    pdo_codec : {'struct', 'canopen'}
        The per-period frames as precompiled ``struct`` codecs (falls back to canopen's path,
        saying why in :attr:`pdo_path`, for a mapping they cannot express), or canopen's own
        per-variable PDO path throughout. The emulated drive uses the same.
    """

    def __init__(self, model: PlantModel, period: float, interface: str = 'virtual',
                 channel: str = 'backlash_vcan', bitrate: int = 1_000_000, node_id: int = 1,
                 eds_file: str = '', emulate: bool = True, substeps: int = 10,
                 rigid_gear: bool = False, lockstep: bool = False, rt_priority: int = 0,
                 pdo_codec: str = 'struct'):
        if pdo_codec not in PDO_CODECS:
            raise ValueError(f'pdo_codec: {pdo_codec!r} is not one of {", ".join(PDO_CODECS)}')
        self.period = float(period)
        self.bitrate = int(bitrate)
        self.lockstep = lockstep
        #: the loop's share of the bus, from the mapping read (set by :meth:`enable`; None on a
        #: lockstep bench, whose SYNC follows the command, not a rate)
        self.bus_load: BusLoad | None = None
        self.pdo_codec = pdo_codec
        self._drive = drive_id(interface, channel, node_id)
        #: which path carries the cyclic frames, and why (set by :meth:`enable`)
        self.pdo_path = 'canopen (not enabled yet)'
        self._rpdo: PdoCodec | None = None
        self._tpdos: dict[int, PdoCodec] = {}     # cob id -> codec, while the struct path runs
        self._tpdo_maps: dict[int, PdoMap] = {}   # cob id -> canopen's map of each enabled TPDO
        self._last_cob: int | None = None         # the TPDO that answers a SYNC last
        self._subscribed: list[tuple[int, object]] = []
        self._answered = threading.Condition()    # the drive's answer (its last TPDO) to a SYNC
        self._syncs = self._answers = 0           # cyclic SYNCs sent, and answered
        self._answer_values: dict[int, int] = {}  # the TPDO values of the last whole answer
        self._malformed: str | None = None
        self._awaiting = False
        self.rated = model.torque_limit
        self.network = canopen.Network()
        self.emulator_network = None
        self.emulator = None
        self.emulator_process: subprocess.Popen[bytes] | None = None
        try:
            if interface == UDP_INTERFACE:
                from .udp_can import UdpLoopbackBus
                udp = UdpLoopbackBus(channel if not emulate else '0')
                self.network = canopen.Network(udp)
                self.network.connect()
                if emulate:
                    self._start_emulator_process(udp, model, node_id, substeps, rigid_gear,
                                                 rt_priority, pdo_codec)
                    emulate = False
            else:
                self.network.connect(interface=interface, channel=channel, bitrate=bitrate,
                                     receive_own_messages=False)
            if emulate:
                self.emulator_network = canopen.Network()
                self.emulator_network.connect(interface=interface, channel=channel,
                                              bitrate=bitrate)
                from .emulated_drive import EmulatedDrive
                self.emulator = EmulatedDrive(self.emulator_network, node_id, model, period,
                                              substeps, rigid_gear, pdo_codec)
            od = eds_file or drive_object_dictionary(node_id, model.torque_limit)
            self.drive = BaseNode402(node_id, od)
            # canopen waits 0.3 s for an SDO answer: a real drive answers in milliseconds, the
            # emulated one on a loaded host sometimes later (a bring-up failed so in a test run)
            self.drive.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT_S
            self.network.add_node(self.drive)
        except Exception as exc:  # noqa: BLE001 - python-can raises per interface
            self.close()
            raise DriveError(f'CiA 402: cannot open {interface} channel {channel!r}: '
                             f'{exc}') from None
        self.transitions: list[str] = []
        self._connected = False

    def _start_emulator_process(self, bus: UdpLoopbackBus, model: PlantModel, node_id: int,
                                substeps: int, rigid_gear: bool, rt_priority: int,
                                pdo_codec: str) -> None:
        """The emulated drive as a process of its own on the UDP bus ``bus``; wait for its
        hello."""
        import dataclasses
        import json
        import sys
        args = [sys.executable, '-m', 'plant_node.emulated_drive', '--peer', str(bus.port),
                '--node-id', str(node_id), '--period', repr(self.period),
                '--substeps', str(substeps), '--model',
                json.dumps(dataclasses.asdict(model)), '--rt-priority', str(rt_priority),
                '--pdo-codec', pdo_codec]
        if rigid_gear:
            args.append('--rigid-gear')
        # stdin is its lifeline: when this process goes, the pipe closes and the drive exits.
        self.emulator_process = subprocess.Popen(args, stdin=subprocess.PIPE)
        if not bus.wait_for_peer(10.0):
            raise DriveError('CiA 402: the emulated drive process did not start within 10 s')

    # -------------------------------------------------------------- bring-up and shutdown
    def connect(self) -> None:
        """NMT to pre-operational, the PDO mapping read from the drive, CST mode (the bridge's
        lifecycle ``configure``); :meth:`enable` does it first if it has not been done."""
        d = self.drive
        try:
            d.nmt.state = 'PRE-OPERATIONAL'
            d.setup_402_state_machine(read_pdos=True)
            d.sdo[0x6060].raw = CST_MODE
        except Exception as exc:  # noqa: BLE001 - SDO timeouts, aborts, bus errors
            raise DriveError(f'CiA 402: bring-up failed reading the drive (mapping, mode): '
                             f'{type(exc).__name__}: {exc}') from None
        self._connected = True

    def enable(self, timeout: float = 5.0) -> None:
        """OPERATION ENABLED (NMT to operational, the state machine through its states), after
        :meth:`connect`."""
        if not self._connected:
            self.connect()
        d = self.drive
        self._cyclic_by_canopen()         # the state machine below waits on canopen's PDO maps
        try:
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
                        try:
                            d.check_statusword(timeout=0.1)
                        except RuntimeError:
                            # no statusword within 0.1 s (a loaded host: seen when a test ran
                            # beside a CPU hog): ask again, until the deadline says stuck
                            pass
                self.transitions.append(target)
        except DriveError:
            raise
        except Exception as exc:  # noqa: BLE001 - SDO timeouts, aborts, bus errors
            raise DriveError(f'CiA 402: bring-up failed: {type(exc).__name__}: {exc}') from None
        finally:
            self.network.sync.stop()
            d.rpdo[1].stop()
        self._cyclic_by_codecs()

    def _cyclic_by_canopen(self) -> None:
        """Back to canopen's PDO maps for every frame (bring-up, reset, or the configured path)."""
        net = self.network
        for cob_id, callback in self._subscribed:
            net.unsubscribe(cob_id, callback)
        for codec in self._tpdos.values():
            net.subscribe(codec.cob_id, self._tpdo_maps[codec.cob_id].on_message)
        self._subscribed, self._tpdos, self._rpdo = [], {}, None

    def _cyclic_by_codecs(self) -> None:
        """After bring-up: the drive's mapping is known; the cyclic frames skip canopen's PDO maps
        where a codec can carry them. The drive's last TPDO answers a SYNC either way."""
        d, net = self.drive, self.network
        maps = d.tpdo.map
        assert maps is not None, "canopen builds a TPDO's maps with it"
        tpdos = [m for _, m in sorted(maps.items()) if m.enabled]
        if not tpdos:
            raise DriveError('CiA 402: the drive maps no TPDO (positions and statusword are '
                             'read from TPDO1-3)')
        self._tpdo_maps = {m.cob_id: m for m in tpdos}
        self._last_cob = tpdos[-1].cob_id
        if not self.lockstep:
            self.bus_load = bus_load(_data_bytes(d.rpdo[1]), [_data_bytes(m) for m in tpdos],
                                     self.bitrate, 1.0 / self.period)
        self._malformed = None
        if self.pdo_codec == 'canopen':
            self.pdo_path = 'canopen (can.pdo_codec: canopen)'
        else:
            try:
                rpdo = PdoCodec.from_map(d.rpdo[1])
                codecs = {m.cob_id: PdoCodec.from_map(m) for m in tpdos}
            except ValueError as exc:
                self.pdo_path = f'canopen (no struct codec: {exc})'
            else:
                for cob_id, m in self._tpdo_maps.items():
                    net.unsubscribe(cob_id, m.on_message)
                    self._subscribe(cob_id, self._on_tpdo)
                self._rpdo, self._tpdos = rpdo, codecs
                self.pdo_path = 'struct codecs'
                return
        self._subscribe(self._last_cob, self._on_answer)

    def _subscribe(self, cob_id: int, callback) -> None:
        self.network.subscribe(cob_id, callback)
        self._subscribed.append((cob_id, callback))

    def _on_tpdo(self, can_id: int, data, timestamp) -> None:
        """A TPDO on the struct path (python-can's notifier thread): its values where canopen
        keeps them (``tpdo_values``, so the state machine reads the statusword as before)."""
        codec = self._tpdos[can_id]
        try:
            self.drive.tpdo_values.update(zip(codec.indices, codec.unpack(data)))
        except ValueError as exc:
            self._malformed = str(exc)
        if can_id == self._last_cob:
            self._on_answer(can_id, data, timestamp)

    def _on_answer(self, can_id, data, timestamp) -> None:
        with self._answered:
            # in order, one per SYNC (answers to the bring-up's SYNCs are not counted)
            self._answers = min(self._answers + 1, self._syncs)
            # one SYNC's values together: a read between this answer's TPDOs takes the last
            # whole answer, not a mix of two periods
            self._answer_values = dict(self.drive.tpdo_values)
            self._answered.notify_all()

    def _all_answered(self) -> bool:
        """The drive has answered every SYNC sent (under ``_answered``)."""
        return self._answers >= self._syncs

    @property
    def state(self) -> str:
        """The drive's CiA 402 state, from the last statusword."""
        return self.drive.state

    def reset(self) -> None:
        """After a fault or a quick stop: fault reset and back to OPERATION ENABLED."""
        if self.drive.state == 'FAULT':
            self._send(State402.CW_SWITCH_ON_DISABLED, 0.0, 0.0)
        self._connected = False          # the whole bring-up again, mapping and mode included
        self.enable()

    def hardware_id(self) -> str:
        return f'{self._drive}, PDOs by {self.pdo_path}'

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
        steps = RESOLUTION.torque_steps
        per_mille = max(-steps, min(steps, RESOLUTION.torque_count(torque, self.rated)))
        load_per_mille = max(-32768, min(32767, RESOLUTION.torque_count(load, self.rated)))
        if self._rpdo is not None:
            self.network.send_message(self._rpdo.cob_id, self._rpdo.pack(
                {0x6040: controlword, 0x6071: per_mille, EMULATED_LOAD_TORQUE: load_per_mille}))
            return
        rp = self.drive.rpdo[1]
        rp['Controlword'].raw = controlword
        rp['Target torque'].raw = per_mille
        try:
            rp['Emulated load torque'].raw = load_per_mille
        except KeyError:
            pass
        rp.transmit()

    def write(self, motor_torque: float, load_torque: float, enabled: bool = True) -> None:
        """Target torque for the next period (load torque: emulated drive only), then SYNC.

        ``enabled=False`` sends the quick-stop controlword instead: the drive leaves OPERATION
        ENABLED for QUICK STOP ACTIVE and applies no torque until :meth:`reset`; the emulated
        load machine stops too.
        """
        cw = State402.CW_OPERATION_ENABLED if enabled else State402.CW_QUICK_STOP
        self._send(cw, motor_torque if enabled else 0.0, load_torque if enabled else 0.0)
        with self._answered:
            self._syncs += 1                   # before SYNC: its answer may come at once
        self.network.sync.transmit()
        self._awaiting = True

    def halt(self) -> None:
        """Quick stop with zero target torque, at once (no SYNC needed to leave OPERATION
        ENABLED)."""
        self._send(State402.CW_QUICK_STOP, 0.0, 0.0)

    def read(self) -> Measurement:
        """Motor and load encoders and the torque actual; the gear side is not measured (NaN).

        In lockstep, waits for the drive's answer to the last SYNC (its last TPDO). On the wall
        clock, waits for it at most :data:`ANSWER_WAIT` of a period (what a CANopen master
        allows its drive after SYNC; the wait also hands the GIL to the thread that takes the
        frames in), then reads what the drive answered last: ``age`` is how many SYNCs it has not
        answered yet.

        Raises
        ------
        DriveError
            No answer within 1 s in lockstep, or a TPDO that does not fit the drive's mapping.
        """
        age = 0
        if self.lockstep and self._awaiting:
            with self._answered:
                if not self._answered.wait_for(self._all_answered, timeout=1.0):
                    raise DriveError('CiA 402: no TPDO from the drive within 1 s of SYNC')
            self._awaiting = False
        elif self._awaiting:
            with self._answered:
                # what the drive answered last: as many periods behind as SYNCs it has not
                self._answered.wait_for(self._all_answered, timeout=ANSWER_WAIT * self.period)
                age = self._syncs - self._answers
        if self._malformed is not None:
            raise DriveError(f'CiA 402: {self._malformed}: does the drive use the mapping it '
                             'reported?')
        v = self._answer_values if self._awaiting or self._answers else self.drive.tpdo_values
        tm = RESOLUTION.torque_of(v.get(0x6077, 0), self.rated)
        pos = (v.get(0x6064, 0) / COUNTS_PER_RAD, math.nan, v.get(0x2000, 0) / COUNTS_PER_RAD)
        vel = (v.get(0x606C, 0) / COUNTS_PER_RAD, math.nan, v.get(0x2001, 0) / COUNTS_PER_RAD)
        return Measurement(pos, vel, (tm, math.nan, math.nan), age)

    def faulted(self) -> bool:
        return self.drive.state == 'FAULT'
