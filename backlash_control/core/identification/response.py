"""The measured frequency response of an excitation run: DFT ratios over the excitation window,
on the bins the excitation carries."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import IdentificationError
from ..excitation import Excitation
from ..linear import IDEAL_CHAIN, MeasurementChain
from ..loop import Trajectory
from .estimates import MIN_INPUT_FRACTION


@dataclass
class FrequencyResponse:
    """Measured responses at ``frequency_hz``: motor wm/Tm and load wl/Tm (rad/s per N*m)."""

    frequency_hz: np.ndarray
    motor: np.ndarray
    load: np.ndarray
    period: float
    source: str = ''
    #: what lies between the bench's model and these signals (the run's sensors, current loop)
    chain: MeasurementChain = IDEAL_CHAIN
    #: standard deviation of ``motor`` and ``load`` per bin, from the spread over the periods of a
    #: periodic excitation (None for a chirp: one realisation, no spread to measure)
    motor_std: np.ndarray | None = None
    load_std: np.ndarray | None = None

    @property
    def band_hz(self) -> tuple[float, float]:
        return float(self.frequency_hz[0]), float(self.frequency_hz[-1])


def excitation_window(excitation: Excitation, steps: int) -> tuple[int, int]:
    """Steps [first, last) of a run used for identification.

    A chirp is used whole (it starts slowly from the settled bias). A PRBS window drops its first
    period, the transient, and is cut to whole periods, so its transform has no leakage.
    """
    first = excitation.start_step
    last = min(excitation.end_step, steps - 1)      # Tm over period k is the effort at k + 1
    if excitation.kind == 'prbs':                   # the first period is the transient
        n = excitation.prbs_period_steps
        first += n
        last = first + n * ((last - first) // n)
    return first, last


def _excited_ratios(excitation: Excitation, first: int, u: np.ndarray, outputs, source: str):
    """(frequency_hz, [Y/U for each output]) on the bins the excitation carries.

    The excitation itself (regenerated from the recorded parameters) says which bins carry it:
    within its band, above :data:`MIN_INPUT_FRACTION` of its median level, and for a PRBS only
    the harmonics of its period. ``u`` and every output cover steps ``first`` .. ``first + n``.
    """
    n = len(u)
    r = excitation.torque_array(first + n, first)
    U, R = np.fft.rfft(u - np.mean(u)), np.fft.rfft(r - np.mean(r))
    f = np.fft.rfftfreq(n, excitation.period)
    in_band = (f >= excitation.frequency_low) & (f <= excitation.frequency_high)
    if not np.any(in_band):
        raise IdentificationError(f'{source}: no frequency of the excited band '
                                  f'{excitation.frequency_low:g}-{excitation.frequency_high:g} Hz '
                                  f'is '
                                  f'resolved by a {n * excitation.period:.3g} s window')
    level = float(np.median(np.abs(R[in_band])))
    use = in_band & (np.abs(R) > MIN_INPUT_FRACTION * level) & (np.abs(U) > 0)
    if excitation.kind == 'prbs':
        use &= (np.arange(len(f)) % (n // excitation.prbs_period_steps) == 0)
    if not level > 0 or np.count_nonzero(use) < 8:
        raise IdentificationError(f'{source}: the run carries no excitation '
                                  f'(torque_amplitude {excitation.torque_amplitude:g} N*m)')
    return f[use], [np.fft.rfft(y - np.mean(y))[use] / U[use] for y in outputs]


def _window(traj: Trajectory, excitation: Excitation, source: str) -> tuple[int, int]:
    """The excitation window of a chirp or PRBS run, long enough for a transform."""
    if excitation.kind not in ('chirp', 'prbs'):
        raise IdentificationError(f'{source}: a {excitation.kind!r} run has no frequency response')
    first, last = excitation_window(excitation, traj.steps)
    if last - first < 64:
        raise IdentificationError(f'{source}: the excitation window holds {max(last - first, 0)} '
                                  'steps; record a longer run')
    return first, last


def measured_response(traj: Trajectory, excitation: Excitation, source: str = '',
                      chain: MeasurementChain = IDEAL_CHAIN) -> FrequencyResponse:
    """wm/Tm and wl/Tm from a chirp or PRBS run, over the excited band.

    Raises :class:`IdentificationError` naming ``source`` when the run has no usable excitation.
    """
    first, last = _window(traj, excitation, source)
    u = traj['applied_torque_prev'][first + 1:last + 1]
    ym = traj['omega_motor'][first:last]
    yl = traj['omega_load'][first:last]
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(ym)) and np.all(np.isfinite(yl))):
        raise IdentificationError(f'{source}: non-finite samples in the excitation window')
    f, (motor, load) = _excited_ratios(excitation, first, u, (ym, yl), source)
    spread = _period_spread(excitation, f, u, (ym, yl)) if excitation.kind == 'prbs' else None
    return FrequencyResponse(f, motor, load, excitation.period, source, chain,
                             *(spread or (None, None)))


#: A periodic excitation's noise is measured from this many whole periods on.
MIN_PERIODS = 4


def _period_spread(excitation: Excitation, f: np.ndarray, u: np.ndarray, outputs):
    """Standard deviation of each ratio of :func:`_excited_ratios` (at frequencies ``f``) from
    its spread over the excitation's periods: each period alone gives the ratio at the same
    harmonics; the whole window's ratio is their mean, its variance theirs over the number of
    periods (the noise is measured, not assumed). None with fewer than :data:`MIN_PERIODS`."""
    n = excitation.prbs_period_steps
    periods = len(u) // n
    if periods < MIN_PERIODS:
        return None
    k = np.rint(f * n * excitation.period).astype(int)       # the harmonics in one period
    rows = []
    for p in range(periods):
        part = slice(p * n, (p + 1) * n)
        U = np.fft.rfft(u[part] - np.mean(u[part]))[k]
        rows.append([np.fft.rfft(y[part] - np.mean(y[part]))[k] / U for y in outputs])
    per = np.array(rows)                      # (period, output, bin)
    return tuple(np.sqrt(np.sum(np.abs(per - per.mean(axis=0)) ** 2, axis=0) / (periods - 1)
                         / periods))


def contact_loss(traj: Trajectory, excitation: Excitation) -> float | None:
    """Fraction of the excitation window with the gear out of contact (zero mesh torque), or
    None where the bench does not measure the gear torque (a drive)."""
    first, last = excitation_window(excitation, traj.steps)
    tg = traj['gear_torque'][first:last]
    if len(tg) == 0 or not np.all(np.isfinite(tg)):
        return None
    return float(np.mean(tg == 0.0))


def compensated_E(traj: Trajectory, excitation: Excitation, Kpf: float, Kb: float, J_1: float,
                  source: str = '') -> tuple[np.ndarray, np.ndarray]:
    """Fig. 7 measured: (frequency_hz, E) with E(jw) = (Jmn + Jgn) jw wm/Tm* of the compensated
    motor, from a chirp or PRBS run of the whole loop (lockstep, so Tm* is recorded per step).

    The excitation r enters at the drive beside the compensator's output, so the motor, the
    observer and the compensator all see v = (1 - Kpf Kb) Tm* + r (the estimate acts on the sum).
    wm/v is then the DFT ratio on the excited bins, whatever the PID feeds back, and
    wm/Tm* = (1 - Kpf Kb) wm/v. ``Kb``, ``J_1``: the design model's (Jgn/(Jmn + Jgn), Jmn + Jgn).
    """
    first, last = _window(traj, excitation, source)
    tm_star = traj['torque_reference'][first:last]
    wm = traj['omega_motor'][first:last]
    if not (np.all(np.isfinite(tm_star)) and np.all(np.isfinite(wm))):
        raise IdentificationError(f'{source}: E needs the torque reference of every step: a '
                                  'lockstep run (backend sim, or cia402 with can.lockstep)')
    v = (1.0 - Kpf * Kb) * tm_star + excitation.torque_array(last, first)
    f, (wm_over_v,) = _excited_ratios(excitation, first, v, (wm,), source)
    return f, J_1 * 2j * np.pi * f * (1.0 - Kpf * Kb) * wm_over_v
