"""The control loop wired from parameters: the same objects offline and inside the nodes.

One step k (t_k = k Tc), in the order the distributed run follows too:

1. the plant reports its state at t_k and the torque Tm[k-1] it applied over the last period;
2. the scenario gives the speed reference w*[k] and the load torque Td[k];
3. the observer takes wm[k] and Tm[k-1] and estimates T_hat_g[k];
4. the PID computes Tm*[k] from w*[k] and wm[k];
5. the compensator pairs Tm*[k] with T_hat_g[k] into the command Tm[k];
6. the plant applies Tm[k] (saturated) and Td[k] for one period.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from plant_node.model import ThreeInertiaPlant

from .compensator import GearTorqueCompensator, ideal_gear_torque_ratio
from .design import ControllerDesign, speed_controller_design
from .observer import GearTorqueObserver
from .params import COMPENSATOR, CONTROLLER, OBSERVER, PLANT, PlantModel, TestbenchConfig
from .pid import TwoDofPid


def build_plant(p: Mapping[str, Any]) -> ThreeInertiaPlant:
    """The simulated bench from validated ``plant`` parameters."""
    return ThreeInertiaPlant(PlantModel.from_params(p), substeps=p['substeps'],
                             rigid_gear=p['rigid_gear'])


def build_observer(p: Mapping[str, Any]) -> GearTorqueObserver:
    """The gear torque observer from validated ``gear_torque_observer`` parameters."""
    return GearTorqueObserver(p['model.J_motor'], p['bandwidth'], p['control_period'],
                              p['discretization'])


def build_controller(p: Mapping[str, Any]) -> tuple[TwoDofPid, ControllerDesign]:
    """The PID (and how its gains were chosen) from validated ``speed_controller`` parameters."""
    design = speed_controller_design(PlantModel.from_params(p), p)
    pid = TwoDofPid(design.gains, p['control_period'], p['torque_limit'], p['derivative_filter'])
    return pid, design


def build_compensator(p: Mapping[str, Any]) -> GearTorqueCompensator:
    """The compensator from validated ``gear_torque_compensator`` parameters (Kb from the model)."""
    return GearTorqueCompensator(p['Kpf'], ideal_gear_torque_ratio(p['model.J_motor'],
                                                                   p['model.J_gear']))


@dataclass(frozen=True)
class ScenarioSignals:
    """Speed reference and load torque as functions of the step index (exact, no float drift)."""

    period: float
    speed_reference: float
    reference_step: int
    disturbance_torque: float
    disturbance_step: int
    steps: int

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> 'ScenarioSignals':
        """From validated ``plant`` parameters (``scenario.*`` and ``control_period``)."""
        Tc = p['control_period']
        return cls(Tc, p['scenario.speed_reference'], round(p['scenario.reference_time'] / Tc),
                   p['scenario.disturbance_torque'], round(p['scenario.disturbance_time'] / Tc),
                   max(1, round(p['scenario.duration'] / Tc)))

    def at(self, k: int) -> tuple[float, float]:
        """(w*[k] in rad/s, Td[k] in N*m)."""
        ref = self.speed_reference if k >= self.reference_step else 0.0
        dist = self.disturbance_torque if k >= self.disturbance_step else 0.0
        return ref, dist


#: Columns of a recorded run, one value per step, SI units.
COLUMNS = ('time', 'speed_reference', 'load_torque', 'theta_motor', 'omega_motor', 'theta_gear',
           'omega_gear', 'theta_load', 'omega_load', 'gear_torque', 'shaft_torque',
           'applied_torque_prev', 'gear_torque_estimate', 'torque_reference', 'motor_torque_command')


@dataclass
class Trajectory:
    """A run: ``columns[name]`` is an array over steps k = 0 .. N-1 (see :data:`COLUMNS`)."""

    columns: dict[str, np.ndarray]
    info: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def steps(self) -> int:
        return len(self.columns['time'])


class TrajectoryRecorder:
    """Collects one row per step; ``finish()`` turns them into a :class:`Trajectory`."""

    def __init__(self):
        self._rows: list[tuple] = []

    def add(self, *row: float) -> None:
        self._rows.append(row)

    def finish(self, info: dict[str, Any] | None = None) -> Trajectory:
        data = np.array(self._rows, dtype=float).reshape(-1, len(COLUMNS))
        return Trajectory({c: data[:, i].copy() for i, c in enumerate(COLUMNS)}, info or {})


def simulate(config: TestbenchConfig, progress=None) -> Trajectory:
    """Run one scenario offline with the configuration's four nodes' parameters."""
    plant = build_plant(config.node(PLANT))
    observer = build_observer(config.node(OBSERVER))
    pid, design = build_controller(config.node(CONTROLLER))
    compensator = build_compensator(config.node(COMPENSATOR))
    signals = ScenarioSignals.from_params(config.node(PLANT))
    Tc = signals.period
    rec = TrajectoryRecorder()
    for k in range(signals.steps):
        s = plant.state()
        tm_prev = plant.applied_torque
        ref, dist = signals.at(k)
        tg_hat = observer.step(s.omega_motor, tm_prev)
        tm_star = pid.update(ref, s.omega_motor)
        tm_cmd = compensator.update(tm_star, tg_hat)
        rec.add(k * Tc, ref, dist, s.theta_motor, s.omega_motor, s.theta_gear, s.omega_gear,
                s.theta_load, s.omega_load, s.gear_torque, s.shaft_torque, tm_prev, tg_hat,
                tm_star, tm_cmd)
        plant.advance(tm_cmd, dist, Tc)
        if progress is not None:
            progress(k + 1, signals.steps)
    info = {'gains': {'Kp': design.gains.Kp, 'Ki': design.gains.Ki, 'Kd': design.gains.Kd,
                      'setpoint_weight': design.gains.setpoint_weight},
            'Kpf': compensator.Kpf, 'rigid_gear': plant.rigid_gear}
    return Trajectory(rec.finish().columns, info)
