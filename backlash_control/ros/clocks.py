"""Timers for a node's housekeeping."""
from __future__ import annotations

from typing import Callable

from rclpy.clock import Clock, ClockType
from rclpy.node import Node


def steady_timer(node: Node, period_s: float, callback: Callable):
    """A timer on the steady clock: housekeeping (diagnostics, polls) keeps its pace whether or
    not the node takes its time from /clock (``use_sim_time``), which stands still between runs."""
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))
