"""One control step, and the run it makes: the same blocks offline and inside the nodes.

One step k (t_k = k Tc), in the order the distributed run follows too:

1. the plant reports its state at t_k as its sensors measure it, and the torque Tm[k-1] it applied
   over the last period;
2. the scenario gives the speed reference w*[k], the load torque Td[k] and, in an
   identification experiment, an excitation torque that the bridge adds to the command;
3. the observer takes wm[k] and Tm[k-1] and estimates T_hat_g[k];
4. the PID computes Tm*[k] from w*[k] and wm[k];
5. the compensator pairs Tm*[k] with T_hat_g[k] into the command Tm[k];
6. the plant applies Tm[k] (plus the excitation, saturated) and Td[k] for one period; with a
   command delay of d periods (:class:`CommandDelay`, a drive's d = 1) it applies Tm[k - d].
"""
from __future__ import annotations

from array import array
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from .compensator import GearTorqueCompensator
from .excitation import Excitation
from .observer import GearTorqueObserver
from .pid import TwoDofPid
from .plant import ThreeInertiaPlant
from .timebase import step_count, step_index, update_interval


@dataclass(frozen=True)
class ScenarioSignals:
    """Speed reference, load torque and excitation as functions of the step index (exact, no
    float drift)."""

    period: float
    speed_reference: float
    reference_step: int
    disturbance_torque: float
    disturbance_step: int
    steps: int
    excitation: Excitation | None = None

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> 'ScenarioSignals':
        """From validated ``plant`` parameters (``scenario.*`` and ``control_period``)."""
        Tc = p['control_period']
        exc = Excitation.from_params(p)
        return cls(Tc, p['scenario.speed_reference'], step_index(p['scenario.reference_time'], Tc),
                   p['scenario.disturbance_torque'], step_index(p['scenario.disturbance_time'],
                                                                Tc),
                   step_count(p['scenario.duration'], Tc),
                   None if exc.kind == 'none' else exc)

    def at(self, k: int) -> tuple[float, float]:
        """(w*[k] in rad/s, Td[k] in N*m)."""
        ref = self.speed_reference if k >= self.reference_step else 0.0
        dist = self.disturbance_torque if k >= self.disturbance_step else 0.0
        if self.excitation is not None:
            ref += self.excitation.speed_offset(k)
        return ref, dist

    def torque_offset(self, k: int) -> float:
        """Excitation torque (N*m) the bridge adds to the command of period k."""
        return 0.0 if self.excitation is None else self.excitation.torque(k)


class CommandDelay:
    """The drive's command delay: the command computed from sample k is applied from sample
    k + ``periods`` on; before the first command arrives none is applied (0 N*m)."""

    def __init__(self, periods: int = 0):
        if int(periods) != periods or periods < 0:
            raise ValueError(f'command delay must be a whole number of periods >= 0, '
                             f'got {periods!r}')
        self.periods = int(periods)
        self._line: deque[float] = deque([0.0] * self.periods)

    def push(self, command: float) -> float:
        """Take the command of this sample; return the one to apply over this period."""
        if not self.periods:
            return command
        self._line.append(command)
        return self._line.popleft()


@dataclass(frozen=True)
class LoopTrace:
    """What a wall-clock run did, period by period, as recorded: ``sources[k]`` is the sample
    whose command the bridge applied in period k (-1: none yet; the age is k - sources[k]), and
    ``answered[block][k]`` whether that block (``observer``, ``controller``, ``compensator``)
    answered sample k (it skipped the others, newer ones having come). ``sample_ages[k]``: how
    many periods older than period k the sample the bridge read in it was (a drive that had not
    answered the last SYNCs yet; None: every sample fresh)."""

    sources: np.ndarray
    answered: Mapping[str, np.ndarray]
    sample_ages: np.ndarray | None = None

    @classmethod
    def from_ages(cls, steps: int, first_period: int | None, age_runs,
                  answered: Mapping[str, np.ndarray], sample_age_runs=None) -> 'LoopTrace':
        """From the bridge's run-length encoded ages (``[[age, periods], ...]`` from
        ``first_period`` on), the samples each block answered, and the run-length encoded
        sample ages (from period 0; None: every sample fresh)."""
        ages = expand_runs(age_runs)
        sources = np.full(steps, -1, dtype=np.int64)
        if first_period is not None:
            k = np.arange(first_period, min(steps, first_period + len(ages)))
            sources[k] = k - ages[:len(k)]
        sample_ages = None
        if sample_age_runs:
            sample_ages = np.zeros(steps, dtype=np.int64)
            held = expand_runs(sample_age_runs)[:steps]
            sample_ages[:len(held)] = held
        return cls(sources, {b: np.asarray(a, dtype=bool)[:steps] for b, a in answered.items()},
                   sample_ages)

    @property
    def ages(self) -> np.ndarray:
        """Periods from the sample to the period its command was applied in (-1: none yet)."""
        k = np.arange(len(self.sources))
        return np.where(self.sources >= 0, k - self.sources, -1)


def run_lengths(values) -> list[list[int]]:
    """``values`` run-length encoded: ``[[value, count], ...]`` (how the bridge records each
    period's ages; :func:`expand_runs` undoes it)."""
    runs: list[list[int]] = []
    for a in values:
        if runs and runs[-1][0] == a:
            runs[-1][1] += 1
        else:
            runs.append([a, 1])
    return runs


def expand_runs(runs) -> np.ndarray:
    """``[[value, count], ...]`` back to the values."""
    return np.repeat([a for a, _ in runs], [n for _, n in runs]).astype(np.int64)


#: Columns of a recorded run, one value per step, SI units.
COLUMNS = ('time', 'speed_reference', 'load_torque', 'theta_motor', 'omega_motor', 'theta_gear',
           'omega_gear', 'theta_load', 'omega_load', 'gear_torque', 'shaft_torque',
           'applied_torque_prev', 'gear_torque_estimate', 'torque_reference',
           'motor_torque_command')


@dataclass
class Trajectory:
    """A run: ``columns[name]`` is an array over steps k = 0 .. N-1 (see :data:`COLUMNS`)."""

    columns: dict[str, np.ndarray]
    info: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def steps(self) -> int:
        return len(self.columns['time'])


class TrajectoryRecorder:
    """Collects one row per step (the :data:`COLUMNS`' values, floats); ``finish()`` turns them
    into a :class:`Trajectory`. The rows go into one buffer of doubles, eight bytes a value (a
    list of tuples of floats takes 528 bytes a step, 1.9 GB for an hour at 1 kHz), and the
    trajectory's columns are views of it, not copies."""

    def __init__(self):
        self._values = array('d')

    def add(self, *row: float) -> None:
        self._values.extend(row)

    def finish(self, info: dict[str, Any] | None = None) -> Trajectory:
        data = np.frombuffer(self._values, dtype=float).reshape(-1, len(COLUMNS))
        self._values = array('d')        # the trajectory owns the buffer now
        return Trajectory({c: data[:, i] for i, c in enumerate(COLUMNS)}, info or {})


def run_loop(plant: ThreeInertiaPlant, observer: GearTorqueObserver, pid: TwoDofPid,
             compensator: GearTorqueCompensator, signals: ScenarioSignals,
             progress: Callable[[int, int], None] | None = None,
             command_delay_periods: int = 0) -> Trajectory:
    """Run ``signals.steps`` control steps of the four blocks in the order above."""
    Tc = signals.period
    rec = TrajectoryRecorder()
    delay = CommandDelay(command_delay_periods)
    for k in range(signals.steps):
        s = plant.measurement()
        tm_prev = plant.applied_torque
        ref, dist = signals.at(k)
        tg_hat = observer.step(s.omega_motor, tm_prev)
        tm_star = pid.update(ref, s.omega_motor)
        tm_cmd = compensator.update(tm_star, tg_hat)
        rec.add(k * Tc, ref, dist, s.theta_motor, s.omega_motor, s.theta_gear, s.omega_gear,
                s.theta_load, s.omega_load, s.gear_torque, s.shaft_torque, tm_prev, tg_hat,
                tm_star, tm_cmd)
        plant.advance(delay.push(tm_cmd) + signals.torque_offset(k), dist, Tc)
        if progress is not None:
            progress(k + 1, signals.steps)
    return rec.finish()


def run_trace(plant: ThreeInertiaPlant, observer: GearTorqueObserver, pid: TwoDofPid,
              compensator: GearTorqueCompensator, signals: ScenarioSignals, trace: LoopTrace,
              torque_limit: float) -> Trajectory:
    """The run that happened on the wall clock, replayed in lockstep: each block answers the
    samples ``trace`` says it answered (integrating the interval since the one before, as the
    nodes do), and in period k the plant gets the command of sample ``trace.sources[k]``, with
    that period's excitation and clipped at ``torque_limit`` (N*m) as the bridge applies it; a
    period without a fresh command holds the torque of the one before. A sample ``trace`` says
    was read late (``sample_ages``) is the bench as it was that many periods before (what the
    drive had answered). Columns of samples a block skipped hold NaN."""
    Tc = signals.period
    rec = TrajectoryRecorder()
    steps = min(signals.steps, len(trace.sources))
    answered = [trace.answered[b] for b in ('observer', 'controller', 'compensator')]
    last: list[int | None] = [None, None]           # the sample observer and PID answered last
    commands: dict[int, float] = {}
    applied, source = 0.0, -1

    def interval(block: int, k: int) -> float | None:
        previous, last[block] = last[block], k
        return None if previous is None else update_interval(k - previous, Tc)
    nan = float('nan')
    tg_hat = tm_star = nan
    held = trace.sample_ages
    seen: list[tuple[Any, float]] = []          # the bench's sample of each period, as read
    for k in range(steps):
        s = plant.measurement()
        tm_prev = plant.applied_torque
        if held is not None:
            seen.append((s, tm_prev))
            if held[k]:
                s, tm_prev = seen[max(0, k - int(held[k]))]
        ref, dist = signals.at(k)
        tg_k = tm_star_k = tm_k = nan
        if answered[0][k]:
            tg_hat = tg_k = observer.step(s.omega_motor, tm_prev, interval(0, k))
        if answered[1][k]:
            tm_star = tm_star_k = pid.update(ref, s.omega_motor, interval(1, k))
        if answered[2][k]:
            tm_k = commands[k] = compensator.update(tm_star, tg_hat)
        rec.add(k * Tc, ref, dist, s.theta_motor, s.omega_motor, s.theta_gear, s.omega_gear,
                s.theta_load, s.omega_load, s.gear_torque, s.shaft_torque, tm_prev, tg_k,
                tm_star_k, tm_k)
        if trace.sources[k] != source and trace.sources[k] >= 0:
            source = int(trace.sources[k])
            command = commands[source] + signals.torque_offset(k)
            applied = min(max(command, -torque_limit), torque_limit)
        plant.advance(applied, dist, Tc)
    return rec.finish()
