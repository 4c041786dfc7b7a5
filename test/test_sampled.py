"""The sampled loop (core/sampled.py): the same arithmetic as the blocks, the continuous loop in
the limit Tc -> 0, and a verdict the nonlinear simulation bears out."""
import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import cont2discrete

from backlash_control.core.compensator import GearTorqueCompensator, ideal_gear_torque_ratio
from backlash_control.core.design import closed_loop_polynomial
from backlash_control.core.linear import contact_state_space
from backlash_control.core.metrics import run_metrics
from backlash_control.core.observer import GearTorqueObserver
from backlash_control.core.pid import PidGains, TwoDofPid
from backlash_control.core.sampled import (
    check_sampled_stable,
    sampled_stability,
    transition_matrix,
)
from backlash_control.errors import DesignError
from backlash_control.params import COMPENSATOR, CONTROLLER, OBSERVER, PLANT
from backlash_control.params.scenarios import case_config
from backlash_control.params.wiring import sampled_loop, simulate


def loop_of(config, case, **changes):
    c = case_config(case, config)
    loop = sampled_loop(c.node(OBSERVER), c.node(CONTROLLER), c.node(COMPENSATOR))
    return dataclasses.replace(loop, **changes)


@pytest.mark.parametrize('form', ['zoh', 'momentum'])
@pytest.mark.parametrize('delay', [0, 1, 2])
def test_matrix_is_the_blocks_arithmetic(config, form, delay):
    """M^k X0 equals the project's observer, PID and compensator driving the ZOH bench."""
    loop = loop_of(config, 'fig17', observer_form=form, command_delay_periods=delay,
                   derivative_filter=2e-4)
    m, Tc = loop.model, loop.period
    A, B, C = contact_state_space(m)
    Ad, Bd, *_ = cont2discrete((A, B, C, np.zeros((2, 1))), Tc, method='zoh')
    x0 = np.array([0.3, -0.1, 0.2, 1e-3, -2e-3])
    wm0 = x0[0]
    z0 = loop.observer_bandwidth * m.J_motor * wm0 if form == 'zoh' else 0.0
    X = np.concatenate([x0, [z0, wm0, 0.0, 0.0], np.zeros(delay + 1)])
    M = transition_matrix(loop)

    obs = GearTorqueObserver(m.J_motor, loop.observer_bandwidth, Tc, form)
    pid = TwoDofPid(loop.gains, Tc, derivative_filter=loop.derivative_filter)
    comp = GearTorqueCompensator(loop.Kpf, ideal_gear_torque_ratio(m.J_motor, m.J_gear))
    x, queue, applied_prev = x0.copy(), [0.0] * delay, 0.0
    for _ in range(400):
        wm = x[0]
        assert X[0] == pytest.approx(wm, rel=1e-9, abs=1e-12)
        command = comp.update(pid.update(0.0, wm), obs.step(wm, applied_prev))
        queue.append(command)
        applied = queue.pop(0)
        x = Ad @ x + Bd[:, 0] * applied
        applied_prev = applied
        X = M @ X


def test_small_period_tends_to_the_continuous_loop(config):
    """At Kpf = 0 the observer is out of the loop: the slowest mode is the design polynomial's."""
    loop = loop_of(config, 'fig15', period=1e-6, observer_bandwidth=8000.0)
    g = loop.gains
    poles = np.roots(closed_loop_polynomial(loop.model, g.Kp, g.Ki, g.Kd))
    assert max(poles.real) < 0
    s = sampled_stability(loop)
    # the decay rate (1/s) of the slowest sampled mode is the continuous one's to 0.1 %
    assert math.log(s.spectral_radius) / 1e-6 == pytest.approx(max(poles.real), rel=1e-3)


def test_verdicts(config):
    assert sampled_stability(loop_of(config, 'fig16')).stable
    with pytest.raises(DesignError, match='sampled at Tc'):
        check_sampled_stable(loop_of(config, 'fig16', gains=PidGains(1e6, 0.0, 5.0)))
    # no gains: the load's speed is nobody's business (a free integrator, |eigenvalue| = 1)
    assert not sampled_stability(loop_of(config, 'fig16', gains=PidGains(0.0, 0.0, 0.0))).stable
    with pytest.raises(DesignError, match='whole number'):
        loop_of(config, 'fig16', command_delay_periods=0.5)


def _gear_torque_ringing(config, Tc):
    """Peak-to-peak gear torque (N*m) over the last 50 ms of fig15 without backlash."""
    per = {n: {'control_period': Tc} for n in (PLANT, OBSERVER, CONTROLLER, COMPENSATOR)}
    per[PLANT].update({'model.backlash': 0.0, 'scenario.duration': 0.5})
    t = simulate(case_config('fig15', config).with_overrides(per))
    late = t['time'] >= 0.45
    return float(np.ptp(t['gear_torque'][late]))


def test_an_unstable_verdict_is_unstable_in_simulation(config):
    """Fig. 15's loop (Kd by eq. 19, no compensation) is stable in s but not at 10 kHz: the
    nonlinear simulation without backlash rings at 1e-4 s and settles at 3e-5 s, as the
    sampled analysis says."""
    assert not sampled_stability(loop_of(config, 'fig15')).stable
    assert sampled_stability(loop_of(config, 'fig15', period=3e-5)).stable
    assert _gear_torque_ringing(config, 1e-4) > 1.0          # N*m, saturating limit cycle
    assert _gear_torque_ringing(config, 3e-5) < 1e-3


def test_command_delay_applies_the_command_of_sample_k_from_k_plus_d(config):
    from backlash_control.core.loop import CommandDelay
    from backlash_control.errors import ConfigError
    line = CommandDelay(2)
    assert [line.push(c) for c in (1.0, 2.0, 3.0, 4.0)] == [0.0, 0.0, 1.0, 2.0]
    assert CommandDelay(0).push(5.0) == 5.0
    with pytest.raises(ValueError, match='whole number'):
        CommandDelay(-1)
    # a wall-clock bridge has its own delay: a second one on top is refused by name
    with pytest.raises(ConfigError, match='command_delay_periods: 1: only a lockstep plant'):
        config.with_overrides({PLANT: {'backend': 'sim_realtime', 'command_delay_periods': 1}})
    # offline, the delayed run's applied torque is its command one period late
    cc = case_config('fig17', config).with_overrides({PLANT: {'command_delay_periods': 1}})
    t = simulate(cc)
    assert np.array_equal(t['applied_torque_prev'][2:], np.clip(
        t['motor_torque_command'][:-2], -10.0, 10.0))


def test_the_twin_of_a_wall_clock_run_is_lockstep_with_one_period_of_delay(config):
    """run --twin: a wall-clock bridge's twin is the simulated bench in lockstep with the one
    period a bridge adds; a lockstep run is its own twin; the comparison says what is outside."""
    from backlash_control.core.metrics import compare_metrics
    from backlash_control.params.wiring import twin_config
    from backlash_control.tools.workflows import TWIN_TOLERANCES, twin_report
    wall = case_config('fig17', config).with_overrides({PLANT: {'backend': 'cia402'}})
    twin = twin_config(wall).node(PLANT)
    assert (twin['backend'], twin['command_delay_periods']) == ('sim', 1)
    lockstep = case_config('fig17', config).with_overrides({PLANT: {'command_delay_periods': 2}})
    assert twin_config(lockstep) == lockstep
    report = twin_report(lockstep, run_metrics(simulate(lockstep), lockstep.node(PLANT)))
    assert report['within'] and all(r['difference'] == 0.0 for r in report['comparison'])
    rows = compare_metrics({'backlash_vib_speed': 1.2, 'shaft_vib': None, 'overshoot_pct': 9.0},
                           {'backlash_vib_speed': 1.0, 'shaft_vib': 0.5, 'overshoot_pct': 5.0},
                           TWIN_TOLERANCES)
    assert [(r['metric'], r['within']) for r in rows] == [
        ('backlash_vib_speed', False), ('shaft_vib', None), ('overshoot_pct', False)]
    assert rows[0]['difference'] == pytest.approx(0.2) and rows[2]['difference'] == 4.0


def test_margins_agree_with_the_frequency_response(config):
    """The gain margin (eigenvalues) sits where the loop gain crosses -180 deg, the delay margin
    (eigenvalues) is what the phase margins of the crossovers allow, and the loop gain is the
    open loop's frequency response (python-control)."""
    import control

    from backlash_control.core.sampled import loop_gain, margins, open_loop
    loop = loop_of(config, 'fig16')
    m = margins(loop)
    f = np.geomspace(1e-2, 0.5 / loop.period * (1 - 1e-9), 200000)
    L = loop_gain(loop, f)
    crossing = (np.sign(L.imag[:-1]) != np.sign(L.imag[1:])) & (L.real[:-1] < 0)
    at_crossings = np.abs(L[:-1][crossing])
    assert np.min(np.abs(at_crossings * 10 ** (m.gain_margin_db / 20) - 1)) < 2e-3
    gain = np.abs(L)
    i = np.nonzero(np.sign(gain[:-1] - 1) != np.sign(gain[1:] - 1))[0]
    lag = np.degrees((np.angle(L[i]) + np.pi) % (2 * np.pi))
    assert m.phase_margin_deg == pytest.approx(lag.min(), abs=0.05)
    # a delay adds lag 360 f Tc per period and leaves |L| alone: it first reaches -1 at the
    # crossover with the least lag per period to spare
    assert m.delay_margin_periods == int(np.min(lag / (360 * f[i] * loop.period)))
    A, B, C = open_loop(loop)
    G = control.ss(A, B, -C, 0, loop.period)
    fs = np.array([1.0, 10.9, 24.1, 200.0, 1000.0])
    ref = control.frequency_response(G, 2 * np.pi * fs)
    assert np.allclose(loop_gain(loop, fs), np.asarray(ref.complex).ravel(), rtol=1e-9)
    with pytest.raises(DesignError):
        margins(loop_of(config, 'fig15'))       # an unstable loop has no margins


def test_sampled_Kpf_tends_to_the_continuous_one(config):
    """Z of the sampled motor-gear part tends to Z with the continuous observer as Tc -> 0, and
    the sampled index is finite only where the compensated motor is stable."""
    from backlash_control.core.design import optimal_Kpf
    from backlash_control.core.sampled import sampled_tradeoff
    m = config.model
    continuous = optimal_Kpf(m, 8000.0)
    fine = optimal_Kpf(m, grid=51, index=lambda ks: sampled_tradeoff(m, ks, 1e-6, 8000.0))
    assert fine.Kpf == pytest.approx(continuous.Kpf, abs=2e-3)
    assert fine.Z_min == pytest.approx(continuous.Z_min, rel=1e-2)


def test_rate_table_says_where_the_compensator_stops_helping(config):
    """10 kHz with a drive's delay: stable, and Fig. 16 far below Fig. 15; 0.5 kHz with the
    delay: the compensator no longer halves the backlash vibration."""
    from backlash_control.tools.workflows import rate_table
    fast, slow = rate_table(config, periods=(1e-4, 2e-3), delays=(1,))
    assert fast['sampled_loop_stable'] and fast['suppresses']
    assert fast['backlash_vib_speed_fig16'] < 0.2 * fast['backlash_vib_speed_fig15']
    assert not slow['suppresses']
    assert slow['observer_bandwidth'] == pytest.approx(0.6 * math.pi / 2e-3)
