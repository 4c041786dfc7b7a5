"""Many runs at once: the loop of :mod:`~backlash_control.core.loop` on numpy arrays.

Column j of every array is one run: its own bench (the batch plant's model values may be arrays),
its own Kpf, the same controller, observer and scenario. The arithmetic is the blocks' own, step by
step in the same order, so a column equals the same run made alone by :func:`run_loop` to rounding
(a test holds them to 1e-9). A run that diverges is marked at the step it did and held at rest from
then on, so the others go on; its columns are meaningless past that step.

Only the columns the metrics read are kept (:data:`BATCH_COLUMNS`), ``steps`` x ``n`` each.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .loop import ScenarioSignals, Trajectory
from .observer import DISCRETIZATIONS
from .pid import PidGains
from .plant import ThreeInertiaPlant

#: What a batch run keeps per step and column (what :func:`~.metrics.compute_metrics` reads).
BATCH_COLUMNS = ('theta_motor', 'omega_motor', 'theta_gear', 'omega_load', 'motor_torque_command')


@dataclass(frozen=True)
class BatchController:
    """The controller every column shares: observer (Jmn, g, form), PID and compensator's Kb."""

    J_motor_nominal: float
    observer_bandwidth: float
    discretization: str
    gains: PidGains
    torque_limit: float
    derivative_filter: float
    Kb: float

    def __post_init__(self):
        if self.discretization not in DISCRETIZATIONS:
            raise ValueError(f'discretization must be one of {DISCRETIZATIONS}')


@dataclass
class BatchRun:
    """``columns[name]`` is (steps, n); ``time``/``speed_reference`` are (steps,);
    ``diverged_at[j]`` is the step at which run j diverged, -1 if it did not."""

    time: np.ndarray
    speed_reference: np.ndarray
    columns: dict[str, np.ndarray]
    diverged_at: np.ndarray

    @property
    def n(self) -> int:
        return len(self.diverged_at)

    def trajectory(self, j: int) -> Trajectory:
        """Run j as a :class:`Trajectory` of the kept columns."""
        cols = {'time': self.time, 'speed_reference': self.speed_reference}
        cols.update({c: self.columns[c][:, j] for c in BATCH_COLUMNS})
        return Trajectory(cols)


def run_batch(plant: ThreeInertiaPlant, controller: BatchController, Kpf: np.ndarray,
              signals: ScenarioSignals, command_delay_periods: int = 0,
              progress: Callable[[int, int], None] | None = None) -> BatchRun:
    """Run ``signals.steps`` steps of every column; ``plant`` is a batch plant of ``len(Kpf)``."""
    n = plant.batch
    Kpf = np.asarray(Kpf, dtype=float)
    if n is None or Kpf.shape != (n,):
        raise ValueError(f'a batch of {n} runs needs {n} Kpf values, got shape {Kpf.shape}')
    c, g = controller, controller.gains
    Tc, steps = signals.period, signals.steps
    Jmn, a = c.J_motor_nominal, math.exp(-c.observer_bandwidth * Tc)
    gJ = c.observer_bandwidth * Jmn
    lim, Tf = c.torque_limit, c.derivative_filter
    momentum = c.discretization == 'momentum'
    cols = {name: np.empty((steps, n)) for name in BATCH_COLUMNS}
    time = np.arange(steps) * Tc
    reference = np.empty(steps)
    diverged_at = np.full(n, -1)
    zero = np.zeros(n)
    z, integral, derivative = zero.copy(), zero.copy(), zero.copy()
    omega_prev = None                    # the observer's and the PID's previous wm (the same)
    line = deque([zero] * command_delay_periods)
    with np.errstate(all='ignore'):
        for k in range(steps):
            s = plant.measurement()
            wm, tm_prev = s.omega_motor, plant.applied_torque
            ref, dist = signals.at(k)
            # observer (GearTorqueObserver.step)
            if momentum:
                if omega_prev is not None:
                    z = a * z + (1.0 - a) * (tm_prev - Jmn * (wm - omega_prev) / Tc)
                tg_hat = z
            else:
                z = gJ * wm if omega_prev is None else a * z + (1.0 - a) * (tm_prev + gJ * omega_prev)
                tg_hat = z - gJ * wm
            # PID (TwoDofPid.update)
            if omega_prev is not None:
                derivative = (Tf * derivative + (wm - omega_prev)) / (Tf + Tc)
            error = ref - wm
            unsat = g.Kp * (g.setpoint_weight * ref - wm) + g.Ki * integral - g.Kd * derivative
            tm_star = np.clip(unsat, -lim, lim)
            windup = ((unsat > lim) & (error > 0.0)) | ((unsat < -lim) & (error < 0.0))
            integral = integral + np.where(windup, 0.0, error * Tc)
            omega_prev = wm
            # compensator (GearTorqueCompensator.update)
            tm_cmd = tm_star + Kpf * (tg_hat - c.Kb * tm_star)
            reference[k] = ref
            cols['theta_motor'][k] = s.theta_motor
            cols['omega_motor'][k] = wm
            cols['theta_gear'][k] = s.theta_gear
            cols['omega_load'][k] = s.omega_load
            cols['motor_torque_command'][k] = tm_cmd
            if command_delay_periods:
                line.append(tm_cmd)
                tm_cmd = line.popleft()
            plant.advance(np.where(diverged_at < 0, tm_cmd, 0.0) + signals.torque_offset(k),
                          dist, Tc)
            bad = plant.diverged_columns() & (diverged_at < 0)
            if bad.any():
                diverged_at[bad] = k
                plant.hold_columns(bad)
                for arr in (z, integral, derivative):
                    arr[bad] = 0.0
                omega_prev = np.where(bad, 0.0, omega_prev)
            if progress is not None:
                progress(k + 1, steps)
    return BatchRun(time, reference, cols, diverged_at)
