"""Many runs at once: the loop of :mod:`~backlash_control.core.loop` compiled, one run per column.

Column j is one run: its own bench (model, friction, current loop, sensors), its own Kpf, the same
controller, observer and scenario. The kernel is the blocks' arithmetic written out on scalars, in
the same order (plant: :mod:`.plant`'s RK4 and mesh, :mod:`.imperfections`; observer, PID and
compensator: their ``step``/``update``), compiled with numba (no fast-math: IEEE operations as
Python does them), so a column equals the same run made alone by :func:`~.loop.run_loop` to
rounding — a test holds them to 1e-9 with every option on. Each column runs on its own, so results
do not depend on how runs are grouped into batches.

A run that diverges (its state not finite or beyond the input bounds, where a run alone raises
:class:`~backlash_control.errors.SimulationError`) is marked at its step and stops; its columns past
that step are NaN. Only the columns the metrics read are kept (:data:`BATCH_COLUMNS`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numba import njit

from ..errors import ConfigError
from .imperfections import NOISE_BLOCK, Friction, Sensors, check_friction_step
from .inputs import InputBounds
from .loop import ScenarioSignals, Trajectory
from .model import PlantModel
from .observer import DISCRETIZATIONS
from .pid import PidGains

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
            raise ConfigError(f'discretization must be one of {", ".join(DISCRETIZATIONS)}')


@dataclass(frozen=True)
class BenchColumn:
    """One column's bench: what :class:`~.plant.ThreeInertiaPlant` takes for one run."""

    model: PlantModel
    friction: Friction = Friction()
    current_loop_bandwidth: float = 0.0
    sensors: Sensors = Sensors()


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


#: The per-column values the kernel reads, in its order.
_BENCH = ('J_motor', 'J_gear', 'J_load', 'K_shaft', 'c_shaft', 'K_gear', 'c_gear', 'B_motor',
          'B_load', 'half_gap', 'torque_limit', 'coulomb_motor', 'coulomb_load', 'stribeck_ratio',
          'stribeck_speed', 'smoothing_speed', 'current_loop_bandwidth', 'quantum_motor',
          'quantum_load', 'speed_noise', 'Kpf')


def _bench_row(c: BenchColumn, Kpf: float) -> list[float]:
    m, f, s = c.model, c.friction, c.sensors
    q = [2.0 * math.pi / n if n else 0.0 for n in (s.encoder_counts_motor, s.encoder_counts_load)]
    return [m.J_motor, m.J_gear, m.J_load, m.K_shaft, m.c_shaft, m.K_gear, m.c_gear, m.B_motor,
            m.B_load, 0.5 * m.backlash, m.torque_limit, f.coulomb_motor, f.coulomb_load,
            f.stribeck_ratio, f.stribeck_speed, f.smoothing_speed, c.current_loop_bandwidth,
            q[0], q[1], s.speed_noise, Kpf]


def _noise(columns: Sequence[BenchColumn], steps: int) -> np.ndarray:
    """(n, steps, 2) standard normal draws of each column's seed, in the blocks a run alone draws
    (:class:`~.imperfections.SensorModel`); (n, 0, 2) when no column is noisy."""
    if not any(c.sensors.speed_noise for c in columns):
        return np.zeros((len(columns), 0, 2))
    blocks = -(-steps // NOISE_BLOCK)
    cache: dict[int, np.ndarray] = {}
    out = np.zeros((len(columns), steps, 2))
    for j, c in enumerate(columns):
        if c.sensors.speed_noise:
            seed = int(c.sensors.noise_seed)
            if seed not in cache:
                rng = np.random.default_rng(seed)
                cache[seed] = np.concatenate([rng.standard_normal((NOISE_BLOCK, 2))
                                              for _ in range(blocks)])[:steps]
            out[j] = cache[seed]
    return out


def run_batch(columns: Sequence[BenchColumn], controller: BatchController, Kpf: Sequence[float],
              signals: ScenarioSignals, command_delay_periods: int = 0, substeps: int = 10,
              rigid_gear: bool = False, bounds: InputBounds = InputBounds()) -> BatchRun:
    """Run ``signals.steps`` steps of every column (bench ``columns[j]`` at ``Kpf[j]``)."""
    n, steps, Tc = len(columns), signals.steps, signals.period
    if len(Kpf) != n:
        raise ConfigError(f'a batch of {n} runs needs {n} Kpf values, got {len(Kpf)}')
    if substeps < 1:
        raise ConfigError(f'substeps must be >= 1, got {substeps}')
    for c in columns:
        if c.friction.active:
            check_friction_step(c.friction, c.model.J_1 if rigid_gear else c.model.J_motor,
                                c.model.J_load, Tc / substeps)
    bench = np.array([_bench_row(c, k) for c, k in zip(columns, Kpf)], dtype=float).reshape(
        n, len(_BENCH))
    ref = np.empty(steps)
    dist = np.empty(steps)
    offset = np.empty(steps)
    for k in range(steps):
        ref[k], dist[k] = signals.at(k)
        offset[k] = signals.torque_offset(k)
    c, g = controller, controller.gains
    out = np.full((len(BATCH_COLUMNS), n, steps), np.nan)
    diverged_at = np.full(n, -1, dtype=np.int64)
    _kernel(bench, _noise(columns, steps), ref, dist, offset, Tc, int(substeps), bool(rigid_gear),
            float(bounds.speed), float(bounds.torque), c.J_motor_nominal,
            math.exp(-c.observer_bandwidth * Tc), c.observer_bandwidth * c.J_motor_nominal,
            c.discretization == 'momentum', g.Kp, g.Ki, g.Kd, g.setpoint_weight,
            c.torque_limit, c.derivative_filter, c.Kb, int(command_delay_periods), out,
            diverged_at)
    return BatchRun(np.arange(steps) * Tc, ref,
                    {name: out[i].T for i, name in enumerate(BATCH_COLUMNS)}, diverged_at)


@njit(cache=True, error_model='numpy', inline='always')
def _friction(w, coulomb, ratio, stribeck, smoothing):
    # Friction.torque
    x = w / smoothing
    r = w / stribeck
    level = coulomb * (1.0 + (ratio - 1.0) / (1.0 + r * r))
    return level * (x if -1.0 < x < 1.0 else (1.0 if x > 0.0 else -1.0))


@njit(cache=True, error_model='numpy', inline='always')
def _mesh(x, v, half_gap, K, c):
    # plant.mesh_torque
    if x > half_gap:
        t = K * (x - half_gap) + c * v
        return t if t > 0.0 else 0.0
    if x < -half_gap:
        t = K * (x + half_gap) + c * v
        return t if t < 0.0 else 0.0
    return 0.0


@njit(cache=True, error_model='numpy', inline='always')
def _rates(x, d, Tm, Td, p, rigid, lag, friction):
    # ThreeInertiaPlant._rates into d
    Jm, Jg, Jl, Ks, cs, Kg, cg, Bm, Bl, hg = p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9]
    thm, wm, thg, wg, thl, wl = x[0], x[1], x[2], x[3], x[4], x[5]
    Ts = Ks * (thg - thl) + cs * (wg - wl)
    Fm = 0.0
    Fl = 0.0
    if friction:
        Fm = _friction(wm, p[11], p[13], p[14], p[15])
        Fl = _friction(wl, p[12], p[13], p[14], p[15])
    if lag:
        d[6] = p[16] * (Tm - x[6])
        Tm = x[6]
    if rigid:
        a1 = (Tm - Ts - Bm * wm - Fm) / (Jm + Jg)
        d[0] = wm
        d[1] = a1
        d[2] = wm
        d[3] = a1
    else:
        Tg = _mesh(thm - thg, wm - wg, hg, Kg, cg)
        d[0] = wm
        d[1] = (Tm - Tg - Bm * wm - Fm) / Jm
        d[2] = wg
        d[3] = (Tg - Ts) / Jg
    d[4] = wl
    d[5] = (Ts - Td - Bl * wl - Fl) / Jl


@njit(cache=True, error_model='numpy')
def _kernel(bench, noise, ref, dist, offset, Tc, substeps, rigid, speed_bound, torque_bound,
            Jmn, a, gJ, momentum, Kp, Ki, Kd, b, lim, Tf, Kb, delay, out, diverged_at):
    n, steps = bench.shape[0], ref.shape[0]
    h = Tc / substeps
    x = np.zeros(7)
    k1 = np.zeros(7)
    k2 = np.zeros(7)
    k3 = np.zeros(7)
    k4 = np.zeros(7)
    y = np.zeros(7)
    line = np.zeros(max(delay, 1))
    for j in range(n):
        p = bench[j]
        lag = p[16] > 0.0
        friction = p[11] > 0.0 or p[12] > 0.0
        qm, ql, sigma = p[17], p[18], p[19]
        noisy = sigma != 0.0 and noise.shape[1] > 0
        x[:] = 0.0
        applied = 0.0
        prev_m = 0.0
        prev_l = 0.0
        z = 0.0
        integral = 0.0
        derivative = 0.0
        omega_prev = 0.0
        line[:] = 0.0
        head = 0
        for k in range(steps):
            # the sensors (SensorModel.measure) at sample k
            thm, wm, thl, wl = x[0], x[1], x[4], x[5]
            if qm > 0.0:
                thm = math.floor(thm / qm) * qm
            if ql > 0.0:
                thl = math.floor(thl / ql) * ql
            if qm > 0.0:
                wm = 0.0 * thm if k == 0 else (thm - prev_m) / Tc
            if ql > 0.0:
                wl = 0.0 * thl if k == 0 else (thl - prev_l) / Tc
            prev_m = thm
            prev_l = thl
            if noisy:
                wm = wm + noise[j, k, 0] * sigma
                wl = wl + noise[j, k, 1] * sigma
            tm_prev = applied
            r = ref[k]
            # the observer (GearTorqueObserver.step)
            if momentum:
                if k > 0:
                    z = a * z + (1.0 - a) * (tm_prev - Jmn * (wm - omega_prev) / Tc)
                tg_hat = z
            else:
                if k > 0:
                    z = a * z + (1.0 - a) * (tm_prev + gJ * omega_prev)
                else:
                    z = gJ * wm
                tg_hat = z - gJ * wm
            # the PID (TwoDofPid.update)
            if k > 0:
                derivative = (Tf * derivative + (wm - omega_prev)) / (Tf + Tc)
            error = r - wm
            unsat = Kp * (b * r - wm) + Ki * integral - Kd * derivative
            tm_star = min(max(unsat, -lim), lim)
            if not ((unsat > lim and error > 0.0) or (unsat < -lim and error < 0.0)):
                integral += error * Tc
            omega_prev = wm
            # the compensator (GearTorqueCompensator.update)
            tm_cmd = tm_star + p[20] * (tg_hat - Kb * tm_star)
            out[0, j, k] = thm
            out[1, j, k] = wm
            out[2, j, k] = x[2]
            out[3, j, k] = wl
            out[4, j, k] = tm_cmd
            if delay > 0:                   # CommandDelay.push
                line[head], tm_cmd = tm_cmd, line[head]
                head = (head + 1) % delay
            # the plant (ThreeInertiaPlant.advance): saturate, RK4
            u = tm_cmd + offset[k]
            tlim = p[10]
            Tm = min(max(u, -tlim), tlim)
            Td = dist[k]
            for _ in range(substeps):
                _rates(x, k1, Tm, Td, p, rigid, lag, friction)
                for i in range(7):
                    y[i] = x[i] + 0.5 * h * k1[i]
                _rates(y, k2, Tm, Td, p, rigid, lag, friction)
                for i in range(7):
                    y[i] = x[i] + 0.5 * h * k2[i]
                _rates(y, k3, Tm, Td, p, rigid, lag, friction)
                for i in range(7):
                    y[i] = x[i] + h * k3[i]
                _rates(y, k4, Tm, Td, p, rigid, lag, friction)
                for i in range(7):
                    x[i] = x[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            applied = Tm
            # diverged (ThreeInertiaPlant._diverged): stop this column
            total = x[0] + x[1] + x[2] + x[3] + x[4] + x[5] + (x[6] if lag else 0.0)
            speed = max(abs(x[1]), abs(x[3]), abs(x[5]))
            torque = 0.0
            if not rigid:
                Ts = p[3] * (x[2] - x[4]) + p[4] * (x[3] - x[5])
                Tg = _mesh(x[0] - x[2], x[1] - x[3], p[9], p[5], p[6])
                torque = max(abs(Tg), abs(Ts))
            if not math.isfinite(total) or speed > speed_bound or torque > torque_bound:
                diverged_at[j] = k
                break
