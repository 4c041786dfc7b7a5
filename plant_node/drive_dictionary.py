"""The CiA 402 drive's object dictionary and process-data units, shared by the bridge (which reads
the mapping from it when no EDS is given) and the emulated drive.

Process data (the drive's default mapping; a real drive's EDS must map the same objects):

- RPDO1 (0x200 + id, synchronous): controlword 0x6040, target torque 0x6071, and, on the emulated
  drive only, the emulated load torque 0x2002;
- TPDO1 (0x180 + id, on SYNC): statusword 0x6041, torque actual 0x6077, modes display 0x6061;
- TPDO2 (0x280 + id, on SYNC): position actual 0x6064, velocity actual 0x606C (motor);
- TPDO3 (0x380 + id, on SYNC): load-side encoder position 0x2000 and velocity 0x2001.

Units: torques in per mille of the rated torque 0x6076 (mN*m); positions in increments,
``COUNTS_PER_REV`` per revolution; velocities in increments per second.
"""
from __future__ import annotations

import canopen
from canopen.objectdictionary import (
    INTEGER8,
    INTEGER16,
    INTEGER32,
    UNSIGNED8,
    UNSIGNED16,
    UNSIGNED32,
    ODRecord,
    ODVariable,
)

from backlash_control.core.imperfections import CIA402_RESOLUTION

#: ``can.interface`` of the two-process bus (:mod:`plant_node.udp_can`): with ``emulate``, the
#: emulated drive runs as a process of its own.
UDP_INTERFACE = 'backlash_udp'
#: The emulated drive's own object: the load torque (per mille of rated) the bench applies.
EMULATED_LOAD_TORQUE = 0x2002

#: The units of the torque, position and velocity objects (per mille of rated; 2^20 counts per
#: revolution), written once in the core: the twin of a CiA 402 run has the same resolution.
RESOLUTION = CIA402_RESOLUTION
COUNTS_PER_REV = RESOLUTION.counts_per_rev
COUNTS_PER_RAD = RESOLUTION.counts_per_rad
CST_MODE = 10      # modes of operation: cyclic synchronous torque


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
              _var(EMULATED_LOAD_TORQUE, 0, 'Emulated load torque', INTEGER16, 'rw', 0)):
        od.add_object(v)
    _pdo_records(od, 0x1400, 0x1600, 0x200 + node_id, [(0x6040, 16), (0x6071, 16),
                                                        (EMULATED_LOAD_TORQUE, 16)])
    _pdo_records(od, 0x1800, 0x1A00, 0x180 + node_id, [(0x6041, 16), (0x6077, 16),
                                                        (0x6061, 8)])
    _pdo_records(od, 0x1801, 0x1A01, 0x280 + node_id, [(0x6064, 32), (0x606C, 32)])
    _pdo_records(od, 0x1802, 0x1A02, 0x380 + node_id, [(0x2000, 32), (0x2001, 32)])
    for i in (1, 2, 3):   # unused PDOs disabled (bit 31)
        _pdo_records(od, 0x1400 + i, 0x1600 + i, 0x80000000 | (0x200 + 0x100 * i + node_id), [])
    _pdo_records(od, 0x1803, 0x1A03, 0x80000000 | (0x480 + node_id), [])
    return od


def counts(rad: float) -> int:
    return max(-2 ** 31, min(2 ** 31 - 1, RESOLUTION.count(rad)))
