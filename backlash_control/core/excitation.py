"""Identification experiments: the torque and speed signals that excite the bench.

Three kinds, each riding on the scenario's speed bias (``scenario.speed_reference``) and load
torque (``scenario.disturbance_torque``, the preload that keeps the gear in contact on a bench
without friction):

``chirp``
    A logarithmic torque sweep from ``frequency_low`` to ``frequency_high`` (Hz) over the first
    90 % of the excitation window, amplitude ``torque_amplitude`` (N*m), added to the controllers'
    command by the bridge (a drive's torque offset); the last 10 % are quiet, so that the ringing
    of the modes dies out inside the window and its transform holds the whole response. Gives the
    frequency response around the resonances.
``prbs``
    A maximum-length pseudo-random binary sequence of +/- ``torque_amplitude``, bit time about
    1/(2.5 ``frequency_high``), one period at least 1/``frequency_low`` long, repeated.
``reversal``
    A triangle of +/- ``speed_amplitude`` (rad/s) and period ``reversal_period`` (s) on the speed
    reference: the acceleration, and with it the torque through the gear, reverses twice a period,
    so the gear crosses its backlash slowly.

Every signal is a function of the step index only, so the bridge, the offline simulation and the
identification (which regenerates the excitation from the recorded parameters) agree exactly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..errors import ConfigError
from .timebase import step_count, step_index

EXCITATION_KINDS = ('none', 'chirp', 'prbs', 'reversal')


@dataclass(frozen=True)
class Excitation:
    """One experiment's excitation over steps ``start_step`` .. ``end_step - 1`` (period
    ``period``).

    Parameters are in SI units except the frequencies, in Hz as on a signal generator.
    """

    kind: str
    period: float
    start_step: int
    end_step: int
    torque_amplitude: float = 0.0
    frequency_low: float = 1.0
    frequency_high: float = 100.0
    speed_amplitude: float = 0.0
    reversal_period: float = 1.0
    #: kind prbs: the maximum-length sequence (+-1) and the steps each of its bits lasts
    _prbs: tuple[float, ...] = field(init=False, repr=False, compare=False, default=())
    _prbs_bit: int = field(init=False, repr=False, compare=False, default=1)

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> 'Excitation':
        """From validated ``plant`` parameters (``scenario.excitation.*``)."""
        Tc = p['control_period']
        return cls(p['scenario.excitation.kind'], Tc,
                   step_index(p['scenario.excitation.start'], Tc),
                   step_count(p['scenario.duration'], Tc),
                   p['scenario.excitation.torque_amplitude'],
                   p['scenario.excitation.frequency_low'],
                   p['scenario.excitation.frequency_high'],
                   p['scenario.excitation.speed_amplitude'],
                   p['scenario.excitation.reversal_period'])

    def __post_init__(self):
        if self.kind not in EXCITATION_KINDS:
            raise ConfigError(f'excitation kind must be one of {", ".join(EXCITATION_KINDS)}, '
                              f'got {self.kind!r}')
        if self.kind == 'prbs':
            bit = max(1, round(1.0 / (2.5 * self.frequency_high * self.period)))
            needed = 1.0 / (self.frequency_low * self.period * bit)
            order = max(3, min(20, math.ceil(math.log2(needed + 1.0))))
            from scipy.signal import max_len_seq  # lazily: every node imports this module
            seq = max_len_seq(order)[0].astype(float) * 2.0 - 1.0
            object.__setattr__(self, '_prbs', tuple(seq.tolist()))
            object.__setattr__(self, '_prbs_bit', bit)

    @property
    def window_s(self) -> float:
        """Length of the excitation window (s)."""
        return max(0, self.end_step - self.start_step) * self.period

    #: Fraction of a chirp's window left quiet at its end.
    CHIRP_TAIL = 0.1

    @property
    def sweep_s(self) -> float:
        """Length of the chirp's sweep (s): the window less its quiet tail."""
        return self.window_s * (1.0 - self.CHIRP_TAIL)

    @property
    def prbs_period_steps(self) -> int:
        """Steps in one PRBS period (kind ``prbs`` only)."""
        return len(self._prbs) * self._prbs_bit

    def torque(self, k: int) -> float:
        """Torque (N*m) the bridge adds to the command applied over period k."""
        j = k - self.start_step
        if j < 0 or k >= self.end_step:
            return 0.0
        if self.kind == 'chirp':
            t = j * self.period
            if t >= self.sweep_s:
                return 0.0
            return self.torque_amplitude * math.sin(self._chirp_phase(t))
        if self.kind == 'prbs':
            bit = (j // self._prbs_bit) % len(self._prbs)
            return self.torque_amplitude * float(self._prbs[bit])
        return 0.0

    def torque_array(self, stop: int, start: int = 0) -> np.ndarray:
        """:meth:`torque` for k = start .. stop - 1."""
        return np.array([self.torque(k) for k in range(start, stop)])

    def speed_offset(self, k: int) -> float:
        """Speed (rad/s) added to the speed reference at step k (kind ``reversal``)."""
        j = k - self.start_step
        if self.kind != 'reversal' or j < 0 or k >= self.end_step:
            return 0.0
        # A triangle that starts at zero going up: 0 -> +A -> -A -> 0 over one period.
        phase = (j * self.period / self.reversal_period + 0.25) % 1.0
        return self.speed_amplitude * (1.0 - 4.0 * abs(phase - 0.5))

    def _chirp_phase(self, t: float) -> float:
        f0, f1, T = self.frequency_low, self.frequency_high, self.sweep_s
        rate = math.log(f1 / f0) / T
        return 2.0 * math.pi * f0 * (math.exp(rate * t) - 1.0) / rate
