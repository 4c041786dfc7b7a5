"""What identification reports per quantity: an estimate with its uncertainty, or the reason
there is none; the thresholds that decide which."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ...errors import IdentificationError

#: A quantity whose relative standard uncertainty exceeds this is reported as not determined.
MAX_RELATIVE_STD = 0.10
#: Relative uncertainty of a prior value: where the data said nothing, and the hold on the mesh
#: where a periodic excitation's band does not reach it.
PRIOR_RELATIVE_STD = 0.3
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

    @property
    def known(self) -> tuple[float, float]:
        """(value, std) of a determined estimate; :class:`IdentificationError` naming it if not."""
        if self.value is None or self.std is None:
            raise IdentificationError(f'{self.name} is not determined: {self.reason}')
        return self.value, self.std

    def as_dict(self) -> dict[str, Any]:
        return {'value': self.value, 'std': self.std, 'unit': self.unit,
                'determined': self.determined, 'reason': self.reason}


def undetermined(name: str, reason: str) -> Estimate:
    return Estimate(name, None, None, QUANTITIES[name], reason)
