"""What a control block accepts as a measurement: finite, and within a physical bound.

A value beyond the bound (``velocity = 1e308`` in a JointState) is not a measurement of this bench;
taken as one it would drive a block's state to infinity for good. It is rejected like NaN, with
:class:`~backlash_control.errors.InputError`, and the block's state stays as it was.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from ..errors import InputError


@dataclass(frozen=True)
class InputBounds:
    """Largest ``|speed|`` (rad/s) and ``|torque|`` (N*m) a block takes as an input."""

    speed: float = math.inf
    torque: float = math.inf

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> 'InputBounds':
        """From validated node parameters (``input_bound.*``)."""
        return cls(p['input_bound.speed'], p['input_bound.torque'])


def checked(block: str, name: str, value: float, bound: float) -> float:
    """``value`` as a float if finite and within ``bound``, else :class:`InputError`."""
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f'{block}: {name} must be finite, got {value!r}')
    if abs(value) > bound:
        raise InputError(f'{block}: {name} = {value!r} is beyond the input bound {bound:g}')
    return value
