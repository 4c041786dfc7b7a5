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

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import cont2discrete

from ..errors import DesignError
from .compensator import ideal_gear_torque_ratio
from .linear import contact_state_space
from .model import PlantModel
from .observer import DISCRETIZATIONS
from .pid import PidGains

#: |eigenvalue| at or above this is not asymptotically stable (a pure integrator sits at 1 exactly).
STABILITY_RADIUS = 1.0 - 1e-9


@dataclass(frozen=True)
class SampledLoop:
    """What the sampled loop consists of (SI units).

    ``model``: the bench (nominal parameters); ``J_motor_nominal``: the observer's and the
    compensator's Jmn (default ``model.J_motor``); ``command_delay_periods``: 0 = the command
    computed from sample k is applied from sample k (lockstep), 1 = from sample k + 1 (a drive).
    """

    model: PlantModel
    gains: PidGains
    period: float
    Kpf: float
    observer_bandwidth: float
    observer_form: str = 'zoh'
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


def transition_matrix(loop: SampledLoop) -> np.ndarray:
    """The one-step map X[k+1] = M X[k] of the loop with zero reference and disturbance.

    X = [bench state (5, rigid 3), observer z, wm[k-1], PID integral, filtered derivative[k-1],
    Tm[k-1] ... Tm[k-1-d]] with d the command delay. Built column by column from :func:`_step`,
    which is the blocks' own arithmetic, so the matrix cannot drift from the equations it states.
    """
    A, B, C = contact_state_space(loop.model, loop.rigid)
    Ad, Bd, *_ = cont2discrete((A, B, C, np.zeros((2, 1))), loop.period, method='zoh')
    n = A.shape[0]
    size = n + 4 + loop.command_delay_periods + 1
    return np.column_stack([_step(loop, Ad, Bd[:, 0], C[0], n, e) for e in np.eye(size)])


def _step(loop: SampledLoop, Ad, Bd, c_wm, n: int, X: np.ndarray) -> np.ndarray:
    x = X[:n]
    z, wm_prev, integral, derivative_prev = X[n:n + 4]
    commands = X[n + 4:]                      # Tm[k-1], Tm[k-2], ..., Tm[k-1-d]
    d = loop.command_delay_periods
    Tc, g = loop.period, loop.observer_bandwidth
    Jmn = loop.model.J_motor
    a = math.exp(-g * Tc)
    applied_prev = commands[d]                # the torque the bench felt over the last period
    wm = c_wm @ x
    # Gear torque observer (observer.GearTorqueObserver.step after its first sample).
    if loop.observer_form == 'momentum':
        z = a * z + (1.0 - a) * (applied_prev - Jmn * (wm - wm_prev) / Tc)
        estimate = z
    else:
        z = a * z + (1.0 - a) * (applied_prev + g * Jmn * wm_prev)
        estimate = z - g * Jmn * wm
    # Two-degree-of-freedom PID (pid.TwoDofPid.update), reference 0.
    Tf = loop.derivative_filter
    derivative = (Tf * derivative_prev + (wm - wm_prev)) / (Tf + Tc)
    gains = loop.gains
    torque_reference = -gains.Kp * wm + gains.Ki * integral - gains.Kd * derivative
    integral = integral - wm * Tc
    # Compensator (compensator.GearTorqueCompensator.update).
    Kb = ideal_gear_torque_ratio(Jmn, loop.model.J_gear)
    command = torque_reference + loop.Kpf * (estimate - Kb * torque_reference)
    applied = command if d == 0 else commands[d - 1]
    x = Ad @ x + Bd * applied
    return np.concatenate([x, [z, wm, integral, derivative], [command], commands[:-1]])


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
            f'Kp = {g.Kp:.6g}, Ki = {g.Ki:.6g}, Kd = {g.Kd:.6g} with Kpf = {loop.Kpf:.6g}, observer '
            f'g = {loop.observer_bandwidth:.6g} rad/s ({loop.observer_form}) make the loop sampled '
            f'at Tc = {loop.period:.6g} s unstable (command delay {loop.command_delay_periods}; '
            f'spectral radius {s.spectral_radius:.6g} >= 1, at {s.dominant_hz:.4g} Hz)')
    return s
