"""The paper's five experiments (§6, Figs. 13-17) as configurations of the one testbench.

A case says what differs from the parameter file: rigid gear or backlash, Kd from CDM or adjusted
by eq. (19), and Kpf (a number, or ``'optimal'`` for Kpf* computed from the design model by eq.
15). The speed step, the load disturbance and every plant value come from the parameter file.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..core.design import optimal_Kpf
from .config import TestbenchConfig
from .specs import (
    COMPENSATOR,
    CONTROLLER,
    NODES,
    OBSERVER,
    PLANT,
    observer_bandwidth_at,
)


@dataclass(frozen=True)
class Case:
    """One experiment: what it changes, and what the paper reports for it."""

    name: str
    title: str
    rigid_gear: bool
    adjust_Kd: bool
    Kpf: float | str
    paper_says: str
    #: the loop this case starts is unstable, and that is what it shows
    #: (plant.allow_unstable_start)
    unstable_on_purpose: bool = False

    def title_at(self, Kpf: float) -> str:
        """The title with the Kpf that ran: ``Kpf = Kpf* = 0.741`` where the case uses Kpf*."""
        return self.title.replace('Kpf = Kpf*', f'Kpf = Kpf* = {Kpf:.3f}')


CASES = (
    Case('fig13', 'no backlash, CDM PID', True, False, 0.0,
         'the target response'),
    Case('fig14', 'backlash, same PID', False, False, 0.0,
         'violent vibration', unstable_on_purpose=True),
    Case('fig15', 'backlash, Kd adjusted by eq. (19)', False, True, 0.0,
         'less unstable than Fig. 14; backlash vibration not sufficiently suppressed',
         unstable_on_purpose=True),
    Case('fig16', 'backlash, Kd adjusted + compensator, Kpf = Kpf*', False, True, 'optimal',
         'backlash vibration well suppressed; some shaft vibration remains'),
    Case('fig17', 'backlash, Kd adjusted + compensator, Kpf = 0.5', False, True, 0.5,
         'backlash vibration somewhat larger than Fig. 16; shaft vibration well suppressed'),
)
CASE_NAMES = tuple(c.name for c in CASES)


def get_case(name: str) -> Case:
    """The case called ``name`` (fig13 .. fig17)."""
    for case in CASES:
        if case.name == name:
            return case
    raise KeyError(f'no scenario {name!r} (scenarios: {", ".join(CASE_NAMES)})')


def resolve_Kpf(case: Case, config: TestbenchConfig) -> float:
    """The case's Kpf: a number, or Kpf* from the design model (ideal observer, eq. 15)."""
    if case.Kpf == 'optimal':
        return optimal_Kpf(config.model).Kpf
    return float(case.Kpf)


def case_overrides(case: Case, config: TestbenchConfig) -> dict[str, dict[str, Any]]:
    """``{node: {parameter: value}}`` that turn the parameter file into this experiment."""
    plant = {'rigid_gear': case.rigid_gear}
    if case.unstable_on_purpose:
        plant['allow_unstable_start'] = True
    return {
        PLANT: plant,
        CONTROLLER: {'gains_from_design': True, 'adjust_Kd': case.adjust_Kd},
        COMPENSATOR: {'Kpf': resolve_Kpf(case, config)},
    }


def case_config(case: Case | str, config: TestbenchConfig) -> TestbenchConfig:
    """The validated configuration of one experiment."""
    case = get_case(case) if isinstance(case, str) else case
    return config.with_overrides(case_overrides(case, config))


def at_rate(config: TestbenchConfig, period: float | None = None,
            command_delay_periods: int | None = None) -> TestbenchConfig:
    """The configuration at control period ``period`` (s; every node, and the observer bandwidth
    by :func:`~.specs.observer_bandwidth_at`) and with the plant's command delay; ``None``
    leaves either as the file has it. ``--set`` applies afterwards, so a bandwidth set there wins.
    """
    overrides: dict[str, dict[str, Any]] = {}
    if period is not None:
        overrides = {n: {'control_period': period} for n in NODES}
        if not config.is_derived(OBSERVER, 'bandwidth'):
            # a bandwidth the file sets is kept where the rate allows it (one it leaves out is
            # derived again from the new period)
            overrides[OBSERVER]['bandwidth'] = observer_bandwidth_at(
                period, config.node(OBSERVER)['bandwidth'])
    if command_delay_periods is not None:
        overrides.setdefault(PLANT, {})['command_delay_periods'] = command_delay_periods
    return config.with_overrides(overrides) if overrides else config
