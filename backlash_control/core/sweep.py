"""Parameter sweeps on the bench: the values to run and the table of what each run measured.

``backlash-testbench sweep`` runs one recorded experiment per value (the runs themselves are the
launcher's); this module only parses the values and gathers the results, so that it can be tested
and reused without ROS.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

from ..errors import ConfigError

#: The most values one sweep runs (each is a recorded run of seconds): a bigger grid is refused
#: before anything is allocated.
MAX_VALUES = 1000

#: Metrics drawn in the sweep's plot: the backlash and the shaft sides of the trade-off.
TRADEOFF_METRICS = ('backlash_vib_speed', 'backlash_vib_torque', 'shaft_vib')


def parse_values(text: str) -> list[float]:
    """``START:STOP:STEP`` (STOP included when the steps land on it) or ``A,B,C``."""
    try:
        if ':' in text:
            parts = [float(v) for v in text.split(':')]
            if len(parts) != 3:
                raise ValueError
            start, stop, step = parts
            if not step > 0 or stop < start or not all(map(math.isfinite, parts)):
                raise ValueError
            n = int(math.floor((stop - start) / step + 1e-9)) + 1
            values = [] if n > MAX_VALUES else [round(start + i * step, 12) for i in range(n)]
        else:
            values = [float(v) for v in text.split(',') if v.strip()]
            n = len(values)
    except ValueError:
        raise ConfigError(f'--values {text!r}: expected START:STOP:STEP with STEP > 0 and '
                          'STOP >= START (for example 0:1:0.05), or a list like 0.2,0.5,0.74') \
            from None
    if n > MAX_VALUES:
        raise ConfigError(f'--values {text!r}: {n:.6g} values; a sweep runs at most '
                          f'{MAX_VALUES} (a larger STEP, or several sweeps)')
    if not values or not all(map(math.isfinite, values)):
        raise ConfigError(f'--values {text!r}: no finite value to run')
    return values


def sweep_table(values: Sequence[float], entries: Sequence[dict]) -> dict[str, Any]:
    """The measured trade-off: each metric of :data:`TRADEOFF_METRICS` against the values."""
    table: dict[str, Any] = {'values': [float(v) for v in values]}
    for key in TRADEOFF_METRICS:
        table[key] = [e['metrics'].get(key) for e in entries]
    return table


def measured_index(table: dict[str, Any], reference: int = 0) -> list[float | None]:
    """The measured counterpart of Z (eq. 14): backlash vibration times shaft vibration, each
    relative to the run ``reference`` (the first value).

    Z = Ep / ((Jmn + Jgn) wr Fr) multiplies the backlash side (the peak Ep) by the inverse of the
    shaft side (Fr, how much the shaft torque still reaches the speed loop). On the bench the
    motor-speed vibration above the backlash band measures the first and the load-speed vibration
    around wr grows as Fr falls, so their product is the bench's index. None where a run has no
    value.
    """
    b, s = table['backlash_vib_speed'], table['shaft_vib']
    b0, s0 = b[reference], s[reference]
    if not b0 or not s0:
        return [None] * len(b)
    return [None if bi is None or si is None else (bi / b0) * (si / s0) for bi, si in zip(b, s)]
