"""The linear bench in contact fitted to measured responses (nonlinear least squares on the
complex logarithm), with uncertainties from the Jacobian and verdicts on what the band supports."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares

from ..linear import IDEAL_CHAIN, MeasurementChain, mode_frequencies, model_response
from ..model import PlantModel
from .estimates import (
    LOAD_RANGE,
    MAX_RELATIVE_STD,
    PRIOR_RELATIVE_STD,
    QUANTITIES,
    Estimate,
    undetermined,
)
from .response import FrequencyResponse

#: With a measured noise (periodic excitation) a bin whose response is not this many standard
#: deviations above its noise is left out: the log of a ratio that noise dominates is biased.
MIN_SNR = 3.0
#: ... and none weighs more than this many (120 dB): a noise-free simulated bench repeats exactly.
MAX_SNR = 1e6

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
        try:
            sol = least_squares(fun, x0, **options)
        except (ValueError, np.linalg.LinAlgError):   # a trial point far out: non-finite
            return x0
    if np.all(np.isfinite(sol.fun)) and np.sum(sol.fun ** 2) < np.sum(r0 ** 2):
        return sol.x
    return x0


def _least_squares(names: Sequence[str], start: PlantModel, rigid: bool, f: np.ndarray,
                   Hm: np.ndarray, Hl: np.ndarray, period: float, fixed: Sequence[str] = (),
                   chain: MeasurementChain = IDEAL_CHAIN, Sm: np.ndarray | None = None,
                   Sl: np.ndarray | None = None, priors: dict[str, float] | None = None):
    """Fit ``names`` (less ``fixed``) of ``start`` to the responses.

    ``Sm``, ``Sl``: each bin's measured standard deviation (a periodic excitation); then every
    residual is weighted by its noise and bins below :data:`MIN_SNR` are left out, so the
    covariance is that of the measured noise (times the residual variance where the model does
    not explain the data to its noise). Without them, equal weight per octave and the residual
    variance alone. ``priors``: name -> value of quantities the data may not determine, each
    held to its value within :data:`PRIOR_RELATIVE_STD` (a residual log(v / prior) / that), so
    that what the band does not show widens the others' uncertainty instead of biasing them.
    Returns (values, std, covariance, rms log error) of all ``names``; the uncertainties mean
    something only when nothing is fixed.
    """
    noise_known = Sm is not None and Sl is not None
    if noise_known:
        # log(G/H) ~ dH/H: each of its two parts has variance sigma^2 / (2 |H|^2)
        with np.errstate(divide='ignore'):
            # capped: a bin that repeats exactly (no noise at all) must not weigh infinitely
            snr_m = np.minimum(np.abs(Hm) / Sm, MAX_SNR)
            snr_l = np.minimum(np.abs(Hl) / Sl, MAX_SNR)
        weight, weight_l = np.sqrt(2.0) * snr_m, np.sqrt(2.0) * snr_l
        motor_ok, load_ok = snr_m >= MIN_SNR, snr_l >= MIN_SNR
    else:
        # Equal weight per octave, not per bin (the bins are linearly spaced).
        weight = 1.0 / np.sqrt(f)
        weight /= np.sqrt(np.mean(weight ** 2))
        weight_l = weight
        motor_ok = np.ones(len(f), dtype=bool)
        # The load response falls as 1/w^3 past the resonance and drowns in leakage; use it
        # where it is within 60 dB of its peak.
        load_ok = np.abs(Hl) > LOAD_RANGE * np.max(np.abs(Hl))
    start_d = {'J_1': start.J_1, **{n: getattr(start, n) for n in _FULL}}
    linear = np.array([n in _LINEAR for n in names])
    scale = np.array([max(1e-3 * math.sqrt(start.K_shaft * start.J_load), 1e-12) if lin else
                      start_d[n] for n, lin in zip(names, linear)])

    def values_of(p):
        return np.where(linear, scale * p, scale * np.exp(np.where(linear, 0.0, p)))

    def residuals(p, phase=True):
        gm, gl = model_response(_model_from(names, values_of(p), start), f, period, rigid, chain)
        # The log of the ratio: log-magnitude error and phase error wrapped to (-pi, pi].
        em = (np.log(gm / Hm) * weight)[motor_ok]
        el = (np.log(gl / Hl) * weight_l)[load_ok]
        held = [np.log(values_of(p)[prior_at]) - np.log(prior_values)] if priors else []
        held = [h / PRIOR_RELATIVE_STD for h in held]
        if not phase:
            return np.concatenate([em.real, el.real, *held])
        return np.concatenate([em.real, em.imag, el.real, el.imag, *held])

    free = np.array([n not in fixed for n in names])
    priors = {n: v for n, v in (priors or {}).items() if n in names and n not in _LINEAR}
    prior_at = np.array([names.index(n) for n in priors], dtype=int)
    prior_values = np.array(list(priors.values()), dtype=float)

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
    if noise_known:      # the noise is measured: a model that explains less only inflates it
        s2 = max(1.0, s2)
    to_si = np.where(linear, scale, values)
    try:
        if not np.all(np.isfinite(jac)):
            raise np.linalg.LinAlgError('non-finite Jacobian')
        cov = np.linalg.pinv(jac.T @ jac) * s2 * np.outer(to_si, to_si)
    except np.linalg.LinAlgError:       # the data say nothing here: no finite uncertainty
        cov = np.full((len(names), len(names)), np.inf)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    if noise_known:      # the rms of the plain log error, comparable with a model's without noise
        rms = _rms_log_error(_model_from(names, values, start), rigid, f[motor_ok], Hm[motor_ok],
                             Hl[motor_ok], period, chain)
    else:
        rms = float(math.sqrt(np.mean(fun ** 2)))
    return values, std, cov, rms


def _rms_log_error(model: PlantModel, rigid: bool, f, Hm, Hl, period: float,
                   chain: MeasurementChain = IDEAL_CHAIN) -> float:
    """rms of the log error of a model on the motor response (for choosing between models)."""
    gm, _ = model_response(model, f, period, rigid, chain)
    return float(np.sqrt(np.mean(np.abs(np.log(gm / Hm)) ** 2)))


def fit_response(responses: Sequence[FrequencyResponse], prior: PlantModel,
                 rigid: bool | None = None) -> ResponseFit:
    """Fit the linear bench to measured responses (see the module docstring).

    First the two-inertia model (J1, Jl, Ks, cs, Bl) below the mesh anti-resonance. Then, when
    the data reach well past the shaft resonance (``rigid=None``; ``False`` forces it), the
    three-inertia model, started from that fit and the mesh features of the data: the mesh part
    with the shaft part held first, then everything. It is kept if it explains the data clearly
    better (rms log error below 70 % of the two-inertia model's on the same bins). With a
    measured noise (PRBS, every response) it is always kept, the mesh held to ``prior`` within
    :data:`PRIOR_RELATIVE_STD` where the band does not show it: below the noise the two-inertia
    model's mismatch is a bias many standard deviations large.
    """
    responses = list(responses)
    main = max(responses, key=lambda r: len(r.frequency_hz))
    features = _features(main)
    start = _start(features, prior)
    period, chain = main.period, main.chain
    f = np.concatenate([r.frequency_hz for r in responses])
    Hm = np.concatenate([r.motor for r in responses])
    Hl = np.concatenate([r.load for r in responses])
    # the measured noise of every response, or of none (a chirp has none: per-octave weights)
    measured = all(r.motor_std is not None for r in responses)
    Sm = np.concatenate([r.motor_std for r in responses]) if measured else None
    Sl = np.concatenate([r.load_std for r in responses]) if measured else None

    def noise(sel):
        return {} if not measured else {'Sm': Sm[sel], 'Sl': Sl[sel]}
    every = np.ones(len(f), dtype=bool)

    # The two-inertia model cannot explain the mesh mode: fit it below the mesh anti-resonance
    # when the data show one.
    low = f < 0.5 * features['omega_ga'] / (2 * math.pi) if 'omega_ga' in features else f > 0
    if np.count_nonzero(low) < 16:
        low = f > 0
    values, std, cov, rms = _least_squares(_RIGID, start, True, f[low], Hm[low], Hl[low], period,
                                           chain=chain, **noise(low))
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
    # With a measured noise the mesh is held to the prior where the band does not show it (so the
    # three-inertia model is always the one fitted: the two-inertia model's mismatch would be a
    # bias far beyond that noise).
    held = ({n: getattr(prior, n) for n in ('J_motor', 'J_gear', 'K_gear', 'c_gear')}
            if measured else None)
    # The mesh part with the shaft part held, then everything together.
    values, *_ = _least_squares(_FULL, start3, False, f, Hm, Hl, period,
                                fixed=('J_load', 'K_shaft', 'c_shaft', 'B_load'), chain=chain,
                                priors=held, **noise(every))
    start3 = _model_from(_FULL, values, start3)
    values, std, cov, rms = _least_squares(_FULL, start3, False, f, Hm, Hl, period, chain=chain,
                                           priors=held, **noise(every))
    if not np.all(np.isfinite(values)):      # the mesh fit ran off: the two-inertia model stays
        return best
    better = measured or rms < 0.7 * _rms_log_error(two, True, f, Hm, Hl, period, chain)
    if rigid is False or better:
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
            out[name] = undetermined(name, verdict[name] or 'not in the fitted model')
        elif verdict[name]:
            out[name] = undetermined(name, verdict[name])
        elif name in _LINEAR and values[name] <= 2.0 * std[name]:
            out[name] = Estimate(name, 0.0, float(std[name]), QUANTITIES[name],
                                 'not distinguishable from zero')
        elif not math.isfinite(std[name]) or std[name] > MAX_RELATIVE_STD * abs(values[name]):
            out[name] = undetermined(
                name, f'too uncertain: {values[name]:.4g} +/- {std[name]:.2g} '
                f'(more than {MAX_RELATIVE_STD:.0%}); excite longer or stronger')
        else:
            out[name] = Estimate(name, float(values[name]), float(std[name]), QUANTITIES[name])
    return out
