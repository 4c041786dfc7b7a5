"""The sampled loop: bench in contact, gear torque observer, PID, compensator and the drive's
command delay, as one discrete linear system.

The continuous design check (``design.check_stable``, eq. 18 and Hurwitz) knows neither the control
period nor the observer nor a drive that applies a command one period late; a stiff loop that is
stable in s can be unstable at Tc. Here every block is written in the difference equations the
project's blocks run (``observer.GearTorqueObserver``, ``pid.TwoDofPid``,
``compensator.GearTorqueCompensator``), the bench is the zero-order-hold sample of
``linear.contact_state_space`` (exact for a held torque), and the loop is stable when every
eigenvalue of its one-step map lies strictly inside the unit circle. Saturation and backlash are
left out: this is the loop in contact, small-signal, which is where a retune must not make it ring.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from .compensator import ideal_gear_torque_ratio
from .linear import contact_state_space, resolvent_row, zero_order_hold
from .model import PlantModel
from .observer import DEFAULT_DISCRETIZATION, DISCRETIZATIONS
from .pid import PidGains

#: ``|eigenvalue|`` at or above this is not asymptotically stable (a pure integrator sits at 1
#: exactly).
STABILITY_RADIUS = 1.0 - 1e-9


@dataclass(frozen=True)
class SampledLoop:
    """What the sampled loop consists of (SI units).

    ``model``: the bench as the nodes know it (nominal parameters; the observer's and the
    compensator's Jmn, Jgn are its J_motor, J_gear); ``command_delay_periods``: 0 = the command
    computed from sample k is applied from sample k (lockstep), 1 = from sample k + 1 (a drive);
    ``rigid``: the two-inertia bench.
    """

    model: PlantModel
    gains: PidGains
    period: float
    Kpf: float
    observer_bandwidth: float
    observer_form: str = DEFAULT_DISCRETIZATION
    derivative_filter: float = 0.0
    command_delay_periods: int = 0
    rigid: bool = False

    def __post_init__(self):
        if self.observer_form not in DISCRETIZATIONS:
            raise DesignError(f'sampled loop: observer form must be one of '
                              f'{", ".join(DISCRETIZATIONS)}, got {self.observer_form!r}')
        if not (math.isfinite(self.period) and self.period > 0.0):
            raise DesignError(f'sampled loop: period must be positive, got {self.period!r}')
        if int(self.command_delay_periods) != self.command_delay_periods or \
                self.command_delay_periods < 0:
            raise DesignError('sampled loop: command_delay_periods must be a whole number >= 0, '
                              f'got {self.command_delay_periods!r}')


def _blocks(loop: SampledLoop):
    A, B, C = contact_state_space(loop.model, loop.rigid)
    Ad, Bd = zero_order_hold(A, B, loop.period)
    n = A.shape[0]
    return Ad, Bd[:, 0], C[0], n, n + 4 + loop.command_delay_periods + 1


def transition_matrix(loop: SampledLoop) -> np.ndarray:
    """The one-step map X[k+1] = M X[k] of the loop with zero reference and disturbance.

    X = [bench state (5, rigid 3), observer z, wm[k-1], PID integral, filtered derivative[k-1],
    Tm[k-1] ... Tm[k-d], the torque applied over the last period] with d the command delay.
    Built column by column from :func:`_step`, which is the blocks' own arithmetic, so the matrix
    cannot drift from the equations it states.
    """
    Ad, Bd, c, n, size = _blocks(loop)
    return np.column_stack([_step(loop, Ad, Bd, c, n, e)[0] for e in np.eye(size)])


def open_loop(loop: SampledLoop) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the loop cut at the motor-torque input: u is the torque the bench gets (and
    the drive reports to the observer), y the torque the controllers would have it apply.

    The loop gain is L(z) = -C (zI - A)^-1 B (the loop closes with u = y); there is no direct
    feed-through (a command depends on the samples, not on the torque applied now).
    """
    Ad, Bd, c, n, size = _blocks(loop)
    zero = np.zeros(size)
    cols = [_step(loop, Ad, Bd, c, n, e, 0.0) for e in np.eye(size)]
    A = np.column_stack([x for x, _ in cols])
    C = np.array([[y for _, y in cols]])
    B = _step(loop, Ad, Bd, c, n, zero, 1.0)[0][:, None]
    return A, B, C


def _observe(form: str, g: float, Jmn: float, Tc: float, z: float, wm: float, wm_prev: float,
             applied_prev: float) -> tuple[float, float]:
    """(z, T_hat_g) of observer.GearTorqueObserver.step after its first sample."""
    a = math.exp(-g * Tc)
    if form == 'momentum':
        z = a * z + (1.0 - a) * (applied_prev - Jmn * (wm - wm_prev) / Tc)
        return z, z
    z = a * z + (1.0 - a) * (applied_prev + g * Jmn * wm_prev)
    return z, z - g * Jmn * wm


def _delayed(command: float, commands: np.ndarray) -> tuple[float, np.ndarray]:
    """The drive's delay line: (the command applied now, the line after this sample), with
    ``commands`` = [Tm[k-1], ..., Tm[k-d]] (empty without delay)."""
    if not len(commands):
        return command, commands
    return commands[-1], np.concatenate([[command], commands[:-1]])


def _step(loop: SampledLoop, Ad, Bd, c_wm, n: int, X: np.ndarray,
          u: float | None = None) -> tuple[np.ndarray, float]:
    """One period from state X: (next state, the torque the controllers apply). ``u`` given: the
    bench gets ``u`` instead (the loop cut at the motor-torque input)."""
    d = loop.command_delay_periods
    x = X[:n]
    z, wm_prev, integral, derivative_prev = X[n:n + 4]
    commands = X[n + 4:n + 4 + d]             # Tm[k-1], ..., Tm[k-d]
    applied_prev = X[n + 4 + d]               # the torque the bench felt over the last period
    Tc = loop.period
    Jmn = loop.model.J_motor
    wm = c_wm @ x
    z, estimate = _observe(loop.observer_form, loop.observer_bandwidth, Jmn, Tc, z, wm, wm_prev,
                           applied_prev)
    # Two-degree-of-freedom PID (pid.TwoDofPid.update), reference 0.
    Tf = loop.derivative_filter
    derivative = (Tf * derivative_prev + (wm - wm_prev)) / (Tf + Tc)
    gains = loop.gains
    torque_reference = -gains.Kp * wm + gains.Ki * integral - gains.Kd * derivative
    integral = integral - wm * Tc
    # Compensator (compensator.GearTorqueCompensator.update).
    Kb = ideal_gear_torque_ratio(Jmn, loop.model.J_gear)
    command = torque_reference + loop.Kpf * (estimate - Kb * torque_reference)
    y, commands = _delayed(command, commands)  # what the drive applies now: Tm[k-d]
    applied = y if u is None else u
    x = Ad @ x + Bd * applied
    return np.concatenate([x, [z, wm, integral, derivative], commands, [applied]]), y


@dataclass(frozen=True)
class Margins:
    """How far the stable sampled loop is from instability, at the motor-torque input.

    The bench's resonances make the loop gain cross 0 dB and -180 deg several times, so the
    classical single-crossing margins are ambiguous; these are exact for any number of crossings:

    ``gain_margin_db``: by how much the loop gain may grow before the loop goes unstable (dB;
    ``inf``: never, up to 80 dB); ``gain_reduction_margin_db``: by how much it may shrink (dB,
    <= 0; ``-inf``: down to -80 dB); both from the eigenvalues of the loop with that gain.
    ``phase_margin_deg``: the smallest phase lag that, added at the input, puts the loop gain on
    -1 at a gain crossover (Nyquist: the encirclements change only there), at
    ``gain_crossover_hz``. ``modulus_margin``: min ``|1 + L|``, the distance to -1.
    ``delay_margin_periods``: how many more periods of command delay it stays stable with.
    """

    gain_margin_db: float
    gain_reduction_margin_db: float
    phase_margin_deg: float
    gain_crossover_hz: float
    modulus_margin: float
    delay_margin_periods: int


def loop_gain(loop: SampledLoop, frequency_hz) -> np.ndarray:
    """L(e^(j w Tc)) at ``frequency_hz`` (Hz) of the loop cut at the motor-torque input."""
    A, B, C = open_loop(loop)
    zs = np.exp(2j * np.pi * np.asarray(frequency_hz, dtype=float) * loop.period)
    eye = np.eye(A.shape[0])
    X = np.linalg.solve(zs[:, None, None] * eye[None] - A[None],
                        np.broadcast_to(B, (len(zs),) + B.shape))
    return -(C @ X)[:, 0, 0]


#: Gain margins are searched up to this factor either way (80 dB).
GAIN_SEARCH = 1e4
#: Delay margins are searched up to this many extra periods.
DELAY_SEARCH = 50


def _gain_margin(A, B, C, up: bool) -> float:
    """The factor k (> 1 up, < 1 down) at which the loop closed with u = k y turns unstable."""
    def stable(k):
        return np.max(np.abs(np.linalg.eigvals(A + k * (B @ C)))) < STABILITY_RADIUS
    grid = np.geomspace(1.0, GAIN_SEARCH if up else 1.0 / GAIN_SEARCH, 161)[1:]
    prev = 1.0
    for k in grid:
        if not stable(k):
            lo, hi = prev, k                   # stable at lo, not at hi
            for _ in range(60):
                mid = math.sqrt(lo * hi)
                lo, hi = (mid, hi) if stable(mid) else (lo, mid)
            return math.sqrt(lo * hi)
        prev = k
    return math.inf if up else 0.0


def margins(loop: SampledLoop, points: int = 40000) -> Margins:
    """The :class:`Margins` of a sampled loop that is stable (:class:`DesignError` otherwise)."""
    check_sampled_stable(loop)
    A, B, C = open_loop(loop)
    up, down = _gain_margin(A, B, C, True), _gain_margin(A, B, C, False)
    f = np.geomspace(1e-2, 0.5 / loop.period * (1 - 1e-9), points)
    L = loop_gain(loop, f)
    mag = np.abs(L)
    pm, fgc = math.inf, math.nan
    for i in np.nonzero(np.sign(mag[:-1] - 1.0) != np.sign(mag[1:] - 1.0))[0]:
        t = (mag[i] - 1.0) / (mag[i] - mag[i + 1])
        step = np.angle(L[i + 1] / L[i])
        lag = math.degrees((np.angle(L[i]) + t * step + math.pi) % (2 * math.pi))
        if lag < pm:
            pm, fgc = lag, float(f[i] + t * (f[i + 1] - f[i]))
    delay = 0
    while delay < DELAY_SEARCH and sampled_stability(dataclasses.replace(
            loop, command_delay_periods=loop.command_delay_periods + delay + 1)).stable:
        delay += 1
    return Margins(20 * math.log10(up), 20 * math.log10(down) if down else -math.inf, pm, fgc,
                   float(np.min(np.abs(1.0 + L))), delay)


@dataclass(frozen=True)
class SampledStability:
    """Spectral radius of the one-step map; stable when below :data:`STABILITY_RADIUS`.

    ``dominant_hz``: the frequency of the eigenvalue of largest modulus (Hz; 0 for a real one), the
    tone an unstable loop rings at.
    """

    spectral_radius: float
    dominant_hz: float

    @property
    def stable(self) -> bool:
        return self.spectral_radius < STABILITY_RADIUS


def sampled_stability(loop: SampledLoop) -> SampledStability:
    """Whether the sampled loop is asymptotically stable, and how close it is."""
    eig = np.linalg.eigvals(transition_matrix(loop))
    i = int(np.argmax(np.abs(eig)))
    return SampledStability(float(abs(eig[i])),
                            float(abs(np.angle(eig[i])) / (2.0 * math.pi * loop.period)))


def check_sampled_stable(loop: SampledLoop) -> SampledStability:
    """Raise :class:`DesignError` naming the gains if the sampled loop is not stable."""
    s = sampled_stability(loop)
    if not s.stable:
        g = loop.gains
        raise DesignError(
            f'Kp = {g.Kp:.6g}, Ki = {g.Ki:.6g}, Kd = {g.Kd:.6g} with Kpf = {loop.Kpf:.6g}, '
            f'observer '
            f'g = {loop.observer_bandwidth:.6g} rad/s ({loop.observer_form}) make the loop '
            f'sampled '
            f'at Tc = {loop.period:.6g} s unstable (command delay {loop.command_delay_periods}; '
            f'spectral radius {s.spectral_radius:.6g} >= 1, at {s.dominant_hz:.4g} Hz)')
    return s


# --------------------------------------------------------------------------- Kpf* when sampled
def _motor_gear_system(model: PlantModel, Kpf: float, period: float, observer_bandwidth: float,
                       observer_form: str, command_delay_periods: int):
    """(M, B) of the sampled motor-gear part with observer, compensator and command delay:
    X = [wm, wg, thm - thg, observer z, wm[k-1], Tm[k-1] .. Tm[k-d], applied torque[k-1]],
    inputs [Tm*, Ts] held over the period."""
    m, Tc, d, g = model, period, command_delay_periods, observer_bandwidth
    Jm, Jg, Kg, cg = m.J_motor, m.J_gear, m.K_gear, m.c_gear
    A = np.array([[-(cg + m.B_motor) / Jm, cg / Jm, -Kg / Jm],
                  [cg / Jg, -cg / Jg, Kg / Jg],
                  [1.0, -1.0, 0.0]])
    B = np.array([[1.0 / Jm, 0.0], [0.0, -1.0 / Jg], [0.0, 0.0]])
    Ad, Bd = zero_order_hold(A, B, Tc)
    Kb = ideal_gear_torque_ratio(Jm, Jg)

    def step(X, r, Ts):
        x, (z, wm_prev), commands, applied_prev = X[:3], X[3:5], X[5:5 + d], X[5 + d]
        wm = x[0]
        z, estimate = _observe(observer_form, g, Jm, Tc, z, wm, wm_prev, applied_prev)
        applied, commands = _delayed(r + Kpf * (estimate - Kb * r), commands)
        x = Ad @ x + Bd @ np.array([applied, Ts])
        return np.concatenate([x, [z, wm], commands, [applied]])

    size = 5 + d + 1
    M = np.column_stack([step(e, 0.0, 0.0) for e in np.eye(size)])
    Bs = np.column_stack([step(np.zeros(size), 1.0, 0.0), step(np.zeros(size), 0.0, 1.0)])
    return M, Bs


def motor_gear_responses(model: PlantModel, Kpf: float, frequency_hz, period: float,
                         observer_bandwidth: float, observer_form: str = DEFAULT_DISCRETIZATION,
                         command_delay_periods: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """E and F of method.md §3 for the sampled motor-gear part (discrete observer, compensator,
    command delay, torques held over each period): E = (Jmn + Jgn) j w wm/Tm* with Ts = 0 and
    F = wm/Ts with Tm* = 0, at ``frequency_hz`` (below the Nyquist frequency)."""
    M, Bs = _motor_gear_system(model, Kpf, period, observer_bandwidth, observer_form,
                               command_delay_periods)
    w = 2 * np.pi * np.atleast_1d(np.asarray(frequency_hz, dtype=float))
    wm = resolvent_row(M, Bs, 0)(np.exp(1j * w * period))
    return model.J_1 * 1j * w * wm[:, 0], wm[:, 1]


def sampled_tradeoff(model: PlantModel, Kpf, period: float, observer_bandwidth: float,
                     observer_form: str = DEFAULT_DISCRETIZATION, command_delay_periods: int = 0,
                     points: int = 4000):
    """Ep, Fr and Z (eqs. 12-14) of the sampled motor-gear part for each ``Kpf``: Ep the peak of
    ``|E|`` below the Nyquist frequency (a log grid refined around its best point), Fr = ``|F|``
    at the two-inertia resonance, Z = Ep / ((Jmn + Jgn) wr Fr). Z is inf where the compensated
    motor is unstable by itself (an eigenvalue outside the unit circle; the free rigid-body mode
    sits on it)."""
    Kpf = np.atleast_1d(np.asarray(Kpf, dtype=float))
    fr = model.omega_r / (2 * np.pi)
    f = np.geomspace(0.1, 0.5 / period * (1 - 1e-6), points)
    Ep, Fr = np.empty_like(Kpf), np.empty_like(Kpf)
    args = (period, observer_bandwidth, observer_form, command_delay_periods)
    for i, k in enumerate(Kpf):
        M, _ = _motor_gear_system(model, k, *args)
        if np.max(np.abs(np.linalg.eigvals(M))) > 1.0 + 1e-9:
            Ep[i], Fr[i] = np.inf, 1.0
            continue
        E, _ = motor_gear_responses(model, k, f, *args)
        j = int(np.argmax(np.abs(E)))
        fine = np.geomspace(f[max(j - 1, 0)], f[min(j + 1, len(f) - 1)], 64)
        Ep[i] = max(np.max(np.abs(E)),
                    np.max(np.abs(motor_gear_responses(model, k, fine, *args)[0])))
        Fr[i] = abs(motor_gear_responses(model, k, [fr], *args)[1][0])
    return Ep, Fr, Ep / (model.J_1 * model.omega_r * Fr)
