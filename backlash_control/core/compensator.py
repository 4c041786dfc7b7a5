"""Gear torque compensator (method.md §2, eqs. 9-11).

    Tm = Tm* + Kpf (T_hat_g - Kb Tm*),   Kb = Jgn / (Jmn + Jgn)

With Kpf = 1 and a perfect estimate the motor sees one nominal inertia, wm/Tm* = 1/((Jmn + Jgn) s);
in general Jm s wm = (1 - Kpf Kb) Tm* - (1 - Kpf) Tg.
"""
from __future__ import annotations

import math

from ..errors import ConfigError
from .inputs import InputBounds, checked


def ideal_gear_torque_ratio(J_motor: float, J_gear: float) -> float:
    """Kb = Jg / (Jm + Jg): the share of Tm the gear carries without backlash and with Ts = 0."""
    return J_gear / (J_motor + J_gear)


class GearTorqueCompensator:
    """Adds Kpf (T_hat_g - Kb Tm*) to the speed controller's torque reference.

    Parameters
    ----------
    Kpf : float
        Compensation gain in [0, 1].
    Kb : float
        Ideal gear torque ratio Jgn/(Jmn + Jgn), see :func:`ideal_gear_torque_ratio`.
    """

    def __init__(self, Kpf: float, Kb: float, bounds: InputBounds = InputBounds()):
        self.bounds = bounds
        self.Kb = float(Kb)
        self.Kpf = 0.0
        self.set_Kpf(Kpf)

    def set_Kpf(self, Kpf: float) -> None:
        """Change the gain (takes effect at the next :meth:`update`)."""
        Kpf = float(Kpf)
        if not (math.isfinite(Kpf) and 0.0 <= Kpf <= 1.0):
            raise ConfigError(f'gear torque compensator: Kpf must be in [0, 1], got {Kpf!r}')
        self.Kpf = Kpf

    def update(self, torque_reference: float, gear_torque_estimate: float) -> float:
        """Motor torque command Tm (N*m) from Tm* and T_hat_g (both N*m)."""
        block, bound = 'gear torque compensator', self.bounds.torque
        tm_star = checked(block, 'torque_reference', torque_reference, bound)
        tg_hat = checked(block, 'gear_torque_estimate', gear_torque_estimate, bound)
        return tm_star + self.Kpf * (tg_hat - self.Kb * tm_star)
