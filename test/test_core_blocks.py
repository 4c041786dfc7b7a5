"""Plant, observer, compensator and PID as separate blocks."""
import math

import numpy as np
import pytest

from backlash_control.core.compensator import GearTorqueCompensator, ideal_gear_torque_ratio
from backlash_control.core.observer import GearTorqueObserver
from backlash_control.core.pid import PidGains, TwoDofPid
from backlash_control.core.plant import ThreeInertiaPlant, mesh_torque, mesh_torque_array
from backlash_control.errors import InputError

Tc = 1e-4


# ------------------------------------------------------------------ plant
def test_mesh_is_a_dead_zone_and_never_adhesive():
    d, K, c = 0.01, 2000.0, 0.05
    assert mesh_torque(0.005, 10.0, d, K, c) == 0.0
    assert mesh_torque(0.011, 0.0, d, K, c) == pytest.approx(K * 0.001)
    assert mesh_torque(-0.011, 0.0, d, K, c) == pytest.approx(-K * 0.001)
    # separating fast: the damper would pull, the mesh does not
    assert mesh_torque(0.0101, -100.0, d, K, c) == 0.0
    assert mesh_torque(-0.0101, 100.0, d, K, c) == 0.0
    x = np.linspace(-0.03, 0.03, 301)
    v = np.linspace(-50, 50, 301)
    scalar = [mesh_torque(a, b, d, K, c) for a, b in zip(x, v)]
    assert mesh_torque_array(x, v, d, K, c) == pytest.approx(scalar, abs=0)


def test_motor_crosses_the_gap_alone(model):
    plant = ThreeInertiaPlant(model)
    torque = 0.05
    half = model.backlash / 2
    t_contact = math.sqrt(2 * half * model.J_motor / torque)
    steps = int(0.9 * t_contact / Tc)
    for _ in range(steps):
        plant.advance(torque, 0.0, Tc)
    s = plant.state()
    assert s.omega_gear == 0.0 and s.omega_load == 0.0
    assert s.omega_motor == pytest.approx(torque * steps * Tc / model.J_motor, rel=1e-9)
    for _ in range(int(0.2 * t_contact / Tc)):
        plant.advance(torque, 0.0, Tc)
    assert plant.state().omega_gear > 0.0


def test_momentum_balance(model):
    # Sum of J w changes by the net external torque times the time, whatever happens inside.
    for rigid in (False, True):
        plant = ThreeInertiaPlant(model, rigid_gear=rigid)
        for k in range(3000):
            plant.advance(2.0 * math.sin(k * 0.01), 0.3, Tc)
        s = plant.state()
        J1 = model.J_1 if rigid else None
        p = (J1 * s.omega_motor if rigid else model.J_motor * s.omega_motor
             + model.J_gear * s.omega_gear) + model.J_load * s.omega_load
        expected = sum(2.0 * math.sin(k * 0.01) for k in range(3000)) * Tc - 0.3 * 3000 * Tc
        assert p == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_batch_path_equals_scalar_path(model):
    torques = np.array([0.5, -1.0, 3.0])
    batch = ThreeInertiaPlant(model, batch=3)
    singles = [ThreeInertiaPlant(model) for _ in torques]
    for k in range(500):
        u = torques * math.cos(k * 0.02)
        batch.advance(u, 0.1, Tc)
        for p, ui in zip(singles, u):
            p.advance(float(ui), 0.1, Tc)
    b = batch.state()
    for i, p in enumerate(singles):
        assert b.omega_motor[i] == pytest.approx(p.state().omega_motor, rel=1e-12, abs=1e-15)
        assert b.gear_torque[i] == pytest.approx(p.state().gear_torque, rel=1e-9, abs=1e-12)


def test_plant_saturates_and_rejects_bad_input(model):
    plant = ThreeInertiaPlant(model)
    plant.advance(1e3, 0.0, Tc)
    assert plant.applied_torque == model.torque_limit
    before = plant.state()
    for bad in (math.nan, math.inf):
        with pytest.raises(InputError, match='torque_command'):
            plant.advance(bad, 0.0, Tc)
    with pytest.raises(InputError, match='time step'):
        plant.advance(0.0, 0.0, 0.0)
    assert plant.state() == before


def test_a_drive_s_resolution_puts_torques_and_readings_on_its_grid(model):
    """CiA 402's units: torque in per mille of the limit, angles and speeds in 2^20 counts/rev."""
    from backlash_control.core.imperfections import CIA402_RESOLUTION, DriveResolution
    from backlash_control.errors import ConfigError
    r, lim = CIA402_RESOLUTION, model.torque_limit
    step, count = lim / 1000, 2 * math.pi / 2 ** 20
    assert r.torque(0.123 * lim + 0.3 * step, lim) == pytest.approx(0.123 * lim)
    assert r.torque_count(-0.5 * lim, lim) == -500
    assert DriveResolution().torque(0.1237, lim) == 0.1237
    plant, exact = ThreeInertiaPlant(model, resolution=r), ThreeInertiaPlant(model)
    for p in (plant, exact):
        p.advance(0.1237 * lim, 0.0, Tc)
        p.advance(0.1237 * lim, 0.0, Tc)
    assert plant.applied_torque == pytest.approx(0.124 * lim) and exact.applied_torque != \
        plant.applied_torque
    s = plant.measurement()
    for x in (s.theta_motor, s.omega_motor, s.theta_load, s.omega_load):
        assert x / count == pytest.approx(round(x / count), abs=1e-6)
    assert s.omega_motor != exact.measurement().omega_motor
    with pytest.raises(ConfigError, match='exact drive'):
        ThreeInertiaPlant(model, batch=3, resolution=r)


# ------------------------------------------------------------------ observer
def _observe_ramp(Jm_true, Jm_nominal, g, discretization, Tg=0.7, steps=300, wobble=1.0):
    """Motor alone, Jm dw/dt = Tm - Tg with Tg constant and Tm held per period."""
    obs = GearTorqueObserver(Jm_nominal, g, Tc, discretization)
    w, tm_prev = 0.0, 0.0
    for k in range(steps):
        est = obs.step(w, tm_prev)
        tm = 2.0 + wobble * math.sin(k * 0.05)
        w += (tm - Tg) / Jm_true * Tc               # exact for a held torque
        tm_prev = tm
    return est, (tm_prev - Tg) / Jm_true             # last estimate, acceleration it saw


def test_momentum_observer_tracks_a_constant_gear_torque():
    est, _ = _observe_ramp(2.5e-3, 2.5e-3, 8000.0, 'momentum')
    assert est == pytest.approx(0.7, abs=1e-9)


def test_zoh_observer_tracks_a_constant_torque_at_constant_speed():
    obs = GearTorqueObserver(2.5e-3, 8000.0, Tc, 'zoh')
    for _ in range(100):
        est = obs.step(5.0, 0.7)   # Tm = Tg: no acceleration
    assert est == pytest.approx(0.7, abs=1e-12)


def test_zoh_observer_bias_while_accelerating():
    # Holding wm over the period lags the estimate by (g Tc / (1 - exp(-g Tc)) - 1) Jmn dw/dt:
    # 45 % of Jmn dw/dt at g Tc = 0.8, vanishing as g Tc -> 0.
    Jm, g = 2.5e-3, 8000.0
    obs = GearTorqueObserver(Jm, g, Tc, 'zoh')
    alpha, w = 300.0, 0.0
    for _ in range(300):
        est = obs.step(w, 1.0)
        w += alpha * Tc
    x = g * Tc
    assert est == pytest.approx(1.0 - x / (1 - math.exp(-x)) * Jm * alpha, rel=1e-9)
    slow = GearTorqueObserver(Jm, 50.0, Tc, 'zoh')
    w = 0.0
    for _ in range(20000):
        est_slow = slow.step(w, 1.0)
        w += alpha * Tc
    assert est_slow == pytest.approx(1.0 - Jm * alpha, rel=1e-2)


def test_observer_with_too_small_nominal_inertia_is_biased():
    est, alpha = _observe_ramp(2.5e-3, 1.25e-3, 8000.0, 'momentum', wobble=0.0)
    assert est == pytest.approx(0.7 + 1.25e-3 * alpha, rel=1e-6)   # Tm - Jmn dw/dt


def test_observer_rejects_bad_input_without_losing_state():
    obs = GearTorqueObserver(2.5e-3, 8000.0, Tc)
    obs.step(1.0, 0.0)
    obs.step(1.1, 0.5)
    snapshot = (obs._z, obs._omega_prev, obs.estimate)
    with pytest.raises(InputError, match='omega_motor'):
        obs.step(math.nan, 0.5)
    assert (obs._z, obs._omega_prev, obs.estimate) == snapshot
    with pytest.raises(ValueError, match='period'):
        GearTorqueObserver(2.5e-3, 8000.0, 0.0)


# ------------------------------------------------------------------ compensator
def test_compensator_formula():
    comp = GearTorqueCompensator(0.74, ideal_gear_torque_ratio(2.5e-3, 1.516e-3))
    assert comp.update(2.0, 0.5) == pytest.approx(2.0 + 0.74 * (0.5 - comp.Kb * 2.0))
    comp.set_Kpf(0.0)
    assert comp.update(2.0, 0.5) == 2.0
    for bad in (-0.1, 1.1, math.nan):
        with pytest.raises(ValueError, match='Kpf'):
            comp.set_Kpf(bad)
    with pytest.raises(InputError):
        comp.update(math.inf, 0.0)


def _open_loop_motor_speed(model, Kpf, torque_reference, seconds, discretization):
    plant = ThreeInertiaPlant(model)
    obs = GearTorqueObserver(model.J_motor, 8000.0, Tc, discretization)
    comp = GearTorqueCompensator(Kpf, ideal_gear_torque_ratio(model.J_motor, model.J_gear))
    w = []
    for _ in range(int(seconds / Tc)):
        s = plant.state()
        est = obs.step(s.omega_motor, plant.applied_torque)
        plant.advance(comp.update(torque_reference, est), 0.0, Tc)
        w.append(s.omega_motor)
    return np.array(w)


@pytest.mark.parametrize('discretization, inertia_factor', [
    ('momentum', 1.0),
    # the zoh form's lag makes the compensated motor look heavier by g Tc / (1 - exp(-g Tc))
    ('zoh', 0.8 / (1 - math.exp(-0.8))),
])
def test_full_compensation_makes_the_motor_one_inertia(model, discretization, inertia_factor):
    # Kpf = 1: wm/Tm* = 1/((Jmn + Jgn) s) whatever the backlash and the shaft do (eq. 11).
    torque, seconds = 0.2, 0.08
    t = np.arange(int(seconds / Tc)) * Tc
    one_inertia = torque * t / (inertia_factor * model.J_1)
    late = t > 0.01
    full = _open_loop_motor_speed(model, 1.0, torque, seconds, discretization)
    none = _open_loop_motor_speed(model, 0.0, torque, seconds, discretization)
    # Mean error: each tooth impact leaves a short blip the observer (g = 8000 rad/s) cannot
    # follow.
    err_full = np.mean(np.abs(full - one_inertia)[late])
    err_none = np.mean(np.abs(none - one_inertia)[late])
    assert err_full < 0.01 * one_inertia[-1]
    assert err_none > 10 * err_full    # without compensation the shaft and the gap show


# ------------------------------------------------------------------ PID
def test_pid_eq16_first_steps():
    gains = PidGains(Kp=0.4, Ki=14.0, Kd=-2e-3, setpoint_weight=0.3)
    pid = TwoDofPid(gains, Tc)
    u0 = pid.update(20.0, 0.0)
    assert u0 == pytest.approx(0.4 * 0.3 * 20.0)          # no derivative or integral yet
    u1 = pid.update(20.0, 0.5)
    expected = 0.4 * (0.3 * 20 - 0.5) + 14.0 * 20.0 * Tc + 2e-3 * 0.5 / Tc
    assert u1 == pytest.approx(expected)


def test_pid_derivative_filter():
    pid = TwoDofPid(PidGains(0.0, 0.0, 1.0), Tc, derivative_filter=9 * Tc)
    pid.update(0.0, 0.0)
    assert pid.update(0.0, 1.0) == pytest.approx(-1.0 / (10 * Tc))   # 1/10 of the raw difference


def test_pid_conditional_integration():
    pid = TwoDofPid(PidGains(1.0, 100.0, 0.0), Tc, torque_limit=1.0)
    for _ in range(1000):
        out = pid.update(100.0, 0.0)
    assert out == 1.0 and pid.saturated
    assert pid.integral == 0.0      # never integrated while pushing into the limit
    free = TwoDofPid(PidGains(1.0, 100.0, 0.0), Tc)
    for _ in range(1000):
        free.update(100.0, 0.0)
    assert free.integral == pytest.approx(10.0)


def test_pid_rejects_bad_input_and_period():
    pid = TwoDofPid(PidGains(1.0, 1.0, 0.0), Tc)
    pid.update(1.0, 0.0)
    snap = (pid.integral, pid._omega_prev, pid._derivative, pid.output)
    with pytest.raises(InputError, match='speed_reference'):
        pid.update(math.nan, 0.0)
    assert (pid.integral, pid._omega_prev, pid._derivative, pid.output) == snap
    for bad in (0.0, -1e-4, math.nan):
        with pytest.raises(ValueError, match='period'):
            TwoDofPid(PidGains(1.0, 1.0, 0.0), bad)
    with pytest.raises(ValueError, match='Kp'):
        PidGains(math.nan, 1.0, 0.0)


# ------------------------------------------------------------------ skipped samples (wall clock)
@pytest.mark.parametrize('discretization', ['momentum', 'zoh'])
def test_an_update_over_skipped_samples_integrates_their_interval(discretization):
    """Issue 24: a wall-clock block that skipped two samples updates over 3 Tc, exactly as a
    block of period 3 Tc would; one period given explicitly changes nothing."""
    samples = [(0.0, 0.0), (1.5, 0.2), (2.5, 0.3), (4.0, 0.1)]
    skipping = GearTorqueObserver(2e-4, 900.0, Tc, discretization)
    slow = GearTorqueObserver(2e-4, 900.0, 3 * Tc, discretization)
    every = GearTorqueObserver(2e-4, 900.0, Tc, discretization)
    explicit = GearTorqueObserver(2e-4, 900.0, Tc, discretization)
    for k, (w, tm) in enumerate(samples):
        assert skipping.step(w, tm, None if k == 0 else 3 * Tc) == pytest.approx(
            slow.step(w, tm), rel=1e-12, abs=1e-15)
        assert every.step(w, tm) == explicit.step(w, tm, Tc)
    with pytest.raises(InputError, match='interval'):
        skipping.step(1.0, 0.0, 0.0)

    pid, slow_pid = TwoDofPid(PidGains(0.4, 14.0, -2e-3, 0.3), Tc, derivative_filter=Tc), \
        TwoDofPid(PidGains(0.4, 14.0, -2e-3, 0.3), 3 * Tc, derivative_filter=Tc)
    for k, (w, _) in enumerate(samples):
        assert pid.update(20.0, w, None if k == 0 else 3 * Tc) == pytest.approx(
            slow_pid.update(20.0, w), rel=1e-12)
    with pytest.raises(InputError, match='interval'):
        pid.update(20.0, 0.0, math.nan)
