"""The emulated CiA 402 drive: the simulated bench behind a drive's object dictionary.

:class:`EmulatedDrive` serves on any canopen network: in the bridge's process on python-can's
``virtual`` bus, or as a process of its own (:func:`main`) on a :mod:`plant_node.udp_can` bus. The
process is started by the bridge (``can.interface: backlash_udp`` with ``can.emulate_drive:
true``); it says hello to the bridge's port, serves until its standard input closes (the bridge
went away) or it gets SIGTERM, and exits. Not meant to be run by hand.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading

import canopen

from backlash_control.core.model import PlantModel
from backlash_control.core.plant import ThreeInertiaPlant
from backlash_control.params.specs import PDO_CODECS

from .drive_dictionary import (
    CST_MODE,
    EMULATED_LOAD_TORQUE,
    RESOLUTION,
    counts,
    drive_object_dictionary,
)
from .pdo_codec import PdoCodec
from .udp_can import UdpLoopbackBus


class EmulatedDrive:
    """The simulated bench behind a CiA 402 drive's object dictionary (canopen ``LocalNode``).

    Implements the CiA 402 state machine on controlword writes, cyclic synchronous torque on SYNC
    (one period of the simulated bench per SYNC) and a fault that only a fault reset clears.
    Its PDO frames go through :mod:`plant_node.pdo_codec` with ``pdo_codec='struct'`` (as a drive's
    firmware packs them), through canopen's PDO maps with ``'canopen'``.
    """

    def __init__(self, network: canopen.Network, node_id: int, model: PlantModel,
                 period: float, substeps: int = 10, rigid_gear: bool = False,
                 pdo_codec: str = 'struct'):
        self.od = drive_object_dictionary(node_id, model.torque_limit)
        self.node = canopen.LocalNode(node_id, self.od)
        self.network = network
        network.add_node(self.node)
        self.node.tpdo.read(from_od=True)
        self.node.rpdo.read(from_od=True)
        #: what the drive transmits, by object index (the TPDOs carry these)
        self.tx = {v.index: 0 for i in (1, 2, 3) for v in self.node.tpdo[i].map}
        self._rx: PdoCodec | None = None
        self._tx: list[PdoCodec] | None = None
        if pdo_codec == 'struct':
            rpdo = self.node.rpdo[1]
            self._rx = PdoCodec.from_map(rpdo)
            self._tx = [PdoCodec.from_map(self.node.tpdo[i]) for i in (1, 2, 3)]
            network.unsubscribe(rpdo.cob_id, rpdo.on_message)
            network.subscribe(rpdo.cob_id, self._on_rpdo_frame)
        else:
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
            self.tx[0x6061] = self.mode
            self.node.set_data(0x6061, 0, data)

    def _on_rpdo(self, pdo_map) -> None:
        self._received(pdo_map[0x6040].raw, pdo_map[0x6071].raw, pdo_map[EMULATED_LOAD_TORQUE].raw)

    def _on_rpdo_frame(self, can_id, data, timestamp) -> None:
        rx = self._rx
        assert rx is not None, 'subscribed with the struct codec only'
        try:
            values = dict(zip(rx.indices, rx.unpack(data)))
        except ValueError:
            return                           # not a frame of this mapping: a drive ignores it
        self._received(values[0x6040], values[0x6071], values[EMULATED_LOAD_TORQUE])

    def _received(self, controlword: int, target: int, load: int) -> None:
        with self._lock:
            self._command(controlword)
            self.target = target
            self.load = load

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
        self.tx[0x6041] = sw
        self.node.set_data(0x6041, 0, sw.to_bytes(2, 'little'))

    def _on_sync(self, can_id, data, timestamp) -> None:
        with self._lock:
            enabled = self.state == 'OPERATION ENABLED' and self.mode == CST_MODE
            torque = RESOLUTION.torque_of(self.target, self.rated) if enabled else 0.0
            load = RESOLUTION.torque_of(self.load, self.rated)
            self.plant.advance(torque, load, self.period)
            s = self.plant.measurement()
            tx = self.tx
            tx[0x6077] = RESOLUTION.torque_count(self.plant.applied_torque, self.rated)
            tx[0x6061] = self.mode
            tx[0x6064], tx[0x606C] = counts(s.theta_motor), counts(s.omega_motor)
            tx[0x2000], tx[0x2001] = counts(s.theta_load), counts(s.omega_load)
            self.syncs += 1
            if self._tx is not None:
                frames = [(c.cob_id, c.pack(tx)) for c in self._tx]
            else:
                for i in (1, 2, 3):
                    for var in self.node.tpdo[i].map:
                        var.raw = tx[var.index]
        if self._tx is not None:
            for cob_id, data in frames:
                self.network.send_message(cob_id, data)
        else:
            for i in (1, 2, 3):
                self.node.tpdo[i].transmit()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--peer', type=int, required=True, help="the bridge's UDP port")
    ap.add_argument('--node-id', type=int, default=1)
    ap.add_argument('--period', type=float, required=True)
    ap.add_argument('--substeps', type=int, default=10)
    ap.add_argument('--rigid-gear', action='store_true')
    ap.add_argument('--model', required=True, help='PlantModel fields as JSON (SI)')
    ap.add_argument('--rt-priority', type=int, default=0)
    ap.add_argument('--pdo-codec', choices=PDO_CODECS, default='struct')
    args = ap.parse_args(argv)
    if args.rt_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
        except (OSError, AttributeError):
            pass
    model = PlantModel(**json.loads(args.model))
    bus = UdpLoopbackBus(f'0:{args.peer}')
    network = canopen.Network(bus)
    network.connect()
    EmulatedDrive(network, args.node_id, model, args.period, args.substeps, args.rigid_gear,
                  args.pdo_codec)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    def lifeline() -> None:         # stdin closes when the bridge's process goes
        sys.stdin.read()
        done.set()
    threading.Thread(target=lifeline, daemon=True).start()
    bus.hello()
    done.wait()
    network.disconnect()
    return 0


if __name__ == '__main__':
    sys.exit(main())
