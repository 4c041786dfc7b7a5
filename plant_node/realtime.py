"""The wall-clock side of the bridge: period deadlines, real-time scheduling, timing statistics.

Plain Python (no ROS): :class:`PeriodClock` sleeps to each deadline k*Tc after the start and
records when each period began and how long its work took; :class:`PeriodTiming` turns that into
the figures ``testbench_status`` and the bench report (achieved rate, jitter, missed deadlines);
:class:`CommandAge` counts how many periods old the torque applied each period is (what the
lockstep twin assumes: one); :class:`Watchdog` checks the command age on a thread of its own;
:class:`FreezeGuard` ends a process that stopped altogether.
"""
from __future__ import annotations

import faulthandler
import math
import os
import threading
import time

from backlash_control.ros.affinity import move_threads

from .histograms import DurationHistogram, Histogram, RunLengths, sorted_quantile


def isolate_on_cpu(cpu: int) -> str | None:
    """The calling thread on ``cpu`` alone: every other thread of this process moved to the other
    CPUs it may use (threads started later by them inherit that). -1: leave it. The reason if
    refused."""
    if cpu < 0:
        return None
    allowed = os.sched_getaffinity(0)
    if cpu not in allowed:
        return f'this process may run on CPUs {sorted(allowed)} only'
    if allowed - {cpu}:
        move_threads(allowed - {cpu}, but=threading.get_native_id())
    os.sched_setaffinity(0, {cpu})
    return None


def set_fifo_priority(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for the calling thread (0: leave it); the reason if refused."""
    if not priority:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return str(exc)
    return None


def sleep_until(deadline: float) -> None:
    """Sleep until ``deadline`` (``time.perf_counter``): the wait of a loop thread of its own."""
    delay = deadline - time.perf_counter()
    if delay > 0:
        time.sleep(delay)


def apply_levers(priority: int, cpu: int) -> dict:
    """The calling thread (the loop) at SCHED_FIFO ``priority`` (0: off) and on CPU ``cpu`` alone
    (-1: off): what was asked and what the system refused (the reason), as the run reports it."""
    refused = {name: reason for name, reason in (('sched_fifo', set_fifo_priority(priority)),
                                                 ('loop_cpu', isolate_on_cpu(cpu))) if reason}
    return {'sched_fifo_priority': priority, 'loop_cpu': cpu, 'refused': refused}


class PeriodClock:
    """Deadlines ``t0 + k * period`` from the moment it is made, on ``time.perf_counter``.

    ``idle(deadline)`` is what the loop does until a deadline: sleep (a loop thread of its own), or
    run the process's executor (the loop that owns the period and runs the chain itself).

    ``skip_missed``: a period begun more than one period late moves the schedule on to now, the
    periods missed are skipped and counted (``skipped_periods``), never run back to back — as
    ros2_control's loop does. A loop that owns the executor must: catching up, it would publish
    sample after sample and leave the chain no time to answer any."""

    def __init__(self, period: float, idle=sleep_until, skip_missed: bool = False):
        self.period = float(period)
        self._idle = idle
        self._skip = skip_missed
        self.skipped = 0
        self.t0 = time.perf_counter()
        self.restart()

    def wait(self, k: int) -> float:
        """Sleep until the deadline of period ``k``; returns the time the period began."""
        deadline = self.deadline(k)
        self._idle(deadline)
        now = time.perf_counter()
        if self._skip and now - deadline > self.period:
            missed = int((now - deadline) / self.period)
            self.skipped += missed
            self.t0 += missed * self.period
            deadline += missed * self.period
        timing = self.timing
        if timing.last_tick is not None:
            timing.periods.add(now - timing.last_tick)
        else:
            timing.first_tick = now
        timing.last_tick = now
        timing.ticks += 1
        late = max(0.0, now - deadline)
        timing.lateness.add(late)
        if late > self.period:
            timing.missed += 1
        return now

    def deadline(self, k: int) -> float:
        """When period ``k`` is due (``time.perf_counter``)."""
        return self.t0 + k * self.period

    def done(self, began: float) -> None:
        """The work of the period that began at ``began`` is finished."""
        self.timing.work.add(time.perf_counter() - began)

    def restart(self) -> None:
        """The figures start afresh (the run after its preflight), on the same schedule."""
        self.timing = PeriodTiming()
        self.skipped = 0

    def summary(self) -> dict:
        summary = self.timing.summary(self.period)
        return {**summary, 'skipped_periods': self.skipped} if self._skip and summary else summary


class PeriodTiming:
    """A wall-clock run's period figures as they accumulate, in bounded memory (histograms):
    when each period began, how late, how long its work took."""

    __slots__ = ('ticks', 'first_tick', 'last_tick', 'periods', 'lateness', 'work', 'missed')

    def __init__(self):
        self.ticks = 0
        self.missed = 0
        self.first_tick: float | None = None
        self.last_tick: float | None = None
        self.periods = DurationHistogram()
        self.lateness = DurationHistogram()
        self.work = DurationHistogram()

    @property
    def span_s(self) -> float:
        """Seconds from the first tick to the last (0 before the first)."""
        if self.first_tick is None or self.last_tick is None:
            return 0.0
        return self.last_tick - self.first_tick

    def summary(self, period: float) -> dict:
        """Achieved period and jitter (p50/p99/max, s), missed deadlines, and the time one
        period's work (sample out, command in) took (p50/p99, s)."""
        if self.ticks < 2:
            return {}
        periods, late, busy = self.periods, self.lateness, self.work
        span = self.span_s
        return {'period_target_s': period, 'period_p50_s': periods.quantile(0.5),
                'period_p99_s': periods.quantile(0.99), 'period_max_s': periods.max,
                'jitter_p50_s': late.quantile(0.5), 'jitter_p99_s': late.quantile(0.99),
                'jitter_max_s': late.max,
                'achieved_rate_hz': (self.ticks - 1) / span, 'periods': self.ticks,
                'missed_deadlines': self.missed,
                'mean_period_s': span / (self.ticks - 1),
                'work_p50_s': busy.quantile(0.5) if busy.n else math.nan,
                'work_p99_s': busy.quantile(0.99) if busy.n else math.nan}


class CommandAge:
    """How old, in periods, the torque applied each period is: the step it is applied in minus
    the step of the sample the controllers computed it from (each command carries that sample's
    stamp). A drive's loop, and the lockstep twin with ``command_delay_periods: 1``, apply each
    command one period after its sample: age 1 in every period. A period without a fresh command
    holds the last one, one period older; a chain that falls behind applies fresh but old
    commands. Fresh-command counts alone do not show the latter.

    ``remember`` samples are kept to look a command's stamp up (older ones count as unknown).
    ``skip``: the first ages left out of the quantiles (a preflight's warm-up). Memory is bounded
    whatever the run's length: the quantiles from a histogram, every period's age run-length
    encoded as it comes.
    """

    def __init__(self, remember: int = 10_000, skip: int = 0):
        self._steps: dict[int, int] = {}       # stamp -> step, oldest first (insertion order)
        self._remember = remember
        self._source: int | None = None        # the sample the applied torque was computed from
        self._skip = skip
        self._runs = RunLengths()              # every period's age
        self.histogram = Histogram()           # of the ages after the first ``skip``
        self._first: int | None = None         # the period of the first age
        self.unknown = 0                       # fresh commands for no sample of this run
        self._sample_runs = RunLengths()       # per sample: periods older than its period
        self._stale = 0

    @property
    def ages(self) -> list[int]:
        """Every period's age, in order (a test's look at a short run)."""
        return self._runs.values()

    def sampled(self, stamp_ns: int, step: int, sample_age: int = 0) -> None:
        """Sample ``step`` went out stamped ``stamp_ns``, ``sample_age`` periods older than its
        period (a drive that had not answered the last SYNCs yet)."""
        self._sample_runs.add(sample_age)
        if sample_age:
            self._stale += 1
        self._steps[stamp_ns] = step
        if len(self._steps) > self._remember:
            del self._steps[next(iter(self._steps))]

    def applied(self, step: int, stamp_ns: int | None) -> None:
        """In period ``step`` the torque applied is the command stamped ``stamp_ns`` (None:
        nothing fresh, the last one is held)."""
        if stamp_ns is not None:
            source = self._steps.get(stamp_ns)
            if source is None:
                self.unknown += 1
            self._source = source
        if self._source is not None:
            if self._first is None:
                self._first = step
            age = step - self._source
            self._runs.add(age)
            if self._skip:
                self._skip -= 1
            else:
                self.histogram.add(age)

    def summary(self) -> dict:
        """Age p50/p99/max (periods) and the fraction of periods at age 1, as the twin has it;
        and the age of every period, run-length encoded (``[[age, periods], ...]`` from the
        first period a command was applied in, ``command_age_first_period``): what delay the
        experiment ran with, kept in the bag with the run's final status."""
        ages = self.histogram
        if not ages.n:
            return {}
        return {'command_age_p50_periods': ages.quantile(0.5),
                'command_age_p99_periods': ages.quantile(0.99),
                'command_age_max_periods': ages.max,
                'command_age_one_fraction': ages.counts.get(1, 0) / ages.n,
                'commands_for_unknown_samples': self.unknown,
                'command_age_first_period': self._first,
                'command_age_runs': self._runs.runs,
                # samples the drive had not answered in time, each period's from the first sample
                'stale_samples': self._stale,
                'sample_age_runs': self._sample_runs.runs}


#: The preflight's bar: the previous sample's command in at least this fraction of its periods.
PREFLIGHT_AGE_ONE = 0.99
#: The preflight's first 1/WARM_UP_FRACTION warms the chain up and is left out of its figures.
WARM_UP_FRACTION = 4


class Preflight:
    """The zero-torque periods before a wall-clock run's step 0: how old the commands the chain
    gives are (:class:`CommandAge`), and how long a period takes from its start to the command
    for its sample (the chain's answer time; its p99 bounds the rate this machine holds at age
    1). ``periods``: how many (0: no preflight)."""

    def __init__(self, periods: int):
        self.periods = periods
        # the first quarter warms the chain up (first callbacks, caches, allocations), which the
        # run is spared: the figures are of the rest, what the run will meet
        self.age = CommandAge(skip=periods // WARM_UP_FRACTION)
        self._began: dict[int, float] = {}     # sample stamp (ns) -> its period's start
        self.answer_times: list[float] = []

    def sent(self, stamp_ns: int, began: float) -> None:
        """The sample stamped ``stamp_ns`` went out in the period begun at ``began``."""
        self._began[stamp_ns] = began

    def answered(self, stamp_ns: int, now: float) -> None:
        """The command for the sample stamped ``stamp_ns`` arrived at ``now``."""
        began = self._began.pop(stamp_ns, None)
        if began is not None:
            self.answer_times.append(now - began)

    def summary(self, period: float, unstable_at=None, watchdog_s: float | None = None) -> dict:
        """The figures, and ``shortfall``: why the run should not be trusted to hold its rate
        (None if it should). ``unstable_at(periods)``: the start check at another delay (the
        refusal, or None), for the delay measured. ``watchdog_s``: the command watchdog's limit;
        a chain whose 99th-percentile answer is later (``cannot_hold``) would trip it if the run
        met what the preflight met (a 10 kHz file on a CiA 402 bench), said in one line with the
        rate held and the profile to use. Said, not refused (``preflight_strict`` refuses): a
        preflight on a loaded machine can meet a chain still warming up that the run never
        meets."""
        warm = self.periods // WARM_UP_FRACTION     # the warm-up, left out (as the ages are)
        ages = self.age.histogram
        times = sorted(self.answer_times[warm:])
        fraction = ages.counts.get(1, 0) / ages.n if ages.n else 0.0
        p99 = sorted_quantile(times, 0.99) if times else None
        out = {'periods': self.periods, 'seconds': self.periods * period,
               'warm_up_periods': warm, 'age_one_fraction': fraction,
               'age_p50_periods': ages.quantile(0.5),
               'age_p99_periods': ages.quantile(0.99),
               'age_max_periods': ages.max if ages.n else None,
               'answered_samples': len(times), 'answer_p99_s': p99,
               'rate_held_hz': None if not p99 else 1.0 / p99}
        why = []
        if fraction < PREFLIGHT_AGE_ONE:
            held = (f'; the chain answered 99 % of its samples within {p99 * 1e3:.3g} ms, so this '
                    f'machine holds about {1.0 / p99:,.0f} Hz' if p99 else
                    '; the chain answered none of its samples')
            why.append(f'the previous sample\'s command in {fraction * 100:.1f} % of '
                       f'{len(ages)} periods at {1.0 / period:,.0f} Hz (at least '
                       f'{PREFLIGHT_AGE_ONE * 100:.0f} % wanted){held}')
        delay = out['age_p99_periods']
        if unstable_at is not None and delay and delay > 1:
            refusal = unstable_at(delay)
            if refusal:
                why.append(f'at the delay measured ({delay} periods, p99) {refusal}')
        out['shortfall'] = '; '.join(why) or None
        # how late the chain's commands came (p99): timed from each sample, else by their age
        late = p99 or (out['age_p99_periods'] * period if out['age_p99_periods'] else None)
        if watchdog_s is not None and late and late > watchdog_s:
            out['cannot_hold'] = (f'this machine holds about {1.0 / late:,.0f} Hz in this '
                                  f'layout, not {1.0 / period:,.0f} Hz (the chain\'s answer, '
                                  'p99, is later than the watchdog allows, which the run will '
                                  'likely trip): run at a rate it holds (config/bench.yaml: 1 '
                                  'kHz in the layout that owns the period; or --control-period)')
        return out


class FreezeGuard:
    """The last resort when the whole bridge process stops: a native call that never returns
    while it holds the GIL (a lock-order deadlock inside the middleware, a hung C extension)
    stops every Python thread, :class:`Watchdog`'s too. faulthandler's timer is a native thread
    that needs no GIL: unless the loop re-arms it (:meth:`alive`) within ``timeout_s``, it writes
    every thread's traceback to stderr (the node's log) and exits the process, so the run fails
    saying where it hung and the drive loses its bridge (SYNC and heartbeat stop: a drive's own
    reaction takes the torque off; the emulated drive exits). ``timeout_s`` 0: off."""

    def __init__(self, timeout_s: float, rearm_every_s: float = 0.1):
        self.timeout_s = float(timeout_s)
        self._every = min(rearm_every_s, self.timeout_s / 4)
        self._armed = -math.inf

    def alive(self, now: float) -> None:
        """The loop is alive at ``now`` (``time.perf_counter``); cheap when called each period."""
        if self.timeout_s > 0.0 and now - self._armed >= self._every:
            faulthandler.dump_traceback_later(self.timeout_s, exit=True)
            self._armed = now

    def stop(self) -> None:
        if self.timeout_s > 0.0:
            faulthandler.cancel_dump_traceback_later()


class Watchdog:
    """A thread of its own that runs ``check(now)`` every ``period`` s, whatever the bridge's loop,
    the executor or DDS are doing; ``check`` returns True once tripped, and then ``on_trip()`` runs
    once (the bridge halts the drive there).

    Runs at SCHED_FIFO ``priority`` when given (above the loop's, so a loop that spins cannot
    starve it).
    """

    def __init__(self, period: float, check, on_trip, priority: int = 0):
        self.period = float(period)
        self._check = check
        self._on_trip = on_trip
        self._priority = priority
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='bridge_watchdog', daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        set_fifo_priority(self._priority)
        latched = False
        while not self._stop.wait(self.period):
            tripped = self._check(time.perf_counter())
            if tripped and not latched:
                self._on_trip()
            latched = tripped          # a reset re-arms it
