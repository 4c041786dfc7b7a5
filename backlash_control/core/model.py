"""The bench's mechanics: the parameters of the three-inertia model, SI units.

Every core block (simulation, design, identification) takes its physics from a :class:`PlantModel`;
the parameter layer builds one from the ``model.*`` parameters of a node.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping


@dataclass(frozen=True)
class PlantModel:
    """The testbench's mechanical model (Table 1), SI units, all referred to the motor side."""

    J_motor: float
    J_gear: float
    J_load: float
    K_shaft: float
    K_gear: float
    c_gear: float
    c_shaft: float = 0.0
    B_motor: float = 0.0
    B_load: float = 0.0
    backlash: float = 0.0
    torque_limit: float = math.inf

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> 'PlantModel':
        """Build from validated node parameters (the ``model.*`` keys)."""
        return cls(**{k[len('model.'):]: v for k, v in p.items() if k.startswith('model.')})

    def with_(self, **changes: float) -> 'PlantModel':
        """A copy with some values changed."""
        return replace(self, **changes)

    @property
    def J_1(self) -> float:
        """Motor-side inertia of the rigid two-inertia model, Jm + Jg (kg*m^2)."""
        return self.J_motor + self.J_gear

    @property
    def omega_a(self) -> float:
        """Anti-resonance frequency of the two-inertia model, sqrt(Ks/Jl) (rad/s)."""
        return math.sqrt(self.K_shaft / self.J_load)

    @property
    def omega_r(self) -> float:
        """Resonance frequency of the two-inertia model, sqrt(Ks (1/J1 + 1/Jl)) (rad/s)."""
        return math.sqrt(self.K_shaft * (1.0 / self.J_1 + 1.0 / self.J_load))
