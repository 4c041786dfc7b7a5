"""What makes a real bench less than ideal: friction, a current loop, encoders and noise.

Every option is off by default (the ideal bench of method.md §1); each one is a plant parameter, so
a bag records which bench it came from.

Friction (motor and load, N*m), Coulomb with an optional Stribeck rise, regularised near zero
speed::

    F(w) = (Fc + (Fs - Fc) / (1 + (w / ws)^2)) * clip(w / w0, -1, 1),   Fs = stribeck_ratio * Fc

The Stribeck curve is the rational (Lorentzian) shape rather than exp(-(w/ws)^2): the same
breakaway and decay, no transcendental function in the integrator's inner loop, so a batch of
benches gives the same results compiled or not. ``w0`` (``smoothing_speed``) replaces the sign
function's jump by a steep slope Fs / w0, which the fixed-step RK4 must resolve:
:func:`check_friction_step` refuses a band too steep for the step.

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

Drive resolution (:class:`DriveResolution`): what a digital drive's objects can carry. The torque
command and the load torque are applied in steps of ``torque_limit / torque_steps`` (CiA 402:
per mille of the rated torque), and the angles and speeds are reported rounded to
``2 pi / counts_per_rev`` rad and rad/s (its position and velocity actual values, in counts). The
twin of a run over a CiA 402 drive has its resolution (:data:`CIA402_RESOLUTION`); with it, a
lockstep simulation is the CiA 402 run to rounding.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..errors import ConfigError

#: RK4's stability limit on the real axis is ``|h lambda|`` < 2.78; the friction band is refused
#: beyond this (a margin below it).
RK4_STEP_LIMIT = 2.5
#: Normal draws are taken in blocks of this many samples (each of two values: motor, load), so a
#: bench run alone and the same bench in a batch draw the same stream.
NOISE_BLOCK = 1024


@dataclass(frozen=True)
class Friction:
    """Coulomb friction on the motor and the load (N*m), Stribeck ratio Fs/Fc (>= 1, 1: none),
    Stribeck speed ws (rad/s) and the regularisation band w0 (rad/s)."""

    coulomb_motor: float = 0.0
    coulomb_load: float = 0.0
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
        return self.coulomb_motor > 0.0 or self.coulomb_load > 0.0

    def torque(self, omega, coulomb):
        """Friction torque (N*m, opposing ``omega`` in rad/s) for one side's Coulomb level."""
        return friction_torque(omega, coulomb, self.stribeck_ratio, self.stribeck_speed,
                               self.smoothing_speed)


def friction_torque(omega: float, coulomb: float, stribeck_ratio: float, stribeck_speed: float,
                    smoothing_speed: float) -> float:
    """:meth:`Friction.torque` on plain numbers (the batch path compiles this same function)."""
    x = omega / smoothing_speed
    r = omega / stribeck_speed
    level = coulomb * (1.0 + (stribeck_ratio - 1.0) / (1.0 + r * r))
    return level * (x if -1.0 < x < 1.0 else (1.0 if x > 0.0 else -1.0))


def check_friction_step(friction: Friction, J_motor: float, J_load: float, step: float) -> None:
    """Refuse a friction band too steep for RK4 steps of ``step`` s (it would oscillate or blow up
    at rest, an artefact of the integration, not friction)."""
    for side, coulomb, J in (('motor', friction.coulomb_motor, J_motor),
                             ('load', friction.coulomb_load, J_load)):
        slope = coulomb * friction.stribeck_ratio / friction.smoothing_speed / J
        if slope * step > RK4_STEP_LIMIT:
            raise ConfigError(
                f'plant friction.smoothing_speed = {friction.smoothing_speed:g} rad/s is too '
                f'steep '
                f'for the {side} (Fs / (J w0) = {slope:.3g} 1/s against RK4 steps of {step:.3g} '
                f's: '
                f'needs <= {RK4_STEP_LIMIT / step:.3g} 1/s): a larger smoothing_speed, or more '
                'substeps')


@dataclass(frozen=True)
class Sensors:
    """Encoder counts per revolution on the motor and the load (0: exact), speed noise standard
    deviation (rad/s) and its seed."""

    encoder_counts_motor: int = 0
    encoder_counts_load: int = 0
    speed_noise: float = 0.0
    noise_seed: int = 0

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> 'Sensors':
        """From validated ``plant`` parameters (``sensor.*``)."""
        return cls(p['sensor.encoder_counts_motor'], p['sensor.encoder_counts_load'],
                   p['sensor.speed_noise'], p['sensor.noise_seed'])

    @property
    def ideal(self) -> bool:
        return not (self.encoder_counts_motor or self.encoder_counts_load or self.speed_noise)


class SensorModel:
    """The measurement of one bench: call :meth:`measure` once per sample, in order (a batch of
    benches measures in :mod:`~backlash_control.core.batch`, the same arithmetic)."""

    def __init__(self, sensors: Sensors):
        self.sensors = sensors
        self._q = tuple(2.0 * math.pi / n if n else 0.0
                        for n in (sensors.encoder_counts_motor, sensors.encoder_counts_load))
        self._prev: tuple[float, float] | None = None
        if sensors.speed_noise:
            self._rng = np.random.default_rng(int(sensors.noise_seed))
            self._block = np.zeros((0, 2))
            self._row = NOISE_BLOCK

    def _noise(self) -> tuple[float, float]:
        if self._row == NOISE_BLOCK:
            self._block = self._rng.standard_normal((NOISE_BLOCK, 2))
            self._row = 0
        row = self._block[self._row]
        self._row += 1
        return row[0] * self.sensors.speed_noise, row[1] * self.sensors.speed_noise

    def measure(self, theta_motor: float, omega_motor: float, theta_load: float,
                omega_load: float, dt: float | None) -> tuple[float, float, float, float]:
        """(theta_motor, omega_motor, theta_load, omega_load) as the sensors report them; ``dt``
        (s) since the last sample, None at the first."""
        out = [theta_motor, omega_motor, theta_load, omega_load]
        for i, q in enumerate(self._q):
            if q:
                out[2 * i] = math.floor(out[2 * i] / q) * q
                prev = self._prev
                out[2 * i + 1] = (0.0 * out[2 * i] if prev is None or dt is None
                                  else (out[2 * i] - prev[i]) / dt)
        self._prev = (out[0], out[2])
        if self.sensors.speed_noise:
            n_m, n_l = self._noise()
            out[1] = out[1] + n_m
            out[3] = out[3] + n_l
        return out[0], out[1], out[2], out[3]


@dataclass(frozen=True)
class DriveResolution:
    """Torque steps over the torque limit and counts per revolution of a drive's objects (0:
    exact)."""

    torque_steps: int = 0
    counts_per_rev: int = 0

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> 'DriveResolution':
        """From validated ``plant`` parameters (``drive.*``)."""
        return cls(p['drive.torque_steps'], p['drive.counts_per_rev'])

    @property
    def exact(self) -> bool:
        return not (self.torque_steps or self.counts_per_rev)

    def torque_count(self, torque: float, limit: float) -> int:
        """``torque`` (N*m) in the drive's steps of ``limit / torque_steps``, rounded."""
        return int(round(torque * float(self.torque_steps) / limit))

    def torque_of(self, count: int, limit: float) -> float:
        """The torque (N*m) of ``count`` steps of ``limit / torque_steps``."""
        return count * limit / float(self.torque_steps)

    def torque(self, torque: float, limit: float) -> float:
        """``torque`` (N*m) as the drive applies it: on its grid of steps (exact: itself)."""
        if not self.torque_steps:
            return torque
        return self.torque_of(self.torque_count(torque, limit), limit)

    @property
    def counts_per_rad(self) -> float:
        return self.counts_per_rev / (2.0 * math.pi)

    def count(self, angle: float) -> int:
        """An angle (rad) or a speed (rad/s) in the drive's counts (counts/s), rounded."""
        return int(round(angle * self.counts_per_rad))

    def measured(self, angle: float) -> float:
        """An angle (rad) or a speed (rad/s) as the drive reports it (exact: itself)."""
        return self.count(angle) / self.counts_per_rad if self.counts_per_rev else angle


#: A CiA 402 drive as the bridge speaks to it: torque in per mille of the rated torque (0x6071,
#: 0x6077; rated = ``model.torque_limit``), angles and speeds in 2^20 counts per revolution.
CIA402_RESOLUTION = DriveResolution(torque_steps=1000, counts_per_rev=2 ** 20)
