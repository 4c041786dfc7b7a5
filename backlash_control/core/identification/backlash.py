"""The backlash from reversal runs: plateaus of the gap coordinate on either flank."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np
from scipy.signal import savgol_filter

from ..excitation import Excitation
from ..loop import Trajectory
from ..model import PlantModel
from .estimates import MAX_RELATIVE_STD, QUANTITIES, Estimate, undetermined

#: Savitzky-Golay window for the accelerations (s): smooths encoder noise, keeps the plateaus.
DERIVATIVE_WINDOW = 5e-3


def _derivative(x: np.ndarray, period: float) -> np.ndarray:
    n = max(5, int(round(DERIVATIVE_WINDOW / period)) | 1)
    if len(x) <= n:
        return np.gradient(x, period)
    return savgol_filter(x, n, 2, deriv=1, delta=period)


@dataclass
class BacklashEstimate:
    """The reversal analysis: the gap coordinate over time and the plateaus found in it."""

    estimate: Estimate
    time: np.ndarray
    gap: np.ndarray                   # thm - thl - Ts/Ks (rad)
    plateaus: list[tuple[float, float, float]]    # (t_start, t_end, level)
    source: str = ''


def estimate_backlash(traj: Trajectory, excitation: Excitation, model: PlantModel,
                      rel_std: Mapping[str, float], source: str = '') -> BacklashEstimate:
    """Backlash dtheta from a reversal run (see the module docstring); ``model`` supplies Jm, Jl,
    Ks, Kg and Bl, ``rel_std`` their relative uncertainties."""
    first, last = excitation.start_step, min(excitation.end_step, traj.steps - 1)
    Tc = excitation.period
    sl = slice(first, last)
    t = traj['time'][sl]
    wm, wl = traj['omega_motor'][sl], traj['omega_load'][sl]
    Tm = traj['applied_torque_prev'][first + 1:last + 1]
    Td = traj['load_torque'][sl]
    if len(t) < 10 or not (np.all(np.isfinite(Tm)) and np.all(np.isfinite(wm))):
        return BacklashEstimate(undetermined('backlash', f'{source}: no usable reversal window'),
                                t, np.zeros(len(t)), [], source)
    al, am = _derivative(wl, Tc), _derivative(wm, Tc)
    Ts = model.J_load * al + model.B_load * wl + Td
    gap = traj['theta_motor'][sl] - traj['theta_load'][sl] - Ts / model.K_shaft
    Tg = savgol_filter(Tm - model.J_motor * am - model.B_motor * wm,
                       max(5, int(round(DERIVATIVE_WINDOW / Tc)) | 1), 1)
    h = 0.3 * float(np.median(np.abs(Tg)))
    side = np.where(Tg > h, 1, np.where(Tg < -h, -1, 0))
    # Runs of one contact side (hysteresis: the dead band between does not end a run).
    runs: list[list[int]] = []
    for i, s in enumerate(side):
        if s == 0:
            continue
        if runs and runs[-1][0] == s:
            runs[-1][2] = i
        else:
            runs.append([s, i, i])
    min_len = max(10, int(0.02 / Tc))
    runs = [r for r in runs if r[2] - r[1] >= min_len]
    merged: list[list[int]] = []
    for r in runs:
        if merged and merged[-1][0] == r[0]:
            merged[-1][2] = r[2]
        else:
            merged.append(r)
    plateaus, levels, torques = [], [], []
    for _, a, b in merged:
        q = (b - a) // 4            # the middle half: away from the impacts of the crossing
        mid = slice(a + q, b - q + 1)
        levels.append(float(np.median(gap[mid])))
        torques.append(float(np.median(Tg[mid])))
        plateaus.append((float(t[a + q]), float(t[b - q]), levels[-1]))
    if len(merged) < 2:
        return BacklashEstimate(undetermined(
            'backlash', f'{source}: the gear torque never reversed: raise speed_amplitude or '
            'shorten reversal_period so that it changes sign at least once'), t, gap, plateaus,
            source)
    # Each pair of neighbouring plateaus is one crossing; the mesh deflection Tg/Kg differs.
    jumps = np.array([abs(levels[i + 1] - levels[i])
                      - abs(torques[i + 1] - torques[i]) / model.K_gear
                      for i in range(len(levels) - 1)])
    twist = np.array([abs(Ts[(merged[i][1] + merged[i][2]) // 2]
                          - Ts[(merged[i + 1][1] + merged[i + 1][2]) // 2]) / model.K_shaft
                      for i in range(len(levels) - 1)])
    value = float(np.mean(jumps))
    spread = float(np.std(jumps, ddof=1) / math.sqrt(len(jumps))) if len(jumps) > 1 else 0.0
    # The twist correction is only as good as Jl and Ks.
    rel = math.hypot(rel_std.get('J_load', 0.0), rel_std.get('K_shaft', 0.0))
    std = math.hypot(spread, rel * float(np.mean(twist)))
    if len(jumps) < 2:
        std = max(std, 0.05 * value)   # one crossing: no spread to measure; claim no more than 5 %
    est = Estimate('backlash', value, std, QUANTITIES['backlash'],
                   f'{len(jumps)} crossing(s)' if value > 0 else '')
    if not value > 0 or std > MAX_RELATIVE_STD * value * 2:
        est = undetermined('backlash', f'{source}: the plateaus do not give a consistent gap '
                            f'({value:.3g} +/- {std:.2g} rad over {len(jumps)} crossings)')
    return BacklashEstimate(est, t, gap, plateaus, source)
