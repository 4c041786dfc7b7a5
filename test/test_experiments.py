"""The paper's experiments on the default configuration: the robust claims of method.md §6."""
import numpy as np
import pytest

from backlash_control.core.claims import design_claims, experiment_claims
from backlash_control.core.design import design_summary
from backlash_control.core.metrics import METRIC_KEYS, run_metrics
from backlash_control.params import COMPENSATOR, CONTROLLER, PLANT
from backlash_control.params.scenarios import CASE_NAMES, case_config, get_case
from backlash_control.params.wiring import simulate


@pytest.fixture(scope='module')
def results(config):
    out = {}
    for name in CASE_NAMES:
        cc = case_config(name, config)
        traj = simulate(cc)
        out[name] = (cc, traj, run_metrics(traj, cc.node(PLANT)))
    return out


def test_cases_configure_what_they_say(results, config):
    cc13 = results['fig13'][0]
    assert cc13.node(PLANT)['rigid_gear'] and not cc13.node(CONTROLLER)['adjust_Kd']
    assert results['fig16'][0].node(COMPENSATOR)['Kpf'] == pytest.approx(0.7408, abs=1e-3)
    assert results['fig17'][0].node(COMPENSATOR)['Kpf'] == 0.5
    assert results['fig15'][1].info['gains']['Kd'] == pytest.approx(-0.8 * config.model.J_motor)
    with pytest.raises(KeyError, match='fig18'):
        get_case('fig18')


def test_metrics_have_the_documented_keys(results):
    for _, traj, m in results.values():
        assert tuple(m) == METRIC_KEYS
        assert traj.steps == 3000


def test_rigid_gear_has_no_backlash_events(results):
    m = results['fig13'][2]
    assert m['tooth_impacts'] == 0 and m['gap_time_fraction'] == 0.0


def test_fig14_vibrates_far_more_than_fig13(results):
    vib = {name: r[2]['backlash_vib_speed'] for name, r in results.items()}
    assert vib['fig14'] > 10 * vib['fig13']
    assert results['fig14'][2]['tooth_impacts'] > 10


def test_compensator_cuts_backlash_vibration_several_fold(results):
    fig15, fig16 = results['fig15'][2], results['fig16'][2]
    assert fig15['backlash_vib_speed'] > 3 * fig16['backlash_vib_speed']
    assert fig15['backlash_vib_torque'] > 3 * fig16['backlash_vib_torque']


def test_more_shaft_vibration_at_Kpf_opt_than_at_half(results):
    assert results['fig16'][2]['shaft_vib'] > results['fig17'][2]['shaft_vib']


def test_disturbance_is_rejected(results):
    for name in ('fig13', 'fig16', 'fig17'):
        m = results[name][2]
        assert m['recovery_time_s'] is not None and m['disturbance_dip'] > 0


def test_claims_report_numbers(results, config):
    d = design_summary(config.model, config.node(CONTROLLER)).as_dict()
    claims = design_claims(d) + experiment_claims({n: r[2] for n, r in results.items()})
    assert len(claims) >= 12
    by_id = {c.id: c for c in claims}
    assert by_id['Kpf_opt'].reproduced and by_id['eq17'].reproduced
    assert by_id['fig14_violent'].reproduced and by_id['fig16_backlash_suppressed'].reproduced
    assert all(c.numbers for c in claims)


def test_offline_runs_are_deterministic(config):
    cc = case_config('fig16', config)
    a, b = simulate(cc), simulate(cc)
    for col in a.columns:
        assert (a[col] == b[col]).all()


def test_fig9_on_the_bench_needs_the_unbiased_observer(config):
    """Issue 17: the measured Fig. 9 claim comes from a Kpf sweep of Fig. 16 (step 0.05); with
    the momentum observer the measured trade-off is smallest inside Z's flat band, with the
    biased held-wm form it is not (0.7 against 0.9, as the composed sweeps measured)."""
    from backlash_control.core.claims import bench_tradeoff_claim
    from backlash_control.params import OBSERVER
    from backlash_control.tools.workflows import bench_tradeoff, design_report
    verdicts = {}
    for form in ('momentum', 'zoh'):
        cfg = config.with_overrides({OBSERVER: {'discretization': form}})
        sweep = bench_tradeoff(cfg)
        assert len(sweep['values']) == 21 and sweep['values'][-1] == 1.0
        claim = bench_tradeoff_claim(sweep, design_report(cfg))
        verdicts[form] = (claim.reproduced, claim.numbers['measured_min_Kpf'])
    assert verdicts == {'momentum': (True, 0.7), 'zoh': (False, 0.9)}


def test_the_bench_tradeoff_batch_equals_its_runs_made_alone(config):
    """The measured Fig. 9's Kpf sweep runs as one compiled batch: at each Kpf its metrics are
    those of the fig16 run made alone (simulate), here with the other observer form."""
    from backlash_control.core.sweep import TRADEOFF_METRICS
    from backlash_control.params import OBSERVER
    from backlash_control.tools.workflows import bench_tradeoff
    cfg = config.with_overrides({OBSERVER: {'discretization': 'zoh'}})
    sweep = bench_tradeoff(cfg, step=0.5)
    assert sweep['values'] == [0.0, 0.5, 1.0]
    for i, Kpf in enumerate(sweep['values']):
        cc = case_config('fig16', cfg).with_overrides({COMPENSATOR: {'Kpf': Kpf}})
        alone = run_metrics(simulate(cc), cc.node(PLANT))
        for key in TRADEOFF_METRICS:
            if alone[key] is None:
                assert sweep[key][i] is None, (Kpf, key)
            else:
                assert sweep[key][i] == pytest.approx(alone[key], rel=1e-9, abs=1e-12), (Kpf, key)


def _chirp_run(config, Kpf):
    """A chirp of 0.05 N*m (2-500 Hz, 2 s) on the nominal bench at ``Kpf``, offline, held by a PID
    without the eq. (19) Kd (with it, Kpf = 0 is unstable when sampled: no linear response)."""
    from types import SimpleNamespace

    from backlash_control.cli.identification import _excitation_overrides
    args = SimpleNamespace(kind='chirp', settle=0.5, window=2.0, band=None, preload=None,
                           bias=None, torque_amplitude=0.05)
    cc = case_config('fig16', config).with_overrides({
        PLANT: _excitation_overrides(args, config), COMPENSATOR: {'Kpf': Kpf},
        CONTROLLER: {'gains_from_design': False, 'Kp': 0.435, 'Ki': 14.26, 'Kd': 0.0}})
    return simulate(cc), cc


def test_fig7_on_the_bench_matches_the_designed_E(config):
    """Issue 17: E measured from the recorded Tm* and wm equals the designed E (with the observer
    bandwidth) above twice wr, where the shaft the designed E leaves out no longer matters: 95 % of
    the chirp's bins within 2 dB at Kpf = 0 and Kpf = 1; the compensator flattens it to 0 dB."""
    from backlash_control.tools.workflows import measured_E
    out = {}
    for Kpf in (0.0, 1.0):
        traj, cc = _chirp_run(config, Kpf)
        r = measured_E(traj, cc, f'Kpf={Kpf}')
        assert r['contact_loss_fraction'] == 0.0
        assert r['deviation_db']['p95'] <= 2.0, r['deviation_db']
        out[Kpf] = r
    assert abs(out[1.0]['median_E_db']) < 0.5                      # one nominal inertia
    high = out[0.0]['frequency_hz'] >= out[0.0]['compare_from_hz']
    assert 20 * np.log10(np.max(np.abs(out[0.0]['E'][high]))) > 20   # the mesh resonance
