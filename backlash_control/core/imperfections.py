"""What makes a real bench less than ideal: friction, a current loop, encoders and noise.

Every option is off by default (the ideal bench of method.md §1); each one is a plant parameter, so a
bag records which bench it came from.

Friction (motor and load, N*m), Coulomb with an optional Stribeck rise, regularised near zero speed::

    F(w) = (Fc + (Fs - Fc) / (1 + (w / ws)^2)) * clip(w / w0, -1, 1),   Fs = stribeck_ratio * Fc

The Stribeck curve is the rational (Lorentzian) shape rather than exp(-(w/ws)^2): the same breakaway
and decay, no transcendental function in the integrator's inner loop, so a batch of benches gives
bit-identical results whatever its size. ``w0`` (``smoothing_speed``) replaces the sign function's
jump by a steep slope Fs / w0, which the fixed-step RK4 must resolve: :func:`check_friction_step`
refuses a band too steep for the step.

Current loop: the torque the motor produces follows the (saturated) command through a first-order
lag of bandwidth ``current_loop_bandwidth`` (rad/s; 0: instantaneous). The drive still reports the
command it was given as the applied torque (what a torque-mode drive echoes), so the observer sees
the command, not the lagging torque, as on a bench.

Sensors: encoders of ``encoder_counts_*`` counts per revolution on the motor and the load (0: exact
angles and speeds). A quantised angle is floor(theta / q) q, q = 2 pi / counts; the speed is the
backward difference of the quantised angle over one control period (what a drive without a speed
estimator reports); the first sample reports 0 rad/s (every run starts at rest). White noise of
standard deviation ``speed_noise`` (rad/s, seeded by ``noise_seed``) is added to both measured
speeds. The gear side is the simulation's truth (a bench has no sensor there).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import ConfigError

#: RK4's stability limit on the real axis is |h lambda| < 2.78; the friction band is refused beyond
#: this (a margin below it).
RK4_STEP_LIMIT = 2.5
#: Normal draws are taken in blocks of this many samples (each of two values: motor, load), so a
#: bench run alone and the same bench in a batch draw the same stream.
NOISE_BLOCK = 1024


@dataclass(frozen=True)
class Friction:
    """Coulomb friction on the motor and the load (N*m), Stribeck ratio Fs/Fc (>= 1, 1: none),
    Stribeck speed ws (rad/s) and the regularisation band w0 (rad/s)."""

    coulomb_motor: Any = 0.0
    coulomb_load: Any = 0.0
    stribeck_ratio: float = 1.0
    stribeck_speed: float = 0.1
    smoothing_speed: float = 0.01

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> 'Friction':
        """From validated ``plant`` parameters (``friction.*``)."""
        return cls(p['friction.coulomb_motor'], p['friction.coulomb_load'],
                   p['friction.stribeck_ratio'], p['friction.stribeck_speed'],
                   p['friction.smoothing_speed'])

    @property
    def active(self) -> bool:
        return bool(np.any(np.asarray(self.coulomb_motor) > 0.0)
                    or np.any(np.asarray(self.coulomb_load) > 0.0))

    def torque(self, omega, coulomb):
        """Friction torque (N*m, opposing ``omega`` in rad/s) for one side's Coulomb level."""
        x = omega / self.smoothing_speed
        r = omega / self.stribeck_speed
        level = coulomb * (1.0 + (self.stribeck_ratio - 1.0) / (1.0 + r * r))
        if isinstance(x, np.ndarray):
            return level * np.clip(x, -1.0, 1.0)
        return level * (x if -1.0 < x < 1.0 else (1.0 if x > 0.0 else -1.0))


def check_friction_step(friction: Friction, J_motor, J_load, step: float) -> None:
    """Refuse a friction band too steep for RK4 steps of ``step`` s (it would oscillate or blow up
    at rest, an artefact of the integration, not friction)."""
    for side, coulomb, J in (('motor', friction.coulomb_motor, J_motor),
                             ('load', friction.coulomb_load, J_load)):
        slope = np.max(np.asarray(coulomb) * friction.stribeck_ratio / friction.smoothing_speed
                       / np.asarray(J))
        if slope * step > RK4_STEP_LIMIT:
            raise ConfigError(
                f'plant friction.smoothing_speed = {friction.smoothing_speed:g} rad/s is too steep '
                f'for the {side} (Fs / (J w0) = {slope:.3g} 1/s against RK4 steps of {step:.3g} s: '
                f'needs <= {RK4_STEP_LIMIT / step:.3g} 1/s): a larger smoothing_speed, or more '
                'substeps')


@dataclass(frozen=True)
class Sensors:
    """Encoder counts per revolution on the motor and the load (0: exact), speed noise standard
    deviation (rad/s) and its seed."""

    encoder_counts_motor: int = 0
    encoder_counts_load: int = 0
    speed_noise: float = 0.0
    noise_seed: Any = 0

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> 'Sensors':
        """From validated ``plant`` parameters (``sensor.*``)."""
        return cls(p['sensor.encoder_counts_motor'], p['sensor.encoder_counts_load'],
                   p['sensor.speed_noise'], p['sensor.noise_seed'])

    @property
    def ideal(self) -> bool:
        return not any(np.any(np.asarray(v)) for v in (
            self.encoder_counts_motor, self.encoder_counts_load, self.speed_noise))


def _quantum(counts) -> Any:
    """Angle per count (rad), 0 for an exact sensor; per column for a batch's array of counts."""
    if isinstance(counts, np.ndarray):
        return np.where(counts > 0, 2.0 * math.pi / np.where(counts > 0, counts, 1), 0.0)
    return 2.0 * math.pi / counts if counts else 0.0


def _quantised(theta, q):
    if isinstance(q, np.ndarray):
        step = np.where(q > 0.0, q, 1.0)
        return np.where(q > 0.0, np.floor(theta / step) * step, theta)
    if isinstance(theta, np.ndarray):
        return np.floor(theta / q) * q
    return math.floor(theta / q) * q


class SensorModel:
    """The measurement of one bench (``batch`` None) or of a batch of them: call :meth:`measure`
    once per sample, in order; ``seeds`` gives each column of a batch its own noise seed."""

    def __init__(self, sensors: Sensors, batch: int | None = None,
                 seeds: Sequence[int] | None = None):
        self.sensors = sensors
        self.batch = batch
        self._q = (_quantum(sensors.encoder_counts_motor), _quantum(sensors.encoder_counts_load))
        self._counted = [bool(np.any(q)) for q in self._q]
        self._prev: list[Any] | None = None
        self._noisy = bool(np.any(np.asarray(sensors.speed_noise)))
        if self._noisy:
            if batch is None:
                self._rngs = [np.random.default_rng(int(sensors.noise_seed))]
            else:
                seeds = [sensors.noise_seed] * batch if seeds is None else list(seeds)
                if len(seeds) != batch:
                    raise ConfigError(f'sensor noise: {len(seeds)} seeds for a batch of {batch}')
                self._rngs = [np.random.default_rng(int(s)) for s in seeds]
            self._block = None
            self._row = NOISE_BLOCK

    def _noise(self):
        if self._row == NOISE_BLOCK:
            draws = [r.standard_normal((NOISE_BLOCK, 2)) for r in self._rngs]
            # (block, 2) for one bench; (block, 2, batch) for a batch
            self._block = draws[0] if self.batch is None else np.stack(draws, axis=-1)
            self._row = 0
        row = self._block[self._row]
        self._row += 1
        return row[0] * self.sensors.speed_noise, row[1] * self.sensors.speed_noise

    def measure(self, theta_motor, omega_motor, theta_load, omega_load, dt: float | None):
        """(theta_motor, omega_motor, theta_load, omega_load) as the sensors report them; ``dt``
        (s) since the last sample, None at the first."""
        out = [theta_motor, omega_motor, theta_load, omega_load]
        counted = self._counted
        for i, q in enumerate(self._q):
            if counted[i]:
                out[2 * i] = _quantised(out[2 * i], q)
        if any(counted):
            prev = self._prev
            for i, q in enumerate(self._q):
                if counted[i]:
                    speed = (0.0 * out[2 * i] if prev is None or dt is None
                             else (out[2 * i] - prev[i]) / dt)
                    # a batch's exact sensors keep the true speed
                    out[2 * i + 1] = (np.where(q > 0.0, speed, out[2 * i + 1])
                                      if isinstance(q, np.ndarray) else speed)
            self._prev = [out[0], out[2]]
        if self._noisy:
            n_m, n_l = self._noise()
            out[1] = out[1] + n_m
            out[3] = out[3] + n_l
        return tuple(out)

    def hold(self, mask: np.ndarray) -> None:
        """A batch's columns ``mask`` restart from rest (see ThreeInertiaPlant.hold_columns)."""
        if self._prev is not None:
            self._prev = [np.where(mask, 0.0, v) for v in self._prev]
