"""The four nodes as real processes over real DDS, on a domain of the test's own."""
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from backlash_control.core.metrics import run_metrics
from backlash_control.params import PLANT
from backlash_control.params.scenarios import CASE_NAMES, case_config
from backlash_control.params.wiring import simulate
from conftest import (
    CONFIG,
    ROOT,
    assert_same_metrics,
    bin_path,
    children_of,
    cmdline,
    wait_for_line,
)

EXE = bin_path('backlash-testbench')


@pytest.fixture(scope='module')
def offline(config):
    out = {}
    for name in CASE_NAMES:
        cc = case_config(name, config)
        out[name] = run_metrics(simulate(cc), cc.node(PLANT))
    return out


def _run(spawn, *args, timeout=240):
    res = spawn.run([EXE, 'run', *args, '--no-record', '--json'], timeout=timeout)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout)


#: The scenarios also run as four processes. What crosses between processes does not depend on the
#: scenario, so two show the layouts agree bit for bit (the backlash compensated, and the load
#: step); every scenario's parameters go through the nodes composed.
PROCESSES_TOO = ('fig16', 'fig17')


@pytest.mark.parametrize('scenario', CASE_NAMES)
def test_processes_and_composed_equal_offline(spawn, offline, scenario):
    composed = _run(spawn, '--scenario', scenario, '--composed')
    assert composed['steps'] == 3000 and composed['mode'] == 'composed'
    assert_same_metrics(composed['metrics'], offline[scenario])
    if scenario in PROCESSES_TOO:
        procs = _run(spawn, '--scenario', scenario)
        assert procs['mode'] == 'processes' and set(procs['exit_codes'].values()) == {0}
        assert procs['metrics'] == composed['metrics']     # bit for bit


@pytest.mark.parametrize('scenario', CASE_NAMES)
def test_a_delayed_command_in_lockstep_equals_simulate(spawn, config, offline, scenario):
    """The twin of a drive: command_delay_periods = 1 in lockstep over DDS is simulate with the
    same setting, to 1e-9, and differs from the undelayed run (composed: the layouts agree bit
    for bit, test_processes_and_composed_equal_offline)."""
    cc = case_config(scenario, config).with_overrides({PLANT: {'command_delay_periods': 1}})
    twin = run_metrics(simulate(cc), cc.node(PLANT))
    procs = _run(spawn, '--scenario', scenario, '--composed',
                 '--set', 'plant.command_delay_periods=1')
    assert_same_metrics(procs['metrics'], twin)
    assert procs['metrics'] != offline[scenario]


def test_a_node_without_the_setting_runs_the_momentum_observer(spawn, tmp_path):
    """Issue 17: the observer node's own default, with a parameter file that does not say."""
    bare = tmp_path / 'bare.yaml'
    # (rcl refuses a section with no parameter at all: the bandwidth stands in for it)
    text = CONFIG.read_text().replace('discretization: momentum', 'bandwidth: 8000.0')
    observer = text.split('gear_torque_observer:')[1].split('speed_controller')[0]
    assert 'discretization' not in observer
    bare.write_text(text)
    spawn.popen([bin_path('gear_torque_observer'), '--ros-args', '--params-file', str(bare)])
    res = spawn.run([EXE, 'param', 'get', 'gear_torque_observer', 'discretization'], timeout=60)
    assert res.returncode == 0 and res.stdout.strip() == "'momentum'", res.stdout + res.stderr


def test_sigint_to_one_node_ends_the_run_cleanly(spawn, tmp_path):
    long = tmp_path / 'long.yaml'
    long.write_text(CONFIG.read_text().replace('duration: 0.3 ', 'duration: 30.0 '))
    launcher = spawn.popen([EXE, 'run', '--scenario', 'fig16', '--params', str(long)])
    # the loop is running (a starved machine can take seconds from matched to the first step)
    wait_for_line(launcher.stderr, 'the loop is closed', timeout=90)
    victims = [p for p in children_of(launcher.pid) if 'gear_torque_compensator' in cmdline(p)]
    assert len(victims) == 1
    nodes = children_of(launcher.pid)
    os.kill(victims[0], signal.SIGINT)
    try:
        _, err = launcher.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail('the launcher hung after a node was stopped')
    assert launcher.returncode != 0
    assert "node gear_torque_compensator exited with code 0 during the run, at step" in err, err
    assert 'Traceback' not in err
    time.sleep(0.5)
    alive = [p for p in nodes if os.path.exists(f'/proc/{p}') and
             open(f'/proc/{p}/stat').read().split()[2] != 'Z']
    assert alive == [], 'nodes left running'


def test_cpu_affinity_pins_every_thread_of_a_node(spawn):
    """Issue 13's affinity lever: ``cpu_affinity`` puts every thread of the node's process (DDS's
    too) on the CPUs named; one this process may not use stops the node, named."""
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[-1]
    node = spawn.popen([bin_path('gear_torque_observer'), '--ros-args', '--params-file',
                        str(CONFIG), '-p', f'cpu_affinity:=[{cpu}]'])
    res = spawn.run([EXE, 'param', 'get', 'gear_torque_observer', 'cpu_affinity'], timeout=60)
    assert res.returncode == 0 and res.stdout.strip() == f'[{cpu}]', res.stdout + res.stderr
    masks = set()
    for task in os.listdir(f'/proc/{node.pid}/task'):
        with open(f'/proc/{node.pid}/task/{task}/status') as f:
            masks |= {line.split()[1] for line in f if line.startswith('Cpus_allowed_list')}
    assert masks == {str(cpu)}, masks
    res = spawn.run([bin_path('speed_controller'), '--ros-args', '--params-file', str(CONFIG),
                     '-p', 'cpu_affinity:=[4000]'], timeout=60)
    assert res.returncode == 2 and 'cpu_affinity [4000]' in res.stderr, res.stderr


def test_bad_parameter_stops_the_node_and_names_it(spawn):
    exe = bin_path('gear_torque_observer')
    res = spawn.run([exe, '--ros-args', '--params-file', str(CONFIG),
                     '-p', 'gear_torque_observer:bandwidth:=-5.0'],
                    timeout=60)
    assert res.returncode == 2
    assert 'bandwidth' in res.stderr and 'parameter error' in res.stderr
    res = spawn.run([bin_path('speed_controller'), '--ros-args', '--params-file', str(CONFIG),
                     '-p', 'speed_controller:setpoint_weight:=1'], timeout=60)
    assert res.returncode == 2 and 'setpoint_weight' in res.stderr


def test_launcher_reports_which_node_failed_to_start(spawn, tmp_path):
    # A configuration that skipped the offline check reaches the nodes: the node must refuse it
    # and the launcher must say which node and why.
    script = textwrap.dedent(f"""
        import sys
        from backlash_control.tools.launcher import LaunchError, run_nodes
        from backlash_control.params import OBSERVER, TestbenchConfig, load_config
        cfg = load_config({str(CONFIG)!r})
        nodes = dict(cfg.nodes)
        # not a loop parameter: the launcher's own check of the loop's start passes it on
        nodes[OBSERVER] = dict(nodes[OBSERVER], diagnostics_period=-5.0)
        try:
            run_nodes(TestbenchConfig('test', nodes), work_dir={str(tmp_path)!r})
        except LaunchError as exc:
            print(exc)
            sys.exit(3)
    """)
    res = spawn.run([sys.executable, '-c', script], timeout=120)
    assert res.returncode == 3, res.stderr
    assert 'node gear_torque_observer exited with code 2 while starting' in res.stdout
    assert 'diagnostics_period' in res.stdout


def test_run_rejects_a_bad_file_before_starting_anything(spawn, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(CONFIG.read_text() + 'gear_torque_compensator:\n  ros__parameters:\n'
                   '    Kpf: .nan\n')
    res = spawn.run([EXE, 'run', '--scenario', 'fig13', '--params', str(bad)], timeout=60)
    assert res.returncode == 2 and 'gear_torque_compensator.Kpf' in res.stderr


def test_colcon_build_and_ros2_run_layout(spawn, tmp_path, offline):
    """Built by colcon as on a ROS install; executables found through the ament index."""
    src = tmp_path / 'ws' / 'src' / 'backlash_control'
    files = subprocess.run(['git', 'ls-files', '--cached', '--others', '--exclude-standard'],
                           cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        if (ROOT / f).is_file():
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, src / f)
    build = subprocess.run([bin_path('colcon'), 'build', '--base-paths', 'src'],
                           cwd=tmp_path / 'ws', capture_output=True, text=True, timeout=300,
                           env=spawn.env)
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    prefix = tmp_path / 'ws' / 'install' / 'backlash_control'
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' /
            'backlash_control').is_file()
    assert (prefix / 'share' / 'backlash_control' / 'config' / 'testbench.yaml').is_file()
    env = dict(spawn.env, AMENT_PREFIX_PATH=str(prefix),
               PYTHONPATH=str(prefix / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}'
                              / 'site-packages'))
    lookup = subprocess.run([sys.executable, '-c', (
        'from ament_index_python.packages import get_package_prefix;'
        'print(get_package_prefix("backlash_control"))')], env=env, capture_output=True,
        text=True, timeout=60)
    assert lookup.stdout.strip() == str(prefix), lookup.stderr
    # ros2 launch backlash_control testbench.launch.py: installed, and what it starts is there
    assert (prefix / 'share' / 'backlash_control' / 'launch' / 'testbench.launch.py').is_file()
    plan = subprocess.run([sys.executable, '-c', (
        'import json; from backlash_control.ros.launch_plan import launch_plan;'
        'print(json.dumps([[n.executable, n.parameters[0]] for n in launch_plan()]))')],
        env=env, capture_output=True, text=True, timeout=60)
    assert plan.returncode == 0, plan.stderr
    for exe, params in json.loads(plan.stdout):
        assert os.access(prefix / 'lib' / 'backlash_control' / exe, os.X_OK), exe
        assert Path(params).is_file() and Path(params).name == 'testbench.yaml'
    for exe in ('plant_node', 'gear_torque_observer', 'speed_controller',
                'gear_torque_compensator', 'backlash-testbench'):
        assert os.access(prefix / 'lib' / 'backlash_control' / exe, os.X_OK), exe
    spawn.env = env
    res = spawn.run([str(prefix / 'lib' / 'backlash_control' / 'backlash-testbench'), 'run',
                     '--scenario', 'fig13', '--no-record', '--json'], timeout=240)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout)
    assert out['executables']['plant'] == str(prefix / 'lib' / 'backlash_control' / 'plant_node')
    assert_same_metrics(out['metrics'], offline['fig13'])
