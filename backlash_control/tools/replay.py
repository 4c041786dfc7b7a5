"""``backlash-testbench replay``: republish a bag's messages, and account for what arrived.

Paced (the default): messages go out serialized, as recorded, with their recorded spacing divided
by ``rate``, on reliable publishers that keep every message no subscriber has acknowledged yet
(KEEP_ALL), with the durability the recording's publishers offered. A subscriber that falls behind
then holds the replay back (it runs slower than asked, and says so) instead of losing messages.
Subscribers are followed on the graph while the replay runs: one that leaves before the end or
joins after the start is named with about how many messages it missed, and at the end every
publisher waits for all its reliable subscribers to acknowledge everything. A loss exits non-zero
unless the caller allows it.

What a subscriber overwrites in its own shallow KEEP_LAST queue no publisher can see (DDS does not
even advertise a subscriber's history); the testbench's nodes keep all
(:data:`~backlash_control.ros.interfaces.LOOP_INPUT_QOS`), so towards them acknowledged means
received and processed.

Lockstep (:func:`replay_lockstep`): one node's recorded inputs, one sample at a time, each sample
sent only when the node has answered the previous one with its outputs for that sample (matched by
stamp) — the protocol the lockstep plant uses — so the replay is deterministic at any machine
speed and as fast as the node can go.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..errors import BacklashControlError
from ..params.specs import NODES, PLANT
from ..ros.interfaces import (
    LOOP,
    LOOP_RECORDER_QOS,
    Interface,
    QosSpec,
    message_class,
    stamp_ns,
)
from ..ros.seal import sealed_for
from .bag import TYPESTORE, BagError
from .bag_stream import Recording, recording

#: How often (s) the replay looks at the graph for subscribers that came or went.
GRAPH_POLL_S = 0.1
#: What the graph calls a node whose name has not been discovered yet.
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
#: The nodes a lockstep replay can drive: those that answer each sample of their inputs.
LOCKSTEP_NODES = tuple(n for n in NODES if n != PLANT)


def _message_class(msgtype: str):
    try:
        return message_class(msgtype)
    except LookupError as exc:
        raise BacklashControlError(str(exc)) from None


def _qos_for(connection) -> QosSpec:
    """Reliable unless every recorded publisher was best effort, transient-local if any was, and
    KEEP_ALL: an unacknowledged message is never overwritten."""
    offered = [QosSpec.from_profile(q) for q in
               list(getattr(connection.ext, 'offered_qos_profiles', []) or [])]
    reliable = not offered or any(q.reliable for q in offered)
    transient = any(q.transient_local for q in offered)
    return QosSpec(reliable=reliable, transient_local=transient, depth=1000, keep_all=True)


def _publish_error():
    from rclpy.impl.implementation_singleton import rclpy_implementation
    return rclpy_implementation.RCLError


# --------------------------------------------------------------------------- accounting
@dataclass
class SubscriberSeen:
    """One subscription seen on a replayed topic: who, how, and when (in messages published)."""

    name: str
    reliable: bool
    joined: int
    left: int | None = None


@dataclass
class TopicAccount:
    """What one topic's replay sent and what its subscribers got."""

    topic: str
    to_publish: int
    published: int = 0
    subscribers: dict[bytes, SubscriberSeen] = field(default_factory=dict)
    #: every reliable subscriber acknowledged every message (None: nobody to wait for)
    acknowledged: bool | None = None
    #: the reliable subscribers still there when acknowledgement did not come
    unacknowledged_by: list[str] = field(default_factory=list)
    #: how long the replay waited for a subscriber (0: it did not ask for one)
    waited_s: float = 0.0

    def see(self, endpoints) -> None:
        """The topic's subscriptions on the graph now."""
        present = set()
        for e in endpoints:
            gid = bytes(e.endpoint_gid)
            present.add(gid)
            name = f'{e.node_namespace.rstrip("/")}/{e.node_name}'
            seen = self.subscribers.get(gid)
            if seen is None or seen.left is not None:
                reliable = getattr(e.qos_profile.reliability, 'name', '') == 'RELIABLE'
                self.subscribers[gid] = SubscriberSeen(name, reliable, self.published)
            elif UNKNOWN_NODE in seen.name:
                seen.name = name      # the graph learns a node's name after its endpoints
        for gid, s in self.subscribers.items():
            if gid not in present and s.left is None:
                s.left = self.published

    def losses(self) -> list[str]:
        """Each loss, one sentence naming the subscriber and the messages it missed."""
        out = []
        if self.waited_s > 0 and not self.subscribers:
            out.append(f'{self.topic}: nobody subscribed within --wait {self.waited_s:g} s, '
                       f'the {self.published} messages reached no one')
        if self.published < self.to_publish:
            out.append(f'{self.topic}: only {self.published} of {self.to_publish} published: '
                       'the subscribers acknowledged nothing for too long')
        for s in self.subscribers.values():
            if not s.reliable:
                continue
            if s.joined > 0:
                out.append(f'{self.topic}: {s.name} subscribed after about {s.joined} of '
                           f'{self.published} messages and missed those (replay --wait S)')
            if s.left is not None and s.left < self.published:
                out.append(f'{self.topic}: {s.name} left after about {s.left} of '
                           f'{self.published} messages and missed at least '
                           f'{self.published - s.left}')
            elif s.left is not None:
                # the graph showed its departure only after the last message: it may have died
                # mid-replay (a loaded host propagates a departure late) or taken everything
                out.append(f'{self.topic}: {s.name} left before the replay could confirm it had '
                           f'all {self.published} messages (seen gone only after the last one)')
        if self.acknowledged is False:
            out.append(f'{self.topic}: not acknowledged in time by '
                       + (', '.join(self.unacknowledged_by) or 'a subscriber that has gone')
                       + ': it fell behind and had not taken every message')
        return out

    def summary(self) -> str:
        reliable = sorted({s.name for s in self.subscribers.values() if s.reliable})
        best_effort = sorted({s.name for s in self.subscribers.values() if not s.reliable})
        text = f'{self.topic}: {self.published} published'
        if self.acknowledged:
            text += ', every one acknowledged by ' + ', '.join(reliable)
        elif not self.subscribers:
            text += ', nobody subscribed'
        if best_effort:
            text += '; best effort, not accounted: ' + ', '.join(best_effort)
        return text


@dataclass
class ReplayResult:
    """A paced replay's account: per topic, and how long it took against the bag's span."""

    topics: dict[str, TopicAccount]
    bag_span_s: float
    wall_s: float
    rate: float
    #: Ctrl-C ended the publishing (the account covers what went out until then)
    interrupted: bool = False

    @property
    def losses(self) -> list[str]:
        return [line for a in self.topics.values() for line in a.losses()]

    @property
    def achieved_rate(self) -> float:
        return self.bag_span_s / self.wall_s if self.wall_s > 0 else float('inf')

    def as_dict(self) -> dict[str, Any]:
        """The account for ``replay --json``: per topic what went out and who took it."""
        return {'bag_span_s': self.bag_span_s, 'wall_s': self.wall_s, 'rate': self.rate,
                'achieved_rate': self.achieved_rate, 'interrupted': self.interrupted,
                'losses': self.losses,
                'topics': {t: {'to_publish': a.to_publish, 'published': a.published,
                               'acknowledged': a.acknowledged,
                               'unacknowledged_by': a.unacknowledged_by,
                               'waited_s': a.waited_s,
                               'subscribers': [asdict(s) for s in a.subscribers.values()]}
                           for t, a in self.topics.items()}}


# --------------------------------------------------------------------------- paced replay
def replay(bag: str | Path, rate: float = 1.0, loop: bool = False, topics=None,
           start_offset: float = 0.0, clock: bool = False, wait: float = 0.0,
           ack_timeout: float = 10.0, progress=None, token: str = '') -> ReplayResult:
    """Publish the bag's messages in log-time order, paced by ``rate``; return what each topic's
    subscribers got (:attr:`ReplayResult.losses` names every message a subscriber missed).
    Ctrl-C ends the publishing and returns the account so far (``interrupted``). The loop's
    samples go out sealed for nodes of the run ``token``
    (:func:`~backlash_control.ros.seal.sealed_for`)."""
    from .session import tool_session

    progress = progress or (lambda msg: None)
    if not rate > 0:
        raise BacklashControlError(f'--rate must be positive, got {rate}')
    if not ack_timeout > 0:
        raise BacklashControlError(f'--ack-timeout must be positive, got {ack_timeout}')
    wanted = None if topics is None else {'/' + t.lstrip('/') for t in topics}
    if not start_offset >= 0:
        raise BagError(f'{bag}: --start-offset must be 0 or more, got {start_offset:g}')
    messages = recording(bag, wanted, {'/clock'} if clock else set(), round(start_offset * 1e9))
    messages.reseal = sealed_for(token, {c.topic: c.msgtype for c in messages.connections})
    with tool_session('testbench_replay') as (node, executor):
        return _publish(node, executor, messages, rate, loop, clock, wait, ack_timeout, progress)


def _publish(node, executor, messages: Recording, rate, loop, clock, wait, ack_timeout,
             progress) -> ReplayResult:
    from rclpy.duration import Duration
    from rosgraph_msgs.msg import Clock

    pubs = {c.topic: node.create_publisher(_message_class(c.msgtype), c.topic,
                                           _qos_for(c).to_rclpy()) for c in messages.connections}
    clock_pub = node.create_publisher(Clock, '/clock', 10) if clock else None
    per_topic = messages.counts
    accounts = {t: TopicAccount(t, n, waited_s=wait) for t, n in per_topic.items()}
    deadline = time.monotonic() + wait
    # every subscriber the graph shows matched (a volatile one loses what comes before)
    while wait > 0 and time.monotonic() < deadline and not all(
            0 < p.get_subscription_count() >= node.count_subscribers(t) for t, p in pubs.items()):
        executor.spin_once(timeout_sec=0.05)

    def look() -> None:
        for t, a in accounts.items():
            a.see(node.get_subscriptions_info_by_topic(t))

    look()
    progress(f'replaying {len(messages)} messages at {rate:g}x to ' + '; '.join(
        f'{t} ({sum(s.left is None for s in a.subscribers.values())} subscribers)'
        for t, a in accounts.items()))
    t_begin = time.perf_counter()
    interrupted, passes = False, 0
    try:
        passes = _paced(messages, pubs, accounts, per_topic, rate, loop, clock_pub, look,
                        ack_timeout)
    except KeyboardInterrupt:             # how --loop ends: account for what went out
        interrupted = True
        for a in accounts.values():
            a.to_publish = a.published
    wall = time.perf_counter() - t_begin
    look()
    # the graph learns node names after the endpoints (seconds on a loaded host): a report
    # names its subscribers
    named_by = time.monotonic() + 3.0
    while time.monotonic() < named_by and any(
            UNKNOWN_NODE in s.name for a in accounts.values() for s in a.subscribers.values()):
        time.sleep(0.05)
        look()
    end = time.monotonic() + ack_timeout
    for topic, pub in pubs.items():
        a = accounts[topic]
        if not any(s.reliable and s.left is None for s in a.subscribers.values()):
            continue
        left = max(0.05, end - time.monotonic())
        a.acknowledged = bool(pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))))
        if not a.acknowledged:
            look()
            a.unacknowledged_by = sorted({s.name for s in a.subscribers.values()
                                          if s.reliable and s.left is None})
    look()
    return ReplayResult(accounts, messages.span_s * max(1, passes), wall, rate, interrupted)


def _paced(messages: Recording, pubs, accounts, per_topic, rate, loop, clock_pub, look,
           ack_timeout) -> int:
    """Publish ``messages`` paced by ``rate`` (again and again with ``loop``), counting into
    ``accounts`` and looking at the graph now and then; returns the passes completed."""
    from rosgraph_msgs.msg import Clock

    from ..ros.block_node import ros_time
    rcl_error = _publish_error()
    next_look = time.monotonic() + GRAPH_POLL_S
    passes = 0
    while True:
        t0_bag: int | None = None
        t0_wall = time.perf_counter()
        for topic, t_ns, data in messages:
            t0_bag = t_ns if t0_bag is None else t0_bag
            delay = t0_wall + (t_ns - t0_bag) * 1e-9 / rate - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            if time.monotonic() >= next_look:
                look()
                next_look = time.monotonic() + GRAPH_POLL_S
            if clock_pub is not None:
                clock_pub.publish(Clock(clock=ros_time(t_ns)))
            # A full history of unacknowledged messages refuses the publish: wait for the
            # subscribers (back-pressure), up to ack_timeout without progress.
            give_up = None
            while True:
                try:
                    pubs[topic].publish(data)
                    break
                except rcl_error:
                    now = time.monotonic()
                    give_up = give_up or now + ack_timeout
                    if now > give_up:
                        return passes       # stalled: the account says what did not go out
                    time.sleep(0.001)
            accounts[topic].published += 1
        passes += 1
        if not loop:
            return passes
        for a in accounts.values():
            a.to_publish = a.published + per_topic[a.topic]


# --------------------------------------------------------------------------- lockstep replay
def node_inputs(node: str) -> tuple[Interface, ...]:
    """The loop topics ``node`` subscribes to."""
    return tuple(i for i in LOOP if node in i.subscribers)


def node_outputs(node: str) -> tuple[Interface, ...]:
    """The loop topics ``node`` publishes."""
    return tuple(i for i in LOOP if i.publisher == node)


@dataclass
class LockstepRun:
    """What a lockstep replay sent to a node and what it answered.

    ``sent``: per input topic, (log time ns, raw) in order; ``answers``: per output topic,
    stamp ns -> raw; ``samples``: the stamps sent, in order; ``incomplete``: samples of the bag
    that lacked one of the node's inputs (not sent: the node would wait for its partner).
    """

    node: str
    samples: list[int]
    sent: dict[str, list[tuple[int, bytes]]]
    answers: dict[str, dict[int, bytes]]
    answer_log_ns: dict[int, int]
    incomplete: int
    wall_s: float

    def as_dict(self) -> dict[str, Any]:
        """What ``replay --lockstep --json`` prints: counts per topic, each named as in the bag
        (``sent`` is keyed so already, ``answers`` by the interface's key), not the messages."""
        return {'node': self.node, 'samples': len(self.samples), 'incomplete': self.incomplete,
                'wall_s': self.wall_s, 'sent': {t: len(m) for t, m in self.sent.items()},
                'answers': {'/' + k: len(a) for k, a in self.answers.items()}}


def recorded_samples(bag, node: str) -> tuple[list[tuple[int, int, dict[str, bytes]]], int]:
    """``node``'s recorded inputs grouped by sample: [(stamp, log time, {topic: raw})] in stamp
    order, and how many samples lacked an input. Raises :class:`BagError` for a bag without them
    or with unstamped (std_msgs/Float64) inputs."""
    inputs = node_inputs(node)
    wanted = {'/' + i.key for i in inputs}
    messages = recording(bag, wanted)
    types = {c.topic: c.msgtype for c in messages.connections}
    for i in inputs:
        if types['/' + i.key] != i.type:
            raise BagError(f'{bag}: /{i.key} is recorded as {types["/" + i.key]}, not {i.type} '
                           '(a bag from before the loop was stamped): a lockstep replay pairs '
                           'by stamp and cannot feed it')
    slots: dict[int, dict[str, bytes]] = {}
    log_ns: dict[int, int] = {}
    for topic, t_ns, raw in messages:
        msg = TYPESTORE.deserialize_cdr(raw, types[topic])
        stamp = stamp_ns(msg)
        slots.setdefault(stamp, {}).setdefault(topic, raw)   # a duplicate: the first counts
        log_ns.setdefault(stamp, t_ns)
    complete = [(s, log_ns[s], slots[s]) for s in sorted(slots) if len(slots[s]) == len(wanted)]
    return complete, len(slots) - len(complete)


def replay_lockstep(bag, node: str, wait: float = 30.0, answer_timeout: float = 10.0,
                    progress: Callable[[str], None] | None = None,
                    before_sample: Callable[[int, int], None] | None = None,
                    stamps: set[int] | None = None, token: str = '') -> LockstepRun:
    """Feed ``node`` (running on this domain) its recorded inputs, one sample at a time, each when
    it has answered the previous one on every output; return what it answered. With ``stamps``,
    only the samples so stamped (those a wall-clock block answered: fed the same samples, it
    integrates the same intervals).

    The samples go out sealed for a node of the run ``token``
    (:func:`~backlash_control.ros.seal.sealed_for`).
    ``before_sample(index, log_ns)`` is called before each sample is sent. Raises
    :class:`BacklashControlError` naming the node when it does not appear within ``wait`` s or
    does not answer a sample within ``answer_timeout`` s.
    """
    from rclpy.serialization import deserialize_message

    from ..ros.block_node import subscription
    from .session import tool_session

    progress = progress or (lambda msg: None)
    if node not in LOCKSTEP_NODES:
        raise BacklashControlError(f'--lockstep {node!r}: one of {", ".join(LOCKSTEP_NODES)}')
    samples, incomplete = recorded_samples(bag, node)
    if stamps is not None:
        samples = [s for s in samples if s[0] in stamps]
    if not samples:
        raise BagError(f'{bag}: no sample holds every input of {node} '
                       f'({", ".join(i.key for i in node_inputs(node))})')
    inputs, outputs = node_inputs(node), node_outputs(node)
    reseal = sealed_for(token, {'/' + i.key: i.type for i in inputs})
    with tool_session('testbench_replay') as (tool, executor):
        pubs = {'/' + i.key: tool.create_publisher(message_class(i.type), i.topic,
                                                   QosSpec(keep_all=True, transient_local=True,
                                                           depth=10).to_rclpy())
                for i in inputs}
        answers: dict[str, dict[int, bytes]] = {o.key: {} for o in outputs}
        strangers = [0]

        def on_answer(data: bytes, key: str, cls) -> None:
            stamp = stamp_ns(deserialize_message(data, cls))
            if stamp in answers[key]:
                strangers[0] += 1
            answers[key].setdefault(stamp, data)

        classes = {o.key: message_class(o.type) for o in outputs}
        subs = [subscription(tool, o, lambda d, k=o.key: on_answer(d, k, classes[k]), raw=True,
                             qos=LOOP_RECORDER_QOS)
                for o in outputs]
        deadline = time.monotonic() + wait
        while not (all(p.get_subscription_count() > 0 for p in pubs.values())
                   and all(s.get_publisher_count() > 0 for s in subs)):
            if time.monotonic() > deadline:
                raise BacklashControlError(
                    f'no {node} on the graph within {wait:g} s (it must subscribe to '
                    f'{", ".join(i.key for i in inputs)} and publish '
                    f'{", ".join(o.key for o in outputs)}): is it running on this '
                    'ROS_DOMAIN_ID?')
            executor.spin_once(timeout_sec=0.05)
        sent: dict[str, list[tuple[int, bytes]]] = {'/' + i.key: [] for i in inputs}
        answer_log: dict[int, int] = {}
        t0 = time.perf_counter()
        next_report = time.monotonic() + 5.0
        for index, (stamp, log_ns, raws) in enumerate(samples):
            if before_sample is not None:
                before_sample(index, log_ns)
            for topic, raw in raws.items():
                raw = reseal(topic, raw)
                pubs[topic].publish(raw)
                sent[topic].append((log_ns, raw))
            give_up = time.monotonic() + answer_timeout
            while not all(stamp in a for a in answers.values()):
                if time.monotonic() > give_up:
                    raise BacklashControlError(
                        f'{node} did not answer the sample stamped {stamp * 1e-9:.6f} s '
                        f'(sample {index + 1} of {len(samples)}) within {answer_timeout:g} s '
                        f'on {", ".join(k for k, a in answers.items() if stamp not in a)}')
                executor.spin_once(timeout_sec=0.01)
            answer_log[stamp] = log_ns
            if time.monotonic() > next_report:
                progress(f'{node}: {index + 1} of {len(samples)} samples answered')
                next_report = time.monotonic() + 5.0
        wall = time.perf_counter() - t0
    if strangers[0]:
        progress(f'{node} answered {strangers[0]} samples twice (the first answer counts)')
    return LockstepRun(node, [s for s, _, _ in samples], sent, answers, answer_log, incomplete,
                       wall)


