"""A long run measured: the resident memory of a run's processes while it runs, sampled from
``/proc`` (Linux), and its slope — what ``make soak`` prints minute by minute and what the
memory test bounds — and whether a per-minute figure drifted. No rclpy: the figures of the
bridge come from its ``/diagnostics`` counts (``periods``, ``loop_s``, ``age_known_periods``,
``age_one_periods``), which the caller hears.
"""
from __future__ import annotations

import os
import statistics
import threading
import time
from dataclasses import dataclass, field

import numpy as np


def process_tree(root: int) -> list[int]:
    """``root`` and every process descended from it, as ``/proc`` lists them now."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as f:
                # the command name may hold spaces and parentheses: the fields follow the last ')'
                ppid = int(f.read().rsplit(')', 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue                      # gone meanwhile
        children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(children.get(pid, ()))
    return out


def resident_mb(pid: int) -> float | None:
    """The resident memory of ``pid`` (MiB), None if it is gone."""
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return 0.0                            # a zombie: no memory of its own


def process_name(pid: int) -> str:
    """What ``pid`` runs: its executable's name (a Python entry point's script, not python)."""
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            argv = [a.decode(errors='replace') for a in f.read().split(b'\0') if a]
    except OSError:
        return '?'
    if not argv:
        return '?'
    exe = os.path.basename(argv[0])
    if exe.startswith('python') and len(argv) > 1:
        exe = os.path.basename(argv[1])
    return exe


@dataclass
class MemorySample:
    """The resident memory (MiB) of each process of the tree at ``t_s`` (s from the start)."""

    t_s: float
    by_process: dict[str, float]

    @property
    def total_mb(self) -> float:
        return sum(self.by_process.values())


@dataclass
class MemorySampler:
    """Samples the memory of ``root``'s process tree every ``every_s`` in a thread of its own,
    until :meth:`stop` or ``root`` is gone. Processes are named ``name`` (``name#2`` for a second
    of the same name), in the order they appeared."""

    root: int
    every_s: float = 1.0
    samples: list[MemorySample] = field(default_factory=list)

    def __post_init__(self):
        self._stop = threading.Event()
        self._names: dict[int, str] = {}
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name='memory_sampler', daemon=True)

    def start(self) -> MemorySampler:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _name(self, pid: int) -> str:
        if pid not in self._names:
            base = process_name(pid)
            taken = sum(1 for n in self._names.values() if n.split('#')[0] == base)
            self._names[pid] = base if not taken else f'{base}#{taken + 1}'
        return self._names[pid]

    def sample(self) -> MemorySample | None:
        """One sample now (None once ``root`` is gone)."""
        sizes = {}
        for pid in process_tree(self.root):
            mb = resident_mb(pid)
            if mb is not None:
                sizes[self._name(pid)] = mb
        if not sizes:
            return None
        s = MemorySample(time.monotonic() - self._t0, sizes)
        self.samples.append(s)
        return s

    def _run(self) -> None:
        while not self._stop.is_set() and self.sample() is not None:
            self._stop.wait(self.every_s)


def slope_mb_per_min(samples: list[MemorySample], since_s: float = 0.0,
                     until_s: float = float('inf'), process: str | None = None) -> float:
    """The least-squares slope (MiB a minute) of the total memory (or ``process``'s) over the
    samples from ``since_s`` to ``until_s``; NaN with fewer than three."""
    chosen = [s for s in samples if since_s <= s.t_s <= until_s
              and (process is None or process in s.by_process)]
    if len(chosen) < 3:
        return float('nan')
    t = np.array([s.t_s for s in chosen])
    y = np.array([s.total_mb if process is None else s.by_process[process] for s in chosen])
    return float(np.polyfit(t, y, 1)[0] * 60.0)


@dataclass(frozen=True)
class QuarterDrift:
    """How a per-minute figure moved over a long run: the mean of its first quarter of minutes
    (``first``), of its last quarter (``last``), ``drop`` = first - last, and the standard error
    of that difference from the minutes' own spread (``standard_error``; 0 with one minute a
    quarter). A drop within two standard errors is the machine's noise, not a drift."""

    first: float
    last: float
    drop: float
    standard_error: float
    minutes: int

    def drifted(self, bound: float) -> bool:
        """Whether the figure fell by more than ``bound`` and by more than its noise."""
        return self.drop > max(bound, 2.0 * self.standard_error)


def quarter_drift(values: list[float]) -> QuarterDrift:
    """:class:`QuarterDrift` of ``values`` (one a minute, two at least); the first and the last
    value when there are fewer than eight."""
    if len(values) < 2:
        raise ValueError('a drift needs two minutes at least')
    q = max(1, len(values) // 4)
    head, tail = values[:q], values[-q:]
    se = (statistics.variance(head) / q + statistics.variance(tail) / q) ** 0.5 if q > 1 else 0.0
    first, last = statistics.fmean(head), statistics.fmean(tail)
    return QuarterDrift(first, last, first - last, se, q)
