"""The paper's claims (§3.2, §4, §6; method.md §6), checked against computed numbers.

This is the only module that knows what the paper reports. Nothing else reads it: the design and
the simulations compute their results, and here those results are compared with the paper's
statements. Qualitative statements need a threshold to be checked; each criterion says which one it
uses.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Mapping

import numpy as np

#: What the paper states numerically (text of §3.2 and §6).
PAPER_OMEGA_R = 152.0          # rad/s, "omega_r ~ 152 rad/s"
PAPER_KPF_OPT = 0.74           # "Kpf which minimizes Z becomes 0.74"

#: Thresholds that turn words into checks (our reading, stated in every criterion).
FAR_MORE = 10.0                # "violent vibration": at least 10x the target's backlash vibration
NOT_SUPPRESSED = 5.0           # "not sufficiently suppressed": still at least 5x the target's
SEVERAL_FOLD = 3.0             # "well suppressed": at least 3x below Fig. 15


@dataclass(frozen=True)
class Claim:
    """One statement of the paper, the check applied, the numbers, and the verdict."""

    id: str
    source: str
    statement: str
    criterion: str
    numbers: dict[str, Any]
    reproduced: bool

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _r(x: float) -> float:
    return float(f'{x:.6g}')


def design_claims(design: Mapping[str, Any]) -> list[Claim]:
    """Claims about the design: wr, eq. (17), Kpf*, and the trends of Ep and Fr (Fig. 9)."""
    curve = np.asarray(design['Z_curve'])
    Ep, Fr = curve[:, 1], curve[:, 2]
    return [
        Claim('omega_r', '§3.2', 'the two-inertia resonance is about 152 rad/s',
              f'|omega_r - {PAPER_OMEGA_R}| < 1 rad/s',
              {'omega_r': _r(design['omega_r'])}, abs(design['omega_r'] - PAPER_OMEGA_R) < 1.0),
        Claim('eq17', '§6', 'for Table 1, eq. (17) holds and Kd must be adjusted',
              'CDM Kd < -Jm, and the 6th-order loop with the CDM Kd is not Hurwitz',
              {'Kd_cdm': _r(design['Kd_cdm']), 'minus_J_motor': _r(design['Kd_limit_eq18']),
               'three_inertia_stable_cdm': design['three_inertia_stable_cdm']},
              bool(design['eq17_unstable'] and not design['three_inertia_stable_cdm'])),
        Claim('eq19_stable', '§4', 'the Kd of eq. (19) makes the three-inertia loop stable',
              '6th-order closed-loop polynomial with the adjusted Kd is Hurwitz',
              {'Kd': _r(design['Kd']), 'polynomial': [_r(a) for a in
                                                      design['three_inertia_polynomial']]},
              bool(design['three_inertia_stable_adjusted'])),
        Claim('Kpf_opt', '§3.2, Fig. 9', 'Kpf minimising Z(Kpf) is 0.74',
              f'Kpf* rounds to {PAPER_KPF_OPT} (|Kpf* - {PAPER_KPF_OPT}| < 0.005)',
              {'Kpf_opt': _r(design['Kpf_opt']),
               'flat_band': [_r(x) for x in design['Kpf_flat_band']]},
              abs(design['Kpf_opt'] - PAPER_KPF_OPT) < 0.005),
        Claim('tradeoff_trends', '§3.2, Fig. 9',
              'Ep (backlash) improves as Kpf grows; Fr (shaft information) improves as Kpf '
              'shrinks',
              'Ep non-increasing and Fr decreasing in Kpf over the Z curve',
              {'Ep_at_0': _r(Ep[0]), 'Ep_at_end': _r(Ep[-1]), 'Fr_at_0': _r(Fr[0]),
               'Fr_at_end': _r(Fr[-1])},
              bool(np.all(np.diff(Ep) <= 1e-12 * Ep[0]) and np.all(np.diff(Fr) < 0))),
    ]


def _label(case: str) -> str:
    return f'Fig. {case[3:]}'


def _compared(cid: str, source: str, statement: str, quantity, larger: str, smaller: str,
              factor: float | None) -> Claim:
    """The claim that ``larger``'s quantity exceeds ``smaller``'s (at least ``factor`` times)."""
    name, values = quantity
    a, b = values[larger], values[smaller]
    numbers = {larger: _r(a), smaller: _r(b)}
    if factor is None:
        return Claim(cid, source, statement,
                     f'{name} of {_label(larger)} above that of {_label(smaller)}', numbers, a > b)
    numbers['ratio'] = _r(a / b)
    return Claim(cid, source, statement,
                 f'{name} of {_label(larger)} at least {factor:g}x that of {_label(smaller)}',
                 numbers, a >= factor * b)


def experiment_claims(m: Mapping[str, Mapping[str, Any]]) -> list[Claim]:
    """Claims about Figs. 13-17 from the metrics of each case (``m['fig13']`` ...)."""
    out: list[Claim] = []
    need = {'fig13', 'fig14', 'fig15', 'fig16', 'fig17'}
    if not need <= set(m):
        return out
    speed = ('backlash vibration in wm', {k: m[k]['backlash_vib_speed'] for k in need})
    torque = ('backlash vibration in the applied torque',
              {k: m[k]['backlash_vib_torque'] for k in need})
    shaft = ('shaft vibration in wl', {k: m[k]['shaft_vib'] for k in need})
    f13 = m['fig13']
    out.append(Claim(
        'fig13_target', 'Fig. 13', 'without backlash the CDM PID gives the target response',
        'wl settles into the 2 % band before the disturbance, overshoot below 5 %',
        {'settling_time_s': f13['settling_time_s'], 'overshoot_pct': _r(f13['overshoot_pct'])},
        f13['settling_time_s'] is not None and f13['overshoot_pct'] < 5.0))
    for cid, source, statement, quantity, larger, smaller, factor in (
            ('fig14_violent', 'Fig. 14', 'with backlash the same PID vibrates violently',
             speed, 'fig14', 'fig13', FAR_MORE),
            ('fig15_less_unstable', 'Fig. 15',
             'adjusting Kd alone makes it less unstable than Fig. 14', speed, 'fig14', 'fig15',
             None),
            ('fig15_not_suppressed', 'Fig. 15',
             'but backlash vibration is not sufficiently suppressed', speed, 'fig15', 'fig13',
             NOT_SUPPRESSED),
            ('fig16_backlash_suppressed', 'Fig. 16',
             'the compensator at Kpf* suppresses backlash vibration', speed, 'fig15', 'fig16',
             SEVERAL_FOLD),
            ('fig16_shaft_remains', 'Fig. 16',
             'some shaft (two-inertia) vibration remains at Kpf*', shaft, 'fig16', 'fig13', None),
            ('fig17_backlash_larger_speed', 'Fig. 17',
             'at Kpf = 0.5 backlash vibration is somewhat larger', speed, 'fig17', 'fig16', None),
            ('fig17_backlash_larger_torque', 'Fig. 17',
             'at Kpf = 0.5 backlash vibration is somewhat larger (seen in the motor torque)',
             torque, 'fig17', 'fig16', None),
            ('fig17_shaft_suppressed', 'Fig. 17',
             'at Kpf = 0.5 shaft vibration is well suppressed', shaft, 'fig16', 'fig17', None)):
        out.append(_compared(cid, source, statement, quantity, larger, smaller, factor))
    return out


def bench_tradeoff_claim(sweep: Mapping[str, Any], design: Mapping[str, Any]) -> Claim:
    """Fig. 9 measured: the bench's trade-off over Kpf (the measured index of a Kpf sweep of
    Fig. 16, :func:`backlash_control.core.sweep.measured_index`) is smallest inside Z's flat band.

    ``sweep``: ``values`` (Kpf) and ``measured_index``; ``design``: ``Kpf_opt`` and
    ``Kpf_flat_band``.
    """
    ks = list(sweep['values'])
    index = [np.nan if v is None else v for v in sweep['measured_index']]
    i = int(np.nanargmin(index))
    lo, hi = design['Kpf_flat_band']
    near = int(np.argmin([abs(k - design['Kpf_opt']) for k in ks]))
    return Claim(
        'fig9_bench', '§3.2, Fig. 9 (measured)',
        "the bench's measured trade-off over Kpf is smallest inside Z's flat band",
        f'argmin over the Kpf sweep (step {ks[1] - ks[0]:g}) of backlash x shaft vibration '
        f'(relative to Kpf = {ks[0]:g}) within Z\'s 1 % band [{lo:.3f}, {hi:.3f}]',
        {'measured_min_Kpf': _r(ks[i]), 'measured_index_min': _r(index[i]),
         'Kpf_opt': _r(design['Kpf_opt']), 'flat_band': [_r(lo), _r(hi)],
         f'measured_index_at_{ks[near]:g}': _r(index[near])},
        bool(lo <= ks[i] <= hi))
