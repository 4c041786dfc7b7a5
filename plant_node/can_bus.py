"""The CAN bus as a limit of its own: how much of it one control period's frames take.

Each period of a CiA 402 bench carries a SYNC, the RPDO the bridge sends and every TPDO the drive
answers with. A classical CAN frame with an 11-bit identifier and ``n`` data bytes is
``47 + 8 n`` bits on the wire, plus the stuff bits the transmitter inserts after five equal bits
in the part from the start of frame to the CRC (``34 + 8 n`` bits): at most one per four bits
after the first (``(33 + 8 n) // 4``). The load is judged on the worst case, as a bus must be
planned: the frames' bits per period times the rate, over the bitrate.

Pure Python, no rclpy: the bridge computes it from the PDO mapping it read from the drive and
prints it; ``docs/bench.md`` tabulates mappings with it.
"""
from __future__ import annotations

from dataclasses import dataclass

#: Above this worst-case share of the bus the bridge warns (a bus that full delays frames by
#: arbitration, and the drive's answer comes late)...
BUS_LOAD_WARN = 0.7
#: ...and above this it refuses the start: the period's frames do not fit into the period.
BUS_LOAD_REFUSE = 1.0


def frame_bits(data_bytes: int) -> tuple[int, int]:
    """(without stuff bits, with the most stuff bits) of one classical CAN frame with an 11-bit
    identifier and ``data_bytes`` (0-8) data bytes, the 3-bit interframe space included."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f'a classical CAN frame carries 0 to 8 data bytes, not {data_bytes}')
    bits = 47 + 8 * data_bytes
    return bits, bits + (33 + 8 * data_bytes) // 4


@dataclass(frozen=True)
class BusLoad:
    """One control period's frames on the bus: ``frames`` (name, data bytes), at ``rate_hz``
    periods a second on a bus of ``bitrate`` bit/s."""

    frames: tuple[tuple[str, int], ...]
    bitrate: int
    rate_hz: float

    @property
    def bits_per_period(self) -> tuple[int, int]:
        """(fewest, most) bits the period's frames take."""
        sizes = [frame_bits(n) for _, n in self.frames]
        return sum(s[0] for s in sizes), sum(s[1] for s in sizes)

    @property
    def fraction(self) -> float:
        """The worst-case share of the bus the loop takes (1.0: all of it)."""
        return self.bits_per_period[1] * self.rate_hz / self.bitrate

    def max_rate_hz(self, share: float = BUS_LOAD_WARN) -> float:
        """The rate at which the frames take ``share`` of the bus, worst case."""
        return share * self.bitrate / self.bits_per_period[1]

    def as_dict(self) -> dict:
        low, high = self.bits_per_period
        return {'frames': [list(f) for f in self.frames], 'bitrate': self.bitrate,
                'rate_hz': self.rate_hz, 'bits_per_period': [low, high],
                'fraction': self.fraction, 'max_rate_hz': self.max_rate_hz(),
                'text': self.text()}

    def text(self) -> str:
        """One line: the frames, their bits, the share of the bus."""
        low, high = self.bits_per_period
        frames = ', '.join(f'{name} {n} B' for name, n in self.frames)
        return (f'CAN bus load {self.fraction * 100:.0f} % at {self.rate_hz:,.0f} Hz on '
                f'{self.bitrate / 1e6:g} Mbit/s ({frames}: {low}-{high} bits a period; '
                f'{BUS_LOAD_WARN * 100:.0f} % at {self.max_rate_hz():,.0f} Hz)')

    def verdict(self) -> tuple[str, str] | None:
        """None below :data:`BUS_LOAD_WARN`; else ('warn' or 'refuse', the reason in one line)."""
        if self.fraction > BUS_LOAD_REFUSE:
            return 'refuse', (f'{self.text()}: the period\'s frames do not fit into the period; '
                              'a lower rate, a faster bus or a leaner PDO mapping (only what the '
                              'loop reads, in fewer frames: docs/bench.md)')
        if self.fraction > BUS_LOAD_WARN:
            return 'warn', (f'{self.text()}: above {BUS_LOAD_WARN * 100:.0f} %, frames wait for '
                            'the bus and the drive\'s answer comes late')
        return None


def bus_load(rpdo_bytes: int, tpdo_bytes: list[int], bitrate: int, rate_hz: float) -> BusLoad:
    """The load of one period's SYNC, the RPDO and the TPDOs (their data bytes, in order)."""
    frames = (('SYNC', 0), ('RPDO1', rpdo_bytes),
              *((f'TPDO{i}', n) for i, n in enumerate(tpdo_bytes, 1)))
    return BusLoad(frames, int(bitrate), float(rate_hz))
