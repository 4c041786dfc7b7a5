"""The loop's two message types encoded as a DDS payload (CDR, little-endian, XCDR1), in the
loop's thread, for :mod:`.loop_record`.

Why not rclpy's ``serialize_message``: its buffer is as long as rmw_fastrtps's *estimate* of the
size, so it ends in a few bytes of whatever memory held (a JointState of one joint: 68 bytes, 8
of them stray), which a strict reader (rosbags) refuses. Why not rosbags' ``serialize_cdr``: about
40 us a JointState here, against a few for the struct packing below. A test holds the bytes equal
to rosbags' and rclpy reading them back equal to the message.
"""
from __future__ import annotations

import struct
from typing import Any, Callable

#: CDR_LE encapsulation, no options; the alignment of what follows counts from its end.
_HEADER = b'\x00\x01\x00\x00'
_STAMP = struct.Struct('<iI')
_UINT32 = struct.Struct('<I')
_FLOAT64 = struct.Struct('<d')


def _pad(out: bytearray, alignment: int) -> None:
    out += bytes(-(len(out) - len(_HEADER)) % alignment)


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
