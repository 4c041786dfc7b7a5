"""What a loop node knows of the other loop nodes' parameters, for its live stability check.

Whether a live change keeps the sampled loop stable depends on all three blocks (observer g, PID
gains, Kpf), but each node owns only its own. A :class:`LoopView` fetches the two peers' parameters
once through their standard parameter services (asynchronously: a node never blocks its executor)
and follows every later change on ``/parameter_events``, which rclpy publishes for each accepted
set. Until both peers have answered, :meth:`LoopView.current` raises: a change that cannot be
checked is refused, not waved through. The plant, where there is one, says how late its commands
are applied (a wall-clock bridge: one period); without an answer from a plant the loop is checked
as the lockstep simulation runs it (no delay).
"""
from __future__ import annotations

import array
import time
from typing import Any

from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from ..errors import ConfigError
from ..params.specs import (
    COMPENSATOR,
    CONTROLLER,
    NODE_SPECS,
    NODE_STATUS_SPECS,
    OBSERVER,
    PLANT,
    validate_node,
)
from ..params.wiring import check_loop_change, command_delay_periods
from .clocks import steady_timer
from .interfaces import PARAMETER_EVENTS, message_class

#: The nodes whose parameters the sampled loop check reads.
LOOP_NODES = (OBSERVER, CONTROLLER, COMPENSATOR)
#: What the loop check needs of the plant: how late its commands are applied.
PLANT_NAMES = ('backend', 'can.lockstep', 'command_delay_periods')
#: How a refusal for want of the peers' parameters begins (a caller may retry: it passes).
UNCHECKED = 'the sampled-loop check needs the current parameters of'
#: How often (s, wall clock) a view asks a peer that has not answered yet.
POLL_S = 0.05
#: A request unanswered this long (s) is asked again: a service the graph already shows can still
#: lose a request sent before its reply path matched (seen in CI: a view that never completed
#: refused every change of the run).
ANSWER_WAIT_S = 1.0


def plain(value: Any) -> Any:
    """rclpy parameter values as the offline validation expects them (arrays become lists)."""
    if isinstance(value, (array.array, tuple)) or hasattr(value, 'tolist'):
        return list(value.tolist() if hasattr(value, 'tolist') else value)
    return value


class LoopView:
    """The current validated parameters of the loop nodes other than ``own`` (in its namespace);
    the plant's view (``own`` the plant) has all three blocks, for the check at ``~/start``."""

    def __init__(self, node: Node, own: str, own_params: dict[str, Any]):
        self.node = node
        self.own = own
        self._own_params = own_params      # the node's live dict: updated on every accepted set
        self.peers = tuple(n for n in LOOP_NODES if n != own)
        ns = node.get_namespace().rstrip('/')
        # the plant only if there is one (and not the plant itself, whose view checks the start)
        self._asking = self.peers if own == PLANT else (*self.peers, PLANT)
        self._by_fqn = {f'{ns}/{p}': p for p in self._asking}
        self._clients = {p: AsyncParameterClient(node, f'{ns}/{p}') for p in self._asking}
        self._fetched: dict[str, dict[str, Any]] = {}
        self._events: dict[str, dict[str, Any]] = {p: {} for p in self._asking}
        self._asked: dict[str, float] = {}      # peer -> when (monotonic s) it was last asked
        self._warned = False
        # what the loop check reads: not the node's own housekeeping (diagnostics_period,
        # cpu_affinity), whose defaults validate_node fills in
        own_only = {s.name for s in NODE_STATUS_SPECS}
        self._names = {p: [s.name for s in NODE_SPECS[p] if s.name not in own_only]
                       for p in self.peers}
        self._names[PLANT] = list(PLANT_NAMES)
        node.create_subscription(message_class(PARAMETER_EVENTS.type), PARAMETER_EVENTS.topic,
                                 self._on_event, PARAMETER_EVENTS.qos.to_rclpy())
        self._timer = steady_timer(node, POLL_S, self._poll)

    def _poll(self) -> None:
        now = time.monotonic()
        for peer, client in self._clients.items():
            if peer in self._fetched:
                continue
            asked = self._asked.get(peer)
            if (asked is None or now - asked > ANSWER_WAIT_S) and client.services_are_ready():
                self._asked[peer] = now
                names = self._names[peer]
                client.get_parameters(names).add_done_callback(
                    lambda future, peer=peer, names=names: self._on_fetched(peer, names, future))
        if all(p in self._fetched for p in self._asking):
            self._timer.cancel()

    def _on_fetched(self, peer: str, names: list[str], future) -> None:
        result = future.result()
        if peer in self._fetched:                # a late answer to a request asked again
            return
        if result is None or len(result.values) != len(names):   # failed or partial: again
            self._asked.pop(peer, None)
            return
        values = {n: plain(parameter_value_to_python(v)) for n, v in zip(names, result.values)}
        # NOT_SET (None) leaves the spec's default; a change seen meanwhile is newer than the
        # reply.
        self._fetched[peer] = {**{n: v for n, v in values.items() if v is not None},
                               **self._events[peer]}
        if self.complete and self.own == CONTROLLER and not self._warned:  # one says it, not three
            try:
                self.check(self._own_params)
            except ValueError as exc:
                self._warned = True
                self.node.get_logger().warning(f'the loop as started is unstable: {exc}')

    def _on_event(self, event) -> None:
        peer = self._by_fqn.get(event.node)
        if peer is None:
            return
        for p in (*event.new_parameters, *event.changed_parameters):
            if p.name not in self._names[peer]:
                continue                         # use_sim_time and the like
            value = plain(parameter_value_to_python(p.value))
            self._events[peer][p.name] = value
            if peer in self._fetched:
                self._fetched[peer][p.name] = value

    @property
    def complete(self) -> bool:
        """True once every peer's parameters are known."""
        return all(p in self._fetched for p in self.peers)

    def current(self) -> dict[str, dict[str, Any]]:
        """Peer name -> its validated parameters; :class:`ConfigError` while one is unknown."""
        missing = [p for p in self.peers if p not in self._fetched]
        if missing:
            raise ConfigError(f'{UNCHECKED} {" and ".join(missing)}, which have not answered '
                              'yet')
        return {p: validate_node(p, self._fetched[p], source=f'{p} (live)') for p in self.peers}

    def command_delay_periods(self) -> int:
        """The plant's command delay (periods); 0 while no plant has answered."""
        plant = self._own_params if self.own == PLANT else self._fetched.get(PLANT)
        if plant is None or any(n not in plant for n in PLANT_NAMES):
            return 0
        return command_delay_periods(plant)

    def check(self, params: dict[str, Any]) -> None:
        """Raise (a ``ValueError``) if ``params`` for this node would leave the sampled loop
        unstable with the peers as they are now."""
        check_loop_change(self.own, params, self.current(), self.command_delay_periods())
