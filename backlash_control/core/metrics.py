"""Metrics of a run: tracking, backlash vibration, shaft vibration, saturation (method.md §6).

All metrics are computed from the per-step columns of a :class:`~.loop.Trajectory`, so a live run,
an offline run and a run read back from a bag give the same numbers.

Key names (stable; the README documents them):

``overshoot_pct``
    Peak of the load speed wl above w* before the disturbance, in % of w*.
``settling_time_s``
    First time after the reference step from which wl stays within 2 % of w* until the disturbance
    (``None`` if it never does).
``disturbance_dip``
    Largest drop of wl below w* after the disturbance step (rad/s).
``recovery_time_s``
    Time from the disturbance step until wl is back within 2 % of w* for good (``None`` if never).
``backlash_vib_speed``
    RMS of the motor speed wm above the backlash band edge (600 rad/s; zero-phase 4th-order
    Butterworth high-pass), rad/s.
``backlash_vib_torque``
    Same for the applied motor torque, N*m.
``tooth_impacts``
    Number of times the gear re-enters contact from the gap (``None`` where the gear side is not
    measured, as on a CiA 402 drive).
``gap_time_fraction``
    Fraction of the run after the first contact spent inside the gap (``None`` likewise).
``shaft_vib``
    RMS of the load speed wl in the band [0.7, 1.4] x wr around the shaft resonance, rad/s.
``saturation_fraction``
    Fraction of steps whose motor torque command is at or beyond the torque limit.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .loop import Trajectory
from .model import PlantModel

BACKLASH_BAND_EDGE = 600.0     # rad/s, lower edge of the backlash (tooth-rattle) band
SHAFT_BAND = (0.7, 1.4)        # x omega_r, band of the shaft (two-inertia) vibration
SETTLING_BAND = 0.02           # fraction of w*

METRIC_KEYS = ('overshoot_pct', 'settling_time_s', 'disturbance_dip', 'recovery_time_s',
               'backlash_vib_speed', 'backlash_vib_torque', 'tooth_impacts', 'gap_time_fraction',
               'shaft_vib', 'saturation_fraction')


def _rms(x: np.ndarray):
    if x.ndim > 1:
        return np.sqrt(np.mean(np.square(x), axis=0))
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else 0.0


@functools.lru_cache(maxsize=256)
def _butter(order: int, edges: tuple[float, ...], btype: str) -> np.ndarray:
    # designed once per band: a population computes the same filters thousands of times
    from scipy.signal import butter  # lazily: a node process never filters a whole run
    return butter(order, edges if len(edges) > 1 else edges[0], btype=btype, output='sos')


def highpass_rms(x: np.ndarray, period: float, edge: float):
    """RMS of ``x`` above ``edge`` rad/s (zero-phase 4th-order Butterworth); of each column for a
    (steps, n) array."""
    nyquist = math.pi / period
    if edge >= nyquist or len(x) < 30:
        return 0.0 if x.ndim == 1 else np.zeros(x.shape[1])
    return _zero_phase_rms(_butter(4, (edge / nyquist,), 'highpass'), x)


def bandpass_rms(x: np.ndarray, period: float, low: float, high: float):
    """RMS of ``x`` in [low, high] rad/s (zero-phase 2nd-order Butterworth band-pass); of each
    column for a (steps, n) array."""
    nyquist = math.pi / period
    if high >= nyquist or len(x) < 30:
        return 0.0 if x.ndim == 1 else np.zeros(x.shape[1])
    return _zero_phase_rms(_butter(2, (low / nyquist, high / nyquist), 'bandpass'), x)


def _zero_phase_rms(sos: np.ndarray, x: np.ndarray):
    """RMS of ``x`` (from its first value) filtered forwards and backwards by ``sos``."""
    from scipy.signal import sosfiltfilt
    return _rms(sosfiltfilt(sos, x - x[0], axis=0))


#: The metrics that filter a whole run (a batch computes them for all its columns at once).
VIBRATION_KEYS = ('backlash_vib_speed', 'backlash_vib_torque', 'shaft_vib')


def vibration(omega_motor: np.ndarray, command: np.ndarray, omega_load: np.ndarray,
              period: float, omega_r: float, torque_limit: float) -> dict:
    """:data:`VIBRATION_KEYS` of one run, or of each column of (steps, n) arrays."""
    return {'backlash_vib_speed': highpass_rms(omega_motor, period, BACKLASH_BAND_EDGE),
            'backlash_vib_torque': highpass_rms(command.clip(-torque_limit, torque_limit), period,
                                                BACKLASH_BAND_EDGE),
            'shaft_vib': bandpass_rms(omega_load, period, SHAFT_BAND[0] * omega_r,
                                      SHAFT_BAND[1] * omega_r)}


def _settling(t: np.ndarray, y: np.ndarray, target: float, band: float) -> float | None:
    """First time from which y stays within band*|target| of target to the end of ``t``."""
    if len(t) == 0 or target == 0.0:
        return None
    outside = np.nonzero(np.abs(y - target) > band * abs(target))[0]
    if len(outside) == 0:
        return float(t[0])
    last = outside[-1]
    return None if last + 1 >= len(t) else float(t[last + 1])


def compute_metrics(traj: Trajectory, period: float, omega_r: float, torque_limit: float,
                    half_gap: float, reference_time: float, disturbance_time: float,
                    vibrations: dict | None = None) -> dict:
    """The metrics of :data:`METRIC_KEYS` for one run (see the module docstring);
    ``vibrations``: its :func:`vibration` already computed (with its batch)."""
    t = traj['time']
    ref = traj['speed_reference']
    wl = traj['omega_load']
    wm = traj['omega_motor']
    target = float(ref[-1]) if len(ref) else 0.0
    pre = (t >= reference_time) & (t < disturbance_time)
    post = t >= disturbance_time
    out: dict[str, Any] = {}
    if target != 0.0 and np.any(pre):
        out['overshoot_pct'] = float(max(0.0, (wl[pre].max() - target) / abs(target) * 100.0))
        settle = _settling(t[pre], wl[pre], target, SETTLING_BAND)
        out['settling_time_s'] = None if settle is None else settle - reference_time
    else:
        out['overshoot_pct'] = 0.0
        out['settling_time_s'] = None
    if np.any(post) and target != 0.0:
        out['disturbance_dip'] = float(max(0.0, np.max(target - wl[post])))
        rec = _settling(t[post], wl[post], target, SETTLING_BAND)
        out['recovery_time_s'] = None if rec is None else rec - disturbance_time
    else:
        out['disturbance_dip'] = 0.0
        out['recovery_time_s'] = None
    command = traj['motor_torque_command']
    command = command[np.isfinite(command)]        # the last one of a wall-clock run is unknown
    if vibrations is None:
        vibrations = vibration(wm, command, wl, period, omega_r, torque_limit)
    out.update({k: float(vibrations[k]) for k in VIBRATION_KEYS})
    deflection = traj['theta_motor'] - traj['theta_gear']
    if np.all(np.isfinite(deflection)):
        contact = np.abs(deflection) > half_gap
        out['tooth_impacts'] = int(np.count_nonzero(contact[1:] & ~contact[:-1]))
        first = np.argmax(contact) if np.any(contact) else len(contact)
        after = contact[first:]
        out['gap_time_fraction'] = float(np.mean(~after)) if len(after) else 0.0
    else:          # a drive measures the motor and the load, not the gear: unknown
        out['tooth_impacts'] = None
        out['gap_time_fraction'] = None
    # At the limit counts: a controller that clips its own output to the drive limit saturates too.
    out['saturation_fraction'] = (float(np.mean(np.abs(command) >= torque_limit * (1.0 - 1e-9)))
                                  if len(command) else 0.0)
    return {k: out[k] for k in METRIC_KEYS}


def run_metrics(traj: Trajectory, plant_params: dict, vibrations: dict | None = None) -> dict:
    """:func:`compute_metrics` with the settings taken from the ``plant`` node's parameters."""
    model = PlantModel.from_params(plant_params)
    return compute_metrics(traj, plant_params['control_period'], model.omega_r, model.torque_limit,
                           0.0 if plant_params['rigid_gear'] else 0.5 * model.backlash,
                           plant_params['scenario.reference_time'],
                           plant_params['scenario.disturbance_time'], vibrations)


def compare_metrics(run: Mapping[str, Any], reference: Mapping[str, Any],
                    tolerances: Mapping[str, tuple[str, float]]) -> list[dict]:
    """``run``'s metrics against ``reference``'s (a twin's prediction), one row per tolerance.

    ``tolerances`` maps a metric to ``('relative', fraction)`` or ``('absolute', amount)`` (in
    the metric's unit: points for ``overshoot_pct``). Each row has ``metric``, ``run``,
    ``reference``, ``difference`` (relative: as a fraction of the reference), ``kind``,
    ``tolerance`` and ``within`` (None when either side did not measure the metric).
    """
    rows = []
    for key, (kind, tol) in tolerances.items():
        a, b = run.get(key), reference.get(key)
        if a is None or b is None:
            diff = within = None
        else:
            diff = a - b
            if kind == 'relative':
                diff = diff / abs(b) if b != 0 else (0.0 if a == 0 else math.inf)
            elif kind != 'absolute':
                raise ValueError(f'{key}: tolerance kind {kind!r} is not relative or absolute')
            within = bool(abs(diff) <= tol)
        rows.append({'metric': key, 'run': a, 'reference': b, 'difference': diff, 'kind': kind,
                     'tolerance': tol, 'within': within})
    return rows
