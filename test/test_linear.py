"""One linear model of the bench in contact (core.linear), checked three ways: against the design's
rational-function algebra, against the design's closed-loop polynomial, and against the nonlinear
simulation while the teeth stay in contact."""
import numpy as np
import pytest
from scipy.signal import cont2discrete

from backlash_control.core import design as d
from backlash_control.core.linear import admittance, contact_state_space, model_response
from backlash_control.core.plant import ThreeInertiaPlant
from backlash_control.params import CONTROLLER


@pytest.mark.parametrize('rigid', [False, True])
def test_design_impedance_is_the_inverse_of_the_state_space_admittance(model, rigid):
    m = model.with_(B_motor=1e-4, B_load=2e-4, c_shaft=1e-3)     # every term of the model
    w = np.logspace(0, 5, 300)
    num, den = d.motor_impedance(m, rigid_gear=rigid)
    impedance = np.polyval(num, 1j * w) / np.polyval(den, 1j * w)
    assert np.allclose(impedance * admittance(m, w, rigid), 1.0, rtol=1e-9, atol=0)


def test_closed_loop_polynomial_has_the_closed_loop_eigenvalues(config):
    m = config.model
    gains = d.speed_controller_design(m, {**config.node(CONTROLLER), 'gains_from_design': True,
                                          'adjust_Kd': True}).gains
    A, B, C = contact_state_space(m)
    c = C[0]                                   # wm
    # Tm = -(Kd dwm/dt + Kp wm + Ki z), z' = wm; dwm/dt = c (A x + B Tm) solved for Tm.
    k = 1.0 + gains.Kd * float(c @ B[:, 0])
    gain_x = -(gains.Kd * (c @ A) + gains.Kp * c) / k
    gain_z = -gains.Ki / k
    n = A.shape[0]
    closed = np.zeros((n + 1, n + 1))
    closed[:n, :n] = A + np.outer(B[:, 0], gain_x)
    closed[:n, n] = B[:, 0] * gain_z
    closed[n, :n] = c
    eig = np.sort_complex(np.linalg.eigvals(closed))
    roots = np.sort_complex(np.roots(d.closed_loop_polynomial(m, gains.Kp, gains.Ki, gains.Kd)))
    assert len(roots) == len(eig) == 6
    assert np.allclose(roots, eig, rtol=1e-6)


def test_the_linear_model_predicts_the_simulation_in_contact(config):
    """No backlash and a torque that keeps the mesh loaded: the nonlinear RK4 bench and the
    zero-order-hold linear model agree sample by sample."""
    m = config.plant_model.with_(backlash=0.0)
    Tc = config.control_period
    n = 2000
    t = np.arange(n) * Tc
    torque = 0.2 * m.torque_limit * np.minimum(1.0, t / 0.05) * (1.0 + 0.1 * np.sin(2e2 * t))
    plant = ThreeInertiaPlant(m, substeps=20)
    wm, wl = [], []
    for u in torque:
        s = plant.state()
        wm.append(s.omega_motor)
        wl.append(s.omega_load)
        assert s.gear_torque >= 0.0
        plant.advance(float(u), 0.0, Tc)
    A, B, C = contact_state_space(m)
    Ad, Bd, *_ = cont2discrete((A, B, C, np.zeros((2, 1))), Tc, method='zoh')
    x = np.zeros(A.shape[0])
    lin = []
    for u in torque:
        lin.append(C @ x)
        x = Ad @ x + Bd[:, 0] * u
    lin = np.array(lin)
    scale = np.max(np.abs(wm))
    assert np.max(np.abs(lin[:, 0] - wm)) < 1e-6 * scale
    assert np.max(np.abs(lin[:, 1] - wl)) < 1e-6 * scale
    # and the sampled frequency response is the same model (its DC gain: 1 / (s J_total))
    gm, _ = model_response(m, [0.1], Tc)
    assert abs(gm[0]) == pytest.approx(1.0 / (2 * np.pi * 0.1 * (m.J_1 + m.J_load)), rel=1e-2)


@pytest.mark.parametrize('kind', ['distinct', 'jordan'])
def test_the_resolvent_row_from_partial_fractions_is_the_solve(kind):
    """design and sampled evaluate frequency responses from the poles' partial fractions; a
    matrix whose eigenvectors are degenerate (a chain of delays: a Jordan block) is solved."""
    from backlash_control.core.linear import resolvent_row
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    if kind == 'jordan':
        A = np.diag(np.full(6, -2.0)) + np.diag(np.ones(5), 1)
    B = rng.normal(size=(6, 2))
    s = 1j * np.geomspace(0.1, 1e4, 500)
    direct = np.linalg.solve(s[:, None, None] * np.eye(6)[None] - A[None],
                             np.broadcast_to(B, (len(s), 6, 2)))[:, 2, :]
    np.testing.assert_allclose(resolvent_row(A, B, 2)(s), direct, rtol=1e-9, atol=1e-12)
