"""Two-degree-of-freedom PID speed controller, eq. (16) of the paper (method.md §4).

    Tm* = Kp (b w* - wm) + Ki integral(w* - wm) dt - Kd dwm/dt

Setpoint weight b on the proportional term only; derivative on the measurement only (no derivative
kick on a reference step). Discretised with period Tc: forward-Euler integral, backward-difference
derivative through an optional first-order filter of time constant ``derivative_filter`` (s).

Anti-windup is *conditional integration* (clamping): while the output is saturated, the error that
would drive it further into saturation is not integrated. It needs no tuning parameter and leaves
the linear behaviour untouched.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ConfigError, InputError
from .inputs import InputBounds, checked


@dataclass(frozen=True)
class PidGains:
    """Kp (N*m*s/rad), Ki (N*m/rad), Kd (N*m*s^2/rad), setpoint weight b (dimensionless)."""

    Kp: float
    Ki: float
    Kd: float
    setpoint_weight: float = 1.0

    def __post_init__(self):
        for name in ('Kp', 'Ki', 'Kd', 'setpoint_weight'):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ConfigError(f'PID gain {name} must be finite, got {value!r}')


class TwoDofPid:
    """Discrete two-degree-of-freedom PID with output saturation and conditional integration.

    Parameters
    ----------
    gains : PidGains
    period : float
        Control period Tc (s), positive.
    torque_limit : float
        Output saturation ``|Tm*|`` <= torque_limit (N*m); ``inf`` for none.
    derivative_filter : float
        Time constant (s) of the first-order filter on the derivative; 0 for a plain difference.
    """

    def __init__(self, gains: PidGains, period: float, torque_limit: float = math.inf,
                 derivative_filter: float = 0.0, bounds: InputBounds = InputBounds()):
        self.bounds = bounds
        if not (math.isfinite(period) and period > 0.0):
            raise ConfigError(f'PID period must be positive and finite, got {period!r}')
        if not torque_limit > 0.0:
            raise ConfigError(f'PID torque_limit must be positive, got {torque_limit!r}')
        if not (math.isfinite(derivative_filter) and derivative_filter >= 0.0):
            raise ConfigError(f'PID derivative_filter must be >= 0 and finite, '
                             f'got {derivative_filter!r}')
        self.gains = gains
        self.period = float(period)
        self.torque_limit = float(torque_limit)
        self.derivative_filter = float(derivative_filter)
        self.reset()

    def reset(self) -> None:
        """Zero integral and derivative state."""
        self.integral = 0.0          # rad, integral of the speed error
        self._omega_prev: float | None = None
        self._derivative = 0.0       # rad/s^2, filtered dwm/dt
        self._integrated_error = 0.0  # rad/s, the error the last update integrated
        self.saturated = False
        self.output = 0.0

    def set_gains(self, gains: PidGains) -> None:
        """New gains, used from the next :meth:`update` on."""
        self.gains = gains

    def update(self, speed_reference: float, omega_motor: float,
               interval: float | None = None) -> float:
        """Tm* (N*m) for w* and wm (rad/s) at this sample; then advance the integral.

        ``interval`` (s): the time since the sample before, when that was not one period (a
        wall-clock block that skipped samples); the derivative uses it, and the integral, which
        took the last error over one period, takes it over the rest of the interval.
        A non-finite input raises :class:`InputError` and leaves the controller as it was.
        """
        r = checked('speed controller', 'speed_reference', speed_reference, self.bounds.speed)
        y = checked('speed controller', 'omega_motor', omega_motor, self.bounds.speed)
        g = self.gains
        Tc = self.period
        if interval is not None and interval != Tc:
            if not (math.isfinite(interval) and interval > 0.0):
                raise InputError(f'speed controller: interval must be positive and finite, '
                                 f'got {interval!r}')
            self.integral += self._integrated_error * (interval - Tc)
            Tc = float(interval)
        if self._omega_prev is None:
            derivative = 0.0
        else:
            Tf = self.derivative_filter
            derivative = (Tf * self._derivative + (y - self._omega_prev)) / (Tf + Tc)
        error = r - y
        unsat = (g.Kp * (g.setpoint_weight * r - y) + g.Ki * self.integral - g.Kd * derivative)
        lim = self.torque_limit
        out = min(max(unsat, -lim), lim)
        self.saturated = out != unsat
        # Conditional integration: do not integrate an error that pushes deeper into saturation.
        self._integrated_error = 0.0
        if not ((unsat > lim and error > 0.0) or (unsat < -lim and error < 0.0)):
            self.integral += error * self.period      # until the next sample, one period on
            self._integrated_error = error
        self._derivative = derivative
        self._omega_prev = y
        self.output = out
        return out
