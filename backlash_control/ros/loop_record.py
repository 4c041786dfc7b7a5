"""The loop's record, batched: every message a composed process's loop publishers send, handed
to a recorder in another process one batch at a time (``testbench_container``).

Why: a writer with a reader in another process sends each message over UDP from the publishing
thread, which cost the owning layout's loop about 60 us more per publish than in-process readers
only, six publishes a period, a third of a 1 kHz period in all when the launcher recorded the
loop topics directly. With the batches the loop's writers have in-process readers only and the
record crosses processes once per :data:`BATCH_S` — realtime_tools' ``RealtimePublisher`` takes
publishing off the real-time path for the same reason. The bag is the same: each message as it
was serialized for its topic, logged at the wall time it was published.

A batch (``std_msgs/UInt8MultiArray``'s ``data``) is a sequence of frames: the topic's index in
:data:`~.interfaces.LOOP` (uint8), the wall time it was published (int64 ns), the length of its
serialized message (uint32), then those bytes (CDR, as published), little-endian.
"""
from __future__ import annotations

import array
import struct
import time
from typing import Any, Iterator

from rclpy.node import Node

from . import cdr
from .clocks import steady_timer
from .interfaces import LOOP, LOOP_RECORD, Interface, message_class

#: How often (s) a batch goes out: one send per 20 periods at 1 kHz, and the record is never
#: more than this behind the loop (a recorder's live view does not notice).
BATCH_S = 0.02
_FRAME = struct.Struct('<BqI')
_INDEX = {iface.topic: k for k, iface in enumerate(LOOP)}


class LoopRecord:
    """The frames of one process's loop messages since the last batch."""

    def __init__(self) -> None:
        self._frames = bytearray()

    def add(self, topic: str, data: bytes) -> None:
        """``data``, a message serialized for ``topic`` (a loop topic), published now."""
        self._frames += _FRAME.pack(_INDEX[topic], time.time_ns(), len(data))
        self._frames += data

    def take(self) -> bytes:
        """The batch so far; the record starts empty again."""
        out = bytes(self._frames)
        self._frames.clear()
        return out


def frames(batch: bytes) -> Iterator[tuple[str, int, bytes]]:
    """(topic, wall time ns it was published, serialized message) of each message of ``batch``
    in order. Raises ``ValueError`` for a batch that is cut short or names no loop topic."""
    view = memoryview(batch)
    at = 0
    while at < len(view):
        if at + _FRAME.size > len(view):
            raise ValueError(f'{LOOP_RECORD.topic}: a batch cut short in a frame header '
                             f'(byte {at} of {len(view)})')
        index, t_ns, size = _FRAME.unpack_from(view, at)
        at += _FRAME.size
        if index >= len(LOOP) or at + size > len(view):
            raise ValueError(f'{LOOP_RECORD.topic}: a frame of topic index {index} and {size} '
                             f'bytes at byte {at} of a {len(view)}-byte batch')
        yield LOOP[index].topic, t_ns, bytes(view[at:at + size])
        at += size


class RecordedPublisher:
    """A loop topic's publisher whose every message also goes into ``record``: serialized once
    (:mod:`.cdr`), the same bytes published and recorded."""

    def __init__(self, publisher: Any, iface: Interface, record: LoopRecord):
        self.publisher = publisher
        self._topic = iface.topic
        self._encode = cdr.ENCODERS[iface.type]
        self._record = record

    def publish(self, msg: Any) -> None:
        data = self._encode(msg)
        self.publisher.publish(data)
        self._record.add(self._topic, data)

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()


_PROCESS: LoopRecord | None = None


def install() -> LoopRecord:
    """This process records its loop: the loop publishers made from now on
    (:func:`~.block_node.loop_publisher`) also write into the returned record."""
    global _PROCESS
    _PROCESS = LoopRecord()
    return _PROCESS


def installed() -> LoopRecord | None:
    """The process's loop record, if :func:`install` was called."""
    return _PROCESS


class BatchSender:
    """The publisher of ``record``'s batches on ``node``, every :data:`BATCH_S` on the node's
    executor (which, in the container, the loop's thread runs between its periods)."""

    def __init__(self, node: Node, record: LoopRecord):
        self._record = record
        self._msg = message_class(LOOP_RECORD.type)()
        self._publisher = node.create_publisher(type(self._msg), LOOP_RECORD.topic,
                                                LOOP_RECORD.qos.to_rclpy())
        steady_timer(node, BATCH_S, self.send)

    def send(self) -> None:
        """What the record holds, as one batch (nothing if it holds nothing)."""
        batch = self._record.take()
        if batch:
            self._msg.data = array.array('B', batch)
            self._publisher.publish(self._msg)
