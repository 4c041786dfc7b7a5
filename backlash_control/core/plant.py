"""The simulated testbench: motor, gear with backlash, elastic shaft, load (method.md §1).

Three inertias on one axis, referred to the motor side::

    Jm dwm/dt = Tm - Tg - Bm wm
    Jg dwg/dt = Tg - Ts
    Jl dwl/dt = Ts - Td - Bl wl
    Ts = Ks (thg - thl) + cs (wg - wl)
    Tg = mesh(thm - thg, wm - wg)       dead zone of width `backlash`, stiffness Kg, damping cg

The rigid variant (``rigid_gear=True``) is the two-inertia plant of eq. (1): Jm and Jg move as one
inertia J1 = Jm + Jg. Both integrate with fixed-step RK4 and ``substeps`` substeps per control
period, the motor torque held over the period (zero-order hold), saturated at ``torque_limit``.

The same arithmetic serves one run (Python floats, the fast path for a control loop) and a batch of
runs (numpy arrays of shape ``(n,)``): only the mesh's dead zone needs two spellings. Populations
of benches run compiled, in :mod:`~backlash_control.core.batch`.

A real bench's imperfections (:mod:`~backlash_control.core.imperfections`: Coulomb/Stribeck
friction, a current-loop lag, encoders and noise) are options, off by default; with any of them on
the general integrator runs (the written-out fast path is the ideal bench's).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ConfigError, InputError, SimulationError
from .imperfections import (
    DriveResolution,
    Friction,
    SensorModel,
    Sensors,
    check_friction_step,
)
from .inputs import InputBounds
from .model import PlantModel


def mesh_torque(x: float, v: float, half_gap: float, K_gear: float, c_gear: float) -> float:
    """Gear mesh torque (N*m) for deflection ``x`` (rad) and its rate ``v`` (rad/s).

    Zero inside the gap ``|x| <= half_gap``; in contact a spring-damper that only pushes (never
    adhesive), so the torque never changes sign against the contact side.
    """
    if x > half_gap:
        t = K_gear * (x - half_gap) + c_gear * v
        return t if t > 0.0 else 0.0
    if x < -half_gap:
        t = K_gear * (x + half_gap) + c_gear * v
        return t if t < 0.0 else 0.0
    return 0.0


def mesh_torque_array(x: np.ndarray, v: np.ndarray, half_gap: float, K_gear: float,
                      c_gear: float) -> np.ndarray:
    """:func:`mesh_torque` for arrays of runs."""
    pos = np.maximum(K_gear * (x - half_gap) + c_gear * v, 0.0)
    neg = np.minimum(K_gear * (x + half_gap) + c_gear * v, 0.0)
    return np.where(x > half_gap, pos, np.where(x < -half_gap, neg, 0.0))


@dataclass
class PlantState:
    """Positions (rad) and speeds (rad/s) of motor, load-side gear and load, and the torques (N*m)
    at that instant: mesh torque ``gear_torque`` (Tg) and shaft torque ``shaft_torque`` (Ts)."""

    theta_motor: Any
    omega_motor: Any
    theta_gear: Any
    omega_gear: Any
    theta_load: Any
    omega_load: Any
    gear_torque: Any
    shaft_torque: Any


class ThreeInertiaPlant:
    """Motor, gear with backlash, shaft and load; ``rigid_gear=True`` gives the two-inertia plant.

    Parameters
    ----------
    model : PlantModel
        Inertias, stiffnesses, damping, backlash and torque limit (SI).
    substeps : int
        RK4 substeps per call of :meth:`advance`.
    rigid_gear : bool
        Treat Jm and Jg as one rigid inertia (no backlash, no mesh compliance).
    batch : int or None
        None for one run on Python floats; n for n runs on numpy arrays.
    friction : Friction or None
        Coulomb (and Stribeck) friction on the motor and the load; None: none.
    current_loop_bandwidth : float
        Bandwidth (rad/s) of the first-order lag from the command to the motor's torque; 0: none.
    sensors : Sensors or None
        Encoders and speed noise of :meth:`measurement`; None: exact (one run only: a batch of
        realistic benches runs in :mod:`~backlash_control.core.batch`).
    resolution : DriveResolution or None
        The drive's torque steps and counts (applied torques, :meth:`measurement`); None: exact
        (one run only).
    """

    def __init__(self, model: PlantModel, substeps: int = 10, rigid_gear: bool = False,
                 batch: int | None = None, bounds: InputBounds = InputBounds(),
                 friction: Friction | None = None, current_loop_bandwidth: float = 0.0,
                 sensors: Sensors | None = None, resolution: DriveResolution | None = None):
        if substeps < 1:
            raise ConfigError(f'substeps must be >= 1, got {substeps}')
        self.model = model
        self.friction = friction if friction is not None and friction.active else None
        self.current_loop_bandwidth = float(current_loop_bandwidth)
        self._lag = self.current_loop_bandwidth > 0.0
        self.sensors = sensors if sensors is not None and not sensors.ideal else None
        self.resolution = (resolution if resolution is not None and not resolution.exact
                           else None)
        if batch is not None and self.sensors is not None:
            raise ConfigError('a batch plant has exact sensors (populations of realistic benches '
                              'run in core/batch.py)')
        if batch is not None and self.resolution is not None:
            raise ConfigError('a batch plant has an exact drive (plant drive.* at 0)')
        #: beyond these speeds or internal torques the simulation has diverged (no bench does
        #: that), and :meth:`advance` says so before any block is handed such a sample
        self.bounds = bounds
        self.substeps = int(substeps)
        self.rigid_gear = bool(rigid_gear)
        self.batch = batch
        self._half_gap = 0.5 * model.backlash
        self._mesh = mesh_torque if batch is None else mesh_torque_array
        self._ideal = self.friction is None and not self._lag
        self._friction_checked: float | None = None   # the step the friction was checked at
        self.reset()

    def reset(self) -> None:
        """At rest, the gear in the middle of the gap (all angles zero), no torque applied."""
        zero: Any = 0.0 if self.batch is None else np.zeros(self.batch)   # one run, or a batch
        # thm, wm, thg, wg, thl, wl, and with a current loop the torque the motor produces
        self._x: list[Any] = [zero] * (7 if self._lag else 6)
        self.time = 0.0
        self.applied_torque: Any = zero    # Tm held over the last period, after saturation
        self._sensor = None if self.sensors is None else SensorModel(self.sensors)
        self._measure(None)

    def _measure(self, dt: float | None) -> None:
        """The sensors' view of the sample just reached (once per sample: they have a state)."""
        s = self.state()
        if self._sensor is not None:
            thm, wm, thl, wl = self._sensor.measure(s.theta_motor, s.omega_motor, s.theta_load,
                                                    s.omega_load, dt)
            s = PlantState(thm, wm, s.theta_gear, s.omega_gear, thl, wl, s.gear_torque,
                           s.shaft_torque)
        r = self.resolution
        if r is not None and r.counts_per_rev:
            s = PlantState(r.measured(s.theta_motor), r.measured(s.omega_motor), s.theta_gear,
                           s.omega_gear, r.measured(s.theta_load), r.measured(s.omega_load),
                           s.gear_torque, s.shaft_torque)
        self._measured = s

    def measurement(self) -> PlantState:
        """The current sample as the bench's sensors report it (:meth:`state` is the truth):
        encoder angles and speeds, and the simulation's gear side and torques."""
        return self._measured

    def saturate(self, torque_command):
        """The torque the drive applies for a command: clipped to +/- torque_limit."""
        lim = self.model.torque_limit
        if self.batch is None:
            return min(max(torque_command, -lim), lim)
        return np.clip(torque_command, -lim, lim)

    def _torques(self, thm, wm, thg, wg, thl, wl):
        m = self.model
        Ts = m.K_shaft * (thg - thl) + m.c_shaft * (wg - wl)
        Tg = self._mesh(thm - thg, wm - wg, self._half_gap, m.K_gear, m.c_gear)
        return Tg, Ts

    def _rates(self, x, Tm, Td):
        thm, wm, thg, wg, thl, wl = x[:6]
        m = self.model
        Ts = m.K_shaft * (thg - thl) + m.c_shaft * (wg - wl)
        f = self.friction
        Fm = 0.0 if f is None else f.torque(wm, f.coulomb_motor)
        Fl = 0.0 if f is None else f.torque(wl, f.coulomb_load)
        lag = ()
        if self._lag:
            # the motor's torque follows the command with a first-order lag
            lag = (self.current_loop_bandwidth * (Tm - x[6]),)
            Tm = x[6]
        if self.rigid_gear:
            a1 = (Tm - Ts - m.B_motor * wm - Fm) / m.J_1
            return (wm, a1, wm, a1, wl, (Ts - Td - m.B_load * wl - Fl) / m.J_load) + lag
        Tg = self._mesh(thm - thg, wm - wg, self._half_gap, m.K_gear, m.c_gear)
        return (wm, (Tm - Tg - m.B_motor * wm - Fm) / m.J_motor,
                wg, (Tg - Ts) / m.J_gear,
                wl, (Ts - Td - m.B_load * wl - Fl) / m.J_load) + lag

    def advance(self, torque_command, load_torque, dt: float) -> None:
        """Apply ``torque_command`` (N*m, saturated here) and ``load_torque`` Td (N*m) for ``dt``
        s.

        A non-finite input raises :class:`InputError` and leaves the state untouched.
        """
        if not dt > 0.0 or not math.isfinite(dt):
            raise InputError(f'plant time step must be positive and finite, got {dt!r}')
        for name, value in (('torque_command', torque_command), ('load_torque', load_torque)):
            finite = math.isfinite(value) if self.batch is None else np.all(np.isfinite(value))
            if not finite:
                raise InputError(f'plant {name} must be finite, got {value!r}')
        Tm = self.saturate(torque_command)
        if self.resolution is not None:
            # what the drive's objects carry: the (saturated) command and the load on its grid
            lim = self.model.torque_limit
            Tm = self.resolution.torque(Tm, lim)
            load_torque = self.resolution.torque(load_torque, lim)
        if self.friction is not None and dt != self._friction_checked:
            check_friction_step(self.friction, self.model.J_1 if self.rigid_gear
                                else self.model.J_motor, self.model.J_load, dt / self.substeps)
            self._friction_checked = dt
        if self.batch is None and not self.rigid_gear and self._ideal:
            self._x = _rk4_three_inertia(self._x, Tm, load_torque, dt, self.substeps,
                                         self.model, self._half_gap)
        else:
            h = dt / self.substeps
            x = self._x
            for _ in range(self.substeps):
                k1 = self._rates(x, Tm, load_torque)
                k2 = self._rates([a + 0.5 * h * b for a, b in zip(x, k1)], Tm, load_torque)
                k3 = self._rates([a + 0.5 * h * b for a, b in zip(x, k2)], Tm, load_torque)
                k4 = self._rates([a + h * b for a, b in zip(x, k3)], Tm, load_torque)
                x = [a + (h / 6.0) * (b + 2.0 * c + 2.0 * d + e)
                     for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
            self._x = x
        self.applied_torque = Tm
        self.time += dt
        self._measure(dt)
        if self.batch is None and self._diverged():
            raise SimulationError(
                f'the simulated bench diverged at t = {self.time:.6g} s: its state is not finite '
                f'or beyond the input bounds ({self.bounds.speed:g} rad/s, '
                f'{self.bounds.torque:g} N*m) (RK4 with {self.substeps} substeps of '
                f'{dt / self.substeps:.3g} s against '
                f'a mesh mode near {self.fastest_mode():.3g} rad/s; more substeps, or a model '
                'with physical values)')

    def _diverged(self) -> bool:
        x = self._x
        if not math.isfinite(sum(x)):
            return True
        speed = max(abs(x[1]), abs(x[3]), abs(x[5]))
        torque = max(abs(t) for t in self._torques(*x[:6])) if not self.rigid_gear else 0.0
        return speed > self.bounds.speed or torque > self.bounds.torque

    def fastest_mode(self) -> float:
        """sqrt(Kg / Jm + Kg / Jg) (rad/s): the mode the integration step must resolve."""
        m = self.model
        stiff = (m.K_shaft / m.J_load if self.rigid_gear
                 else m.K_gear / m.J_motor + m.K_gear / m.J_gear)
        return math.sqrt(stiff)

    def state(self) -> PlantState:
        """Positions, speeds and internal torques now (the simulation's truth)."""
        thm, wm, thg, wg, thl, wl = self._x[:6]
        m = self.model
        if self.rigid_gear:
            Ts = m.K_shaft * (thg - thl) + m.c_shaft * (wg - wl)
            # The torque the rigid gear transmits between Jm and Jg: what Jg needs plus Ts.
            Tm = self._x[6] if self._lag else self.applied_torque
            if self.friction is not None:
                Tm = Tm - self.friction.torque(wm, self.friction.coulomb_motor)
            Tg = (m.J_gear * (Tm - m.B_motor * wm) + m.J_motor * Ts) / m.J_1
        else:
            Tg, Ts = self._torques(thm, wm, thg, wg, thl, wl)
        return PlantState(thm, wm, thg, wg, thl, wl, Tg, Ts)

    @property
    def gear_deflection(self):
        """thm - thg (rad): inside the gap while ``|deflection|`` <= backlash/2."""
        return self._x[0] - self._x[2]


def _rk4_three_inertia(x, Tm, Td, dt, substeps, m: PlantModel, half_gap):
    """The scalar three-inertia RK4 of :meth:`ThreeInertiaPlant.advance`, written out on locals.

    The same arithmetic as ``_rates`` in the same order (a test holds the two paths equal); it is
    the plant's inner loop, four times per substep, so it avoids every list and attribute lookup.
    """
    Jm, Jg, Jl = m.J_motor, m.J_gear, m.J_load
    Ks, cs, Kg, cg, Bm, Bl = m.K_shaft, m.c_shaft, m.K_gear, m.c_gear, m.B_motor, m.B_load
    mesh = mesh_torque
    h = dt / substeps
    hh = 0.5 * h
    h6 = h / 6.0
    thm, wm, thg, wg, thl, wl = x

    def rates(thm, wm, thg, wg, thl, wl):
        Ts = Ks * (thg - thl) + cs * (wg - wl)
        Tg = mesh(thm - thg, wm - wg, half_gap, Kg, cg)
        return (Tm - Tg - Bm * wm) / Jm, (Tg - Ts) / Jg, (Ts - Td - Bl * wl) / Jl

    for _ in range(substeps):
        a1m, a1g, a1l = rates(thm, wm, thg, wg, thl, wl)
        a2m, a2g, a2l = rates(thm + hh * wm, wm + hh * a1m, thg + hh * wg, wg + hh * a1g,
                              thl + hh * wl, wl + hh * a1l)
        v2m, v2g, v2l = wm + hh * a1m, wg + hh * a1g, wl + hh * a1l
        a3m, a3g, a3l = rates(thm + hh * v2m, wm + hh * a2m, thg + hh * v2g, wg + hh * a2g,
                              thl + hh * v2l, wl + hh * a2l)
        v3m, v3g, v3l = wm + hh * a2m, wg + hh * a2g, wl + hh * a2l
        a4m, a4g, a4l = rates(thm + h * v3m, wm + h * a3m, thg + h * v3g, wg + h * a3g,
                              thl + h * v3l, wl + h * a3l)
        v4m, v4g, v4l = wm + h * a3m, wg + h * a3g, wl + h * a3l
        thm = thm + h6 * (wm + 2.0 * v2m + 2.0 * v3m + v4m)
        thg = thg + h6 * (wg + 2.0 * v2g + 2.0 * v3g + v4g)
        thl = thl + h6 * (wl + 2.0 * v2l + 2.0 * v3l + v4l)
        wm = wm + h6 * (a1m + 2.0 * a2m + 2.0 * a3m + a4m)
        wg = wg + h6 * (a1g + 2.0 * a2g + 2.0 * a3g + a4g)
        wl = wl + h6 * (a1l + 2.0 * a2l + 2.0 * a3l + a4l)
    return [thm, wm, thg, wg, thl, wl]
