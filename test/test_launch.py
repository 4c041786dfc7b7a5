"""What ``ros2 launch backlash_control testbench.launch.py`` starts (the launch plan), and that the
nodes started that way — four processes, no launcher — run a scenario to its end by themselves."""
import ast
import json
import sys
import textwrap

import pytest
import yaml

from backlash_control.errors import ConfigError
from backlash_control.params import load_config
from backlash_control.params.scenarios import case_overrides, get_case
from backlash_control.ros.interfaces import CONTAINER, NODE_TABLE
from backlash_control.ros.launch_plan import LAUNCH_ARGUMENTS, launch_plan
from conftest import CONFIG, ROOT, bin_path, wait_for_line

LAUNCH_FILE = ROOT / 'launch' / 'testbench.launch.py'


def test_the_plan_is_the_node_table_with_the_parameter_file():
    plan = launch_plan(CONFIG)
    assert [(n.name, n.executable) for n in plan] == [(e.name, e.executable) for e in NODE_TABLE]
    for n in plan:
        assert n.parameters[0] == str(CONFIG) and n.namespace == ''
        assert n.parameters[1]['use_sim_time'] is True     # lockstep sim: /clock owns time
    assert plan[0].parameters[1]['autostart'] is True
    # the launch file drives the bridge's lifecycle (configure, then activate once inactive)
    assert [n.managed for n in plan] == [True, False, False, False]
    assert plan[0].parameters[1]['initial_state'] == 'unconfigured'
    wall = launch_plan(CONFIG, backend='sim_realtime')
    assert not any(n.parameters[1]['use_sim_time'] for n in wall)   # no /clock there
    # the blocks' newest-sample inputs follow the backend as use_sim_time does (issue 24)
    assert [n.parameters[1].get('wall_clock') for n in plan] == [None, False, False, False]
    assert [n.parameters[1].get('wall_clock') for n in wall] == [None, True, True, True]


def test_a_scenario_and_a_backend_become_overrides():
    plan = {n.name: n for n in launch_plan(CONFIG, scenario='fig16', backend='sim_realtime',
                                           namespace='/bench1', use_sim_time='true',
                                           autostart='false')}
    expected = case_overrides(get_case('fig16'), load_config(CONFIG))
    assert plan['gear_torque_compensator'].parameters[1]['Kpf'] == pytest.approx(
        expected['gear_torque_compensator']['Kpf'])
    assert plan['plant'].parameters[1]['backend'] == 'sim_realtime'
    assert plan['plant'].parameters[1]['autostart'] is False
    assert all(n.namespace == 'bench1' and n.parameters[1]['use_sim_time'] for n in plan.values())


def test_composed_the_plan_is_one_container_with_every_nodes_section():
    (only,) = launch_plan(CONFIG, scenario='fig16', backend='sim_realtime', composed='true')
    assert only.executable == CONTAINER.executable and only.name is None
    effective, common = only.parameters
    assert common == {'use_sim_time': False}
    sections = yaml.safe_load(open(effective))
    assert set(sections) == {e.name for e in NODE_TABLE}
    plant = sections['plant']['ros__parameters']
    assert plant['backend'] == 'sim_realtime' and plant['autostart'] is True
    token = plant['command_token']
    assert token and sections['gear_torque_compensator']['ros__parameters'][
        'command_token'] == token                           # the token follows the plant
    assert all(sections[n]['ros__parameters']['wall_clock'] is True for n in sections
               if n != 'plant')


def test_a_launch_whose_loop_starts_unstable_is_refused_unless_the_scenario_means_it(tmp_path):
    kpf0 = tmp_path / 'kpf0.yaml'
    kpf0.write_text(CONFIG.read_text() + 'gear_torque_compensator:\n  ros__parameters:\n'
                    '    Kpf: 0.0\n')
    with pytest.raises(ConfigError, match='unstable.*allow_unstable_start'):
        launch_plan(kpf0)
    assert launch_plan(kpf0, scenario='fig14')          # unstable on purpose: it says so


@pytest.mark.parametrize('args,needle', [
    ({'scenario': 'fig99'}, 'scenario:=fig99'),
    ({'backend': 'ethercat'}, 'backend'),
    ({'autostart': 'maybe'}, 'autostart:='),
    ({'composed': 'yes'}, 'composed:='),
    ({'params_file': '/nonexistent.yaml'}, '/nonexistent.yaml'),
])
def test_a_bad_launch_argument_is_refused_by_name(args, needle):
    with pytest.raises(ConfigError, match=needle.replace('.', r'\.')):
        launch_plan(**{'params_file': CONFIG, **args})


def test_the_launch_file_declares_every_argument_of_the_plan():
    """The launch file (launch_ros is not installed here) passes each declared argument on."""
    tree = ast.parse(LAUNCH_FILE.read_text())
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    assert {'LAUNCH_ARGUMENTS', 'launch_plan', 'generate_launch_description'} <= names | {
        f.name for f in ast.walk(tree) if isinstance(f, ast.FunctionDef)}
    # the managed bridge: a launch_ros LifecycleNode, configured, activated once inactive
    assert {'LifecycleNode', 'ChangeState', 'OnStateTransition', 'Transition'} <= names
    assert {'TRANSITION_CONFIGURE', 'TRANSITION_ACTIVATE'} <= {
        a.attr for a in ast.walk(tree) if isinstance(a, ast.Attribute)}
    import inspect
    assert [a[0] for a in LAUNCH_ARGUMENTS] == list(inspect.signature(launch_plan).parameters)


STATUS = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from std_msgs.msg import String
    from backlash_control.ros.interfaces import RUN_STATUS
    rclpy.init()
    node = rclpy.create_node('watch_status')
    states = []
    node.create_subscription(String, RUN_STATUS.topic, lambda m: states.append(
        json.loads(m.data)), RUN_STATUS.qos.to_rclpy())
    print('ready', flush=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(s.get('state') == 'done' for s in states):
        rclpy.spin_once(node, timeout_sec=0.1)
    print(json.dumps(states[-1] if states else {}), flush=True)
''')


#: What the launch file's events do to the managed bridge: configure, then activate, through the
#: standard lifecycle services (launch_ros calls /plant/change_state).
LIFECYCLE = textwrap.dedent('''
    import rclpy
    from backlash_control.tools.lifecycle import bring_up
    rclpy.init()
    node = rclpy.create_node('launch_events')
    bring_up(node, '/plant', lambda t: rclpy.spin_once(node, timeout_sec=t))
    print('active', flush=True)
''')


def test_nodes_started_as_the_launch_file_does_run_by_themselves(spawn, tmp_path):
    """Each node as ``ros2 launch`` starts it (its executable, the package's parameter file, the
    plan's overrides as a second file), the bridge configured and activated as the launch file's
    lifecycle events do: the plant starts the run once active and all are matched, and runs it to
    the end, no launcher involved. No launch argument, as a newcomer types it: the shipped file's
    stable loop (Kpf* computed at start), which the plant checked before it started."""
    plan = launch_plan(CONFIG)
    watcher = spawn.popen([sys.executable, '-c', STATUS])
    wait_for_line(watcher.stdout, 'ready', timeout=60)
    for n in plan:
        overrides = tmp_path / f'{n.name}.yaml'
        overrides.write_text(yaml.safe_dump({n.name: {'ros__parameters': n.parameters[1]}}))
        spawn.popen([bin_path(n.executable), '--ros-args', '-r', f'__node:={n.name}',
                     '--params-file', n.parameters[0], '--params-file', str(overrides)])
    events = spawn.run([sys.executable, '-c', LIFECYCLE], timeout=120)
    assert events.returncode == 0 and 'active' in events.stdout, events.stderr[-3000:]
    out, _ = watcher.communicate(timeout=180)
    final = json.loads(out.strip().splitlines()[-1])
    assert final.get('state') == 'done', final
    assert final['step'] == final['steps']


def test_the_container_started_as_the_launch_file_does_runs_by_itself(spawn, tmp_path):
    """``composed:=true``: the four nodes in one process, as ``ros2 launch`` starts it (the plan's
    effective parameter file), run a lockstep scenario to its end by themselves."""
    (plan,) = launch_plan(CONFIG, scenario='fig13', composed=True)
    watcher = spawn.popen([sys.executable, '-c', STATUS])
    wait_for_line(watcher.stdout, 'ready', timeout=60)
    spawn.popen([bin_path(plan.executable), '--ros-args', '--params-file', plan.parameters[0],
                 '-p', f'use_sim_time:={str(plan.parameters[1]["use_sim_time"]).lower()}'])
    out, _ = watcher.communicate(timeout=180)
    final = json.loads(out.strip().splitlines()[-1])
    assert final.get('state') == 'done', final
    assert final['step'] == final['steps']
