"""The emulated CiA 402 drive in a process of its own, on a :mod:`plant_node.udp_can` bus.

Started by the bridge (``can.interface: backlash_udp`` with ``can.emulate_drive: true``); it says
hello to the bridge's port, serves until its standard input closes (the bridge went away) or it
gets SIGTERM, and exits. Not meant to be run by hand.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading

import canopen

from backlash_control.params import PlantModel

from .cia402 import EmulatedDrive
from .udp_can import UdpLoopbackBus


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--peer', type=int, required=True, help="the bridge's UDP port")
    ap.add_argument('--node-id', type=int, default=1)
    ap.add_argument('--period', type=float, required=True)
    ap.add_argument('--substeps', type=int, default=10)
    ap.add_argument('--rigid-gear', action='store_true')
    ap.add_argument('--model', required=True, help='PlantModel fields as JSON (SI)')
    ap.add_argument('--rt-priority', type=int, default=0)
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
    EmulatedDrive(network, args.node_id, model, args.period, args.substeps, args.rigid_gear)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    bus.hello()
    done.wait()
    network.disconnect()
    return 0


if __name__ == '__main__':
    sys.exit(main())
