"""The launcher's ear on the run: it receives every recorded topic as it travelled (serialized),
spools the loop's messages to a file for the metrics (:class:`LoopSpool`: memory flat whatever
the run's length), and writes everything into the bag with its log time (and relays it to the
live view, when one is open).

In lockstep, log time is the sample time: the k-th message of a loop topic (and of ``/clock``)
belongs to step k and is logged at k*Tc; messages without a step of their own (status,
diagnostics, parameter events, logs) at the latest sample's time, or at the step the plant holds
before during a retune. On the wall clock (no ``/clock``) every message is logged at the wall time
it arrived — a loop message that came in a batch of the container's loop record
(:mod:`~backlash_control.ros.loop_record`, ``fed``) at the wall time it was published.
Those that arrive before the bag's topics are declared wait in a buffer and are written then.
"""
from __future__ import annotations

import struct
import tempfile
import time
from collections import Counter
from typing import Any, Callable, Iterator

from ..params.specs import PLANT
from ..ros import cdr
from ..ros.block_node import subscription
from ..ros.interfaces import (
    CLOCK,
    DIAGNOSTICS,
    JOINT_STATE,
    LOOP,
    LOOP_RECORD,
    LOOP_RECORDER_QOS,
    PARAMETER_EVENTS,
    RECORDED,
    REFUSED_COMMANDS,
    REFUSED_INPUTS,
    ROSOUT,
    RUN_STATUS,
    QosSpec,
)
from ..ros.loop_record import frames
from .processes import LaunchError

#: The loop topics whose messages carry their sample's stamp (all but the load torque, which
#: the preflight does not publish).
STAMPED = frozenset(i.topic for i in LOOP if i.type == JOINT_STATE)

_LENGTH = struct.Struct('<I')
#: How much of a spool is read at a time when the run is read back (bytes).
READ_CHUNK = 1 << 22


class LoopSpool:
    """The loop's messages of one run, as they came (serialized), each topic in an anonymous
    temporary file: the launcher's memory stays flat however long the run (a list of every
    message grew by 74 MB a minute at 1 kHz), and a message costs one buffered write. Read back
    once, at the end, into columns (:meth:`columns`): eight bytes a value. The files go when the
    spool is closed, or with the process."""

    def __init__(self):
        self.counts: dict[str, int] = {i.topic: 0 for i in LOOP}
        self._files = {i.topic: tempfile.TemporaryFile(prefix='backlash_loop_') for i in LOOP}

    def append(self, topic: str, data: bytes) -> None:
        f = self._files[topic]
        try:
            f.write(_LENGTH.pack(len(data)))
            f.write(data)
        except OSError as exc:
            raise LaunchError(f'the launcher cannot keep the loop\'s messages for the metrics in '
                              f'{tempfile.gettempdir()}: {exc.strerror or exc} (TMPDIR chooses '
                              'another folder); the bag, if recorded, holds the run up to here') \
                from None
        self.counts[topic] += 1

    def messages(self, topic: str) -> Iterator[bytes]:
        """The messages of ``topic`` in the order they came, read a chunk at a time."""
        f = self._files[topic]
        f.flush()
        f.seek(0)
        rest = b''                    # a message cut by the chunk's end
        while chunk := f.read(READ_CHUNK):
            buffer = memoryview(rest + chunk)
            at = 0
            while at + 4 <= len(buffer):
                (n,) = _LENGTH.unpack_from(buffer, at)
                if at + 4 + n > len(buffer):
                    break
                yield bytes(buffer[at + 4:at + 4 + n])
                at += 4 + n
            rest = bytes(buffer[at:])
        f.seek(0, 2)                  # appending goes on where it was

    def columns(self):
        """The run's :class:`~.recorded.LoopColumns`, each message read by :mod:`..ros.cdr`
        (a tenth of rclpy's time for the hundreds of thousands of a long run)."""
        from .recorded import LoopColumns, rows_of
        return LoopColumns({i.key: rows_of(i, (cdr.READERS[i.type](b)
                                               for b in self.messages(i.topic)),
                                           self.counts[i.topic]) for i in LOOP})

    def close(self) -> None:
        for f in self._files.values():
            f.close()


class BagTap:
    """Subscriptions of the launcher's node onto the run, feeding ``recorder`` (or None) and
    ``live`` (a :class:`~.live_view.LiveView`, or None) with the same serialized messages.

    ``on_status(data)`` receives every serialized ``testbench_status`` message. ``fed``: the loop's
    messages come in the batches of the loop nodes' process (``testbench_container``), not from
    subscriptions to the loop topics, whose writers then have no reader outside that process.
    """

    def __init__(self, recorder, period_ns: int, on_status: Callable[[bytes], None],
                 on_diagnostics: Callable[[bytes], None] = lambda data: None, live=None,
                 lockstep: bool = True, fed: bool = False):
        self.recorder = recorder
        self.fed = fed
        #: the simulation owns time (sample-time log times, a /clock to record)
        self.lockstep = lockstep
        self.live = live
        #: somebody takes every message: the bag, the live view or both
        self.relaying = recorder is not None or live is not None
        self.period_ns = period_ns
        self.on_status = on_status
        self.on_diagnostics = on_diagnostics
        #: the run's loop messages (the preflight's and strangers' left out)
        self.loop = LoopSpool()
        self.clock_count = 0
        self.parameter_events = 0
        #: commands the bridge refused (not the run's compensator's), received on REFUSED_COMMANDS
        self.refused = 0
        self.hold_step: int | None = None
        self._early: list | None = []
        #: Loop messages that cannot be this run's: they came before the run's topics were
        #: declared (nothing of this run is published before the plant starts), per topic.
        self.foreign: Counter = Counter()
        #: Where the run begins: a loop sample stamped before it is the wall-clock preflight's
        #: (counted here, not recorded). Lockstep: 0. On the wall clock the plant's status says
        #: it; until then the loop messages wait in ``_unplaced``.
        self.t0_ns: int | None = 0 if lockstep else None
        self.preflight: Counter = Counter()
        self._unplaced: list[tuple[str, bytes, int]] = []

    def subscribe(self, node) -> None:
        """Create the subscriptions on ``node`` (the loop and the status always; the rest when
        recording or relaying to a live view)."""
        if self.fed:
            subscription(node, LOOP_RECORD, self._on_batch)
        for iface in LOOP if not self.fed else ():
            subscription(node, iface, lambda data, topic=iface.topic: self._on_loop(topic, data),
                         raw=True, qos=LOOP_RECORDER_QOS)
        subscription(node, RUN_STATUS, self._on_status, raw=True)
        subscription(node, DIAGNOSTICS, self._on_diagnostics, raw=True)
        if self.relaying and self.lockstep:
            subscription(node, CLOCK, self._on_clock, raw=True)
        if self.relaying:
            subscription(node, PARAMETER_EVENTS, self._on_parameter_event, raw=True)
            subscription(node, ROSOUT, lambda d: self.record_now(ROSOUT.topic, d), raw=True)
            for iface in REFUSED_INPUTS.values():
                subscription(node, iface, lambda data, topic=iface.topic: self._on_refused(
                    topic, data), raw=True)

    def _on_loop(self, topic: str, data: bytes, published_ns: int | None = None) -> None:
        """A loop message (serialized), published at ``published_ns`` if known (else now)."""
        if self._early is not None:          # before the run: not this run's
            self.foreign[topic] += 1
            return
        if self.t0_ns is None:
            self._unplaced.append((topic, data, published_ns or time.time_ns()))
            return
        if self.t0_ns and topic in STAMPED:
            try:
                stamp = cdr.stamp_ns(data)
            except ValueError:               # not a JointState of ours
                self.foreign[topic] += 1
                return
            if stamp < self.t0_ns:
                self.preflight[topic] += 1
                return
        if self.relaying:
            self._write(topic, self.loop.counts[topic] * self.period_ns if self.lockstep
                        else published_ns or time.time_ns(), data)
        self.loop.append(topic, data)

    def start_at(self, t0_ns: int) -> None:
        """The wall-clock run's step 0 is stamped ``t0_ns`` (the plant's status): the loop
        messages that waited for it are placed."""
        if self.t0_ns is not None:
            return
        self.t0_ns = t0_ns
        unplaced, self._unplaced = self._unplaced, []
        for topic, data, t_ns in unplaced:
            self._on_loop(topic, data, t_ns)

    def _on_batch(self, msg) -> None:
        try:
            messages = list(frames(msg.data.tobytes()))
        except ValueError:       # not the container's: a stranger's, the run is not valid
            self.foreign[LOOP_RECORD.topic] += 1
            return
        for topic, published_ns, data in messages:
            self._on_loop(topic, data, published_ns)

    def declare(self, node) -> None:
        """The bag's connections, with the QoS each topic's publishers offer; then the buffer.
        From here on, loop messages belong to the run."""
        for iface in RECORDED if self.recorder is not None else ():
            if iface is CLOCK and not self.lockstep:
                continue                     # nobody publishes /clock on the wall clock
            offered = [QosSpec.from_profile(i.qos_profile).to_rosbags()
                       for i in node.get_publishers_info_by_topic(iface.topic)]
            self.recorder.add_topic(iface.topic, iface.type, offered)
        if self.recorder is not None:
            # the schemas and channels on disk before any message: a disk that fills during the
            # run leaves a file that bag repair can rebuild
            self.recorder.checkpoint(force=True)
        early, self._early = self._early or [], None
        for topic, t_ns, data in early:
            self._write(topic, t_ns, data)

    def _write(self, topic: str, t_ns: int, data: bytes) -> None:
        if self.recorder is not None:
            self.recorder.write(topic, t_ns, data)
        if self.live is not None:
            self.live.write(topic, t_ns, data)

    def foreign_messages(self) -> dict[str, int]:
        """Messages that were not this run's, per topic (the tap's and the recorder's)."""
        out = Counter(self.foreign)
        if self.recorder is not None:
            out.update(self.recorder.foreign)
        return dict(out)

    def received(self) -> int:
        """Loop messages received so far (all topics)."""
        return sum(self.loop.counts.values())

    def heard(self) -> int:
        """Loop messages heard so far, the run's and the preflight's, placed or waiting for the
        run's start: what says the loop is alive."""
        return self.received() + sum(self.preflight.values()) + len(self._unplaced)

    def _on_status(self, data: bytes) -> None:
        self.on_status(data)
        self.record_now(RUN_STATUS.topic, data)

    def _on_diagnostics(self, data: bytes) -> None:
        self.on_diagnostics(data)
        self.record_now(DIAGNOSTICS.topic, data)

    def _on_parameter_event(self, data: bytes) -> None:
        self.parameter_events += 1
        self.record_now(PARAMETER_EVENTS.topic, data)

    def _on_refused(self, topic: str, data: bytes) -> None:
        if topic == REFUSED_COMMANDS.topic:
            self.refused += 1
        self.record_now(topic, data)

    def _on_clock(self, data: bytes) -> None:
        self._write(CLOCK.topic, self.clock_count * self.period_ns, data)
        self.clock_count += 1

    def record_now(self, topic: str, data: bytes) -> None:
        """A message without a step of its own, logged at the latest sample time."""
        if not self.relaying:
            return
        step = self.hold_step if self.hold_step is not None else max(0, self.clock_count - 1)
        t_ns = step * self.period_ns if self.lockstep else time.time_ns()
        if self._early is not None:
            self._early.append((topic, t_ns, data))
        else:
            self._write(topic, t_ns, data)

    # ------------------------------------------------------------------ the nothing-lost check
    @staticmethod
    def published_counts(steps_done: int, lockstep: bool) -> dict[str, int]:
        """Messages published per recorded topic, where the lockstep protocol fixes the number.

        The plant publishes one sample per step and every other loop node one message per sample;
        the plant's own step counter (``testbench_status``) says how many steps ran. On the wall
        clock only the plant's own output is fixed (and there is no /clock).
        """
        if not lockstep:
            return {i.topic: steps_done for i in LOOP if i.publisher == PLANT}
        counts = {i.topic: steps_done for i in LOOP}
        counts[CLOCK.topic] = steps_done
        return counts

    def recording_check(self, steps_done: int, lockstep: bool) -> dict[str, dict[str, Any]]:
        """Per recorded topic: published (where the protocol fixes it), received, written."""
        written = self.recorder.written()
        published = self.published_counts(steps_done, lockstep)
        return {t: {'published': published.get(t), 'received': self.recorder.received[t],
                    'written': written[t]} for t in written}
