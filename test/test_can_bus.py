"""Issue 35: the CAN bus is a limit of its own — the loop's frames per period, with bit stuffing,
against the bitrate (plant_node/can_bus.py, pure Python)."""
import pytest

from plant_node.can_bus import BUS_LOAD_WARN, bus_load, frame_bits


def test_a_frame_is_47_bits_and_8_a_byte_plus_its_stuff_bits():
    assert frame_bits(0) == (47, 55)                # a SYNC
    assert frame_bits(8) == (111, 135)              # a full frame: 24 stuff bits at most
    with pytest.raises(ValueError, match='0 to 8 data bytes, not 9'):
        frame_bits(9)


def test_the_drive_mapping_takes_half_the_bus_at_1khz_and_more_than_all_at_2khz():
    """SYNC, RPDO1 (6 B), TPDO1-3 (5, 8, 8 B) on 1 Mbit/s: the issue's 480-560 bits a period."""
    one = bus_load(6, [5, 8, 8], 1_000_000, 1000.0)
    assert one.bits_per_period == (451, 545)
    assert one.fraction == pytest.approx(0.545) and one.verdict() is None
    two = bus_load(6, [5, 8, 8], 1_000_000, 2000.0)
    verdict, why = two.verdict()
    assert verdict == 'refuse' and why.startswith('CAN bus load 109 % at 2,000 Hz')
    assert bus_load(6, [5, 8, 8], 1_000_000, 1400.0).verdict()[0] == 'warn'
    assert one.max_rate_hz() == pytest.approx(BUS_LOAD_WARN * 1e6 / 545)


def test_a_lean_mapping_fits_2khz():
    """Only what the loop reads, in fewer frames (docs/bench.md's table): RPDO1 with the
    controlword and the target torque (4 B), one synchronous TPDO with both velocities (8 B), the
    statusword sent on change: 285 bits, 57 % at 2 kHz. Two synchronous TPDOs are above the
    warning there."""
    lean = bus_load(4, [8], 1_000_000, 2000.0)
    assert lean.bits_per_period == (237, 285) and lean.verdict() is None
    assert bus_load(4, [8, 6], 1_000_000, 2000.0).verdict()[0] == 'warn'
