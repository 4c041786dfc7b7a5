"""The backlash-testbench command as a user runs it: a real process, its output and exit code."""
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from backlash_control.core.metrics import METRIC_KEYS
from conftest import CONFIG, assert_json_keys, bin_path

EXE = shutil.which('backlash-testbench',
                   path=str(Path(sys.executable).parent)) or 'backlash-testbench'


def run(*args, check=True):
    res = subprocess.run([EXE, *args], capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, MPLBACKEND='Agg'))
    if check:
        assert res.returncode == 0, res.stderr
    return res


def test_help_lists_subcommands():
    out = run('--help').stdout
    for sub in ('design', 'simulate', 'reproduce'):
        assert sub in out


def test_design_json(tmp_path):
    plot = tmp_path / 'design.png'
    d = json.loads(run('design', '--json', '--plot', str(plot)).stdout)
    assert_json_keys('design', d)
    for key in ('Kp', 'Ki', 'Kd_cdm', 'Kd', 'tau', 'omega_r', 'omega_a', 'eq17_unstable',
                'Kpf_opt', 'Kpf_flat_band', 'Z_curve'):
        assert key in d
    assert d['eq17_unstable'] is True and d['Kd'] > -2.5e-3 > d['Kd_cdm']
    assert all(len(row) == 4 for row in d['Z_curve'])
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:4] == b'\x89PNG'


def test_design_of_the_sampled_loop():
    """Issue 13: the sampled loop at a rate and delay, with its margins and its own Kpf*."""
    keys = ('sampled_loop_stable', 'gain_margin_db', 'phase_margin_deg', 'Kpf_opt_sampled')
    slow = ('design', '--control-period', '1e-3', '--command-delay', '1', '--json')
    d = json.loads(run(*slow).stdout)
    assert all(k in d for k in keys)
    assert d['control_period'] == 1e-3 and d['command_delay_periods'] == 1
    assert d['observer_bandwidth'] == pytest.approx(0.6 * math.pi / 1e-3)   # the rate's rule
    assert d['sampled_loop_stable'] is True and 0 < d['gain_margin_db'] < 6   # momentum: holds
    d = json.loads(run(*slow, '--set', 'gear_torque_observer.discretization=zoh').stdout)
    assert d['sampled_loop_stable'] is False and d['gain_margin_db'] is None   # zoh: does not
    d = json.loads(run('design', '--json').stdout)               # 10 kHz, lockstep: stable
    assert d['sampled_loop_stable'] is True
    assert d['sampled_loop_stable_without_compensation'] is False
    assert 0 < d['gain_margin_db'] < 6 and 20 < d['phase_margin_deg'] < 60
    assert 0 <= d['Kpf_opt_sampled'] < 1
    zoh = json.loads(run('design', '--json', '--set',
                         'gear_torque_observer.discretization=zoh').stdout)
    assert zoh['gain_margin_db'] != d['gain_margin_db']     # --set reaches the analysis


def test_design_text():
    out = run('design').stdout
    assert 'Kpf*' in out and 'Eq. (17)' in out


def test_simulate_json_one_scenario(tmp_path):
    plot = tmp_path / 'fig13.png'
    d = json.loads(run('simulate', '--scenario', 'fig13', '--json', '--plot', str(plot)).stdout)
    assert_json_keys('simulate', d)
    entry = d['scenarios']['fig13']
    assert tuple(entry['metrics']) == METRIC_KEYS and entry['steps'] == 3000
    assert plot.exists()


def test_bad_params_file_is_one_clear_line(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(CONFIG.read_text().replace('J_load: 2.921e-3', 'J_load: -1.0'))
    res = run('simulate', '--params', str(bad), check=False)
    assert res.returncode == 2
    assert 'model.J_load' in res.stderr and str(bad) in res.stderr
    assert 'Traceback' not in res.stderr


def test_reproduce_json_marks_every_claim():
    d = json.loads(run('reproduce', '--json').stdout)
    assert_json_keys('reproduce', d)
    assert set(d['scenarios']) == {'fig13', 'fig14', 'fig15', 'fig16', 'fig17'}
    assert d['claims_total'] == len(d['claims']) >= 12
    for c in d['claims']:
        assert isinstance(c['reproduced'], bool) and c['numbers'] and c['criterion']


def test_reproduce_sensitivity_rows():
    d = json.loads(run('reproduce', '--json', '--sensitivity').stdout)
    rows = d['sensitivity']
    assert rows[0]['variation'] == 'as configured'
    assert rows[0]['reproduced'] == d['reproduced']
    assert len(rows) >= 5 and all('not_reproduced' in r or 'error' in r for r in rows)
    # the mesh damping moves Kpf*: the paper's 0.74 depends on it (method.md §3)
    damped = [r for r in rows if 'damping' in r['variation']][0]
    assert damped['Kpf_opt'] > rows[0]['Kpf_opt'] + 0.05
    # a typical industrial bench, each imperfection alone and together: run, and each row says
    # which claims survive (the design's Kpf* is the nominal one: the bench is not the model)
    real = {r['variation']: r for r in rows[-4:]}
    assert list(real) == ['encoders 2^17 counts/rev', 'current loop 0.5 kHz',
                          'Coulomb friction 2 % of the limit', 'industrial bench (all three)']
    assert all('error' not in r and r['Kpf_opt'] == rows[0]['Kpf_opt'] for r in real.values())


def test_the_output_says_which_gains_ran():
    out = run('simulate', '--scenario', 'fig16').stdout
    assert 'gains: Kp, Ki, Kd from the CDM design' in out and 'gains_from_design=false' in out
    d = json.loads(run('simulate', '--scenario', 'fig16', '--json').stdout)
    assert d['scenarios']['fig16']['gains_source'] == 'cdm'


@pytest.mark.parametrize('executable', ['plant_node', 'gear_torque_observer', 'speed_controller',
                                        'gear_torque_compensator', 'testbench_container'])
def test_every_node_executable_prints_its_help(executable):
    """Issue 35: `plant_node --help` printed `parameter error: ROS parameters:
    plant.control_period: missing`; it prints how to start it, and exits 0."""
    res = subprocess.run([bin_path(executable), '--help'], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith(f'usage: {executable} [--ros-args --params-file FILE')
    assert 'docs/reference/parameters.md' in res.stdout and 'error' not in res.stdout + res.stderr
