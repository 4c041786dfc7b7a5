"""Gear torque observer (method.md §2): a disturbance observer on the motor.

    T_hat_g = g/(s + g) * (Tm - Jmn s wm)

realised without differentiating wm, for period Tc, a = exp(-g Tc), in one of two forms.

``momentum`` (the default, method.md §2's correction): filter the momentum balance over the last
period, which is exact for a torque held over the period whatever g Tc is::

    T_hat_g[k] = a T_hat_g[k-1] + (1 - a) (Tm[k-1] - Jmn (wm[k] - wm[k-1]) / Tc)

``zoh`` (method.md's original form): the zero-order-hold form with wm held over the period::

    T_hat_g[k] = z[k] - g Jmn wm[k]
    z[k+1]     = a z[k] + (1 - a) (Tm[k] + g Jmn wm[k])

While the motor accelerates at alpha the held wm biases it by (g Tc / (1 - a) - 1) Jmn alpha (45 %
of Jmn alpha at g = 8000 rad/s, Tc = 0.1 ms), so the compensated motor looks heavier than Jmn + Jgn
and the bench's best Kpf moves away from Z's. Tm is the torque actually applied (after the
drive's saturation).
"""
from __future__ import annotations

import math

from ..errors import ConfigError, InputError
from .inputs import InputBounds, checked

#: 'zoh': method.md's form (wm held over the period, biased while accelerating). 'momentum': filter
#: the momentum balance Tm[k-1] - Jmn (wm[k] - wm[k-1]) / Tc, exact for a held torque.
DISCRETIZATIONS = ('zoh', 'momentum')
#: The form every node and tool uses unless told otherwise.
DEFAULT_DISCRETIZATION = 'momentum'



class GearTorqueObserver:
    """Estimates the gear torque Tg (N*m) from the applied motor torque and the motor speed.

    Parameters
    ----------
    J_motor_nominal : float
        Nominal motor-side inertia Jmn (kg*m^2).
    bandwidth : float
        Observer bandwidth g (rad/s).
    period : float
        Control period Tc (s).
    """

    def __init__(self, J_motor_nominal: float, bandwidth: float, period: float,
                 discretization: str = DEFAULT_DISCRETIZATION,
                 bounds: InputBounds = InputBounds()):
        self.bounds = bounds
        if discretization not in DISCRETIZATIONS:
            raise ConfigError(f'gear torque observer: discretization must be one of '
                             f'{", ".join(DISCRETIZATIONS)}, got {discretization!r}')
        self.discretization = discretization
        for name, value in (('J_motor_nominal', J_motor_nominal), ('bandwidth', bandwidth),
                            ('period', period)):
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f'gear torque observer: {name} must be positive and finite, '
                                 f'got {value!r}')
        self.J_motor_nominal = float(J_motor_nominal)
        self.bandwidth = float(bandwidth)
        self.period = float(period)
        self._a = math.exp(-self.bandwidth * self.period)
        self.reset()

    def set_bandwidth(self, bandwidth: float) -> None:
        """Change g between steps, keeping the current estimate (no jump in T_hat_g)."""
        if not (math.isfinite(bandwidth) and bandwidth > 0.0):
            raise ConfigError(f'gear torque observer: bandwidth must be positive and finite, '
                             f'got {bandwidth!r}')
        if self.discretization == 'zoh' and self._omega_prev is not None:
            self._z = self.estimate + bandwidth * self.J_motor_nominal * self._omega_prev
        self.bandwidth = float(bandwidth)
        self._a = math.exp(-self.bandwidth * self.period)

    @staticmethod
    def _interval(interval: float) -> float:
        if not (math.isfinite(interval) and interval > 0.0):
            raise InputError(f'gear torque observer: interval must be positive and finite, '
                             f'got {interval!r}')
        return float(interval)

    def reset(self) -> None:
        """At rest: no torque, no estimate, no sample seen yet."""
        self._z = 0.0
        self._omega_prev: float | None = None
        self.estimate: float = 0.0

    def step(self, omega_motor: float, applied_torque_prev: float,
             interval: float | None = None) -> float:
        """Take sample k and return T_hat_g[k].

        ``omega_motor`` is wm[k] (rad/s); ``applied_torque_prev`` is Tm[k-1] (N*m), the torque the
        drive applied over the period that ended at sample k (ignored at the first sample).
        ``interval`` (s) is the time since the sample taken before, when that was not one period
        (a wall-clock block that skipped samples); the torque is taken as held over it.
        A non-finite input raises :class:`InputError` and leaves the observer as it was.
        """
        wm = checked('gear torque observer', 'omega_motor', omega_motor, self.bounds.speed)
        tm_prev = checked('gear torque observer', 'applied_torque_prev', applied_torque_prev,
                          self.bounds.torque)
        gJ = self.bandwidth * self.J_motor_nominal
        dt, a = self.period, self._a
        if interval is not None and interval != self.period:
            dt, a = self._interval(interval), math.exp(-self.bandwidth * interval)
        if self.discretization == 'momentum':
            if self._omega_prev is not None:
                # Average gear torque over the last period, exact for a held Tm (momentum balance).
                measured = tm_prev - self.J_motor_nominal * (wm - self._omega_prev) / dt
                self._z = a * self._z + (1.0 - a) * measured
            self._omega_prev = wm
            self.estimate = self._z
            return self.estimate
        z = self._z
        if self._omega_prev is not None:
            z = a * z + (1.0 - a) * (tm_prev + gJ * self._omega_prev)
        else:
            # Start in steady state for the first sample, so the estimate begins at zero.
            z = gJ * wm
        self._z = z
        self._omega_prev = wm
        self.estimate = z - gJ * wm
        return self.estimate
