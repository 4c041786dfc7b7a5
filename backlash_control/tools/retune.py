"""Scheduled retunes: ``run --retune TIME:NODE.NAME=VALUE``, exact to the step.

The lockstep plant holds before each step with a scheduled change (``hold_steps``); there the
scheduler sets the parameters through the nodes' parameter services and waits until every accepted
change's parameter event is in the bag, and the launcher then lets the plant go on.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable

from ..core.timebase import period_ns, step_index
from ..errors import BacklashControlError
from ..params import NODES
from .processes import LaunchError

PARAMETER_EVENT_WAIT_S = 5.0


@dataclass(frozen=True)
class Retune:
    """A parameter change at a given simulation time: ``TIME:NODE.NAME=VALUE``."""

    time: float
    node: str
    name: str
    value: str

    @classmethod
    def parse(cls, text: str) -> 'Retune':
        try:
            when, rest = text.split(':', 1)
            target, value = rest.split('=', 1)
            node, name = target.split('.', 1)
            t = float(when)
        except ValueError:
            raise LaunchError(f'--retune {text!r}: expected TIME:NODE.PARAMETER=VALUE, for '
                              'example 0.2:gear_torque_compensator.Kpf=0.5') from None
        if node not in NODES:
            raise LaunchError(f'--retune {text!r}: no node {node!r} (nodes: {", ".join(NODES)})')
        if not (math.isfinite(t) and t >= 0):
            raise LaunchError(f'--retune {text!r}: the time must be >= 0 s')
        return cls(t, node, name, value)


class RetuneScheduler:
    """The run's retunes in step order, applied through parameter clients when their step comes.

    Parameters
    ----------
    retunes : sequence of Retune
    period : float
        Control period (s): a retune at time t happens before step round(t / Tc).
    progress : callable
        Receives one line per change (accepted with old -> new, or rejected with the reason).
    steps : int or None
        The run's length: a retune at or after its end is refused here, before anything runs.
    """

    def __init__(self, retunes, period: float, progress: Callable[[str], None],
                 steps: int | None = None):
        self.period = period
        self.schedule = sorted(((step_index(r.time, period), r) for r in retunes),
                               key=lambda sr: sr[0])
        late = [] if steps is None else [r for k, r in self.schedule if k >= steps]
        if late and steps is not None:
            raise LaunchError(f'--retune at {late[0].time:g} s ({late[0].node}.{late[0].name}): '
                              f'the run ends at {steps * period:g} s (step {steps}); it would '
                              'never happen')
        self.progress = progress
        self.results: list[dict[str, Any]] = []
        self._next = 0
        self._clients: dict[str, Any] = {}

    def hold_steps(self) -> list[int]:
        """Steps before which the plant must hold (step 0 needs no hold: the run has not begun)."""
        return sorted({k for k, _ in self.schedule if k > 0})

    def due(self, step: int) -> bool:
        """True if the next unapplied retune belongs to ``step``."""
        return self._next < len(self.schedule) and self.schedule[self._next][0] == step

    def apply(self, step: int, node, executor, tap, check: Callable[[], None]) -> None:
        """Every change scheduled for ``step``, set through the nodes' parameter services while
        the plant holds; waits until each accepted change's parameter event is recorded."""
        from .param_client import ParamClient
        tap.hold_step = step
        expected = tap.parameter_events
        t = step * period_ns(self.period) * 1e-9      # as the bag logs it
        while self.due(step):
            r = self.schedule[self._next][1]
            self._next += 1
            client = self._clients.get(r.node)
            if client is None:
                client = ParamClient(node, executor, r.node, check=check)
                client.wait_for_services()
                self._clients[r.node] = client
            try:
                res = client.set(r.name, r.value)
                ok, reason, old, new = res.successful, res.reason, res.old, res.new
            except BacklashControlError as exc:
                ok, reason, old, new = False, str(exc), None, None
            expected += ok
            self.results.append({'time': t, 'step': step, 'node': r.node, 'name': r.name,
                                 'value': r.value, 'successful': ok, 'reason': reason,
                                 'old': old, 'new': new})
            word = f'accepted ({old} -> {new})' if ok else f'REJECTED: {reason}'
            self.progress(f'retune at t = {t:.4f} s (step {step}): {r.node}.{r.name} = {r.value} '
                          f'{word}')
        deadline = time.monotonic() + PARAMETER_EVENT_WAIT_S
        while tap.recorder is not None and tap.parameter_events < expected \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        tap.hold_step = None
