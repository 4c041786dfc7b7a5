"""Bounded accumulators of a wall-clock run's figures: counts of integer values
(:class:`Histogram`, the command ages), fixed-bin durations (:class:`DurationHistogram`, periods
and jitter) and run-length encoded sequences (:class:`RunLengths`, every period's age for the
twin). A run of any length holds a bounded amount, never the values themselves. Plain Python.
"""
from __future__ import annotations

import math
import mmap
from array import array

import numpy as np

#: The timing histograms: 50 ns bins (the figures are printed in microseconds) up to 20 ms,
#: coarser (1 us) above, where only a stalled period goes.
TIMING_RESOLUTION_S = 5e-8
TIMING_FINE_SPAN_S = 20e-3
COARSE_RESOLUTION_S = 1e-6


class Histogram:
    """Counts of integer values (ages in periods), for quantiles in bounded memory: a run of any
    length holds one count per distinct value, never the values themselves.

    Quantiles are as :func:`sorted_quantile` of the sorted values: the value at index
    ``int(f * n)``."""

    __slots__ = ('counts', 'n', 'max')

    def __init__(self):
        self.counts: dict[int, int] = {}
        self.n = 0
        self.max = -math.inf

    def add(self, x: int) -> None:
        self.counts[x] = self.counts.get(x, 0) + 1
        self.n += 1
        if x > self.max:
            self.max = x

    def __len__(self) -> int:
        return self.n

    def quantile(self, f: float):
        """The ``f`` quantile (None when empty)."""
        return self.value_at(min(self.n - 1, int(f * self.n))) if self.n else None

    def value_at(self, index: int):
        """The ``index``-th smallest value counted (from 0)."""
        seen = 0
        for key in sorted(self.counts):
            seen += self.counts[key]
            if seen > index:
                return key
        return self.max


class DurationHistogram:
    """Counts of durations (s) in fixed bins, for quantiles in bounded memory: 50 ns bins up to
    :data:`TIMING_FINE_SPAN_S`, 1 us bins above. A list of every period's figures grew by 7 MB a
    minute at 1 kHz. The fine bins are 1.6 MB of anonymous memory, backed by the kernel only
    where touched: all of it at worst, once late periods have been spread over the 20 ms (with
    10 ns bins that worst case was 16 MB, and an hour's soak grew towards it). Quantiles as
    :func:`sorted_quantile` of the sorted values, to the bin (its middle, within 25 ns); the
    maximum exactly."""

    __slots__ = ('_map', 'fine', 'coarse', 'n', 'max')

    def __init__(self):
        bins = round(TIMING_FINE_SPAN_S / TIMING_RESOLUTION_S)
        # anonymous memory, zero until touched; a memoryview's item costs a third of numpy's;
        # 32-bit counts: a bin fills up after 24 days at 1 kHz
        self._map = mmap.mmap(-1, 4 * bins)
        self.fine = memoryview(self._map).cast('i')
        self.coarse = Histogram()           # of the coarse bins' indices
        self.n = 0
        self.max = -math.inf

    def add(self, x: float) -> None:
        k = int(x / TIMING_RESOLUTION_S)
        if k < len(self.fine):
            self.fine[k] += 1
        else:
            self.coarse.add(int(x / COARSE_RESOLUTION_S))
        self.n += 1
        if x > self.max:
            self.max = x

    def __len__(self) -> int:
        return self.n

    def quantile(self, f: float):
        """The ``f`` quantile (None when empty)."""
        if not self.n:
            return None
        index = min(self.n - 1, int(f * self.n))
        cumulative = np.cumsum(np.frombuffer(self._map, dtype=np.int32), dtype=np.int64)
        if index < cumulative[-1]:
            k = int(np.searchsorted(cumulative, index, side='right'))
            return min(self.max, (k + 0.5) * TIMING_RESOLUTION_S)
        return min(self.max, self.coarse.value_at(index - int(cumulative[-1]))
                   * COARSE_RESOLUTION_S)


class RunLengths:
    """Values run-length encoded as they come (``[[value, count], ...]``, as
    :func:`~backlash_control.core.loop.run_lengths` encodes a list): every period's age for the
    bag, in 16 bytes a change of value (two machine-integer arrays), not a Python list a
    period."""

    __slots__ = ('_values', '_counts')

    def __init__(self):
        self._values = array('q')
        self._counts = array('q')

    def add(self, value: int) -> None:
        if self._values and self._values[-1] == value:
            self._counts[-1] += 1
        else:
            self._values.append(value)
            self._counts.append(1)

    @property
    def runs(self) -> list[list[int]]:
        """``[[value, count], ...]`` (for the status's JSON)."""
        return [[v, n] for v, n in zip(self._values, self._counts)]

    def values(self) -> list[int]:
        """Every value again (a test's look at a short run)."""
        return [v for v, n in zip(self._values, self._counts) for _ in range(n)]


def sorted_quantile(xs: list, f: float):
    """The ``f`` quantile of the sorted ``xs`` (the sample at or just below it)."""
    return xs[min(len(xs) - 1, int(f * len(xs)))]
