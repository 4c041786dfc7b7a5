"""Identification, re-design and sweeps: excitation signals, the frequency-response fit, the
backlash from reversals, the identified parameter file, and the commands over real nodes and real
bags."""
import json

import numpy as np
import pytest
import yaml

from backlash_control.core.design import optimal_Kpf
from backlash_control.core.excitation import Excitation
from backlash_control.core.identification import Experiment, identify, measured_response
from backlash_control.core.linear import model_response
from backlash_control.core.sweep import measured_index, parse_values
from backlash_control.errors import ConfigError, IdentificationError
from backlash_control.params import PLANT, load_config
from backlash_control.params.identified import identified_params_text
from backlash_control.params.scenarios import case_config
from backlash_control.params.wiring import simulate
from conftest import CONFIG, bin_path, isolated_env

EXE = bin_path('backlash-testbench')
DRAWN = ('J_motor', 'J_gear', 'J_load', 'K_shaft', 'K_gear', 'c_gear', 'backlash')


# ------------------------------------------------------------------ excitation signals
def _excitation(kind, **kw):
    p = dict(kind=kind, period=1e-4, start_step=1000, end_step=21000, torque_amplitude=0.3,
             frequency_low=2.0, frequency_high=400.0, speed_amplitude=5.0, reversal_period=0.5)
    p.update(kw)
    return Excitation(**p)


def test_chirp_sweeps_its_band_inside_its_window():
    e = _excitation('chirp')
    u = e.torque_array(22000)
    assert np.all(u[:1000] == 0) and np.all(u[19000:] == 0)     # quiet tail: 10 % of the window
    assert np.max(np.abs(u)) == pytest.approx(0.3, rel=1e-3)
    # Instantaneous frequency from the unwrapped analytic phase: 2 Hz at the start, 400 Hz at
    # the end, exponential in between (a logarithmic sweep).
    from scipy.signal import hilbert
    phase = np.unwrap(np.angle(hilbert(u[1000:19000])))
    f = np.diff(phase) / (2 * np.pi * 1e-4)
    t = np.arange(len(f)) * 1e-4
    expected = 2.0 * (400.0 / 2.0) ** (t / 1.8)
    mid = slice(2000, 16000)              # away from the ends, where Hilbert transforms ring
    assert np.median(np.abs(f[mid] / expected[mid] - 1)) < 0.02


def test_prbs_is_binary_and_periodic():
    e = _excitation('prbs')
    u = e.torque_array(21000)[1000:]
    assert set(np.unique(u)) == {-0.3, 0.3}
    n = e.prbs_period_steps
    assert n * 1e-4 >= 1.0 / 2.0                    # one period covers the lowest frequency
    assert np.array_equal(u[:n], u[n:2 * n])


def test_reversal_is_a_speed_triangle():
    e = _excitation('reversal')
    w = np.array([e.speed_offset(k) for k in range(21000)])
    assert e.torque(5000) == 0.0
    assert w[1000] == 0.0 and w[1000 + 1250] == pytest.approx(5.0)      # +A at a quarter period
    assert w[1000 + 3750] == pytest.approx(-5.0)
    accel = np.diff(w[1000:21000]) / 1e-4
    assert set(np.round(np.unique(np.round(accel, 6)), 3)) == {-40.0, 40.0}   # 4 A / P


def test_bad_excitation_parameters_are_named(config):
    with pytest.raises(ConfigError, match='frequency_low'):
        config.with_overrides({PLANT: {'scenario.excitation.kind': 'chirp',
                                       'scenario.excitation.frequency_low': 600.0}})
    with pytest.raises(ConfigError, match='Nyquist'):
        config.with_overrides({PLANT: {'scenario.excitation.kind': 'chirp',
                                       'scenario.excitation.frequency_high': 6000.0}})
    with pytest.raises(ConfigError, match='excitation.start'):
        config.with_overrides({PLANT: {'scenario.excitation.kind': 'prbs',
                                       'scenario.excitation.start': 5.0}})
    # a wall-clock bench at 1 kHz runs its scenarios with the (unused) default band
    config.with_overrides({'plant': {'control_period': 1e-3}})
    with pytest.raises(ConfigError, match='excitation.kind'):
        config.with_overrides({PLANT: {'scenario.excitation.kind': 'sine'}})


def test_sweep_values():
    assert parse_values('0:1:0.05') == pytest.approx([i * 0.05 for i in range(21)])
    assert parse_values('0:1:0.05')[-1] == 1.0
    assert parse_values('0.2,0.5,0.74') == [0.2, 0.5, 0.74]
    for bad in ('1:0:0.1', '0:1:0', '0:1', 'a,b', ''):
        with pytest.raises(ConfigError, match='--values'):
            parse_values(bad)
    table = {'backlash_vib_speed': [2.0, 1.0, 0.5], 'shaft_vib': [1.0, 1.0, 4.0]}
    assert measured_index(table) == [1.0, 0.5, 1.0]


# ------------------------------------------------------------------ the estimators, offline
def _true_config(config, seed=7, low=0.7, high=1.4):
    """The default file with the bench (the plant's own section) drawn at random."""
    rng = np.random.default_rng(seed)
    m = config.model
    return {f'model.{n}': float(getattr(m, n) * rng.uniform(low, high)) for n in DRAWN}


def _offline(config, truth, **scenario):
    cc = case_config('fig16', config).with_overrides(
        {PLANT: {**truth, 'scenario.speed_reference': 20.0, 'scenario.reference_time': 0.0,
                 'scenario.disturbance_time': 0.0, 'scenario.excitation.start': 0.5,
                 **{f'scenario.{k}': v for k, v in scenario.items()}}})
    return Experiment(simulate(cc), cc.node(PLANT), str(scenario.get('excitation.kind'))), cc


def _chirp(config, truth, duration, low=2.0, high=500.0, amplitude=0.2):
    """:func:`_offline` chirp run, the gear preloaded with 1 N*m."""
    return _offline(config, truth, **{'disturbance_torque': 1.0, 'duration': duration,
                                      'excitation.kind': 'chirp',
                                      'excitation.torque_amplitude': amplitude,
                                      'excitation.frequency_low': low,
                                      'excitation.frequency_high': high})


def test_measured_response_is_the_sampled_model(config):
    # In contact (preloaded) the bench is linear: the measured response must be the zero-order-
    # hold model of the true plant, which fixes the alignment of torque and speed samples.
    truth = _true_config(config, seed=3)
    e, cc = _chirp(config, truth, 2.5)
    fr = measured_response(e.trajectory, e.excitation, 'offline')
    gm, gl = model_response(cc.plant_model, fr.frequency_hz, fr.period)
    err = np.abs(np.log(fr.motor / gm))
    assert np.median(err) < 1e-3 and np.percentile(err, 99) < 0.02
    # the held torque matters: the continuous-time response is 100 times further off
    continuous = model_response(cc.plant_model, fr.frequency_hz, 1e-9)[0]
    assert np.median(np.abs(np.log(fr.motor / continuous))) > 100 * np.median(err)


def test_too_little_excitation_is_reported_not_guessed(config):
    narrow, _ = _chirp(config, {}, 1.5, low=40.0, high=120.0)
    res = identify([narrow], config.model)
    for n in ('J_1', 'J_load', 'K_shaft'):
        assert not res.estimates[n].determined and 'anti-resonance' in res.estimates[n].reason
    for n in ('J_motor', 'J_gear', 'K_gear', 'c_gear'):
        assert not res.estimates[n].determined and res.estimates[n].value is None
    assert 'no reversal run' in res.estimates['backlash'].reason
    low, _ = _chirp(config, {}, 2.0, high=60.0)
    res = identify([low], config.model)
    assert res.estimates['J_1'].determined and res.estimates['K_shaft'].determined
    assert 'mesh mode' in res.estimates['K_gear'].reason        # not reached below 60 Hz
    silent, _ = _offline(config, {}, **{'disturbance_torque': 1.0, 'duration': 1.0,
                                         'excitation.kind': 'chirp',
                                         'excitation.torque_amplitude': 0.0})
    with pytest.raises(IdentificationError, match='carries no excitation'):
        identify([silent], config.model)
    held, _ = _offline(config, {}, **{'disturbance_torque': 1.0, 'duration': 1.5,
                                       'excitation.kind': 'reversal',
                                       'excitation.speed_amplitude': 2.0})
    res = identify([held], config.model)
    assert not res.estimates['backlash'].determined
    assert 'never reversed' in res.estimates['backlash'].reason


def test_identified_file_replaces_the_design_model_only(config):
    truth = _true_config(config, seed=11)
    chirp, _ = _chirp(config, truth, 2.5)
    res = identify([chirp], config.model)
    template = yaml.safe_load(CONFIG.read_text())
    template['plant']['ros__parameters']['model'] = {'J_load': truth['model.J_load']}
    template['speed_controller']['ros__parameters']['model'] = {'J_load': 1.0}
    text = identified_params_text(yaml.safe_dump(template), res, ['chirp'], 'template')
    cc = load_config('identified', text=text)
    assert cc.model.J_load == pytest.approx(res.estimates['J_load'].value)
    assert cc.plant_model.J_load == truth['model.J_load']       # the bench stays the bench
    assert cc.model.backlash == config.model.backlash             # not determined: kept
    assert 'backlash    not determined' in text
    # the controller's own J_load override is gone, so the identified value reaches it
    assert cc.node('speed_controller')['model.J_load'] == cc.model.J_load


# ------------------------------------------------------------------ over the nodes, recorded
#: Made once and read by several tests: they run in one pytest-xdist worker (conftest).
SHARED_FIXTURES = ('identified',)


@pytest.fixture(scope='module')
def identified(tmp_path_factory):
    """A bench with drawn parameters, excited over DDS (the nodes composed in one process: the
    layouts agree bit for bit, test_ros_nodes), identified from its bags."""
    import subprocess
    config = load_config(CONFIG)
    truth = _true_config(config, seed=2027)
    folder = tmp_path_factory.mktemp('ident')
    doc = yaml.safe_load(CONFIG.read_text())
    model = doc['plant']['ros__parameters'].setdefault('model', {})
    model.update({k.split('.', 1)[1]: v for k, v in truth.items()})
    true_file = folder / 'true.yaml'
    true_file.write_text(yaml.safe_dump(doc))
    env = isolated_env()

    def run(*args, timeout=400):
        return subprocess.run([EXE, *args], capture_output=True, text=True, env=env,
                              timeout=timeout, start_new_session=True, cwd=folder)

    # a 1 s chirp and one 0.5 s reversal triangle: on this noise-free bench the fit recovers
    # every value to 0.05 % (the tolerances below are 5 % and 20 %)
    chirp = run('excite', '--kind', 'chirp', '--composed', '--params', str(true_file),
                '--window', '1.0', '--bag-dir', str(folder / 'chirp'), '--json')
    assert chirp.returncode == 0, chirp.stderr[-3000:]
    rev = run('excite', '--kind', 'reversal', '--composed', '--params', str(true_file),
              '--periods', '1', '--reversal-period', '0.5',
              '--bag-dir', str(folder / 'reversal'), '--json')
    assert rev.returncode == 0, rev.stderr[-3000:]
    ident = run('identify', str(folder / 'chirp'), str(folder / 'reversal'), '--params',
                str(true_file), '--write-params', str(folder / 'identified.yaml'), '--plot',
                str(folder / 'identified.png'), '--json')
    assert ident.returncode == 0, ident.stderr[-3000:]
    return {'truth': load_config(true_file).plant_model, 'folder': folder, 'env': env,
            'chirp': json.loads(chirp.stdout), 'reversal': json.loads(rev.stdout),
            'identify': json.loads(ident.stdout), 'run': run, 'true_file': true_file}


def test_excite_records_an_experiment_that_kept_the_gear_in_contact(identified):
    chirp, rev = identified['chirp'], identified['reversal']
    assert chirp['steps'] == 15000 and rev['steps'] == 10000
    assert chirp['contact_loss_fraction'] == 0.0
    assert chirp['excitation']['excitation.kind'] == 'chirp'
    assert rev['excitation']['excitation.kind'] == 'reversal'
    assert chirp['saturation_fraction'] == 0.0


def test_identification_recovers_the_drawn_bench(identified):
    est, truth = identified['identify']['estimates'], identified['truth']
    for name, true, tol in (('J_1', truth.J_1, 0.05), ('J_load', truth.J_load, 0.05),
                            ('K_shaft', truth.K_shaft, 0.05), ('backlash', truth.backlash, 0.20)):
        assert est[name]['determined'], (name, est[name]['reason'])
        assert est[name]['value'] == pytest.approx(true, rel=tol), name
        assert 0 < est[name]['std'] < 0.1 * est[name]['value'], name
    # the drawn values really are far from the file's: the test would notice a no-op
    nominal = load_config(CONFIG).model
    assert abs(truth.J_load / nominal.J_load - 1) > 0.05 or abs(truth.K_shaft / nominal.K_shaft
                                                               - 1) > 0.05
    assert (identified['folder'] / 'identified.png').stat().st_size > 20000


def test_design_on_the_identified_file_finds_the_true_Kpf(identified):
    res = identified['run']('design', '--params', str(identified['folder'] / 'identified.yaml'),
                            '--json')
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    true_opt = optimal_Kpf(identified['truth']).Kpf
    nominal_opt = optimal_Kpf(load_config(CONFIG).model).Kpf
    assert d['Kpf_opt'] == pytest.approx(true_opt, abs=0.03)
    assert d['Kpf_opt'] == pytest.approx(identified['identify']['design']['Kpf_opt'], abs=1e-9)
    assert abs(true_opt - nominal_opt) > 0.03          # the file's own Kpf* would have failed
    assert identified['identify']['Kpf_opt_from_prior_values'] == []


def test_identify_applies_the_design_to_running_nodes(identified, spawn):
    for exe in ('gear_torque_observer', 'speed_controller', 'gear_torque_compensator'):
        spawn.popen([bin_path(exe), '--ros-args', '--params-file', str(identified['true_file'])])
    res = spawn.run([EXE, 'identify', str(identified['folder'] / 'chirp'),
                     str(identified['folder'] / 'reversal'), '--apply', '--timeout', '30'],
                    timeout=180)
    assert res.returncode == 0, res.stdout + res.stderr[-2000:]
    design = identified['identify']['design']

    def get(node, name):
        r = spawn.run([EXE, 'param', 'get', node, name], timeout=60)
        assert r.returncode == 0, r.stderr
        return r.stdout.strip()

    assert float(get('gear_torque_compensator', 'Kpf')) == pytest.approx(design['Kpf_opt'])
    assert get('speed_controller', 'gains_from_design') == 'False'
    assert float(get('speed_controller', 'Kd')) == pytest.approx(design['Kd'])


def test_identify_names_a_bag_that_is_no_experiment(identified):
    res = identified['run']('identify', str(CONFIG.parent.parent / 'bags' / 'reference' / 'fig16'))
    assert res.returncode == 2
    assert 'no identification experiment' in res.stderr and 'fig16' in res.stderr
    res = identified['run']('identify', str(identified['folder'] / 'no_such_bag'))
    assert res.returncode == 2 and 'no_such_bag: no such bag' in res.stderr


def test_sweep_records_one_run_per_value_and_draws_the_tradeoff(spawn):
    sweep = [EXE, 'sweep', '--param', 'gear_torque_compensator.Kpf', '--values', '0:1:0.25',
             '--scenario', 'fig16', '--composed', '--bag-root', 'sweeps', '--json']
    # Kpf = 0 on fig16's loop is unstable when sampled: refused before the first run, named
    refused = spawn.run(sweep, timeout=120)
    assert refused.returncode == 2 and 'unstable at Kpf = 0' in refused.stderr, refused.stderr
    assert 'allow_unstable_start' in refused.stderr and not (spawn.cwd / 'sweeps').exists()
    res = spawn.run(sweep + ['--set', 'plant.allow_unstable_start=true'], timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout)
    assert out['values'] == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert '5/5' in res.stderr                                  # the progress bar got there
    from backlash_control.tools.bag import read_bag
    for bag, kpf in zip(out['bags'], out['values']):
        run = read_bag(spawn.cwd / bag, topics=['joint_states'])
        assert len(run.topics['joint_states']) == 3000
        assert f'Kpf: {kpf}' in run.params_yaml
    b = out['backlash_vib_speed']
    assert b[0] > 3 * b[2] and b[2] > b[3]          # compensation suppresses the backlash side
    assert out['shaft_vib'][4] > out['shaft_vib'][0]  # ... and lets the shaft side grow
    assert out['Kpf_opt_design'] == pytest.approx(optimal_Kpf(load_config(CONFIG).model).Kpf)
    plot = spawn.cwd / out['plot']
    assert plot.name == 'sweep.png' and plot.stat().st_size > 20000
    assert json.loads((plot.parent / 'sweep.json').read_text())['values'] == out['values']


def test_measure_e_on_a_recorded_chirp(spawn, tmp_path):
    """Fig. 7 from a bag: a recorded chirp at Kpf = 1 (composed, 1 s) gives E within 2 dB of the
    design on 95 % of its bins above 2 wr (1.62 dB: the run is deterministic), flat at 0 dB, and
    the plot."""
    bag = tmp_path / 'kpf1'
    res = spawn.run([EXE, 'excite', '--kind', 'chirp', '--composed', '--window', '1.0',
                     '--torque-amplitude', '0.05', '--bag-dir', str(bag),
                     '--set', 'gear_torque_compensator.Kpf=1.0',
                     '--set', 'speed_controller.gains_from_design=false',
                     '--set', 'speed_controller.Kp=0.435', '--set', 'speed_controller.Ki=14.26',
                     '--set', 'speed_controller.Kd=0.0'], timeout=240)
    assert res.returncode == 0, res.stderr[-2000:]
    plot = tmp_path / 'fig7.png'
    res = spawn.run([EXE, 'measure-e', str(bag), '--json', '--plot', str(plot)], timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    run = json.loads(res.stdout)['runs'][0]
    assert run['Kpf'] == 1.0 and run['contact_loss_fraction'] == 0.0
    assert run['deviation_db']['p95'] <= 2.0 and abs(run['median_E_db']) < 0.5
    assert plot.read_bytes()[:4] == b'\x89PNG'
    res = spawn.run([EXE, 'measure-e', str(CONFIG.parent.parent / 'bags' / 'reference' / 'fig16')],
                    timeout=120)
    assert res.returncode == 2 and 'no frequency response' in res.stderr
