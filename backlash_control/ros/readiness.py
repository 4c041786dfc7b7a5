"""When the loop is ready to run: every loop topic on the graph with its publisher and
subscribers, and every publisher *matched* to the subscribers the interfaces table gives it.

The graph (``count_subscribers``) is what a node's participant has discovered; a publisher is
matched to a subscriber only once its own participant has discovered that subscriber, which under
load can come later. The loop's inputs are volatile (a default-QoS publisher feeds them), so a
message published before that match is lost to the subscriber, and a lockstep run would stall at
its first step. Each loop node therefore reports how many subscribers each of its loop publishers
has matched (:func:`matched_values`, in its ``/diagnostics`` status, at once whenever it changes
while the node starts: :class:`MatchWatch`), and whoever starts the run — the ``run`` launcher, an
``autostart`` plant — waits for :func:`unready_loop_topics` to be empty.
"""
from __future__ import annotations

from typing import Callable, Iterable, Mapping

from rclpy.node import Node
from rclpy.publisher import Publisher

from .clocks import steady_timer
from .interfaces import LOOP, Interface

#: The key-value a node's diagnostics carry per loop publisher: this prefix and the topic.
MATCHED_KEY = 'matched_subscribers '
#: How often (s) a starting node looks at its publishers' matches.
POLL_S = 0.02


def _published(node: Node) -> list[tuple[Interface, Publisher]]:
    """The loop interfaces ``node`` publishes, with its publisher of each."""
    by_name = {p.topic_name: p for p in node.publishers}
    return [(i, by_name[node.resolve_topic_name(i.topic)]) for i in LOOP
            if node.resolve_topic_name(i.topic) in by_name]


def output_matches(node: Node) -> dict[str, int]:
    """Loop topic -> subscribers its publisher in ``node`` has matched (topics with a table
    subscriber only: nothing waits for the others)."""
    return {i.topic: pub.get_subscription_count() for i, pub in _published(node) if i.subscribers}


def matched_values(node: Node) -> list[tuple[str, int]]:
    """``node``'s matches as diagnostics key-values."""
    return [(MATCHED_KEY + topic, n) for topic, n in output_matches(node).items()]


def reported_matches(values: Iterable) -> dict[str, int]:
    """The matches a diagnostics status reports (its ``KeyValue`` list)."""
    return {kv.key[len(MATCHED_KEY):]: int(kv.value) for kv in values
            if kv.key.startswith(MATCHED_KEY)}


def unready_loop_topics(node: Node, reported: Mapping[str, int],
                        extra_subscribers: int = 0) -> list[str]:
    """The loop topics not ready yet, as ``node`` sees the graph: without their publisher, with
    fewer subscribers than the table's plus ``extra_subscribers`` (the caller's own), or whose
    publisher has not reported (``reported``: topic -> matched) matching every one of them (a
    count, not names: the table's subscribers alone would let the recorder's match stand in
    for a missing node's)."""
    def unready(i: Interface) -> bool:
        seen = node.count_subscribers(i.topic)
        if node.count_publishers(i.topic) < 1 or seen < len(i.subscribers) + extra_subscribers:
            return True
        return bool(i.subscribers) and reported.get(i.topic, 0) < seen
    return [i.topic for i in LOOP if unready(i)]


class MatchWatch:
    """While ``node`` starts, call ``on_change()`` whenever a loop publisher's match count changes;
    stop once each has matched its table subscribers and every one the graph shows (its periodic
    diagnostics go on reporting later ones)."""

    def __init__(self, node: Node, on_change: Callable[[], None]):
        self._node = node
        self._on_change = on_change
        self._last: dict[str, int] | None = None
        self._timer = steady_timer(node, POLL_S, self._poll)

    def _poll(self) -> None:
        now = output_matches(self._node)
        if now != self._last:
            self._last = now
            self._on_change()
        required = {i.topic: len(i.subscribers) for i in LOOP}
        if now and all(n >= max(required[t], self._node.count_subscribers(t))
                       for t, n in now.items()):
            self._timer.cancel()


def publisher_names(node: Node, topics: Iterable[str]) -> list[str]:
    """The nodes publishing on ``topics`` as the graph shows them (``/namespace/name``; one whose
    name discovery has not brought yet, as such), sorted, each once."""
    return sorted({'a node still being discovered' if 'UNKNOWN' in p.node_name else
                   f'{p.node_namespace.rstrip("/")}/{p.node_name}'
                   for t in topics for p in node.get_publishers_info_by_topic(t)})
