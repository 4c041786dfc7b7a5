"""The loop's two message types as a DDS payload (CDR, little-endian, XCDR1): encoded in the
loop's thread for :mod:`.loop_record`, and read by the loop nodes' inputs and the launcher.

Why not rclpy's ``serialize_message``: its buffer is as long as rmw_fastrtps's *estimate* of the
size, so it ends in a few bytes of whatever memory held (a JointState of one joint: 68 bytes, 8
of them stray), which a strict reader (rosbags) refuses. Why not rosbags' ``serialize_cdr``: about
40 us a JointState here, against a few for the struct packing below. A test holds the bytes equal
to rosbags' and rclpy reading them back equal to the message.
"""
from __future__ import annotations

import struct
from typing import Any, Callable, NamedTuple

#: CDR_LE encapsulation, no options; the alignment of what follows counts from its end.
_HEADER = b'\x00\x01\x00\x00'
_STAMP = struct.Struct('<iI')
_UINT32 = struct.Struct('<I')
_FLOAT64 = struct.Struct('<d')


def _padding(at: int, alignment: int) -> int:
    """Bytes from offset ``at`` of a payload to the next ``alignment`` (counted after the
    encapsulation header)."""
    return -(at - len(_HEADER)) % alignment


def _pad(out: bytearray, alignment: int) -> None:
    out += bytes(_padding(len(out), alignment))


def _string(out: bytearray, text: str) -> None:
    data = text.encode()
    _pad(out, 4)
    out += _UINT32.pack(len(data) + 1)
    out += data
    out += b'\0'


def _float64s(out: bytearray, values: Any) -> None:
    _pad(out, 4)
    out += _UINT32.pack(len(values))
    if len(values):
        _pad(out, 8)
        out += struct.pack(f'<{len(values)}d', *values)


def joint_state(msg: Any) -> bytes:
    """A ``sensor_msgs/JointState`` (rclpy's), as published."""
    out = bytearray(_HEADER)
    stamp = msg.header.stamp
    out += _STAMP.pack(stamp.sec, stamp.nanosec)
    _string(out, msg.header.frame_id)
    names = msg.name
    _pad(out, 4)
    out += _UINT32.pack(len(names))
    for name in names:
        _string(out, name)
    _float64s(out, msg.position)
    _float64s(out, msg.velocity)
    _float64s(out, msg.effort)
    return bytes(out)


def float64(msg: Any) -> bytes:
    """A ``std_msgs/Float64`` (rclpy's), as published."""
    return _HEADER + _FLOAT64.pack(msg.data)


#: The encoder of each message type the loop publishes.
ENCODERS: dict[str, Callable[[Any], bytes]] = {
    'sensor_msgs/msg/JointState': joint_state,
    'std_msgs/msg/Float64': float64,
}


# ---------------------------------------------------------------------- reading
class Stamp(NamedTuple):
    sec: int
    nanosec: int


class Header(NamedTuple):
    stamp: Stamp
    frame_id: str


class JointStateView(NamedTuple):
    """What a loop node reads of a ``sensor_msgs/JointState``, as rclpy's message names it;
    ``raw``: the message as it came (CDR)."""

    header: Header
    name: list[str]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]
    raw: bytes


#: A JointState that says it holds more entries than this is refused before anything is read.
MAX_ENTRIES = 4096


def _count(data: bytes, at: int) -> tuple[int, int]:
    at += _padding(at, 4)
    if at + 4 > len(data):
        raise ValueError(f'cut short at byte {at} of {len(data)}')
    (n,) = _UINT32.unpack_from(data, at)
    if n > MAX_ENTRIES:
        raise ValueError(f'a length of {n} at byte {at} (at most {MAX_ENTRIES})')
    return n, at + 4


def _read_string(data: bytes, at: int) -> tuple[str, int]:
    n, at = _count(data, at)
    if n < 1 or at + n > len(data) or data[at + n - 1] != 0:
        raise ValueError(f'a string of {n} bytes at byte {at} of {len(data)} (not NUL-ended '
                         'inside the message)')
    return data[at:at + n - 1].decode(), at + n


def _read_float64s(data: bytes, at: int) -> tuple[tuple[float, ...], int]:
    n, at = _count(data, at)
    if not n:
        return (), at
    at += _padding(at, 8)
    if at + 8 * n > len(data):
        raise ValueError(f'{n} float64 at byte {at} of {len(data)}')
    return struct.unpack_from(f'<{n}d', data, at), at + 8 * n


def read_joint_state(data: bytes) -> JointStateView:
    """A ``sensor_msgs/JointState`` as published (CDR little-endian, what Fast DDS and Cyclone
    DDS send on this machine's byte order), in a few us where rclpy's message takes 15-30.
    Raises ``ValueError`` saying where a message is cut short or does not hold together."""
    if data[:2] != _HEADER[:2]:
        raise ValueError(f'encapsulation {bytes(data[:2]).hex()}, not CDR little-endian (0001)')
    if len(data) < 12:
        raise ValueError(f'cut short at byte {len(data)}: no header stamp')
    sec, nanosec = _STAMP.unpack_from(data, 4)
    frame_id, at = _read_string(data, 12)
    n, at = _count(data, at)
    names = []
    for _ in range(n):
        name, at = _read_string(data, at)
        names.append(name)
    position, at = _read_float64s(data, at)
    velocity, at = _read_float64s(data, at)
    effort, at = _read_float64s(data, at)
    return JointStateView(Header(Stamp(sec, nanosec), frame_id), names, position, velocity,
                          effort, bytes(data))


class Float64View(NamedTuple):
    """A ``std_msgs/Float64`` as rclpy's message names it; ``raw``: the message as it came."""

    data: float
    raw: bytes


def read_float64(data: bytes) -> Float64View:
    """A ``std_msgs/Float64`` as published; ``ValueError`` for one that is not."""
    if data[:2] != _HEADER[:2] or len(data) < 12:
        raise ValueError(f'not a CDR little-endian Float64: {len(data)} bytes, encapsulation '
                         f'{bytes(data[:2]).hex()}')
    return Float64View(_FLOAT64.unpack_from(data, 4)[0], bytes(data))


#: The reader of each message type the loop publishes (:data:`ENCODERS`' inverse).
READERS: dict[str, Callable[[bytes], Any]] = {
    'sensor_msgs/msg/JointState': read_joint_state,
    'std_msgs/msg/Float64': read_float64,
}


def stamp_ns(data: bytes) -> int:
    """The header stamp (integer ns) of a JointState as published, read from its first bytes."""
    if len(data) < 12 or data[:2] != _HEADER[:2]:
        raise ValueError(f'no CDR little-endian header stamp in {len(data)} bytes')
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec
