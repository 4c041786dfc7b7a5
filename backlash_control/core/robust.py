"""Robust Kpf: the population's measured trade-off, Kpf by Kpf, and the choice that holds for it.

Each bench i ran at each Kpf_j; ``metrics[i][j]`` is that run's metrics (None: it diverged). Per
Kpf this module gives the median, the 95th percentile and the worst bench of backlash vibration,
shaft vibration and overshoot, the share of benches that went unstable (diverged) or saturated, and
the measured index (backlash x shaft vibration, the bench's Z; :func:`~.sweep.measured_index`) of
every bench, normalised by the *nominal* bench at the grid's first value so that benches compare on
one scale. The robust Kpf is the grid value with the smallest 95th percentile of that index: the
Kpf that is good on 95 % of the benches, not only on the nominal one. A diverged run counts as an
infinitely bad one, so a Kpf that loses more than 5 % of the benches cannot be chosen.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

#: Benches per chunk (one task) unless told: the batch holds chunk x Kpf grid columns, and a
#: finished chunk is kept on Ctrl-C.
DEFAULT_CHUNK = 25
#: The metrics the study summarises (the trade-off's two sides and the tracking).
ROBUST_METRICS = ('backlash_vib_speed', 'shaft_vib', 'overshoot_pct', 'measured_index')
#: The quantiles reported per Kpf (the worst bench is the maximum).
QUANTILES = {'median': 50.0, 'p95': 95.0}
#: A run saturates when its command sat at the torque limit for more than this share of steps.
SATURATED_FRACTION = 0.0


def _value(m: dict | None, key: str) -> float:
    v = None if m is None else m.get(key)
    return math.inf if v is None else float(v)


def index_matrix(metrics: Sequence[Sequence[dict | None]], nominal: Sequence[dict | None]) \
        -> np.ndarray:
    """(benches, Kpf) of backlash_vib_speed x shaft_vib relative to the nominal bench's first
    run; inf where a run diverged."""
    b0, s0 = _value(nominal[0], 'backlash_vib_speed'), _value(nominal[0], 'shaft_vib')
    if not (0.0 < b0 < math.inf and 0.0 < s0 < math.inf):
        raise ValueError('the nominal bench has no finite vibration at the first Kpf: no scale '
                         'for the index (start the grid at a stable Kpf)')
    b = np.array([[_value(m, 'backlash_vib_speed') for m in row] for row in metrics])
    s = np.array([[_value(m, 'shaft_vib') for m in row] for row in metrics])
    return (b / b0) * (s / s0)


def summarise(values: Sequence[float], metrics: Sequence[Sequence[dict | None]],
              nominal: Sequence[dict | None],
              margins: Sequence[float] | None = None) -> dict[str, Any]:
    """Quantiles per Kpf, shares unstable and saturated, and the robust choice.

    With ``margins`` (eq. 19's Kd margin m) the runs of a bench are every (m, Kpf) pair, margin
    by margin: column j is margin ``j // len(values)``, Kpf ``values[j % len(values)]``; the
    table's ``values`` and ``Kd_margin`` give each column's pair, and the robust choice is a pair.
    """
    values = [float(v) for v in values]
    n = len(metrics)
    table: dict[str, Any] = {'values': values, 'benches': n}
    if margins is not None:
        table['Kd_margin'] = [float(m) for m in margins for _ in values]
        table['values'] = values = values * len(margins)
    index = index_matrix(metrics, nominal)
    for key in ROBUST_METRICS:
        x = index if key == 'measured_index' else np.array(
            [[_value(m, key) for m in row] for row in metrics])
        stats = {q: _finite(_percentile(x, p)) for q, p in QUANTILES.items()}
        stats['worst'] = _finite(np.max(x, axis=0))
        table[key] = stats
    table['unstable_fraction'] = [sum(row[j] is None for row in metrics) / n
                                  for j in range(len(values))]
    table['saturated_fraction'] = [
        sum(m is not None and (m['saturation_fraction'] or 0.0) > SATURATED_FRACTION
            for m in (row[j] for row in metrics)) / n for j in range(len(values))]
    p95 = _percentile(index, QUANTILES['p95'])
    best = int(np.argmin(p95)) if np.any(np.isfinite(p95)) else None
    table['robust_Kpf'] = None if best is None else values[best]
    if margins is not None:
        table['robust_Kd_margin'] = None if best is None else table['Kd_margin'][best]
    nominal_index = index_matrix([nominal], nominal)[0]
    table['nominal_measured_index'] = _finite(nominal_index)
    nominal_best = int(np.argmin(nominal_index)) if np.any(np.isfinite(nominal_index)) else None
    table['nominal_measured_Kpf'] = None if nominal_best is None else values[nominal_best]
    if margins is not None:
        table['nominal_measured_Kd_margin'] = (None if nominal_best is None
                                               else table['Kd_margin'][nominal_best])
    return table


def _percentile(x: np.ndarray, p: float) -> np.ndarray:
    """Per column; between an infinite (diverged) and any run it is infinite (not NaN)."""
    with np.errstate(invalid='ignore'):
        return np.nan_to_num(np.percentile(x, p, axis=0), nan=math.inf)


def _finite(x: np.ndarray) -> list[float | None]:
    """A list for JSON: None where a quantile is infinite (diverged runs) or undefined."""
    return [float(v) if math.isfinite(v) else None for v in np.asarray(x, dtype=float)]
