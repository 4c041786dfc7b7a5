"""Identification of the bench from recorded experiments (``backlash-testbench identify``).

Two estimators, both on measured signals a real bench has (motor torque applied by the drive, motor
and load speeds and positions; never the gear side):

1. **Frequency response** (chirp or PRBS runs, gear held in contact by a preload). The measured
   responses wm/Tm and wl/Tm are the ratio of the discrete Fourier transforms of the outputs and the
   applied torque over the excitation window. The linear bench model in contact (three inertias,
   mesh stiffness Kg and damping cg, shaft Ks, cs, load friction Bl), discretised exactly with the
   zero-order hold the drive applies, is fitted to both responses by nonlinear least squares on the
   complex logarithm (``scipy.optimize.least_squares``), started from the features of the measured
   response (low-frequency inertia, anti-resonance, resonance, mesh mode). Standard uncertainties
   come from the Jacobian at the solution. If the data do not reach the mesh mode, only the
   two-inertia model (J1 = Jm + Jg, Jl, Ks) is fitted.
2. **Backlash** (reversal runs). While the gear torque has one sign the motor-side gear rests on one
   flank: the gap coordinate thm - thg = thm - thl - Ts/Ks sits on +dtheta/2 (plus the mesh
   deflection), and on -dtheta/2 after the reversal. Ts = Jl dwl/dt + Bl wl comes from the measured
   load acceleration and the identified Jl, Ks; the jump between the plateaus is dtheta, and the
   spread over the reversals gives its uncertainty.

A quantity the data do not determine (excitation outside its band, relative uncertainty above
:data:`MAX_RELATIVE_STD`, no reversal crossing the gap) is reported with the reason and no number.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from ..errors import IdentificationError
from .excitation import Excitation
from .linear import mode_frequencies, model_response
from .loop import Trajectory
from .model import PlantModel

#: A quantity whose relative standard uncertainty exceeds this is reported as not determined.
MAX_RELATIVE_STD = 0.10
#: The load response is fitted where it is within this factor (60 dB) of its peak.
LOAD_RANGE = 1e-3
#: Bins whose input amplitude is below this fraction of the band's median are not used.
MIN_INPUT_FRACTION = 0.05

#: What identification can estimate, in the order reported, with units.
QUANTITIES = {
    'J_1': 'kg*m^2', 'J_motor': 'kg*m^2', 'J_gear': 'kg*m^2', 'J_load': 'kg*m^2',
    'K_shaft': 'N*m/rad', 'c_shaft': 'N*m*s/rad', 'K_gear': 'N*m/rad', 'c_gear': 'N*m*s/rad',
    'B_load': 'N*m*s/rad', 'backlash': 'rad',
}


@dataclass(frozen=True)
class Estimate:
    """One identified quantity: value and standard uncertainty (SI), or why there is none."""

    name: str
    value: float | None
    std: float | None
    unit: str
    reason: str = ''

    @property
    def determined(self) -> bool:
        return self.value is not None

    def as_dict(self) -> dict[str, Any]:
        return {'value': self.value, 'std': self.std, 'unit': self.unit,
                'determined': self.determined, 'reason': self.reason}


def _undetermined(name: str, reason: str) -> Estimate:
    return Estimate(name, None, None, QUANTITIES[name], reason)


# --------------------------------------------------------------------------- measured response
@dataclass
class FrequencyResponse:
    """Measured responses at ``frequency_hz``: motor wm/Tm and load wl/Tm (rad/s per N*m)."""

    frequency_hz: np.ndarray
    motor: np.ndarray
    load: np.ndarray
    period: float
    source: str = ''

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


def measured_response(traj: Trajectory, excitation: Excitation, source: str = '') -> FrequencyResponse:
    """wm/Tm and wl/Tm from a chirp or PRBS run, over the excited band.

    Raises :class:`IdentificationError` naming ``source`` when the run has no usable excitation.
    """
    if excitation.kind not in ('chirp', 'prbs'):
        raise IdentificationError(f'{source}: a {excitation.kind!r} run has no frequency response')
    first, last = excitation_window(excitation, traj.steps)
    n = last - first
    if n < 64:
        raise IdentificationError(f'{source}: the excitation window holds {max(n, 0)} steps; '
                                  'record a longer run')
    u = traj['applied_torque_prev'][first + 1:last + 1]
    ym = traj['omega_motor'][first:last]
    yl = traj['omega_load'][first:last]
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(ym)) and np.all(np.isfinite(yl))):
        raise IdentificationError(f'{source}: non-finite samples in the excitation window')
    # The excitation itself (regenerated from the recorded parameters) says which bins carry it.
    r = excitation.torque_array(last, first)
    U, Ym, Yl, R = (np.fft.rfft(x - np.mean(x)) for x in (u, ym, yl, r))
    f = np.fft.rfftfreq(n, excitation.period)
    in_band = (f >= excitation.frequency_low) & (f <= excitation.frequency_high)
    if not np.any(in_band):
        raise IdentificationError(f'{source}: no frequency of the excited band '
                                  f'{excitation.frequency_low:g}-{excitation.frequency_high:g} Hz is '
                                  f'resolved by a {n * excitation.period:.3g} s window')
    level = float(np.median(np.abs(R[in_band])))
    use = in_band & (np.abs(R) > MIN_INPUT_FRACTION * level) & (np.abs(U) > 0)
    if excitation.kind == 'prbs':
        use &= (np.arange(len(f)) % (n // excitation.prbs_period_steps) == 0)
    if not level > 0 or np.count_nonzero(use) < 8:
        raise IdentificationError(f'{source}: the run carries no excitation '
                                  f'(torque_amplitude {excitation.torque_amplitude:g} N*m)')
    return FrequencyResponse(f[use], Ym[use] / U[use], Yl[use] / U[use], excitation.period, source)


def contact_loss(traj: Trajectory, excitation: Excitation) -> float | None:
    """Fraction of the excitation window with the gear out of contact (zero mesh torque), or
    None where the bench does not measure the gear torque (a drive)."""
    first, last = excitation_window(excitation, traj.steps)
    tg = traj['gear_torque'][first:last]
    if len(tg) == 0 or not np.all(np.isfinite(tg)):
        return None
    return float(np.mean(tg == 0.0))


# --------------------------------------------------------------------------- fit
#: Fitted parameters of each model (positive ones on a log scale).
_FULL = ('J_motor', 'J_gear', 'J_load', 'K_shaft', 'K_gear', 'c_gear', 'c_shaft', 'B_load')
_RIGID = ('J_1', 'J_load', 'K_shaft', 'c_shaft', 'B_load')
_LINEAR = ('c_shaft', 'B_load')       # may be zero: linear scale, bounded at zero


@dataclass
class ResponseFit:
    """The fitted linear model, its parameter covariance and the data it was fitted to."""

    model: PlantModel
    rigid: bool
    names: tuple[str, ...]
    values: np.ndarray
    std: np.ndarray
    covariance: np.ndarray          # of ``values``, SI units
    responses: list[FrequencyResponse]
    rms_log_error: float
    features: dict[str, float] = field(default_factory=dict)


def _features(fr: FrequencyResponse) -> dict[str, float]:
    """Starting values from the shape of |wm/Tm|: its anti-resonances and resonances (the local
    extremes of w |wm/Tm|, smoothed on a log scale) and the total inertia at low frequency."""
    f, mag = fr.frequency_hz, np.abs(fr.motor)
    w = 2 * np.pi * f
    jw_mag = w * mag                                  # 1/J where the response is inertial
    logm = np.log(jw_mag)
    k = max(3, (len(f) // 200) | 1)
    smooth = np.convolve(logm, np.ones(k) / k, mode='same')
    mins = [i for i in range(k, len(f) - k) if smooth[i] == smooth[i - k:i + k + 1].min()]
    maxs = [i for i in range(k, len(f) - k) if smooth[i] == smooth[i - k:i + k + 1].max()]
    out: dict[str, float] = {}
    if mins:
        out['omega_a'] = float(w[mins[0]])
        after = [i for i in maxs if i > mins[0]]
        if after:
            out['omega_r'] = float(w[after[0]])
            later_min = [i for i in mins if i > after[0]]
            if later_min:
                out['omega_ga'] = float(w[later_min[0]])
                later = [i for i in maxs if i > later_min[0]]
                if later:
                    out['omega_g'] = float(w[later[0]])
    # Below the anti-resonance w |wm/Tm| = |1 - (w/wa)^2| / (|1 - (w/wr)^2| J_total).
    wa, wr = out.get('omega_a', np.inf), out.get('omega_r', np.inf)
    low = w < 0.5 * wa if np.isfinite(wa) else np.arange(len(w)) < max(3, len(w) // 50)
    if np.count_nonzero(low) < 3:
        low = np.arange(len(w)) < 3
    with np.errstate(divide='ignore', invalid='ignore'):
        shape = np.abs(1 - (w / wa) ** 2) / np.abs(1 - (w / wr) ** 2)
    out['J_total'] = float(np.median(shape[low] / jw_mag[low]))
    return out


def _start(features: dict[str, float], prior: PlantModel) -> PlantModel:
    """A model with the measured features, the unmeasured ratios taken from ``prior``.

    Two-inertia part: wr^2 / wa^2 = J_total / J1, Ks = Jl wa^2. Mesh part, the shaft decoupled
    at those frequencies: wg^2 / wga^2 = J1 / Jm, Kg = Jg wga^2.
    """
    Jt = features['J_total']
    wa = features.get('omega_a', prior.omega_a)
    wr = features.get('omega_r', prior.omega_r)
    J1 = Jt * (wa / wr) ** 2 if wr > wa else prior.J_1
    Jl = max(Jt - J1, 1e-3 * Jt)
    Ks = Jl * wa ** 2
    if 'omega_g' in features:
        wga, wg = features['omega_ga'], features['omega_g']
        Jm = J1 * (wga / wg) ** 2
        Kg = (J1 - Jm) * wga ** 2
    else:
        Jm, Kg = J1 * prior.J_motor / prior.J_1, prior.K_gear
    return _sane(prior.with_(J_motor=Jm, J_gear=J1 - Jm, J_load=Jl, K_shaft=Ks, K_gear=Kg,
                             c_shaft=0.0, B_load=0.0, B_motor=0.0), prior)


def _sane(model: PlantModel, prior: PlantModel) -> PlantModel:
    """``model`` with every non-finite or non-positive stiffness or inertia (features of a
    response that shows little) replaced by the prior's."""
    bad = {n: getattr(prior, n) for n in ('J_motor', 'J_gear', 'J_load', 'K_shaft', 'K_gear')
           if not (math.isfinite(getattr(model, n)) and getattr(model, n) > 0.0)}
    bad.update({n: getattr(prior, n) for n in ('c_gear', 'c_shaft', 'B_load')
                if not (math.isfinite(getattr(model, n)) and getattr(model, n) >= 0.0)})
    return model.with_(**bad) if bad else model


def _model_from(names: Sequence[str], values: Sequence[float], base: PlantModel) -> PlantModel:
    d = dict(zip(names, (float(v) for v in values)))
    if 'J_1' in d:       # rigid: the split is unknown; keep the base's ratio for a complete model
        ratio = base.J_motor / base.J_1
        d['J_motor'], d['J_gear'] = ratio * d['J_1'], (1.0 - ratio) * d.pop('J_1')
    return base.with_(**d)


def _solve(fun, x0: np.ndarray, **options) -> np.ndarray:
    """``scipy.optimize.least_squares`` from ``x0``, kept only if it lowers a finite cost (a
    response that shows little can leave the model at a point with infinite residuals)."""
    with np.errstate(all='ignore'):
        r0 = fun(x0)
        if not np.all(np.isfinite(r0)):
            return x0
        sol = least_squares(fun, x0, **options)
    if np.all(np.isfinite(sol.fun)) and np.sum(sol.fun ** 2) < np.sum(r0 ** 2):
        return sol.x
    return x0


def _least_squares(names: Sequence[str], start: PlantModel, rigid: bool, f: np.ndarray,
                   Hm: np.ndarray, Hl: np.ndarray, period: float, fixed: Sequence[str] = ()):
    """Fit ``names`` (less ``fixed``) of ``start`` to the responses.

    Returns (values, std, covariance, rms log error) of all ``names``; the uncertainties mean
    something only when nothing is fixed.
    """
    # Equal weight per octave, not per bin (the bins are linearly spaced).
    weight = 1.0 / np.sqrt(f)
    weight /= np.sqrt(np.mean(weight ** 2))
    # The load response falls as 1/w^3 past the resonance and drowns in leakage; use it where it
    # is within 60 dB of its peak.
    load_ok = np.abs(Hl) > LOAD_RANGE * np.max(np.abs(Hl))
    start_d = {'J_1': start.J_1, **{n: getattr(start, n) for n in _FULL}}
    linear = np.array([n in _LINEAR for n in names])
    scale = np.array([max(1e-3 * math.sqrt(start.K_shaft * start.J_load), 1e-12) if lin else
                      start_d[n] for n, lin in zip(names, linear)])

    def values_of(p):
        return np.where(linear, scale * p, scale * np.exp(np.where(linear, 0.0, p)))

    def residuals(p, phase=True):
        gm, gl = model_response(_model_from(names, values_of(p), start), f, period, rigid)
        # The log of the ratio: log-magnitude error and phase error wrapped to (-pi, pi].
        em = np.log(gm / Hm) * weight
        el = (np.log(gl / Hl) * weight)[load_ok]
        if not phase:
            return np.concatenate([em.real, el.real])
        return np.concatenate([em.real, em.imag, el.real, el.imag])

    free = np.array([n not in fixed for n in names])

    def on(mask, base, to_p, phase=True):
        def fun(x):
            q = base.copy()
            q[mask] = x
            return residuals(to_p(q), phase)
        return fun

    # Stage 1, every free parameter on a log scale, Levenberg-Marquardt: the damping and friction
    # start at a few per cent of critical, because an undamped model has infinite peaks and the
    # log error around them is all false minima; the magnitude alone first (no phase wraps).
    floor = 0.05 * math.sqrt(start.K_shaft * start.J_load)
    with np.errstate(divide='ignore'):           # a held zero stays zero (log 0 = -inf)
        log_v = np.log(np.array([max(start_d[n], floor) if lin and n not in fixed else
                                 start_d[n] for n, lin in zip(names, linear)]))

    def from_log(lv):
        with np.errstate(all='ignore'):             # a trial step far out: an inf residual
            v = np.exp(lv)
            return np.where(linear, v / scale, np.log(v / np.where(linear, 1.0, scale)))

    if np.any(free):
        log_v[free] = _solve(on(free, log_v, from_log, False), log_v[free], method='lm')
        log_v[free] = _solve(on(free, log_v, from_log), log_v[free], method='lm')
    p = from_log(log_v)
    for i, n in enumerate(names):      # what was held stays exactly as given (zero included)
        if not free[i] and linear[i]:
            p[i] = start_d[n] / scale[i]
    # Stage 2, the damping and friction on a linear scale bounded at zero (they may be nil). A
    # trust region crawls along a bound, so it is capped and kept only if it improves the fit.
    if np.any(free & linear):
        lower = np.where(linear, 0.0, -np.inf)[free]
        p[free] = _solve(on(free, p, lambda q: q), p[free], bounds=(lower, np.inf),
                         method='trf', max_nfev=50 * int(np.count_nonzero(free)))
    fun = residuals(p)
    values = values_of(p)
    # Uncertainty in the coordinates q = log(value) (positive) and value/scale (may be zero):
    # central differences, covariance s^2 (J^T J)^-1, s^2 the residual variance.
    jac = np.empty((len(fun), len(names)))
    for i in range(len(names)):
        h = max(1e-4, 1e-3 * abs(p[i])) if linear[i] else 1e-4
        up, down = p.copy(), p.copy()
        up[i] += h
        down[i] = max(down[i] - h, 0.0) if linear[i] else down[i] - h
        with np.errstate(invalid='ignore'):
            jac[:, i] = (residuals(up) - residuals(down)) / (up[i] - down[i])
    s2 = float(np.sum(fun ** 2)) / max(1, len(fun) - len(names))
    to_si = np.where(linear, scale, values)
    try:
        if not np.all(np.isfinite(jac)):
            raise np.linalg.LinAlgError('non-finite Jacobian')
        cov = np.linalg.pinv(jac.T @ jac) * s2 * np.outer(to_si, to_si)
    except np.linalg.LinAlgError:       # the data say nothing here: no finite uncertainty
        cov = np.full((len(names), len(names)), np.inf)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return values, std, cov, float(math.sqrt(np.mean(fun ** 2)))


def _rms_log_error(model: PlantModel, rigid: bool, f, Hm, Hl, period: float) -> float:
    """rms of the log error of a model on the motor response (for choosing between models)."""
    gm, _ = model_response(model, f, period, rigid)
    return float(np.sqrt(np.mean(np.abs(np.log(gm / Hm)) ** 2)))


def fit_response(responses: Sequence[FrequencyResponse], prior: PlantModel,
                 rigid: bool | None = None) -> ResponseFit:
    """Fit the linear bench to measured responses (see the module docstring).

    First the two-inertia model (J1, Jl, Ks, cs, Bl) below the mesh anti-resonance. Then, when
    the data reach well past the shaft resonance (``rigid=None``; ``False`` forces it), the
    three-inertia model, started from that fit and the mesh features of the data: the mesh part
    with the shaft part held first, then everything. It is kept if it explains the data clearly
    better (rms log error below 70 % of the two-inertia model's on the same bins).
    """
    responses = list(responses)
    main = max(responses, key=lambda r: len(r.frequency_hz))
    features = _features(main)
    start = _start(features, prior)
    period = main.period
    f = np.concatenate([r.frequency_hz for r in responses])
    Hm = np.concatenate([r.motor for r in responses])
    Hl = np.concatenate([r.load for r in responses])

    # The two-inertia model cannot explain the mesh mode: fit it below the mesh anti-resonance
    # when the data show one.
    low = f < 0.5 * features['omega_ga'] / (2 * math.pi) if 'omega_ga' in features else f > 0
    if np.count_nonzero(low) < 16:
        low = f > 0
    values, std, cov, rms = _least_squares(_RIGID, start, True, f[low], Hm[low], Hl[low], period)
    best = ResponseFit(_model_from(_RIGID, values, start), True, _RIGID, values, std, cov,
                       responses, rms, features)
    if rigid is True:
        return best
    two = best.model
    if rigid is None and not f.max() > 2.5 * two.omega_r / (2 * math.pi):
        return best
    # The three-inertia start: the two-inertia fit for J1, Jl, Ks, the split and the mesh
    # stiffness from the features (as in the first start).
    ratio = start.J_motor / start.J_1
    start3 = _sane(two.with_(J_motor=ratio * two.J_1, J_gear=(1 - ratio) * two.J_1,
                             K_gear=start.K_gear * (1 - ratio) * two.J_1 / start.J_gear,
                             c_gear=prior.c_gear), prior)
    # The mesh part with the shaft part held, then everything together.
    values, *_ = _least_squares(_FULL, start3, False, f, Hm, Hl, period,
                                fixed=('J_load', 'K_shaft', 'c_shaft', 'B_load'))
    start3 = _model_from(_FULL, values, start3)
    values, std, cov, rms = _least_squares(_FULL, start3, False, f, Hm, Hl, period)
    if rigid is False or rms < 0.7 * _rms_log_error(two, True, f, Hm, Hl, period):
        best = ResponseFit(_model_from(_FULL, values, start3), False, _FULL, values, std, cov,
                           responses, rms, features)
    return best


def _band_verdicts(fit: ResponseFit) -> dict[str, str]:
    """Why a fitted quantity is not supported by the measured band ('' if it is)."""
    lo, hi = min(r.band_hz[0] for r in fit.responses), max(r.band_hz[1] for r in fit.responses)
    m = fit.model
    fa, fr = m.omega_a / (2 * math.pi), m.omega_r / (2 * math.pi)
    out = {n: '' for n in QUANTITIES}
    if not ('omega_a' in fit.features and 'omega_r' in fit.features) or \
            not (lo < 0.8 * fa and fr * 1.25 < hi):
        why = (f'the measured band {lo:.3g}-{hi:.3g} Hz does not contain the anti-resonance and '
               f'the resonance with margin (fit: {fa:.3g} and {fr:.3g} Hz); excite from below '
               f'{0.5 * fa:.2g} Hz to above {2 * fr:.2g} Hz')
        for n in ('J_1', 'J_load', 'K_shaft', 'c_shaft', 'B_load'):
            out[n] = why
    mesh_hz = float(mode_frequencies(m).max()) / (2 * math.pi)
    if fit.rigid or not (mesh_hz * 1.25 < hi and mesh_hz > 2.0 * fr):
        why = (f'the measured band (up to {hi:.3g} Hz) does not reach past the gear mesh mode '
               f'(a second resonance above the shaft resonance at {fr:.3g} Hz); excite higher')
        for n in ('J_motor', 'J_gear', 'K_gear', 'c_gear'):
            out[n] = why
    if out['J_1']:
        for n in ('J_motor', 'J_gear', 'K_gear', 'c_gear'):
            out[n] = out[n] or 'the two-inertia part is not determined: ' + out['J_1']
    return out


def response_estimates(fit: ResponseFit) -> dict[str, Estimate]:
    """The fitted quantities as estimates, each determined or with its reason."""
    verdict = _band_verdicts(fit)
    values = dict(zip(fit.names, fit.values))
    std = dict(zip(fit.names, fit.std))
    if not fit.rigid:        # J1 = Jm + Jg: var = var(Jm) + var(Jg) + 2 cov(Jm, Jg)
        i, j = fit.names.index('J_motor'), fit.names.index('J_gear')
        c = fit.covariance
        values['J_1'] = values['J_motor'] + values['J_gear']
        std['J_1'] = math.sqrt(max(c[i, i] + c[j, j] + 2.0 * c[i, j], 0.0))
    out = {}
    for name in QUANTITIES:
        if name == 'backlash':
            continue
        if name not in values:
            out[name] = _undetermined(name, verdict[name] or 'not in the fitted model')
        elif verdict[name]:
            out[name] = _undetermined(name, verdict[name])
        elif name in _LINEAR and values[name] <= 2.0 * std[name]:
            out[name] = Estimate(name, 0.0, float(std[name]), QUANTITIES[name],
                                 'not distinguishable from zero')
        elif not math.isfinite(std[name]) or std[name] > MAX_RELATIVE_STD * abs(values[name]):
            out[name] = _undetermined(
                name, f'too uncertain: {values[name]:.4g} +/- {std[name]:.2g} '
                f'(more than {MAX_RELATIVE_STD:.0%}); excite longer or stronger')
        else:
            out[name] = Estimate(name, float(values[name]), float(std[name]), QUANTITIES[name])
    return out


# --------------------------------------------------------------------------- backlash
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
        return BacklashEstimate(_undetermined('backlash', f'{source}: no usable reversal window'),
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
    for s, a, b in merged:
        q = (b - a) // 4            # the middle half: away from the impacts of the crossing
        mid = slice(a + q, b - q + 1)
        levels.append(float(np.median(gap[mid])))
        torques.append(float(np.median(Tg[mid])))
        plateaus.append((float(t[a + q]), float(t[b - q]), levels[-1]))
    if len(merged) < 2:
        return BacklashEstimate(_undetermined(
            'backlash', f'{source}: the gear torque never reversed: raise speed_amplitude or '
            'shorten reversal_period so that it changes sign at least once'), t, gap, plateaus,
            source)
    # Each pair of neighbouring plateaus is one crossing; the mesh deflection Tg/Kg differs.
    jumps = np.array([abs(levels[i + 1] - levels[i]) - abs(torques[i + 1] - torques[i]) / model.K_gear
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
        est = _undetermined('backlash', f'{source}: the plateaus do not give a consistent gap '
                            f'({value:.3g} +/- {std:.2g} rad over {len(jumps)} crossings)')
    return BacklashEstimate(est, t, gap, plateaus, source)


# --------------------------------------------------------------------------- the whole identification
@dataclass
class Experiment:
    """One recorded run given to :func:`identify`: its columns, plant parameters and name."""

    trajectory: Trajectory
    plant_params: Mapping[str, Any]
    source: str

    @cached_property
    def excitation(self) -> Excitation:
        return Excitation.from_params(self.plant_params)


#: Relative uncertainty assumed for a prior value used where the data said nothing.
PRIOR_RELATIVE_STD = 0.3


@dataclass
class Identification:
    """What :func:`identify` found: estimates, the resulting model, and how it got there."""

    estimates: dict[str, Estimate]
    model: PlantModel                    # identified where determined, the prior elsewhere
    prior: PlantModel
    fit: ResponseFit | None
    backlash: list[BacklashEstimate]
    notes: list[str]

    @property
    def undetermined(self) -> list[str]:
        return [n for n, e in self.estimates.items() if not e.determined]

    def as_dict(self) -> dict[str, Any]:
        return {'estimates': {n: e.as_dict() for n, e in self.estimates.items()},
                'undetermined': self.undetermined,
                'model': {n: getattr(self.model, n) for n in _MODEL_FIELDS},
                'fit': None if self.fit is None else {
                    'model': 'two-inertia (rigid gear)' if self.fit.rigid else
                    'three-inertia in contact', 'rms_log_error': self.fit.rms_log_error,
                    'band_hz': [min(r.band_hz[0] for r in self.fit.responses),
                                max(r.band_hz[1] for r in self.fit.responses)],
                    'features': self.fit.features},
                'notes': self.notes}


_MODEL_FIELDS = ('J_motor', 'J_gear', 'J_load', 'K_shaft', 'c_shaft', 'K_gear', 'c_gear',
                 'B_motor', 'B_load', 'backlash', 'torque_limit')


def identify(experiments: Sequence[Experiment], prior: PlantModel) -> Identification:
    """Estimate the bench from chirp/PRBS runs (frequency response) and reversal runs (backlash).

    ``prior`` is the model the runs were designed with; it starts nothing but the split Jm/Jg of
    a two-inertia fit and fills in what the data do not determine. Raises
    :class:`IdentificationError` when no run is an identification experiment.
    """
    notes: list[str] = []
    responses, reversals = [], []
    for e in experiments:
        kind = e.excitation.kind
        if kind in ('chirp', 'prbs'):
            try:
                responses.append(measured_response(e.trajectory, e.excitation, e.source))
            except IdentificationError as exc:
                notes.append(str(exc))
                continue
            lost = contact_loss(e.trajectory, e.excitation)
            if lost:
                notes.append(f'{e.source}: the gear was out of contact {lost:.1%} of the window: '
                             'the linear model does not hold there (raise the preload or lower '
                             'the torque amplitude)')
        elif kind == 'reversal':
            reversals.append(e)
        else:
            notes.append(f'{e.source}: not an identification run (scenario.excitation.kind '
                         f'{kind!r}); ignored')
    if not responses and not reversals:
        raise IdentificationError('no identification experiment among the runs: '
                                  + '; '.join(notes))
    estimates: dict[str, Estimate] = {}
    fit = None
    if responses:
        fit = fit_response(responses, prior)
        estimates.update(response_estimates(fit))
        notes.append(f'frequency response: {"two" if fit.rigid else "three"}-inertia model fitted '
                     f'to {sum(len(r.frequency_hz) for r in responses)} bins, rms log error '
                     f'{fit.rms_log_error:.3g}')
    else:
        why = 'no chirp or PRBS run: record one with backlash-testbench excite --kind chirp'
        estimates.update({n: _undetermined(n, why) for n in QUANTITIES if n != 'backlash'})
    model = _merge(prior, estimates)
    rel = {n: (e.std / e.value if e.determined and e.value else PRIOR_RELATIVE_STD)
           for n, e in estimates.items()}
    analyses = [estimate_backlash(e.trajectory, e.excitation, model, rel, e.source)
                for e in reversals]
    good = [a.estimate for a in analyses if a.estimate.determined]
    if good:
        w = np.array([1.0 / max(g.std, 1e-12) ** 2 for g in good])
        value = float(np.sum(w * [g.value for g in good]) / np.sum(w))
        estimates['backlash'] = Estimate('backlash', value, float(1.0 / math.sqrt(np.sum(w))),
                                         QUANTITIES['backlash'],
                                         f'from {len(good)} reversal run(s)')
        if not estimates['K_shaft'].determined:
            notes.append('backlash: the shaft twist was corrected with the prior Jl and Ks')
    elif analyses:
        estimates['backlash'] = _undetermined('backlash', '; '.join(a.estimate.reason
                                                                     for a in analyses))
    else:
        estimates['backlash'] = _undetermined(
            'backlash', 'no reversal run: record one with backlash-testbench excite --kind reversal')
    estimates = {n: estimates[n] for n in QUANTITIES}
    return Identification(estimates, _merge(prior, estimates), prior, fit, analyses, notes)


def _merge(prior: PlantModel, estimates: Mapping[str, Estimate]) -> PlantModel:
    """``prior`` with every determined estimate; a determined J1 without its split keeps the
    prior's ratio Jm/J1."""
    d = {n: e.value for n, e in estimates.items() if e.determined and n != 'J_1'}
    j1 = estimates.get('J_1')
    if j1 is not None and j1.determined and 'J_motor' not in d and 'J_gear' not in d:
        ratio = prior.J_motor / prior.J_1
        d['J_motor'], d['J_gear'] = ratio * j1.value, (1.0 - ratio) * j1.value
    return prior.with_(**d)


def identified_params_text(template_text: str, result: Identification, sources: Sequence[str],
                           template_name: str) -> str:
    """A parameter file like ``template_text`` with the identified model in its ``/**`` section.

    The design-model copies in the controller, observer and compensator sections are removed, so
    that the shared values apply; the plant's own section (a simulated bench's true values) stays.
    """
    import yaml
    doc = yaml.safe_load(template_text) or {}
    shared = doc.setdefault('/**', {}).setdefault('ros__parameters', {})
    model = shared.setdefault('model', {})
    for n in _MODEL_FIELDS:
        model[n] = float(getattr(result.model, n))
    for node in ('gear_torque_observer', 'speed_controller', 'gear_torque_compensator'):
        params = (doc.get(node) or {}).get('ros__parameters') or {}
        if isinstance(params.get('model'), dict):
            for n in _MODEL_FIELDS:
                params['model'].pop(n, None)
            if not params['model']:
                params.pop('model')
    lines = ['# Identified by backlash-testbench identify from:']
    lines += [f'#   {s}' for s in sources]
    lines.append(f'# on the template {template_name}. Estimates (value +/- standard uncertainty, SI):')
    for n, e in result.estimates.items():
        if e.determined:
            lines.append(f'#   {n:<9} = {e.value:.6g} +/- {e.std:.2g} {e.unit}'
                         + (f'  ({e.reason})' if e.reason else ''))
        else:
            lines.append(f'#   {n:<9}   not determined ({e.reason}); the template\'s value kept')
    return '\n'.join(lines) + '\n' + yaml.safe_dump(doc, sort_keys=False)
