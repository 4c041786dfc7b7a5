"""The control loop wired from parameters: the same objects offline and inside the nodes.

One step k (t_k = k Tc), in the order the distributed run follows too:

1. the plant reports its state at t_k and the torque Tm[k-1] it applied over the last period;
2. the scenario gives the speed reference w*[k], the load torque Td[k] and, in an
   identification experiment, an excitation torque that the bridge adds to the command;
3. the observer takes wm[k] and Tm[k-1] and estimates T_hat_g[k];
4. the PID computes Tm*[k] from w*[k] and wm[k];
5. the compensator pairs Tm*[k] with T_hat_g[k] into the command Tm[k];
6. the plant applies Tm[k] (plus the excitation, saturated) and Td[k] for one period.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from plant_node.model import ThreeInertiaPlant

from .compensator import GearTorqueCompensator, ideal_gear_torque_ratio
from .design import ControllerDesign, check_stable, speed_controller_design
from .excitation import Excitation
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


# Live retuning: how validated new parameters reach a running block (applied between steps).
def retune_observer(observer: GearTorqueObserver, p: Mapping[str, Any]) -> None:
    observer.set_bandwidth(p['bandwidth'])


def retune_controller(pid: TwoDofPid, p: Mapping[str, Any]) -> None:
    pid.set_gains(speed_controller_design(PlantModel.from_params(p), p).gains)
    pid.torque_limit = p['torque_limit']
    pid.derivative_filter = p['derivative_filter']


def retune_compensator(compensator: GearTorqueCompensator, p: Mapping[str, Any]) -> None:
    compensator.set_Kpf(p['Kpf'])


def check_controller_change(p: Mapping[str, Any]) -> None:
    """A live change of the speed controller must leave the three-inertia loop stable."""
    model = PlantModel.from_params(p)
    check_stable(model, speed_controller_design(model, p).gains)


@dataclass(frozen=True)
class ScenarioSignals:
    """Speed reference, load torque and excitation as functions of the step index (exact, no
    float drift)."""

    period: float
    speed_reference: float
    reference_step: int
    disturbance_torque: float
    disturbance_step: int
    steps: int
    excitation: Excitation | None = None

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> 'ScenarioSignals':
        """From validated ``plant`` parameters (``scenario.*`` and ``control_period``)."""
        Tc = p['control_period']
        exc = Excitation.from_params(p)
        return cls(Tc, p['scenario.speed_reference'], round(p['scenario.reference_time'] / Tc),
                   p['scenario.disturbance_torque'], round(p['scenario.disturbance_time'] / Tc),
                   max(1, round(p['scenario.duration'] / Tc)),
                   None if exc.kind == 'none' else exc)

    def at(self, k: int) -> tuple[float, float]:
        """(w*[k] in rad/s, Td[k] in N*m)."""
        ref = self.speed_reference if k >= self.reference_step else 0.0
        dist = self.disturbance_torque if k >= self.disturbance_step else 0.0
        if self.excitation is not None:
            ref += self.excitation.speed_offset(k)
        return ref, dist

    def torque_offset(self, k: int) -> float:
        """Excitation torque (N*m) the bridge adds to the command of period k."""
        return 0.0 if self.excitation is None else self.excitation.torque(k)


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
        plant.advance(tm_cmd + signals.torque_offset(k), dist, Tc)
        if progress is not None:
            progress(k + 1, signals.steps)
    info = {'gains': {'Kp': design.gains.Kp, 'Ki': design.gains.Ki, 'Kd': design.gains.Kd,
                      'setpoint_weight': design.gains.setpoint_weight},
            'Kpf': compensator.Kpf, 'rigid_gear': plant.rigid_gear}
    return rec.finish(info)


def trajectory_from_topics(topics: Mapping[str, list], period: float,
                           info: dict[str, Any] | None = None, lockstep: bool = True) -> Trajectory:
    """Rebuild the run's columns from the loop's messages, the i-th message of a topic being step i.

    ``topics`` maps the loop's topic names to message lists; messages only need the fields of
    sensor_msgs/JointState (``name``, ``position``, ``velocity``, ``effort``) and std_msgs/Float64
    (``data``), so rclpy messages and messages read back from a bag serve alike. Only whole steps
    (every topic present) are kept.

    On the wall clock (``lockstep=False``) the controllers' messages do not belong to a step, so
    the command column is the torque the bridge applied over each period (the next sample's
    motor effort) and the estimate and the torque reference are NaN.
    """
    js = topics['joint_states']
    names = ('speed_reference', 'load_torque', 'gear_torque_estimate', 'torque_reference',
             'motor_torque_command') if lockstep else ('speed_reference', 'load_torque')
    floats = {c: topics[c] for c in names}
    n = min([len(js)] + [len(v) for v in floats.values()])
    if n == 0:
        return Trajectory({c: np.zeros(0) for c in COLUMNS}, info or {})
    order = list(js[0].name)
    try:
        im, ig, il = (order.index(j) for j in ('motor', 'gear', 'load'))
    except ValueError:
        raise ValueError(f'joint_states must name the joints motor, gear and load, '
                         f'got {order}') from None
    pos = np.array([m.position for m in js[:n]], dtype=float)
    vel = np.array([m.velocity for m in js[:n]], dtype=float)
    eff = np.array([m.effort for m in js[:n]], dtype=float)
    cols = {'time': np.arange(n) * period,
            'theta_motor': pos[:, im], 'omega_motor': vel[:, im],
            'theta_gear': pos[:, ig], 'omega_gear': vel[:, ig],
            'theta_load': pos[:, il], 'omega_load': vel[:, il],
            'applied_torque_prev': eff[:, im], 'gear_torque': eff[:, ig],
            'shaft_torque': eff[:, il]}
    for c, msgs in floats.items():
        cols[c] = np.array([m.data for m in msgs[:n]], dtype=float)
    if not lockstep:
        applied = np.append(eff[1:, im], np.nan)
        cols['motor_torque_command'] = applied
        cols['gear_torque_estimate'] = np.full(n, np.nan)
        cols['torque_reference'] = np.full(n, np.nan)
    return Trajectory({c: cols[c] for c in COLUMNS}, info or {})
