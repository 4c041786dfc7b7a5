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


class NewestSample:
    """The newest sample (stamp, integer ns) that any input of one node has taken: in lockstep,
    where the simulation owns time, the node's "now" (:class:`SampleSchedule`)."""

    def __init__(self) -> None:
        self.stamp: int | None = None


class SampleSchedule:
    """Which stamps (integer ns) belong to a run's schedule, for one loop input: sample k is
    stamped k Tc after the run's origin — 0 in lockstep, the bridge's start on the wall clock
    (learnt from the first sample taken: every later one is whole periods from it).

    A stamp is off the schedule when it is not a whole number of periods from the origin, when
    it is not newer than the last sample taken, before the run (lockstep: negative), or ahead by
    more than one period. Ahead of what: in lockstep, of the newest sample any input of the node
    has taken (``newest``, shared by a node's inputs, so that a sample one input never got — an
    observer that skipped a malformed one — leaves the other inputs on time); on the wall clock,
    of the system time, which the bridge's stamps come from, with ``clock_slack_ns`` more for two
    clocks that disagree a little (a slewing NTP, a bridge on another host).
    """

    def __init__(self, period_ns: int, lockstep: bool, clock_slack_ns: int = 0,
                 newest: NewestSample | None = None):
        self.period_ns = int(period_ns)
        self.lockstep = lockstep
        self.clock_slack_ns = int(clock_slack_ns)
        self.newest = newest or NewestSample()
        self.origin: int | None = 0 if lockstep else None
        self.last: int | None = None

    def refusal(self, stamp: int, now_ns: int) -> str | None:
        """Why ``stamp`` is off the schedule (a phrase: "stamped ... s: ..."), or None."""
        if self.origin is not None and (stamp - self.origin) % self.period_ns:
            return (f'{_at(stamp)}: not a whole number of periods ({self.period_ns} ns) from the '
                    f'run\'s origin ({self.origin * 1e-9:.9f} s)')
        if self.lockstep and stamp < 0:
            return f'{_at(stamp)}: before the run'
        if self.last is not None and stamp <= self.last:
            return (f'{_at(stamp)}: not newer than the sample taken last '
                    f'({self.last * 1e-9:.9f} s)')
        if self.lockstep:
            if self.newest.stamp is not None and stamp - self.newest.stamp > self.period_ns:
                return self._ahead(stamp, self.newest.stamp, self.period_ns,
                                   'the newest sample taken')
        elif stamp - now_ns > self.period_ns + self.clock_slack_ns:
            return self._ahead(stamp, now_ns, self.period_ns + self.clock_slack_ns, 'now')
        return None

    @staticmethod
    def _ahead(stamp: int, of_ns: int, limit: int, of: str) -> str:
        return (f'{_at(stamp)}: {(stamp - of_ns) * 1e-9:.6f} s ahead of {of} (at most '
                f'{limit * 1e-9:.6f} s)')

    def taken(self, stamp: int) -> None:
        """The input took the sample stamped ``stamp``."""
        if self.origin is None:
            self.origin = stamp
        self.last = stamp
        if self.newest.stamp is None or stamp > self.newest.stamp:
            self.newest.stamp = stamp


def _at(stamp: int) -> str:
    return f'stamped {stamp * 1e-9:.9f} s'
