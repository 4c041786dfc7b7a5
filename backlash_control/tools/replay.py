"""``backlash-testbench replay``: republish a bag's messages with their recorded spacing.

Messages go out serialized, as they were recorded, on publishers with the QoS the recording's
publishers offered (so a live node with the loop's transient-local subscriptions accepts them).
"""
from __future__ import annotations

import time
from pathlib import Path

from rosbags.rosbag2 import Reader

from ..errors import BacklashControlError
from ..ros.interfaces import QosSpec, message_class
from .bag import BagError, read_bag


def _message_class(msgtype: str):
    try:
        return message_class(msgtype)
    except LookupError as exc:
        raise BacklashControlError(str(exc)) from None


def _qos_for(connection):
    """What the recording's publishers offered: reliable unless all were best effort,
    transient-local if any was; a deep history for bursts."""
    offered = [QosSpec.from_profile(q) for q in
               list(getattr(connection.ext, 'offered_qos_profiles', []) or [])]
    reliable = not offered or any(q.reliable for q in offered)
    transient = any(q.transient_local for q in offered)
    return QosSpec(reliable=reliable, transient_local=transient, depth=1000).to_rclpy()


def replay(bag: str | Path, rate: float = 1.0, loop: bool = False, topics=None,
           start_offset: float = 0.0, clock: bool = False, wait: float = 0.0,
           progress=None) -> int:
    """Publish the bag's messages in log-time order, paced by ``rate``; returns an exit code."""
    from .session import tool_session

    progress = progress or (lambda msg: None)
    if not rate > 0:
        raise BacklashControlError(f'--rate must be positive, got {rate}')
    read_bag(bag, topics=[])          # validates the bag (metadata, readable) before anything
    wanted = None if topics is None else {'/' + t.lstrip('/') for t in topics}
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if (wanted is None or c.topic in wanted)
                 and not (clock and c.topic == '/clock')]
        missing = (wanted or set()) - {c.topic for c in reader.connections}
        if missing:
            raise BagError(f'{bag}: no topic {", ".join(sorted(missing))} in the bag '
                           f'(topics: {", ".join(sorted(c.topic for c in reader.connections))})')
        if not conns:
            raise BagError(f'{bag}: nothing to replay')
        try:
            messages = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages(connections=conns)]
        except Exception as exc:  # noqa: BLE001
            raise BagError(f'{bag}: cannot read the bag ({exc})') from None
        start_ns = reader.start_time
    if not messages:
        raise BagError(f'{bag}: nothing to replay')
    if not (start_offset >= 0 and start_offset * 1e9 <= messages[-1][1] - start_ns):
        raise BagError(f'{bag}: --start-offset {start_offset:g} s is outside the bag '
                       f'(0 .. {(messages[-1][1] - start_ns) * 1e-9:.6g} s)')
    offset_ns = round(start_offset * 1e9)
    messages = [m for m in messages if m[1] - start_ns >= offset_ns]
    with tool_session('testbench_replay') as (node, executor):
        try:
            return _publish(node, executor, conns, messages, rate, loop, clock, wait, bag,
                            progress)
        except KeyboardInterrupt:
            progress('replay interrupted')
            return 130


def _publish(node, executor, conns, messages, rate, loop, clock, wait, bag, progress) -> int:
    """Publish ``messages`` (topic, log time ns, data) paced by ``rate``; returns 0."""
    from rosgraph_msgs.msg import Clock
    from ..ros.block_node import ros_time
    pubs = {c.topic: node.create_publisher(_message_class(c.msgtype), c.topic, _qos_for(c))
            for c in conns}
    clock_pub = node.create_publisher(Clock, '/clock', 10) if clock else None
    deadline = time.monotonic() + wait
    while wait > 0 and time.monotonic() < deadline and not all(
            p.get_subscription_count() > 0 for p in pubs.values()):
        executor.spin_once(timeout_sec=0.05)
    count = 0
    while True:
        t0_bag = messages[0][1]
        t0_wall = time.perf_counter()
        for topic, t_ns, data in messages:
            delay = t0_wall + (t_ns - t0_bag) * 1e-9 / rate - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            if clock_pub is not None:
                clock_pub.publish(Clock(clock=ros_time(t_ns)))
            pubs[topic].publish(data)
            count += 1
        if not loop:
            break
    # let reliable, transient-local deliveries finish before the publishers go away
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    progress(f'replayed {count} messages on {len(pubs)} topics from {bag}')
    return 0
