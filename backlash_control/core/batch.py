"""Many runs at once: the loop of :mod:`~backlash_control.core.loop` compiled, one run per column.

Column j is one run: its own bench (model, friction, current loop, sensors), its own Kpf, the same
controller, observer and scenario. The kernel is the blocks' arithmetic written out on scalars, in
the same order (plant: :mod:`.plant`'s RK4 and mesh, :mod:`.imperfections`; observer, PID and
compensator: their ``step``/``update``), compiled with numba (no fast-math: IEEE operations as
Python does them), so a column equals the same run made alone by :func:`~.loop.run_loop` to
rounding — a test holds them to 1e-9 with every option on. Every stage loops over the columns
innermost, so the compiler runs several columns per instruction (SIMD); each column's arithmetic is
its own, so results do not depend on how runs are grouped into batches.

A run that diverges (its state not finite or beyond the input bounds, where a run alone raises
:class:`~backlash_control.errors.SimulationError`) is marked at its step and stops; its columns
past that step are NaN. Only the columns the metrics read are kept (:data:`BATCH_COLUMNS`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numba import njit

from ..errors import ConfigError
from .imperfections import NOISE_BLOCK, Friction, Sensors, check_friction_step, friction_torque
from .inputs import InputBounds
from .loop import ScenarioSignals, Trajectory
from .model import PlantModel
from .observer import DISCRETIZATIONS
from .pid import PidGains
from .plant import mesh_torque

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
    ctl, g = controller, controller.gains
    out = np.full((len(BATCH_COLUMNS), n, steps), np.nan)
    diverged_at = np.full(n, -1, dtype=np.int64)
    _kernel(bench, _noise(columns, steps), ref, dist, offset, Tc, int(substeps), bool(rigid_gear),
            float(bounds.speed), float(bounds.torque), ctl.J_motor_nominal,
            math.exp(-ctl.observer_bandwidth * Tc), ctl.observer_bandwidth * ctl.J_motor_nominal,
            ctl.discretization == 'momentum', g.Kp, g.Ki, g.Kd, g.setpoint_weight,
            ctl.torque_limit, ctl.derivative_filter, ctl.Kb, int(command_delay_periods), out,
            diverged_at)
    return BatchRun(np.arange(steps) * Tc, ref,
                    {name: out[i].T for i, name in enumerate(BATCH_COLUMNS)}, diverged_at)


# The plant's own scalar functions, compiled: one definition of the mesh and of friction.
_friction = njit(cache=True, error_model='numpy', inline='always')(friction_torque)
_mesh = njit(cache=True, error_model='numpy', inline='always')(mesh_torque)


@njit(cache=True, error_model='numpy')
def _rates(X, D, Tm, Td, P, rigid, lag, friction):
    # ThreeInertiaPlant._rates, column by column (the inner loop runs over columns: SIMD lanes)
    for j in range(X.shape[1]):
        Jm, Jg, Jl, Ks, cs, Kg, cg, Bm, Bl = P[0, j], P[1, j], P[2, j], P[3, j], P[4, j], \
            P[5, j], P[6, j], P[7, j], P[8, j]
        thm, wm, thg, wg, thl, wl = X[0, j], X[1, j], X[2, j], X[3, j], X[4, j], X[5, j]
        tm = Tm[j]
        Ts = Ks * (thg - thl) + cs * (wg - wl)
        Fm = 0.0
        Fl = 0.0
        if friction:
            Fm = _friction(wm, P[11, j], P[13, j], P[14, j], P[15, j])
            Fl = _friction(wl, P[12, j], P[13, j], P[14, j], P[15, j])
        if lag and P[16, j] > 0.0:
            D[6, j] = P[16, j] * (tm - X[6, j])
            tm = X[6, j]
        if rigid:
            a1 = (tm - Ts - Bm * wm - Fm) / (Jm + Jg)
            D[0, j] = wm
            D[1, j] = a1
            D[2, j] = wm
            D[3, j] = a1
        else:
            Tg = _mesh(thm - thg, wm - wg, P[9, j], Kg, cg)
            D[0, j] = wm
            D[1, j] = (tm - Tg - Bm * wm - Fm) / Jm
            D[2, j] = wg
            D[3, j] = (Tg - Ts) / Jg
        D[4, j] = wl
        D[5, j] = (Ts - Td - Bl * wl - Fl) / Jl


@njit(cache=True, error_model='numpy')
def _axpy(Y, X, c, K):
    # Y = X + c K, element by element (an RK4 stage's input)
    for i in range(X.shape[0]):
        for j in range(X.shape[1]):
            Y[i, j] = X[i, j] + c * K[i, j]


@njit(cache=True, error_model='numpy')
def _kernel(bench, noise, ref, dist, offset, Tc, substeps, rigid, speed_bound, torque_bound,
            Jmn, a, gJ, momentum, Kp, Ki, Kd, b, lim, Tf, Kb, delay, out, diverged_at):
    n, steps = bench.shape[0], ref.shape[0]
    P = np.ascontiguousarray(bench.T)
    h = Tc / substeps
    X = np.zeros((7, n))
    K1 = np.zeros((7, n))
    K2 = np.zeros((7, n))
    K3 = np.zeros((7, n))
    K4 = np.zeros((7, n))
    Y = np.zeros((7, n))
    Tm = np.zeros(n)
    applied = np.zeros(n)
    prev_m = np.zeros(n)
    prev_l = np.zeros(n)
    z = np.zeros(n)
    integral = np.zeros(n)
    derivative = np.zeros(n)
    omega_prev = np.zeros(n)
    line = np.zeros((max(delay, 1), n))
    head = 0
    lag = False
    friction = False
    for j in range(n):
        lag = lag or P[16, j] > 0.0
        friction = friction or P[11, j] > 0.0 or P[12, j] > 0.0
    noisy = noise.shape[1] > 0
    for k in range(steps):
        r = ref[k]
        for j in range(n):
            if diverged_at[j] >= 0:
                Tm[j] = 0.0
                continue
            # the sensors (SensorModel.measure) at sample k
            qm, ql = P[17, j], P[18, j]
            thm, wm, thl, wl = X[0, j], X[1, j], X[4, j], X[5, j]
            if qm > 0.0:
                thm = math.floor(thm / qm) * qm
                wm = 0.0 * thm if k == 0 else (thm - prev_m[j]) / Tc
            if ql > 0.0:
                thl = math.floor(thl / ql) * ql
                wl = 0.0 * thl if k == 0 else (thl - prev_l[j]) / Tc
            prev_m[j] = thm
            prev_l[j] = thl
            if noisy and P[19, j] != 0.0:
                wm = wm + noise[j, k, 0] * P[19, j]
                wl = wl + noise[j, k, 1] * P[19, j]
            tm_prev = applied[j]
            # the observer (GearTorqueObserver.step)
            if momentum:
                if k > 0:
                    z[j] = a * z[j] + (1.0 - a) * (tm_prev - Jmn * (wm - omega_prev[j]) / Tc)
                tg_hat = z[j]
            else:
                if k > 0:
                    z[j] = a * z[j] + (1.0 - a) * (tm_prev + gJ * omega_prev[j])
                else:
                    z[j] = gJ * wm
                tg_hat = z[j] - gJ * wm
            # the PID (TwoDofPid.update)
            if k > 0:
                derivative[j] = (Tf * derivative[j] + (wm - omega_prev[j])) / (Tf + Tc)
            error = r - wm
            unsat = Kp * (b * r - wm) + Ki * integral[j] - Kd * derivative[j]
            tm_star = min(max(unsat, -lim), lim)
            if not ((unsat > lim and error > 0.0) or (unsat < -lim and error < 0.0)):
                integral[j] += error * Tc
            omega_prev[j] = wm
            # the compensator (GearTorqueCompensator.update)
            tm_cmd = tm_star + P[20, j] * (tg_hat - Kb * tm_star)
            out[0, j, k] = thm
            out[1, j, k] = wm
            out[2, j, k] = X[2, j]
            out[3, j, k] = wl
            out[4, j, k] = tm_cmd
            if delay > 0:                   # CommandDelay.push
                line[head, j], tm_cmd = tm_cmd, line[head, j]
            # ThreeInertiaPlant.advance: the drive saturates
            u = tm_cmd + offset[k]
            Tm[j] = min(max(u, -P[10, j]), P[10, j])
        if delay > 0:
            head = (head + 1) % delay
        Td = dist[k]
        for _ in range(substeps):           # RK4, as ThreeInertiaPlant.advance
            _rates(X, K1, Tm, Td, P, rigid, lag, friction)
            _axpy(Y, X, 0.5 * h, K1)
            _rates(Y, K2, Tm, Td, P, rigid, lag, friction)
            _axpy(Y, X, 0.5 * h, K2)
            _rates(Y, K3, Tm, Td, P, rigid, lag, friction)
            _axpy(Y, X, h, K3)
            _rates(Y, K4, Tm, Td, P, rigid, lag, friction)
            for i in range(7):
                for j in range(n):
                    X[i, j] = X[i, j] + (h / 6.0) * (K1[i, j] + 2.0 * K2[i, j] + 2.0 * K3[i, j]
                                                     + K4[i, j])
        for j in range(n):
            applied[j] = Tm[j]
            if diverged_at[j] >= 0:
                for i in range(7):
                    X[i, j] = 0.0           # held at rest: its columns end at its step
                continue
            # diverged (ThreeInertiaPlant._diverged): this run stops here
            total = X[0, j] + X[1, j] + X[2, j] + X[3, j] + X[4, j] + X[5, j] + X[6, j]
            speed = max(abs(X[1, j]), abs(X[3, j]), abs(X[5, j]))
            torque = 0.0
            if not rigid:
                Ts = P[3, j] * (X[2, j] - X[4, j]) + P[4, j] * (X[3, j] - X[5, j])
                Tg = _mesh(X[0, j] - X[2, j], X[1, j] - X[3, j], P[9, j], P[5, j], P[6, j])
                torque = max(abs(Tg), abs(Ts))
            if not math.isfinite(total) or speed > speed_bound or torque > torque_bound:
                diverged_at[j] = k
                for i in range(7):
                    X[i, j] = 0.0
