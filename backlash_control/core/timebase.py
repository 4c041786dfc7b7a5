"""The run's time base: sample k is at t_k = k Tc. One place for turning times into steps.

Every layer (simulation, nodes, launcher, reports) counts steps with these functions, so a duration
or an event time always falls on the same step everywhere.
"""
from __future__ import annotations

from typing import Any, Mapping


def step_index(time_s: float, period_s: float) -> int:
    """The step at (or nearest to) ``time_s``: round(t / Tc)."""
    return round(time_s / period_s)


def step_count(duration_s: float, period_s: float) -> int:
    """Steps in a run of ``duration_s`` (at least one)."""
    return max(1, round(duration_s / period_s))


#: The shortest control period a bench runs at (s): 1 MHz, beyond any drive's current loop.
MIN_CONTROL_PERIOD = 1.0e-6
#: The most steps one run may take (an hour at 10 kHz is 3.6e7; offline, about 3,000 steps/s).
MAX_RUN_STEPS = 50_000_000


def run_steps(plant_params: Mapping[str, Any]) -> int:
    """Steps of the run that validated ``plant`` parameters describe."""
    return step_count(plant_params['scenario.duration'], plant_params['control_period'])


def period_ns(period_s: float) -> int:
    """The control period in integer nanoseconds (stamps and log times are k * period_ns)."""
    return round(period_s * 1e9)


def update_interval(periods: int, period_s: float) -> float | None:
    """What a block's update integrates when it answers a sample ``periods`` after the one it
    answered before (a wall-clock block skips samples): None for the next sample (one period,
    the blocks' own), else ``periods`` x Tc. The nodes and the twin of a wall-clock run
    (:func:`~.loop.run_trace`) take it from here."""
    return None if periods == 1 else periods * period_s
