"""Live retuning: validated, applied at a step boundary, recorded, reported; param get/set/list."""
import json
import sys
import time

import pytest

from backlash_control.core.design import DesignError, check_stable, optimal_Kpf
from backlash_control.core.pid import PidGains
from backlash_control.params import COMPENSATOR, CONTROLLER, OBSERVER, load_config
from backlash_control.params.wiring import build_controller, check_loop_change, retune_controller
from backlash_control.tools.bag import read_bag
from conftest import (
    CONFIG,
    ROOT,
    assert_same_metrics,
    bin_path,
    isolated_env,
    topic_values,
    trigger_script,
)

EXE = bin_path('backlash-testbench')
REFERENCE = ROOT / 'bags' / 'reference' / 'fig16'
BAD = [
    ('gear_torque_compensator.Kpf=1.5', 'out of range'),
    ('gear_torque_compensator.Kpf=nan', 'out of range'),
    ('gear_torque_compensator.Kpf=abc', 'is not a value for Kpf'),
    ('speed_controller.adjust_Kd=false', 'breaks eq. (18)'),
    ('speed_controller.Kd=-0.01', ''),          # ignored: gains come from the design
    ('gear_torque_observer.bandwidth=1e6', 'Nyquist'),
    ('gear_torque_compensator.control_period=0.001', 'read-only'),
    ('gear_torque_compensator.no_such=1', 'has no parameter'),
]


def _first_difference(a, b):
    for i, (x, y) in enumerate(zip(a, b)):
        if x != y:
            return i
    return None


#: Made once and read by several tests: they run in one pytest-xdist worker (conftest).
SHARED_FIXTURES = ('retuned',)


@pytest.fixture(scope='module')
def retuned(tmp_path_factory):
    import subprocess
    bag = tmp_path_factory.mktemp('retune') / 'bag'
    args = [EXE, 'run', '--scenario', 'fig16', '--bag-dir', str(bag), '--json',
            '--retune', '0.2:gear_torque_compensator.Kpf=0.5']
    for i, (change, _) in enumerate(BAD):
        args += ['--retune', f'{0.25 + 0.001 * i:.3f}:{change}']
    env = isolated_env()
    res = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300,
                         start_new_session=True)
    assert res.returncode == 0, res.stderr[-3000:]
    return bag, json.loads(res.stdout), res.stderr


def test_change_takes_effect_exactly_at_its_step(retuned):
    bag, out, _ = retuned
    changed, unchanged = read_bag(bag), read_bag(REFERENCE)
    cmd_a = topic_values(changed, 'motor_torque_command')
    cmd_b = topic_values(unchanged, 'motor_torque_command')
    assert len(cmd_a) == len(cmd_b) == 3000
    assert _first_difference(cmd_a, cmd_b) == 2000          # Tm[2000] already uses Kpf = 0.5
    vel_a = [tuple(m.velocity) for m in changed.topics['joint_states']]
    vel_b = [tuple(m.velocity) for m in unchanged.topics['joint_states']]
    assert _first_difference(vel_a, vel_b) == 2001          # the plant feels it one period later
    assert out['retunes'][0] == {'time': 0.2, 'step': 2000, 'node': 'gear_torque_compensator',
                                 'name': 'Kpf', 'value': '0.5', 'successful': True, 'reason': '',
                                 'old': pytest.approx(0.7408, abs=1e-3), 'new': 0.5}


def test_bad_values_are_rejected_with_reasons_and_no_step_is_lost(retuned):
    bag, out, err = retuned
    results = out['retunes'][1:]
    assert len(results) == len(BAD)
    for (change, reason), r in zip(BAD, results):
        if change.startswith('speed_controller.Kd'):
            continue
        assert not r['successful'], change
        assert reason in r['reason'], (change, r['reason'])
        assert 'REJECTED' in err
    assert out['steps'] == 3000
    for topic, c in out['recording'].items():
        assert c['received'] == c['written'], topic
    assert out['recording']['joint_states']['written'] == 3000


def test_rejected_changes_leave_the_run_untouched(retuned, spawn, tmp_path):
    # The same run with only the accepted Kpf change: every loop message must be identical, so
    # no rejected value reached a block (and the accepted manual Kd, unused while the gains come
    # from the design, changed nothing either). Composed: the layouts agree bit for bit.
    bag, out, _ = retuned
    kd = [r for r in out['retunes'] if r['name'] == 'Kd'][0]
    assert kd['successful'] and kd['new'] == -0.01
    only = tmp_path / 'only'
    res = spawn.run([EXE, 'run', '--scenario', 'fig16', '--composed', '--bag-dir', str(only),
                     '--retune', '0.2:gear_torque_compensator.Kpf=0.5'], timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    a, b = read_bag(bag), read_bag(only)

    def js(run):
        return [(tuple(m.position), tuple(m.velocity), tuple(m.effort))
                for m in run.topics['joint_states']]
    assert js(a) == js(b)
    for topic in ('gear_torque_estimate', 'torque_reference', 'motor_torque_command'):
        assert topic_values(a, topic) == topic_values(b, topic), topic


def test_change_is_in_the_bag_and_the_report(retuned, tmp_path):
    import subprocess
    bag, out, _ = retuned
    run = read_bag(bag, topics=['parameter_events'])
    changed = [(e.node,
                p.name) for e in run.topics['parameter_events'] for p in e.changed_parameters]
    assert ('/gear_torque_compensator', 'Kpf') in changed
    plot = tmp_path / 'r.png'
    res = subprocess.run([EXE, 'report', str(bag), '--json', '--plot', str(plot)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    rep = json.loads(res.stdout)
    kpf = [c for c in rep['parameter_changes'] if c['name'] == 'Kpf']
    assert kpf == [{'time': 0.2, 'node': 'gear_torque_compensator', 'name': 'Kpf',
                    'old': pytest.approx(0.7408, abs=1e-3), 'new': 0.5}]
    assert_same_metrics(rep['metrics'], out['metrics'], rel=0)
    assert plot.exists()
    # the table gives the Kpf in force after the retune, beside the one the run started with
    table = subprocess.run([EXE, 'report', str(bag)], capture_output=True, text=True,
                           timeout=120).stdout.splitlines()
    assert next(x for x in table if x.startswith('Kpf after retuning')).split()[-1] == '0.5'


def test_param_cli_against_a_running_node(spawn):
    node = spawn.popen([bin_path('gear_torque_compensator'), '--ros-args', '--params-file',
                        str(CONFIG)])

    def param(*args):
        return spawn.run([EXE, 'param', *args], timeout=60)

    # alone, the compensator cannot know whether a new Kpf keeps the loop stable: it refuses
    res = param('set', 'gear_torque_compensator', 'Kpf', '1')
    assert res.returncode == 1 and 'have not answered yet' in res.stdout, res.stdout + res.stderr
    for peer in ('gear_torque_observer', 'speed_controller'):
        spawn.popen([bin_path(peer), '--ros-args', '--params-file', str(CONFIG)])
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:     # until the compensator has heard from both peers
        res = param('set', 'gear_torque_compensator', 'Kpf', '1')     # an integer for a double
        if 'have not answered yet' not in res.stdout:
            break
    assert res.returncode == 0, res.stdout + res.stderr
    # the shipped file leaves Kpf out: the compensator started at Kpf*
    kpf_star = optimal_Kpf(load_config(CONFIG).model).Kpf
    assert f'Kpf: {kpf_star!r} -> 1.0' in res.stdout, res.stdout
    res = param('list', 'gear_torque_compensator')
    assert res.returncode == 0 and 'Kpf' in res.stdout.split() and 'model.J_motor' in res.stdout
    assert param('get', 'gear_torque_compensator', 'Kpf').stdout.strip() == '1.0'
    res = param('set', 'gear_torque_compensator', 'Kpf', '2')
    assert res.returncode == 1 and 'rejected' in res.stdout and 'Max: 1.0' in res.stdout
    assert param('get', 'gear_torque_compensator', 'Kpf').stdout.strip() == '1.0'
    res = param('set', 'gear_torque_compensator', 'Kpf', 'x')
    assert res.returncode == 1 and 'is not a value' in res.stdout
    res = param('get', 'gear_torque_compensator', 'nope')
    assert res.returncode == 2 and 'has no parameter' in res.stderr
    # the probe's mid-run gains (issue 12, item 10), refused by the sampled-loop check: no gains
    # at all, then Kp = 1e6 with Kd = 5 (stable in s, unstable at 10 kHz)
    res = param('set', 'speed_controller', 'gains_from_design', 'false')   # Kp = Ki = Kd = 0
    assert res.returncode == 1 and 'unstable' in res.stdout, res.stdout
    for name, value in (('Kp', '1e6'), ('Kd', '5')):       # unused while the design rules
        assert param('set', 'speed_controller', name, value).returncode == 0
    res = param('set', 'speed_controller', 'gains_from_design', 'false')
    assert res.returncode == 1 and 'sampled at Tc' in res.stdout, res.stdout
    res = param('set', 'gear_torque_compensator', 'Kpf', '0')   # the loop would ring: refused
    assert res.returncode == 1 and 'sampled at Tc' in res.stdout, res.stdout
    res = param('get', 'no_such_node', 'Kpf', '--timeout', '2')
    assert res.returncode == 2 and 'no node /no_such_node' in res.stderr
    assert node.poll() is None


def test_controller_change_checks_stability(config):
    p = config.node(CONTROLLER)
    loop = {OBSERVER: config.node(OBSERVER), COMPENSATOR: {**config.node(COMPENSATOR), 'Kpf': 0.7}}
    check_loop_change(CONTROLLER, p, loop)                   # eq. (19) Kd: stable
    with pytest.raises(DesignError, match=r'eq\. \(18\)'):
        check_loop_change(CONTROLLER, {**p, 'adjust_Kd': False}, loop)   # CDM Kd < -Jm
    manual = {**p, 'gains_from_design': False, 'Kp': 1e6, 'Ki': 0.0, 'Kd': 5.0}
    with pytest.raises(DesignError, match='sampled at Tc'):   # stable in s, not at 10 kHz
        check_loop_change(CONTROLLER, manual, loop)
    with pytest.raises(DesignError, match='sampled at Tc'):   # the same gains, Kpf from 0.7 to 0
        check_loop_change(COMPENSATOR, {**loop[COMPENSATOR], 'Kpf': 0.0}, {**loop, CONTROLLER: p})
    # Collocated PID with non-negative gains on this passive plant is stable whenever eq. (18)
    # holds, so the Hurwitz stage only bites on gains the parameter ranges already forbid.
    with pytest.raises(DesignError, match='Hurwitz'):
        check_stable(config.model, PidGains(Kp=-0.1, Ki=14.0, Kd=-0.002))
    pid, _ = build_controller(p)
    retune_controller(pid, {**p, 'setpoint_weight': 0.7, 'torque_reference_limit': 5.0})
    assert pid.gains.setpoint_weight == 0.7 and pid.torque_limit == 5.0


START_PLANT = trigger_script('/plant/start')


def test_plant_parameters_are_validated_live(spawn):
    """The plant checks a change like the other nodes: bad values are rejected with the reason,
    read-only ones always, the scenario only once the run has begun."""
    spawn.popen([bin_path('plant_node'), '--ros-args', '--params-file', str(CONFIG)])

    def param(*args):
        return spawn.run([EXE, 'param', *args], timeout=60)

    for name, value, reason in (('scenario.duration', 'nan', 'finite'),
                                ('scenario.duration', '-5.0', 'outside'),
                                ('scenario.reference_time', 'inf', 'finite'),
                                ('scenario.excitation.kind', 'bogus', 'expected one of'),
                                ('backend', 'sim_realtime', 'read-only')):
        res = param('set', 'plant', name, value)
        assert res.returncode == 1 and reason in res.stdout, (name, value, res.stdout)
    res = param('set', 'plant', 'scenario.duration', '0.5')
    assert res.returncode == 0, res.stdout + res.stderr
    res = param('get', 'plant', 'hold_steps')            # declared, not set: no traceback
    assert res.returncode == 0 and res.stdout.strip() == 'not set', res.stderr
    res = param('set', 'plant', 'hold_steps', '[5]')
    assert res.returncode == 1 and 'read-only' in res.stdout, res.stdout + res.stderr
    started = spawn.run([sys.executable, '-c', START_PLANT], timeout=90)
    assert started.returncode == 0, started.stderr
    assert 'of 5000' in started.stdout          # the accepted duration is the run's (0.5 s / Tc)
    res = param('set', 'plant', 'scenario.duration', '1.0')
    assert res.returncode == 1 and 'only before ~/start' in res.stdout, res.stdout
