"""A tool's place on the ROS graph: the environment every run and tool uses, and a tool's own
context (one node and its executor) for the command-line tools (param, replay, identify --apply).
"""
from __future__ import annotations

import os
from contextlib import contextmanager


def isolate_environment(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a run: the user's ROS_DOMAIN_ID kept, discovery limited to this host
    unless the user chose otherwise (a demo must not talk to the rest of a LAN)."""
    env = dict(os.environ if env is None else env)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # Fast DDS's shared-memory transport: a participant killed with SIGKILL can leave the others
    # blocked in publish until its lease expires, which would freeze the bridge exactly when its
    # watchdog must act. UDP loopback costs no measurable speed here (see README).
    env.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
    return env


@contextmanager
def tool_session(node_name: str):
    """A command-line tool's own ROS context: one node and its executor, discovery kept to this
    host unless the user chose otherwise, Python's own SIGINT handling (Ctrl-C raises
    KeyboardInterrupt); everything is torn down on exit."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from ..ros.block_node import make_executor
    os.environ.update(isolate_environment())
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(node_name, context=context)
    executor = make_executor(context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
