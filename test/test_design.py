"""Closed forms of method.md §3-4 against the implementation."""
import math

import control
import numpy as np
import pytest

from backlash_control.core import design as d
from backlash_control.errors import DesignError


def test_E_is_one_at_full_compensation(model):
    w = np.logspace(0, 6, 5000)
    assert np.allclose(d.E_response(model, 1.0, w), 1.0, rtol=0, atol=1e-12)
    assert d.peak_E(model, 1.0) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize('gamma', [(2.5, 2.0, 2.0), (3.0, 2.5, 2.0), (2.0, 2.2, 3.1)])
def test_cdm_gains_give_back_their_stability_indices(model, gamma):
    g = d.cdm_gains(model, gamma)
    poly = d.two_inertia_polynomial(model, g.Kp, g.Ki, g.Kd)
    assert d.stability_indices(poly) == pytest.approx(gamma, rel=1e-12)
    assert g.tau == pytest.approx(gamma[0] * math.sqrt(gamma[1]) / model.omega_a, rel=1e-12)


def test_cdm_rejects_gamma_without_solution(model):
    with pytest.raises(DesignError, match='gamma'):
        d.cdm_gains(model, (1.1, 1.1, 1.1))


def test_impedance_algebra_matches_closed_forms(model):
    g = d.cdm_gains(model)
    rigid = d.closed_loop_polynomial(model, g.Kp, g.Ki, g.Kd, rigid_gear=True)
    assert rigid == pytest.approx(d.two_inertia_polynomial(model, g.Kp, g.Ki, g.Kd), rel=1e-12)
    full = d.closed_loop_polynomial(model, g.Kp, g.Ki, g.Kd)
    assert len(full) == 7
    assert full[0] == pytest.approx((model.J_motor + g.Kd) * model.J_gear * model.J_load,
                                    rel=1e-12)


def test_hurwitz_agrees_with_roots(model):
    rng = np.random.default_rng(1)
    for _ in range(2000):
        # roots spread over five decades, real or in complex pairs, some unstable
        k = int(rng.integers(1, 5))
        mags = np.exp(rng.uniform(-3, 8, size=k))
        sign = np.where(rng.random(k) < 0.15, 1.0, -1.0)
        roots = []
        for r, pair in zip(sign * mags, rng.random(k) < 0.5):
            roots += [r + 2j * abs(r), r - 2j * abs(r)] if pair else [r]
        poly = np.real(np.poly(roots))
        assert d.is_hurwitz(poly) == bool(np.all(np.real(roots) < 0)), roots
    g = d.cdm_gains(model)
    for Kd in (g.Kd, d.adjusted_Kd(model.J_motor, 0.2)):
        poly = d.closed_loop_polynomial(model, g.Kp, g.Ki, Kd)
        assert d.is_hurwitz(poly) == bool(np.all(np.roots(poly).real < 0))


def test_eq17_holds_for_table1_and_adjustment_stabilises(model):
    g = d.cdm_gains(model)
    assert d.eq17_unstable(model, g.Kd)
    assert not d.is_hurwitz(d.closed_loop_polynomial(model, g.Kp, g.Ki, g.Kd))
    Kd = d.adjusted_Kd(model.J_motor, 0.2)
    assert Kd == pytest.approx(-0.8 * model.J_motor)
    assert not d.eq17_unstable(model, Kd)
    assert d.is_hurwitz(d.closed_loop_polynomial(model, g.Kp, g.Ki, Kd))


def test_eq17_does_not_hold_with_a_light_load_side_gear(model):
    # Same J1 = Jm + Jg, so the same CDM gains; with most of J1 on the motor side Kd > -Jm.
    light = model.with_(J_motor=3.5e-3, J_gear=model.J_1 - 3.5e-3)
    g = d.cdm_gains(light)
    assert not d.eq17_unstable(light, g.Kd)
    assert d.is_hurwitz(d.closed_loop_polynomial(light, g.Kp, g.Ki, g.Kd))
    summary = d.speed_controller_design(light, {'setpoint_weight': 0.3, 'gains_from_design': True,
                                                 'gamma': [2.5, 2.0, 2.0], 'adjust_Kd': True,
                                                 'Kd_margin': 0.2})
    assert not summary.Kd_adjusted and summary.gains.Kd == g.Kd


def test_describing_function_limits():
    delta = 0.01
    assert d.describing_function(0.5 * delta, delta) == 0.0
    assert d.describing_function(delta, delta) == pytest.approx(0.0, abs=1e-12)
    assert d.describing_function(1e6 * delta, delta) == pytest.approx(1.0, abs=1e-5)
    A = np.linspace(delta, 100 * delta, 500)
    kl = d.describing_function(A, delta)
    assert np.all(np.diff(kl) > 0) and np.all((kl >= 0) & (kl <= 1))
    # Large-amplitude expansion: Kl ~ 1 - 4 d / (pi A).
    assert d.describing_function(1e3 * delta, delta) == pytest.approx(1 - 4 / (np.pi * 1e3),
                                                                      abs=1e-8)
    assert d.describing_function(3.0, 0.0) == 1.0


def test_peak_of_E_is_exact(model):
    for k in (0.0, 0.3, 0.74, 0.95):
        ep = d.peak_E(model, k)
        w = np.logspace(2.5, 3.5, 200001)
        grid = np.abs(d.E_response(model, k, w)).max()
        assert ep >= grid * (1 - 1e-12)
        assert ep == pytest.approx(grid, rel=1e-4)


def test_undamped_mesh_has_infinite_peak(model):
    assert math.isinf(d.peak_E(model.with_(c_gear=0.0), 0.5))


def test_Fr_at_zero_is_the_one_inertia_value(model):
    fr = abs(d.F_response(model, 0.0, model.omega_r))
    assert fr == pytest.approx(1.0 / (model.J_1 * model.omega_r), rel=0.05)


def test_optimum_and_flat_band(model):
    choice = d.optimal_Kpf(model)
    ks = np.linspace(0, 0.999, 2000)
    Z = d.tradeoff(model, ks)[2]
    assert choice.Z_min <= Z.min() * (1 + 1e-9)
    lo, hi = choice.band
    assert lo < choice.Kpf < hi
    inside = (ks > lo + 1e-6) & (ks < hi - 1e-6)
    assert np.all(Z[inside] <= 1.01 * choice.Z_min * (1 + 1e-9))
    assert np.all(Z[(ks < lo - 1e-6) | (ks > hi + 1e-6)] > 1.01 * choice.Z_min)


def test_reconstructed_table1_gives_the_papers_optimum(model):
    # method.md §5 claims its reconstruction gives Kpf* = 0.74 and wr = 152.3 rad/s.
    assert round(d.optimal_Kpf(model).Kpf, 2) == 0.74
    assert model.omega_r == pytest.approx(152.3, abs=0.05)


def test_finite_bandwidth_observer_tends_to_ideal(model):
    ks = np.array([0.0, 0.5, 0.74])
    Ep, Fr, Z = d.tradeoff(model, ks)
    Ep_o, Fr_o, Z_o = d.tradeoff(model, ks, bandwidth=1e9)  # error ~ 1/g
    assert Ep_o == pytest.approx(Ep, rel=1e-3)
    assert Fr_o == pytest.approx(Fr, rel=1e-3)
    E_slow, _ = d.EF_response_observer(model, 0.74, [1e3], 8000.0)
    E_fast = d.E_response(model, 0.74, 1e3)
    assert abs(E_slow[0] - E_fast) > 1e-3  # a finite observer does change E


def test_two_inertia_response_matches_python_control(model):
    m = model.with_(B_motor=0.01, B_load=0.02, c_shaft=0.003)
    # x = [w1, w_l, theta_1 - theta_l], u = Tm, y = w1
    A = np.array([[-(m.B_motor + m.c_shaft) / m.J_1, m.c_shaft / m.J_1, -m.K_shaft / m.J_1],
                  [m.c_shaft / m.J_load, -(m.B_load + m.c_shaft) / m.J_load, m.K_shaft / m.J_load],
                  [1.0, -1.0, 0.0]])
    sys = control.ss(A, [[1.0 / m.J_1], [0.0], [0.0]], [[1.0, 0.0, 0.0]], [[0.0]])
    w = np.logspace(0, 4, 300)
    ref = control.frequency_response(sys, w).complex.ravel()
    num, den = d.motor_impedance(m, rigid_gear=True)
    ours = np.polyval(den, 1j * w) / np.polyval(num, 1j * w)
    assert ours == pytest.approx(ref, rel=1e-9)
