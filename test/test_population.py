"""A realistic bench (friction, current loop, encoders, noise), the batch path, and the robust-Kpf
study on Dask (issue 15)."""
import json
import math
import os
import signal
import time

import numpy as np
import pytest

from backlash_control.core.imperfections import Friction, Sensors
from backlash_control.core.metrics import run_metrics
from backlash_control.core.plant import ThreeInertiaPlant
from backlash_control.errors import ConfigError
from backlash_control.params import COMPENSATOR, PLANT
from backlash_control.params.population import run_population
from backlash_control.params.scenarios import case_config
from backlash_control.params.spread import draw_benches, parse_spread
from backlash_control.params.wiring import simulate
from backlash_control.tools import robust
from conftest import ROOT, assert_json_keys, assert_same_metrics, bin_path

EXE = bin_path('backlash-testbench')
Tc = 1e-4
#: Every option of the realistic bench on, stronger than a typical bench so that each one shows.
REALISTIC = {'friction.coulomb_motor': 0.2, 'friction.coulomb_load': 0.15,
             'friction.stribeck_ratio': 1.5, 'friction.stribeck_speed': 0.5,
             'current_loop_bandwidth': 2 * math.pi * 500, 'sensor.encoder_counts_motor': 2 ** 17,
             'sensor.encoder_counts_load': 2 ** 16, 'sensor.speed_noise': 0.02,
             'sensor.noise_seed': 11}
SPREAD = {'model.backlash': {'uniform': [0.0175, 0.0436]},
          'model.K_gear': {'uniform': [-0.3, 0.0], 'relative': True},
          'model.J_load': {'normal': [0.0, 0.1], 'relative': True},
          'sensor.encoder_counts_motor': {'list': [65536, 131072]}}


# ------------------------------------------------------------------ the realistic bench
def test_encoders_quantise_angles_and_difference_speeds(model):
    counts = 4096
    q = 2 * math.pi / counts
    plant = ThreeInertiaPlant(model, sensors=Sensors(counts, counts))
    assert plant.measurement().omega_motor == 0.0
    prev = 0.0
    for _ in range(200):
        plant.advance(0.5, 0.0, Tc)
        m, s = plant.measurement(), plant.state()
        assert m.theta_motor / q == pytest.approx(round(m.theta_motor / q), abs=1e-9)
        assert s.theta_motor - q <= m.theta_motor <= s.theta_motor
        assert m.omega_motor == pytest.approx((m.theta_motor - prev) / Tc)
        prev = m.theta_motor
    assert m.theta_gear == s.theta_gear          # no sensor on the gear: the truth


def test_speed_noise_is_seeded_and_white(model):
    def noise(seed):
        plant = ThreeInertiaPlant(model, sensors=Sensors(0, 0, 0.1, seed))
        out = []
        for _ in range(3000):
            out.append(plant.measurement().omega_motor - plant.state().omega_motor)
            plant.advance(0.0, 0.0, Tc)
        return np.array(out)
    a, b, c = noise(1), noise(1), noise(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.std(a) == pytest.approx(0.1, rel=0.1) and abs(np.mean(a)) < 0.01


def test_coulomb_friction_stops_a_coasting_bench_and_holds_it(model):
    rigid = model.with_(backlash=0.0)

    def momentum(p):
        s = p.state()
        return rigid.J_1 * s.omega_motor + rigid.J_load * s.omega_load

    def coast(plant):
        for _ in range(100):
            plant.advance(1.0, 0.0, Tc)
        p0 = momentum(plant)
        for _ in range(20000):
            plant.advance(0.0, 0.0, Tc)
        return p0, momentum(plant)
    p0, p1 = coast(ThreeInertiaPlant(rigid, rigid_gear=True,
                                     friction=Friction(coulomb_motor=0.1, coulomb_load=0.1)))
    # 0.2 N*m stop the bench's 1e-2 N*m*s in 0.05 s, well inside the 2 s of coasting
    assert abs(p1) < 0.01 * p0
    free0, free1 = coast(ThreeInertiaPlant(rigid, rigid_gear=True))
    assert free1 == pytest.approx(free0, rel=1e-9)        # without friction it is conserved


def test_stribeck_friction_breaks_away_above_coulomb():
    f = Friction(coulomb_motor=0.1, stribeck_ratio=2.0, stribeck_speed=0.5, smoothing_speed=0.01)
    assert f.torque(0.02, 0.1) == pytest.approx(0.1 * (1 + 1 / (1 + 0.04 ** 2)))
    assert f.torque(50.0, 0.1) == pytest.approx(0.1, rel=1e-3)
    assert f.torque(-0.005, 0.1) == -f.torque(0.005, 0.1)          # odd, and inside the band
    assert f.torque(0.005, 0.1) == pytest.approx(0.5 * 0.1 * (1 + 1 / (1 + 0.01 ** 2)))
    assert [f.torque(w, 0.1) for w in (-50.0, 0.0, 50.0)] == pytest.approx([-0.1, 0.0, 0.1],
                                                                          rel=1e-3)


def test_current_loop_lags_the_command_by_its_time_constant(model):
    wc = 2 * math.pi * 100
    rigid = model.with_(backlash=0.0)
    lagged = ThreeInertiaPlant(rigid, rigid_gear=True, current_loop_bandwidth=wc)
    ideal = ThreeInertiaPlant(rigid, rigid_gear=True)
    steps = int(round(1 / wc / Tc))
    for p in (lagged, ideal):
        for _ in range(steps):
            p.advance(1.0, 0.0, Tc)
    # momentum delivered by a first-order step response over one time constant tau: (1/e) tau
    ratio = lagged.state().omega_motor / ideal.state().omega_motor
    assert ratio == pytest.approx(math.exp(-1), rel=0.02)
    assert lagged.applied_torque == 1.0        # the drive reports the command it was given


def test_a_friction_band_too_steep_for_the_step_is_refused(model):
    plant = ThreeInertiaPlant(model, friction=Friction(coulomb_motor=1.0, smoothing_speed=1e-6))
    with pytest.raises(ConfigError, match='smoothing_speed'):
        plant.advance(0.0, 0.0, Tc)


# ------------------------------------------------------------------ the batch path
@pytest.fixture(scope='module')
def fig16(config):
    return case_config('fig16', config)


#: The studies' tests run a shorter fig16 (the reference step and the disturbance, 0.2 s).
SHORT = {'scenario.duration': 0.2, 'scenario.disturbance_time': 0.1}


@pytest.fixture(scope='module')
def fig16_short(fig16):
    return fig16.with_overrides({PLANT: SHORT})


def test_a_bench_of_the_batch_equals_the_same_bench_alone(fig16):
    """All options on, three different benches at three Kpf each, and an ideal one among them:
    metrics to 1e-9."""
    benches = [fig16.with_overrides({PLANT: {**REALISTIC, 'model.K_gear': kg,
                                             'model.J_load': jl, 'sensor.noise_seed': seed}})
               for kg, jl, seed in ((2000.0, 2.921e-3, 1), (1500.0, 3.3e-3, 2),
                                    (1800.0, 2.5e-3, 3))]
    benches.append(fig16.with_overrides({PLANT: {'model.K_gear': 1700.0}}))   # ideal, same batch
    grid = [0.0, 0.5, 0.8]
    batch = run_population(fig16, [b.node(PLANT) for b in benches], grid)
    for i, bench in enumerate(benches):
        for j, kpf in enumerate(grid):
            alone = bench.with_overrides({COMPENSATOR: {'Kpf': kpf}})
            assert_same_metrics(batch[i][j], run_metrics(simulate(alone), alone.node(PLANT)))


def test_the_ideal_batch_equals_the_fast_scalar_path(fig16):
    batch = run_population(fig16, [fig16.node(PLANT)], [0.74])[0][0]
    alone = fig16.with_overrides({COMPENSATOR: {'Kpf': 0.74}})
    assert_same_metrics(batch, run_metrics(simulate(alone), alone.node(PLANT)))


def test_a_diverging_run_is_marked_and_the_others_go_on(fig16):
    good = fig16.node(PLANT)
    # a bench far stiffer than its 10 substeps resolve: RK4 blows up
    bad = fig16.with_overrides({PLANT: {'model.K_gear': 5.0e8, 'substeps': 10}}).node(PLANT)
    out = run_population(fig16, [good, bad], [0.5])
    assert out[1][0] is None
    assert out[0][0] == run_population(fig16, [good], [0.5])[0][0]


# ------------------------------------------------------------------ spread files
@pytest.mark.parametrize('tree, message', [
    ({'model.K_gear': {'triangular': [0, 1]}}, 'exactly one of uniform, normal, list'),
    ({'model.K_gaer': {'uniform': [0, 1]}}, "did you mean 'model.K_gear'"),
    ({'scenario.duration': {'uniform': [0.1, 0.2]}}, 'cannot differ between benches'),
    ({'model.backlash': {'uniform': [0.02, 0.02]}}, 'empty range'),
    ({'model.backlash': {'uniform': [0.03, 0.02]}}, 'low < high'),
    ({'model.J_load': {'normal': [0.0, 0.0]}}, 'std > 0'),
    ({'model.J_load': {'list': []}}, 'list is empty'),
    ({'model.J_load': {'uniform': [0, 'x']}}, 'finite numbers'),
    ({}, 'expected a mapping'),
])
def test_a_bad_spread_is_refused_naming_the_parameter(tree, message):
    with pytest.raises(ConfigError, match=message):
        parse_spread(tree, 'spread.yaml')


def test_a_draw_outside_a_parameters_range_names_the_bench(fig16):
    spreads = parse_spread({'model.J_load': {'normal': [0.0, 2.0], 'relative': True}}, 's')
    with pytest.raises(ConfigError, match=r'spread: bench \d+: plant.model.J_load'):
        draw_benches(fig16, spreads, 50, 0)


def test_benches_are_latin_hypercube_seeded_and_validated(fig16):
    spreads = parse_spread(SPREAD, 's')
    a, b = draw_benches(fig16, spreads, 20, 3), draw_benches(fig16, spreads, 20, 3)
    assert a == b and a != draw_benches(fig16, spreads, 20, 4)
    lo, hi = SPREAD['model.backlash']['uniform']
    strata = sorted(int((x['model.backlash'] - lo) / (hi - lo) * 20) for x in a)
    assert strata == list(range(20))          # one bench per stratum: a Latin hypercube
    assert {x['sensor.encoder_counts_motor'] for x in a} == {65536, 131072}
    assert len({x['sensor.noise_seed'] for x in a}) == 20


# ------------------------------------------------------------------ the study
def _study(config, chunk, samples=6):
    return robust.Study.make(config, 'fig16', [0.0, 0.5, 0.75, 1.0], parse_spread(SPREAD, 's'),
                             samples, 5, chunk)


def _run(study, folder, **kw):
    robust.start(study, folder)
    return robust.run(study, folder, **kw)


STUDY_KEYS = ('quantiles', 'samples', 'robust_Kpf', 'failed', 'unstable_fraction',
              'saturated_fraction', 'nominal_Kpf', 'nominal_measured_Kpf')


#: Made once and read by several tests: they run in one pytest-xdist worker (conftest).
SHARED_FIXTURES = ('serial',)


@pytest.fixture(scope='module')
def serial(fig16_short, tmp_path_factory):
    return _run(_study(fig16_short, 2), tmp_path_factory.mktemp('serial'))


def test_a_study_reports_what_the_issue_asks(serial, tmp_path):
    assert set(STUDY_KEYS) <= set(serial)
    assert len(serial['samples']) == 6 and serial['robust_Kpf'] in (0.0, 0.5, 0.75, 1.0)
    q = serial['quantiles']['backlash_vib_speed']
    assert all(m <= p <= w for m, p, w in zip(q['median'], q['p95'], q['worst']))
    folder = os.path.dirname(serial['plot'])
    assert open(serial['plot'], 'rb').read(4) == b'\x89PNG'
    from backlash_control.params import load_config
    assert load_config(serial['params_file']).node(COMPENSATOR)['Kpf'] == serial['robust_Kpf']
    assert json.load(open(os.path.join(folder, robust.RESULT_FILE)))['robust_Kpf'] == \
        serial['robust_Kpf']


def test_two_local_dask_workers_and_another_chunking_equal_the_serial_study(serial, fig16_short,
                                                                            tmp_path):
    on_dask = _run(_study(fig16_short, 2), tmp_path / 'dask', workers=2)
    other_chunks = _run(_study(fig16_short, 4), tmp_path / 'chunks')
    for key in STUDY_KEYS:
        assert on_dask[key] == serial[key], key
        assert other_chunks[key] == serial[key], key


def test_the_study_runs_on_an_existing_cluster_through_its_scheduler(serial, fig16_short,
                                                                      tmp_path):
    from distributed import LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=None) as cluster:
        remote = _run(_study(fig16_short, 3), tmp_path / 'remote',
                      scheduler=cluster.scheduler_address)
    for key in STUDY_KEYS:
        assert remote[key] == serial[key], key


def test_a_study_over_kd_margins_chooses_a_pair(serial, fig16_short, tmp_path):
    """Margins 0.2 (the file's) and 0.5 of eq. (19): the 0.2 half is the study without margins,
    and the robust choice is a pair, written to the parameter file."""
    study = robust.Study.make(fig16_short, 'fig16', [0.0, 0.5, 0.75, 1.0],
                              parse_spread(SPREAD, 's'), 6, 5, 2, margins=[0.2, 0.5])
    both = _run(study, tmp_path / 'margins')
    assert both['Kd_margin'] == [0.2] * 4 + [0.5] * 4 and both['values'] == [0.0, 0.5, 0.75,
                                                                             1.0] * 2
    for key in ('backlash_vib_speed', 'measured_index'):
        for q in ('median', 'p95', 'worst'):
            assert both['quantiles'][key][q][:4] == serial['quantiles'][key][q], (key, q)
    from backlash_control.params import CONTROLLER, load_config
    chosen = load_config(both['params_file'])
    assert chosen.node(CONTROLLER)['Kd_margin'] == both['robust_Kd_margin'] in (0.2, 0.5)
    assert chosen.node(COMPENSATOR)['Kpf'] == both['robust_Kpf']
    with pytest.raises(ConfigError, match='Kd_margin'):
        robust.Study.make(fig16_short, 'fig16', [0.5], parse_spread(SPREAD, 's'), 2, 0, 1,
                          margins=[1.5])


def test_resume_runs_only_the_missing_chunks(serial, fig16_short, tmp_path):
    study = _study(fig16_short, 2)
    folder = tmp_path / 'resumed'
    _run(study, folder)
    chunks = sorted((folder / robust.CHUNK_FOLDER).glob('*.json'))
    kept = chunks[0].stat().st_mtime_ns
    chunks[1].unlink()
    again = robust.run(robust.load(folder), folder)
    assert chunks[0].stat().st_mtime_ns == kept and chunks[1].exists()
    for key in STUDY_KEYS:
        assert again[key] == serial[key], key
    with pytest.raises(ConfigError, match='--resume'):
        robust.start(study, folder)


def test_an_edited_or_damaged_chunk_is_named_and_recomputed_never_trusted(serial, fig16_short,
                                                                          tmp_path):
    """Issue 25 item 3: a chunk with every metric x 100 (still valid JSON) was taken by
    --resume (robust Kpf 0.70 instead of 0.75); a truncated one was a JSONDecodeError."""
    study = _study(fig16_short, 2)
    folder = tmp_path / 'tampered'
    first = _run(study, folder)
    assert first['sha256'] and first['study_sha256'] == robust.study_digest(study)
    chunks = sorted((folder / robust.CHUNK_FOLDER).glob('*.json'))
    doc = json.loads(chunks[0].read_text())
    doc['metrics'] = [[{k: v * 100 if isinstance(v, float) else v for k, v in m.items()} if m
                       else m for m in row]
                      for row in doc['metrics']]
    chunks[0].write_text(json.dumps(doc))
    chunks[1].write_text(chunks[1].read_text()[:40])
    said = []
    again = robust.run(robust.load(folder), folder, log=said.append)
    for key in STUDY_KEYS:
        assert again[key] == serial[key], key
    assert any(chunks[0].name in m and 'does not match its checksum' in m for m in said), said
    assert any(chunks[1].name in m and 'unreadable' in m for m in said), said
    assert all((c.parent / (c.name + '.rejected')).is_file() for c in chunks[:2])
    robust.unsealed(chunks[0], study)            # recomputed and sealed again


def test_ctrl_c_keeps_the_finished_chunks_and_resume_finishes(spawn, tmp_path):
    spread = tmp_path / 'spread.yaml'
    spread.write_text(json.dumps(SPREAD))
    out = tmp_path / 'study'
    # enough one-bench chunks (about 20 ms each) that the interrupt, sent within 0.1 s of the
    # first chunk on disk, comes in the middle
    samples = 400
    args = [EXE, 'robust', '--spread', spread, '--samples', str(samples), '--values', '0,0.75',
            '--chunk-size', '1', '--workers', '0', '--output', out]
    p = spawn.popen([str(a) for a in args])
    deadline = time.monotonic() + 120
    while not list((out / robust.CHUNK_FOLDER).glob('*.json')) and time.monotonic() < deadline:
        time.sleep(0.1)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err[-2000:]
    kept = list((out / robust.CHUNK_FOLDER).glob('*.json'))
    assert 1 <= len(kept) < samples and not list(out.glob('**/*.part'))
    assert f'--resume {out}' in err
    res = spawn.run([EXE, 'robust', '--resume', str(out), '--workers', '0', '--json'])
    assert res.returncode == 0, res.stderr[-2000:]
    assert f'{len(kept)} of {samples} benches already done' in res.stderr
    assert len(json.loads(res.stdout)['samples']) == samples
    assert_json_keys('robust', json.loads(res.stdout))


def test_the_command_refuses_a_bad_spread_before_anything_runs(spawn, tmp_path):
    spread = tmp_path / 'spread.yaml'
    spread.write_text('model.backlash: {uniform: [0.02, 0.01]}\n')
    res = spawn.run([EXE, 'robust', '--spread', str(spread), '--output', str(tmp_path / 'o')])
    assert res.returncode == 2 and 'model.backlash' in res.stderr and 'low < high' in res.stderr
    assert not (tmp_path / 'o').exists()


def test_an_unreachable_scheduler_and_bad_options_are_clear_errors(spawn, tmp_path):
    spread = tmp_path / 'spread.yaml'
    spread.write_text(json.dumps(SPREAD))
    res = spawn.run([EXE, 'robust', '--spread', str(spread), '--samples', '2', '--values', '0.5',
                     '--scheduler', 'tcp://127.0.0.1:9', '--output', str(tmp_path / 'o')])
    assert res.returncode == 2 and 'no Dask scheduler answered' in res.stderr, res.stderr[-2000:]
    res = spawn.run([EXE, 'robust', '--resume', str(tmp_path / 'o'), '--spread', str(spread)])
    assert res.returncode == 2 and 'not both' in res.stderr
    res = spawn.run([EXE, 'robust', '--spread', str(spread), '--workers', '-1',
                     '--output', str(tmp_path / 'w')])
    assert res.returncode == 2 and '--workers' in res.stderr


def test_the_shipped_spread_file_is_valid(fig16):
    from backlash_control.params.spread import read_spread
    assert len(draw_benches(fig16, read_spread(ROOT / 'config' / 'spread.yaml'), 10, 0)) == 10


# ------------------------------------------------------------------ identification, honestly
def test_identify_on_a_realistic_bench_covers_the_truth_within_two_sigma(config):
    """Repeated seeded PRBS runs on a typical industrial bench (17-bit encoders, 0.5 kHz current
    loop, Coulomb friction 2 % of the limit, speed noise) at 1 kHz, the bench 10 % off the file's
    model: the true value lies within +-2 sigma of the estimate in about 95 % of the cases."""
    from types import SimpleNamespace

    from backlash_control.cli.identification import _excitation_overrides
    from backlash_control.core.identification import Experiment, identify
    from backlash_control.params.scenarios import at_rate
    from backlash_control.tools.workflows import (
        INDUSTRIAL_CURRENT_LOOP,
        INDUSTRIAL_ENCODERS,
        industrial_friction,
    )
    cfg = at_rate(config, 1e-3)
    m = cfg.model
    bench = {'model.J_load': 1.1 * m.J_load, 'model.K_shaft': 0.9 * m.K_shaft,
             'model.K_gear': 0.85 * m.K_gear, **INDUSTRIAL_ENCODERS, **INDUSTRIAL_CURRENT_LOOP,
             **industrial_friction(cfg), 'sensor.speed_noise': 0.02}
    excite = _excitation_overrides(SimpleNamespace(
        kind='prbs', band=None, window=8.0, settle=0.5, preload=None, bias=None,
        torque_amplitude=None), cfg)
    z = []
    for seed in range(16):
        cc = case_config('fig16', cfg).with_overrides(
            {PLANT: {**bench, **excite, 'sensor.noise_seed': seed}})
        result = identify([Experiment(simulate(cc), cc.node(PLANT), f'prbs {seed}')], m)
        truth = cc.plant_model
        for name in ('J_1', 'J_load', 'K_shaft'):
            e = result.estimates[name]
            assert e.determined, (seed, name, e.reason)
            z.append((e.value - getattr(truth, name)) / e.std)
    z = np.abs(np.array(z))
    assert np.mean(z <= 2.0) >= 0.85, np.round(z, 2)           # about 95 %
    assert np.median(z) > 0.1, np.round(z, 2)                  # and not by inflating sigma tenfold
