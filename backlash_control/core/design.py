"""Design: CDM PID gains, closed-loop stability, eqs. (17)-(19), and the choice of Kpf (method.md
§3-4).

Polynomials are numpy coefficient arrays, highest power first (``numpy.polyval`` order).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..errors import DesignError
from .compensator import ideal_gear_torque_ratio
from .linear import resolvent_row
from .model import PlantModel
from .pid import PidGains

STANDARD_GAMMA = (2.5, 2.0, 2.0)


# --------------------------------------------------------------------------- CDM speed controller
@dataclass(frozen=True)
class CdmGains:
    """PID gains from the coefficient diagram method on the two-inertia plant.

    ``Kp`` (N*m*s/rad), ``Ki`` (N*m/rad), ``Kd`` (N*m*s^2/rad), equivalent time constant ``tau`` =
    Kp/Ki (s), and ``S`` = 1/(1 - 1/(g2 g3) - 1/(g1 g2)).
    """

    Kp: float
    Ki: float
    Kd: float
    tau: float
    S: float
    gamma: tuple[float, float, float]


def cdm_gains(model: PlantModel, gamma=STANDARD_GAMMA) -> CdmGains:
    """Closed-form CDM gains for stability indices ``gamma`` = (g1, g2, g3) (method.md §4).

    The closed-loop polynomial of the two-inertia plant (J1 = Jm + Jg) under eq. (16) is
    a4 s^4 + ... + a0; matching its three stability indices to ``gamma`` fixes Kp, Ki and Kd.
    """
    g1, g2, g3 = (float(g) for g in gamma)
    denom = 1.0 - 1.0 / (g2 * g3) - 1.0 / (g1 * g2)
    if not denom > 0.0:
        raise DesignError(f'CDM: gamma={gamma!r} has no solution (needs 1/(g2 g3) + 1/(g1 g2) < '
                          f'1)')
    S = 1.0 / denom
    Jl, wa = model.J_load, model.omega_a
    Kp = S / math.sqrt(g2) * Jl * wa
    Ki = S / (g1 * g2) * Jl * wa ** 2
    Kd = S / (g2 * g3) * Jl - model.J_1
    return CdmGains(Kp, Ki, Kd, Kp / Ki, S, (g1, g2, g3))


def two_inertia_polynomial(model: PlantModel, Kp: float, Ki: float, Kd: float) -> np.ndarray:
    """[a4, a3, a2, a1, a0] of the undamped two-inertia loop under eq. (16), in closed form."""
    J1, Jl, Ks = model.J_1, model.J_load, model.K_shaft
    return np.array([(J1 + Kd) * Jl, Kp * Jl, Ks * (J1 + Jl + Kd) + Ki * Jl, Kp * Ks, Ki * Ks])


def stability_indices(poly) -> np.ndarray:
    """CDM stability indices gamma_i = a_i^2 / (a_(i+1) a_(i-1)), i = 1 .. n-1 (low order
    first)."""
    a = np.asarray(poly, dtype=float)[::-1]          # a[0] = a0
    return np.array([a[i] ** 2 / (a[i + 1] * a[i - 1]) for i in range(1, len(a) - 1)])


# ------------------------------------------------------------------------- closed-loop polynomials
def _add(a, b):
    return (np.polyadd(np.polymul(a[0], b[1]), np.polymul(b[0], a[1])), np.polymul(a[1], b[1]))


def _series(a, b):
    """Two mechanical elements in a chain (same torque, speeds add): a b / (a + b)."""
    return (np.polymul(a[0], b[0]), np.polyadd(np.polymul(a[0], b[1]), np.polymul(b[0], a[1])))


def motor_impedance(model: PlantModel, rigid_gear: bool = False):
    """Tm/wm of the plant as a rational function (num, den), linear gear (Kl = 1).

    Mechanical impedances (torque per speed): inertia J s + B, spring-damper (c s + K)/s.
    """
    m = model
    shaft = (np.array([m.c_shaft, m.K_shaft]), np.array([1.0, 0.0]))
    load = (np.array([m.J_load, m.B_load]), np.array([1.0]))
    shaft_and_load = _series(shaft, load)
    if rigid_gear:
        return _add((np.array([m.J_1, m.B_motor]), np.array([1.0])), shaft_and_load)
    gear = _add((np.array([m.J_gear, 0.0]), np.array([1.0])), shaft_and_load)
    mesh = (np.array([m.c_gear, m.K_gear]), np.array([1.0, 0.0]))
    return _add((np.array([m.J_motor, m.B_motor]), np.array([1.0])), _series(mesh, gear))


def closed_loop_polynomial(model: PlantModel, Kp: float, Ki: float, Kd: float,
                           rigid_gear: bool = False) -> np.ndarray:
    """Characteristic polynomial of the PID speed loop on the motor (eq. 16), linear gear.

    wm = Tm / Z(s), Tm = -(Kd s^2 + Kp s + Ki)/s wm  ->  s num(Z) + den(Z) (Kd s^2 + Kp s + Ki).
    Of 4th order for the rigid gear, 6th order for the three-inertia plant (a6 = (Jm + Kd) Jg Jl).
    """
    num, den = motor_impedance(model, rigid_gear)
    poly = np.polyadd(np.polymul(num, [1.0, 0.0]), np.polymul(den, [Kd, Kp, Ki]))
    # The impedance algebra leaves common factors of s; the loop has none (Ki > 0).
    while len(poly) > 1 and poly[-1] == 0.0:
        poly = poly[:-1]
    return np.trim_zeros(poly, 'f')


def is_hurwitz(poly) -> bool:
    """True if every root of ``poly`` has a negative real part (Routh-Hurwitz, no root finding).

    The variable is scaled first (s = w0 x with w0 = (a0/an)^(1/n)) so that coefficients spanning
    many decades (1e-9 ... 1e6 for the testbench) do not swamp the Routh array; an entry that is
    zero to rounding, relative to the terms it came from, counts as not strictly Hurwitz.
    """
    a = np.trim_zeros(np.asarray(poly, dtype=float), 'f')
    if len(a) == 0 or not np.all(np.isfinite(a)):
        return False
    a = a / a[0]
    if np.any(a <= 0.0):
        return False
    n = len(a) - 1
    if n == 0:
        return True
    w0 = a[-1] ** (1.0 / n)
    a = a / w0 ** np.arange(n + 1)            # coefficient of x^(n-i) is a_i w0^(n-i) / w0^n
    upper, lower = a[0::2].copy(), a[1::2].copy()
    lower = np.pad(lower, (0, len(upper) - len(lower)))
    for _ in range(n - 1):
        if lower[0] <= 0.0:
            return False
        cross = lower[0] * upper[1:] - upper[0] * lower[1:]
        size = np.abs(lower[0] * upper[1:]) + np.abs(upper[0] * lower[1:])
        new = np.zeros_like(upper)
        new[:-1] = np.where(np.abs(cross) <= 1e-12 * size, 0.0, cross) / lower[0]
        upper, lower = lower, new
    return bool(lower[0] > 0.0)


def eq17_unstable(model: PlantModel, Kd: float) -> bool:
    """Eq. (17): the 6th-order coefficient (Jm + Kd) Jg Jl is negative, i.e. Kd < -Jm."""
    return Kd < -model.J_motor


def adjusted_Kd(J_motor_nominal: float, margin: float) -> float:
    """Eq. (19): Kd = -(1 - m) Jmn, inside the stability limit Kd > -Jm of eq. (18)."""
    if not 0.0 <= margin < 1.0:
        raise DesignError(f'Kd margin must be in [0, 1), got {margin!r}')
    return -(1.0 - margin) * J_motor_nominal


def check_stable(model: PlantModel, gains: PidGains) -> None:
    """Raise :class:`DesignError` if the gains make the three-inertia loop unstable.

    Eq. (18) first (Kd > -Jm), then the Hurwitz test of the whole 6th-order polynomial.
    """
    if gains.Kd <= -model.J_motor:
        raise DesignError(f'Kd = {gains.Kd:.6g} breaks eq. (18): the three-inertia loop needs '
                          f'Kd > -Jm = {-model.J_motor:.6g} N*m*s^2/rad')
    poly = closed_loop_polynomial(model, gains.Kp, gains.Ki, gains.Kd)
    if not is_hurwitz(poly):
        raise DesignError(f'Kp = {gains.Kp:.6g}, Ki = {gains.Ki:.6g}, Kd = {gains.Kd:.6g} make '
                          f'the '
                          'three-inertia loop unstable (its 6th-order closed-loop polynomial is '
                          'not Hurwitz)')


@dataclass(frozen=True)
class ControllerDesign:
    """The speed controller's gains and how they were reached."""

    gains: PidGains
    source: str                 # 'cdm' or 'manual'
    Kd_cdm: float | None
    eq17_unstable: bool
    Kd_adjusted: bool


def speed_controller_design(model: PlantModel, p: Mapping[str, Any]) -> ControllerDesign:
    """Gains for validated ``speed_controller`` parameters ``p``: CDM (+ eq. 19) or manual."""
    b = p['setpoint_weight']
    if not p['gains_from_design']:
        Kd = p['Kd']
        return ControllerDesign(PidGains(p['Kp'], p['Ki'], Kd, b), 'manual', None,
                                eq17_unstable(model, Kd), False)
    cdm = cdm_gains(model, p['gamma'])
    unstable = eq17_unstable(model, cdm.Kd)
    adjust = bool(p['adjust_Kd'] and unstable)
    Kd = adjusted_Kd(model.J_motor, p['Kd_margin']) if adjust else cdm.Kd
    return ControllerDesign(PidGains(cdm.Kp, cdm.Ki, Kd, b), 'cdm', cdm.Kd, unstable, adjust)


# --------------------------------------------------------------------------- describing function
def describing_function(amplitude, half_gap: float):
    """Equivalent gain Kl(A) of a dead zone of half width ``half_gap`` for input A sin(wt).

    Kl = 1 - (2/pi) [asin(d/A) + (d/A) sqrt(1 - (d/A)^2)] for A >= d, else 0; 0 <= Kl <= 1.
    """
    A = np.asarray(amplitude, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        r = np.where(A > half_gap, half_gap / np.where(A > 0, A, 1.0), 1.0)
    kl = 1.0 - (2.0 / np.pi) * (np.arcsin(r) + r * np.sqrt(np.clip(1.0 - r * r, 0.0, None)))
    kl = np.where(A > half_gap, kl, 0.0)
    return float(kl) if kl.ndim == 0 else kl


# --------------------------------------------------------------------------- choice of Kpf
def _Jeq(model: PlantModel, Kpf):
    return model.J_motor + (1.0 - np.asarray(Kpf, dtype=float)) * model.J_gear


def E_response(model: PlantModel, Kpf, omega):
    """E(jw) = (Jmn + Jgn) jw wm / Tm* with Ts = 0, ideal observer, linear gear (method.md §3).

    Broadcasts over ``Kpf`` and ``omega`` (rad/s).
    """
    s = 1j * np.asarray(omega, dtype=float)
    Jeq = _Jeq(model, Kpf)
    M = model.J_motor * model.J_gear / Jeq
    k, c = model.K_gear, model.c_gear
    return (model.J_gear * s ** 2 + c * s + k) / (M * s ** 2 + c * s + k)


def F_response(model: PlantModel, Kpf, omega):
    """F(jw) = wm / Ts with Tm* = 0, ideal observer, linear gear (rad/s per N*m)."""
    s = 1j * np.asarray(omega, dtype=float)
    Kpf = np.asarray(Kpf, dtype=float)
    Jeq = _Jeq(model, Kpf)
    C = model.K_gear / s + model.c_gear
    return -(1.0 - Kpf) / (s * (Jeq + model.J_motor * model.J_gear * s / C))


def peak_E(model: PlantModel, Kpf):
    """Ep = max over w of ``|E(jw)|``, exactly (eq. 12); vectorised over ``Kpf``.

    ``|E|^2 = N(x)/D(x)`` with x = w^2 and N, D quadratics; the stationary points are the roots of
    the quadratic N'D - ND', so the peak is one of those, x = 0 (``|E|`` = 1) or x -> inf (Jeq/Jm).
    Infinite when the mesh is undamped (cg = 0) and Kpf < 1.
    """
    Kpf = np.asarray(Kpf, dtype=float)
    Jeq = _Jeq(model, Kpf)
    M = model.J_motor * model.J_gear / Jeq
    k, c, Jg = model.K_gear, model.c_gear, model.J_gear
    n2, n1, n0 = Jg ** 2 + 0 * M, c * c - 2 * k * Jg + 0 * M, k * k + 0 * M
    d2, d1, d0 = M ** 2, c * c - 2 * k * M, k * k + 0 * M
    qa, qb, qc = n2 * d1 - n1 * d2, 2.0 * (n2 * d0 - n0 * d2), n1 * d0 - n0 * d1
    disc = np.sqrt(np.clip(qb * qb - 4 * qa * qc, 0.0, None))
    with np.errstate(divide='ignore', invalid='ignore'):
        safe = np.where(qa != 0, qa, 1.0)
        roots = np.stack([(-qb + disc) / (2 * safe), (-qb - disc) / (2 * safe),
                          np.where(qb != 0, -qc / np.where(qb != 0, qb, 1.0), -1.0)])
        roots = np.where(np.stack([qa != 0, qa != 0, qa == 0]), roots, -1.0)
        x = np.where(roots > 0, roots, 0.0)
        N = (n2 * x + n1) * x + n0
        D = (d2 * x + d1) * x + d0
        gain2 = np.where(D > 0, N / D, np.inf)
    candidates = np.concatenate([np.sqrt(gain2), np.ones((1,) + Kpf.shape),
                                 (Jeq / model.J_motor)[None, ...]], axis=0)
    ep = np.max(candidates, axis=0)
    return float(ep) if ep.ndim == 0 else ep


def _state_space(model: PlantModel, Kpf: float, bandwidth: float):
    """Motor-gear part with a finite-bandwidth observer: x = [thm - thg, wm, wg, z], u = [Tm*,
    Ts]."""
    m = model
    Jm, Jg, Kg, cg, Bm = m.J_motor, m.J_gear, m.K_gear, m.c_gear, m.B_motor
    g, Kb = bandwidth, ideal_gear_torque_ratio(m.J_motor, m.J_gear)
    # Tg = Kg x0 + cg (x1 - x2);  T_hat = x3 - g Jm x1;  Tm = (1 - Kpf Kb) Tm* + Kpf T_hat
    tg = np.array([Kg, cg, -cg, 0.0])
    tm_x = Kpf * np.array([0.0, -g * Jm, 0.0, 1.0])
    tm_u = np.array([1.0 - Kpf * Kb, 0.0])
    A = np.zeros((4, 4))
    B = np.zeros((4, 2))
    A[0] = [0.0, 1.0, -1.0, 0.0]
    A[1] = (tm_x - tg - np.array([0.0, Bm, 0.0, 0.0])) / Jm
    B[1] = tm_u / Jm
    A[2] = tg / Jg
    B[2] = [0.0, -1.0 / Jg]
    A[3] = -g * np.array([0.0, 0.0, 0.0, 1.0]) + g * (tm_x + np.array([0.0, g * Jm, 0.0, 0.0]))
    B[3] = g * tm_u
    return A, B


def observer_response(model: PlantModel, Kpf: float, bandwidth: float):
    """``response(omega) -> (E(jw), F(jw))`` with a gear torque observer of finite ``bandwidth``
    g (rad/s), for many calls at one ``Kpf`` (the motor speed's row of the resolvent, from its
    partial fractions: :func:`~.linear.resolvent_row`)."""
    A, B = _state_space(model, Kpf, bandwidth)
    speed = resolvent_row(A, B, 1)

    def response(omega):
        s = 1j * np.atleast_1d(np.asarray(omega, dtype=float))
        wm = speed(s)
        return model.J_1 * s * wm[:, 0], wm[:, 1]
    return response


def EF_response_observer(model: PlantModel, Kpf: float, omega, bandwidth: float):
    """E(jw) and F(jw) with a gear torque observer of finite ``bandwidth`` g (rad/s)."""
    return observer_response(model, Kpf, bandwidth)(omega)


def _peak_on_grid(func, lo: float = 1.0, hi: float = 1.0e6, n: int = 4000) -> float:
    """max |func(w)| over [lo, hi]: a log grid, then Brent's method around the best point."""
    from scipy.optimize import minimize_scalar  # lazily: the nodes import this module
    lw = np.linspace(math.log(lo), math.log(hi), n)
    mag = np.abs(func(np.exp(lw)))
    i = int(np.argmax(mag))
    a, b = lw[max(i - 1, 0)], lw[min(i + 1, n - 1)]
    res = minimize_scalar(lambda u: -abs(func(np.exp([u]))[0]), bounds=(a, b), method='bounded',
                          options={'xatol': 1e-12})
    return float(max(mag[i], -res.fun))


def tradeoff(model: PlantModel, Kpf, bandwidth: float | None = None):
    """Ep, Fr and Z (eqs. 12-14) for each ``Kpf``; ``bandwidth`` None for the ideal observer.

    Fr = ``|F(j wr)|`` at the two-inertia resonance wr; Z = Ep / ((Jmn + Jgn) wr Fr).
    """
    Kpf = np.atleast_1d(np.asarray(Kpf, dtype=float))
    wr = model.omega_r
    if bandwidth is None:
        Ep = np.atleast_1d(peak_E(model, Kpf))
        Fr = np.abs(F_response(model, Kpf, wr))
    else:
        Ep = np.empty_like(Kpf)
        Fr = np.empty_like(Kpf)
        for i, k in enumerate(Kpf):
            response = observer_response(model, k, bandwidth)
            Ep[i] = _peak_on_grid(lambda w, r=response: r(w)[0])
            Fr[i] = abs(response([wr])[1][0])
    with np.errstate(divide='ignore'):
        Z = Ep / (model.J_1 * wr * Fr)
    return Ep, Fr, Z


@dataclass(frozen=True)
class KpfChoice:
    """Kpf* minimising Z over [0, 1), the minimum, and the band where Z <= (1 + tol) Z_min."""

    Kpf: float
    Z_min: float
    band: tuple[float, float]
    tolerance: float


def optimal_Kpf(model: PlantModel, bandwidth: float | None = None, tolerance: float = 0.01,
                grid: int = 201, index=None) -> KpfChoice:
    """Eq. (15): Kpf* = argmin Z(Kpf) over 0 <= Kpf < 1, refined to 1e-9, with its flat band.

    ``index(Kpf_array) -> (Ep, Fr, Z)`` replaces :func:`tradeoff` (the sampled loop's, say).
    """
    from scipy.optimize import brentq, minimize_scalar
    index = index or (lambda ks: tradeoff(model, ks, bandwidth))

    def Z(k):
        return float(index(np.array([k]))[2][0])

    ks = np.linspace(0.0, 1.0, grid)[:-1]
    zs = index(ks)[2]
    if not np.any(np.isfinite(zs)):
        raise DesignError('Z(Kpf) is infinite everywhere: the mesh needs contact damping c_gear > '
                          '0')
    i = int(np.nanargmin(zs))
    lo, hi = ks[max(i - 1, 0)], ks[min(i + 1, len(ks) - 1)] if i + 1 < len(ks) else ks[i]
    if hi > lo:
        res = minimize_scalar(Z, bounds=(lo, hi), method='bounded', options={'xatol': 1e-9})
        k_opt, z_min = (float(res.x), float(res.fun)) if res.fun <= zs[i] else (ks[i], zs[i])
    else:
        k_opt, z_min = float(ks[i]), float(zs[i])
    level = (1.0 + tolerance) * z_min

    def excess(k):
        return Z(k) - level

    left = 0.0 if excess(0.0) <= 0 else brentq(excess, 0.0, k_opt, xtol=1e-9)
    top = ks[-1] + 0.5 * (1.0 - ks[-1])
    right = top if excess(top) <= 0 else brentq(excess, k_opt, top, xtol=1e-9)
    return KpfChoice(k_opt, z_min, (float(left), float(right)), tolerance)


# --------------------------------------------------------------------------- the whole design
@dataclass(frozen=True)
class DesignSummary:
    """Everything ``backlash-testbench design`` reports of the design, SI units: the CDM gains
    (N*m*s/rad, N*m/rad, N*m*s^2/rad), eq. (17)'s instability and eq. (19)'s Kd, the Hurwitz tests,
    Z(Kpf) and Kpf*. :meth:`as_dict` is its ``--json``."""

    Kp: float
    Ki: float
    Kd_cdm: float
    #: the Kd the controller runs: eq. (19)'s where eq. (17) says the CDM one is unstable
    Kd: float
    #: CDM equivalent time constant (s) and stability limit
    tau: float
    S: float
    gamma: list[float]
    #: the stability indices of the two-inertia polynomial with the CDM gains (equal to gamma)
    gamma_check: list[float]
    #: resonance and anti-resonance (rad/s)
    omega_r: float
    omega_a: float
    eq17_unstable: bool
    Kd_adjusted: bool
    #: eq. (18): Kd must stay above -J_motor (N*m*s^2/rad)
    Kd_limit_eq18: float
    two_inertia_stable: bool
    three_inertia_stable_cdm: bool
    three_inertia_stable_adjusted: bool
    three_inertia_polynomial: list[float]
    #: the ideal gear-torque ratio J_gear / (J_motor + J_gear)
    Kb: float
    Kpf_opt: float
    Z_min: float
    Kpf_flat_band: list[float]
    Kpf_flat_tolerance: float
    #: rows of (Kpf, Ep, Fr, Z)
    Z_curve: list[list[float]]
    #: with an observer of this bandwidth (rad/s) instead of an ideal one
    observer_bandwidth: float | None = None
    Kpf_opt_observer: float | None = None
    Kpf_flat_band_observer: list[float] | None = None

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values; the observer's three only when one was given."""
        out = dict(vars(self))
        if self.observer_bandwidth is None:
            for key in ('observer_bandwidth', 'Kpf_opt_observer', 'Kpf_flat_band_observer'):
                del out[key]
        return out


def design_summary(model: PlantModel, controller: Mapping[str, Any],
                   observer_bandwidth: float | None = None, z_points: int = 101) -> DesignSummary:
    """The whole design of ``model`` with the speed controller's parameters ``controller``; Z(Kpf)
    on ``z_points`` values in [0, 1), Kpf* also with an observer of ``observer_bandwidth``."""
    cdm = cdm_gains(model, controller['gamma'])
    chosen = speed_controller_design(model, {**controller, 'gains_from_design': True})
    g = chosen.gains
    ks = np.linspace(0.0, 1.0, z_points)[:-1]
    Ep, Fr, Z = tradeoff(model, ks)
    kpf = optimal_Kpf(model)
    observer: dict[str, Any] = {}
    if observer_bandwidth is not None:
        obs = optimal_Kpf(model, observer_bandwidth)
        observer = {'observer_bandwidth': observer_bandwidth, 'Kpf_opt_observer': obs.Kpf,
                    'Kpf_flat_band_observer': list(obs.band)}
    return DesignSummary(
        Kp=cdm.Kp, Ki=cdm.Ki, Kd_cdm=cdm.Kd, Kd=g.Kd, tau=cdm.tau, S=cdm.S,
        gamma=list(cdm.gamma),
        gamma_check=stability_indices(two_inertia_polynomial(model, cdm.Kp, cdm.Ki,
                                                             cdm.Kd)).tolist(),
        omega_r=model.omega_r, omega_a=model.omega_a,
        eq17_unstable=chosen.eq17_unstable, Kd_adjusted=chosen.Kd_adjusted,
        Kd_limit_eq18=-model.J_motor,
        two_inertia_stable=is_hurwitz(closed_loop_polynomial(model, cdm.Kp, cdm.Ki, cdm.Kd,
                                                             rigid_gear=True)),
        three_inertia_stable_cdm=is_hurwitz(closed_loop_polynomial(model, cdm.Kp, cdm.Ki,
                                                                   cdm.Kd)),
        three_inertia_stable_adjusted=is_hurwitz(closed_loop_polynomial(model, g.Kp, g.Ki,
                                                                        g.Kd)),
        three_inertia_polynomial=closed_loop_polynomial(model, g.Kp, g.Ki, g.Kd).tolist(),
        Kb=ideal_gear_torque_ratio(model.J_motor, model.J_gear),
        Kpf_opt=kpf.Kpf, Z_min=kpf.Z_min, Kpf_flat_band=list(kpf.band),
        Kpf_flat_tolerance=kpf.tolerance,
        Z_curve=np.column_stack([ks, Ep, Fr, Z]).tolist(), **observer)
