"""A bag's messages read a pass at a time: the topics a replay publishes, from an offset on, in
log-time order, never all in memory (rosbags reads a chunk at a time; a split bag reads as one).
"""
from __future__ import annotations

from typing import AbstractSet, Callable, Iterator

from rosbags.rosbag2 import Reader

from .bag import BagError, read_bag


class Recording:
    """The messages of a bag's wanted topics from ``start_ns`` on, in log-time order, as
    ``(topic, log time ns, raw)`` with ``reseal`` applied: read from the bag afresh for each
    pass, a chunk at a time, never all in memory (an hour's bag replays in a minute's memory).

    ``connections``: the bag's connections replayed; ``counts``: the messages per topic from
    ``start_ns`` on; ``span_s``: the log time from the first message to the last one read so
    far (s)."""

    def __init__(self, bag, connections: list, start_ns: int, counts: dict[str, int],
                 reseal: Callable[[str, bytes], bytes] = lambda topic, raw: raw):
        self.bag = bag
        self.connections = connections
        self.start_ns = start_ns
        self.counts = counts
        self.reseal = reseal
        self.span_s = 0.0

    def __len__(self) -> int:
        return sum(self.counts.values())

    def __iter__(self) -> Iterator[tuple[str, int, bytes]]:
        topics = {c.topic for c in self.connections}
        first: int | None = None
        with Reader(self.bag) as reader:
            conns = [c for c in reader.connections if c.topic in topics]
            messages = reader.messages(connections=conns, start=self.start_ns)
            while True:
                try:
                    c, t, raw = next(messages)
                except StopIteration:
                    return
                except Exception as exc:  # noqa: BLE001 - rosbags raises per storage
                    raise BagError(f'{self.bag}: cannot read the bag ({exc})') from None
                first = t if first is None else first
                self.span_s = max(self.span_s, (t - first) * 1e-9)
                yield c.topic, t, self.reseal(c.topic, bytes(raw))


def recording(bag, wanted: set[str] | None, skip: AbstractSet[str] = frozenset(),
              start_offset_ns: int = 0) -> Recording:
    """The :class:`Recording` of the ``wanted`` topics of ``bag`` (None: all) but ``skip``, from
    ``start_offset_ns`` after the bag's start on. Raises :class:`BagError` for a topic the bag
    does not hold, an offset outside it, or nothing to replay."""
    read_bag(bag, topics=[])          # validates the bag (metadata, readable) before anything
    with Reader(bag) as reader:
        missing = (wanted or set()) - {c.topic for c in reader.connections}
        if missing:
            raise BagError(f'{bag}: no topic {", ".join(sorted(missing))} in the bag '
                           f'(topics: {", ".join(sorted(c.topic for c in reader.connections))})')
        conns = [c for c in reader.connections if (wanted is None or c.topic in wanted)
                 and c.topic not in skip]
        if not conns:
            raise BagError(f'{bag}: nothing to replay')
        # rosbags' duration runs to 1 ns after the last message
        start_ns, span_ns = reader.start_time, max(0, reader.duration - 1)
        if not 0 <= start_offset_ns <= span_ns:
            raise BagError(f'{bag}: --start-offset {start_offset_ns * 1e-9:g} s is outside the '
                           f'bag (0 .. {span_ns * 1e-9:.6g} s)')
        counts = {c.topic: 0 for c in conns}
        for c in conns:
            counts[c.topic] += c.msgcount
    rec = Recording(bag, conns, start_ns + start_offset_ns, counts)
    if start_offset_ns:              # what is left after the offset: one pass to count it
        rec.counts = dict.fromkeys(counts, 0)
        for topic, _, _ in rec:
            rec.counts[topic] += 1
        rec.span_s = 0.0
    if not len(rec):
        raise BagError(f'{bag}: nothing to replay')
    return rec
