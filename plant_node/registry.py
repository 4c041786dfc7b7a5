"""The backends by name: what the plant's ``backend`` parameter can choose, each a factory that
builds the backend from validated plant parameters (:data:`BACKENDS`). A new backend is one
entry here and one choice in the parameter's spec (a test holds the two to one list)."""
from __future__ import annotations

from typing import Any, Callable, Mapping

from backlash_control.core.model import PlantModel
from backlash_control.params.wiring import build_plant

from .backends import PlantBackend, SimBackend, Unconfigured, drive_id


def _simulated(p: Mapping[str, Any]) -> PlantBackend:
    return SimBackend(build_plant(p), p['control_period'], p['backend'])


def _cia402(p: Mapping[str, Any]) -> PlantBackend:
    from .cia402 import Cia402Backend  # canopen and python-can only where a drive is used
    return Cia402Backend(PlantModel.from_params(p), p['control_period'],
                         lockstep=p['can.lockstep'],
                         interface=p['can.interface'], channel=p['can.channel'],
                         bitrate=p['can.bitrate'], node_id=p['can.node_id'],
                         eds_file=p['can.eds_file'], emulate=p['can.emulate_drive'],
                         substeps=p['substeps'], rigid_gear=p['rigid_gear'],
                         rt_priority=p['rt_priority'], pdo_codec=p['can.pdo_codec'])


#: Every backend, by the name the plant's ``backend`` parameter gives it: a factory that builds it
#: from validated plant parameters, a drive's bus open and nothing read from it yet
#: (:meth:`~.backends.PlantBackend.connect`, then ``enable``). The parameter's choices are these
#: names.
BACKENDS: dict[str, Callable[[Mapping[str, Any]], PlantBackend]] = {
    'sim': _simulated,              # lockstep: the controllers step it
    'sim_realtime': _simulated,     # the same bench on the wall clock
    'cia402': _cia402,              # a CANopen CiA 402 drive, or its emulation
}


def unconfigured(p: Mapping[str, Any]) -> Unconfigured:
    """The bridge's backend until lifecycle ``configure`` builds the one ``p`` names: its
    hardware id says what that will be."""
    if p['backend'] == 'cia402':
        return Unconfigured(f'{drive_id(p["can.interface"], p["can.channel"], p["can.node_id"])}'
                            ', PDOs by (not configured yet)')
    return Unconfigured(f'simulated bench ({p["backend"]}), not configured yet')
