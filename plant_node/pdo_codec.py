"""The per-period PDO frames as precompiled ``struct`` codecs, built from a PDO mapping.

canopen keeps what it is good at — NMT, SDO, the CiA 402 state machine, reading a drive's PDO
mapping — and the cyclic exchange skips its per-variable path: setting three RPDO variables and
building the frame costs ≈ 14 µs there, decoding three TPDOs and running their callbacks ≈ 26 µs;
one ``struct.pack`` or ``unpack`` of the whole frame costs 0.2–0.6 µs. A whole lockstep cycle
(bridge and emulated drive in one process) went from 270–390 to 145–170 µs of CPU
(``bench/bench_bridge.py`` prints it). A mapping whose objects are not whole bytes at byte
offsets (bit-packed flags, 24-bit integers) has no codec here: :meth:`PdoCodec.from_map` says
why, and canopen's own path carries it.
"""
from __future__ import annotations

import struct
from collections.abc import Mapping

from canopen.objectdictionary import BOOLEAN, UNSIGNED8, ODVariable


class PdoCodec:
    """One PDO's frame: the mapped objects in order, packed or unpacked in one ``struct`` call.

    Parameters
    ----------
    cob_id : int
        The PDO's CAN identifier.
    indices : tuple of int
        The mapped objects' indices, in frame order (one object per index: CiA 402 maps
        subindex 0 of each of its objects).
    fmt : str
        The ``struct`` format of the whole frame (little-endian, as CANopen is).
    defaults : tuple of int
        What :meth:`pack` sends for an object it is not given (the value canopen held when the
        codec was built).
    """

    def __init__(self, cob_id: int, indices: tuple[int, ...], fmt: str,
                 defaults: tuple[int, ...] | None = None):
        self.cob_id = int(cob_id)
        self.indices = tuple(indices)
        self.struct = struct.Struct(fmt)
        self.size = self.struct.size
        self.defaults = tuple(defaults) if defaults is not None else (0,) * len(self.indices)

    @classmethod
    def from_map(cls, pdo_map) -> PdoCodec:
        """The codec of a canopen ``PdoMap`` whose mapping has been read.

        Raises
        ------
        ValueError
            Naming the object the codec cannot express (not byte-aligned, a length that is not
            its type's, a type without a ``struct`` format), so the caller can fall back to
            canopen's path and say why.
        """
        fmt, offset, indices, defaults = '<', 0, [], []
        for var in pdo_map.map:
            where = f'{pdo_map.name} 0x{var.index:04X}:{var.subindex} ({var.name})'
            data_type = var.od.data_type
            # a BOOLEAN is carried as one byte, as canopen does
            packer = ODVariable.STRUCT_TYPES.get(UNSIGNED8 if data_type == BOOLEAN else data_type)
            if not isinstance(packer, struct.Struct):
                raise ValueError(f'{where}: data type 0x{data_type:02X} has no struct format')
            if var.offset != offset or var.offset % 8 or var.length != packer.size * 8:
                raise ValueError(f'{where}: {var.length} bits at bit {var.offset} is not a whole '
                                 f'{packer.size * 8}-bit field at the next byte')
            if var.index in indices:
                raise ValueError(f'{where}: index mapped twice')
            fmt += packer.format.lstrip('<')
            offset += var.length
            indices.append(var.index)
            try:
                defaults.append(int(var.raw))
            except (TypeError, ValueError, IndexError, struct.error):   # nothing held yet
                defaults.append(0)
        return cls(pdo_map.cob_id, tuple(indices), fmt, tuple(defaults))

    def pack(self, values: Mapping[int, int]) -> bytes:
        """The frame for ``values`` (index → raw integer); objects not given send their default."""
        return self.struct.pack(*[values.get(i, d) for i, d in zip(self.indices, self.defaults)])

    def unpack(self, data) -> tuple[int, ...]:
        """The raw values of a received frame, in :attr:`indices` order.

        Raises
        ------
        ValueError
            A frame shorter or longer than the mapping says.
        """
        if len(data) != self.size:
            raise ValueError(f'PDO 0x{self.cob_id:03X}: {len(data)} bytes, the mapping has '
                             f'{self.size}')
        return self.struct.unpack(data)
