"""The parameter file: ROS 2 form, clear errors naming the file and the key, rclpy's own
reading."""
import json
import subprocess
import sys
import textwrap

import pytest

from backlash_control.errors import ConfigError
from backlash_control.params import (
    CONTROLLER,
    NODES,
    OBSERVER,
    PLANT,
    load_config,
    node_values,
    read_params_file,
)
from conftest import CONFIG, isolated_env


def _write(tmp_path, text, name='bad.yaml'):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


#: The shipped file leaves the compensator's Kpf and the observer's bandwidth out (derived): a
#: file that states them.
WITH_KPF = CONFIG.read_text().replace(
    '    # bandwidth: left out', '    bandwidth: 8000.0               # rad/s\n'
    '    # bandwidth: left out', 1) \
    + 'gear_torque_compensator:\n  ros__parameters:\n    Kpf: 0.5 \n'


def _edit(tmp_path, old, new):
    text = WITH_KPF
    assert old in text
    return _write(tmp_path, text.replace(old, new, 1))


def test_default_file_is_complete(config):
    assert set(config.nodes) == set(NODES)
    assert config.model.J_motor == 2.5e-3
    assert config.node(OBSERVER)['bandwidth'] == 8000.0


def test_broken_yaml_names_file_and_line(tmp_path):
    path = _write(tmp_path, """\
        /**:
          ros__parameters:
            control_period: [1.0e-4
        """)
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert str(path) in str(e.value) and 'line' in str(e.value)


@pytest.mark.parametrize('old, new, words', [
    ('J_motor: 2.5e-3 ', 'J_motor: -2.5e-3 ', ['model.J_motor', 'outside']),
    ('K_shaft: 39.21 ', 'K_shaft: .nan ', ['model.K_shaft', 'finite']),
    ('K_gear: 2000.0 ', 'K_gear: .inf ', ['model.K_gear', 'finite']),
    ('torque_limit: 10.0            # N*m, the drive',
     'torque_limit: 10            # N*m, the drive',
     ['model.torque_limit', 'double']),
    ('Kpf: 0.5 ', 'Kpf: 1.5 ', ['gear_torque_compensator.Kpf', '[0.0, 1.0]']),
    ('bandwidth: 8000.0 ', 'bandwidth: 40000.0 ', ['bandwidth', 'Nyquist']),
    ('Kpf: 0.5 ', 'Kfp: 0.5 ', ['Kfp', 'unknown']),
    ('gamma: [2.5, 2.0, 2.0]', 'gamma: [2.5, 2.0]', ['speed_controller.gamma', '3 values']),
    ('gamma: [2.5, 2.0, 2.0]', 'gamma: [1.2, 1.2, 1.2]', ['speed_controller.gamma', 'CDM']),
    ('backend: sim ', 'backend: drive ', ['plant.backend', 'sim']),
    # issue 25 item 5: 1 ns was taken, and simulate and run hung on 3e8 steps with no word
    ('control_period: 1.0e-4 ', 'control_period: 1.0e-9 ', ['control_period', '[1e-06, 1.0]']),
])
def test_bad_values_are_named(tmp_path, old, new, words):
    path = _edit(tmp_path, old, new)
    with pytest.raises(ConfigError) as e:
        load_config(path)
    msg = str(e.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, msg


def test_a_run_of_too_many_steps_is_refused_with_its_count(tmp_path):
    text = CONFIG.read_text().replace('control_period: 1.0e-4 ', 'control_period: 1.0e-5 ', 1)
    path = _write(tmp_path, text.replace('duration: 0.3 ', 'duration: 600.0 ', 1))
    with pytest.raises(ConfigError, match=r'plant\.scenario\.duration: 600\.0 s at control_period '
                       r'1e-05 s is 60,000,000 steps, more than a run may take \(50,000,000'):
        load_config(path)


def test_a_key_given_twice_is_refused_with_both_lines(tmp_path):
    """Issue 25 item 9: PyYAML keeps the last of two keys silently (a second J_motor changed
    the design); rcl refuses such a file too."""
    text = CONFIG.read_text()
    line = next(x for x in text.splitlines(keepends=True) if 'J_motor:' in x)
    path = _write(tmp_path, text.replace(line, line + line.replace('2.5e-3', '5.0e-3'), 1))
    first = text.splitlines().index(line.rstrip('\n')) + 1
    with pytest.raises(ConfigError, match=rf"line {first + 1}, .*duplicate key 'J_motor' \(first "
                                          rf"at line {first}\)"):
        load_config(path)


def test_missing_key_is_named(tmp_path):
    path = _edit(tmp_path, '      J_load: 2.921e-3              # kg*m^2, load (Jl)\n', '')
    with pytest.raises(ConfigError, match=r'model\.J_load: missing'):
        load_config(path)


def test_missing_file_and_unknown_node(tmp_path):
    with pytest.raises(ConfigError, match='cannot read'):
        load_config(tmp_path / 'nope.yaml')
    path = _write(tmp_path, CONFIG.read_text() + '\nobserver:\n  ros__parameters:\n    x: 1.0\n')
    with pytest.raises(ConfigError, match='observer: no such node'):
        load_config(path)


def test_node_section_overrides_wildcard(tmp_path):
    path = _edit(tmp_path, '    substeps: 10 ',
                 '    model:\n      J_gear: 1.0e-3\n    substeps: 10 ')
    cfg = load_config(path)
    assert cfg.plant_model.J_gear == 1.0e-3
    assert cfg.model.J_gear == 1.516e-3


@pytest.mark.ros
def test_offline_reading_equals_rclpy_reading(tmp_path):
    """rclpy (rcl's YAML parser) and our reader give every node the same values."""
    path = _edit(tmp_path, '    substeps: 10 ',
                 '    model:\n      J_gear: 1.0e-3\n    substeps: 10 ')
    # numbers in scientific notation without a dot are doubles to rcl, and so to us
    text = path.read_text().replace('bandwidth: 8000.0 ', 'bandwidth: 8e3 ')
    path.write_text(text.replace('J_gear: 1.0e-3', 'J_gear: 1e-3'))
    script = textwrap.dedent("""
        import json, sys
        import rclpy
        from rclpy.node import Node
        rclpy.init(args=sys.argv)
        out = {}
        for name in sys.argv[1].split(','):
            node = Node(name, automatically_declare_parameters_from_overrides=True)
            out[name] = {k: p.value for k, p in node._parameter_overrides.items()}
            for k, v in out[name].items():
                if hasattr(v, 'tolist'):
                    out[name][k] = v.tolist()
                elif isinstance(v, (list, tuple)) or type(v).__name__ == 'array':
                    out[name][k] = list(v)
            node.destroy_node()
        rclpy.shutdown()
        print(json.dumps(out))
    """)
    env = isolated_env()
    res = subprocess.run([sys.executable, '-c', script, ','.join(NODES), '--ros-args',
                          '--params-file', str(path)], capture_output=True, text=True, env=env,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    from_rclpy = json.loads(res.stdout.strip().splitlines()[-1])
    ours = read_params_file(path)
    for name in NODES:
        assert node_values(ours, name) == from_rclpy[name], name
    assert from_rclpy[PLANT]['model.J_gear'] == 1.0e-3
    assert from_rclpy[CONTROLLER]['model.J_gear'] == 1.516e-3
    assert from_rclpy[OBSERVER]['bandwidth'] == 8000.0
    assert load_config(path).node(OBSERVER)['bandwidth'] == 8000.0


def test_one_number_syntax_for_files_and_settings(tmp_path):
    from backlash_control.core.sweep import parse_values
    from backlash_control.params import parse_setting
    assert parse_setting('gear_torque_compensator.Kpf=5e-1') == {
        'gear_torque_compensator': {'Kpf': 0.5}}
    for v in parse_values('0.00001,0.5'):           # a sweep's values as it passes them on
        assert parse_setting(f'gear_torque_compensator.Kpf={v!r}')['gear_torque_compensator'][
            'Kpf'] == v
    with pytest.raises(ConfigError, match='at most'):
        parse_values('0:1e12:1')                    # refused before anything is allocated


def test_the_default_observer_is_the_momentum_form_everywhere(config):
    """Issue 17: offline tools, the specs the nodes declare from, the core block and the sampled
    analysis read one default (the nodes' own, over DDS, in test_ros_nodes)."""
    from backlash_control.core.observer import DEFAULT_DISCRETIZATION, GearTorqueObserver
    from backlash_control.core.sampled import SampledLoop
    from backlash_control.params import OBSERVER
    from backlash_control.params.specs import NODE_SPECS, validate_node
    assert DEFAULT_DISCRETIZATION == 'momentum'
    spec = next(s for s in NODE_SPECS[OBSERVER] if s.name == 'discretization')
    assert spec.default == 'momentum'
    p = {k: v for k, v in config.node(OBSERVER).items() if k != 'discretization'}
    assert validate_node(OBSERVER, p, 'test')['discretization'] == 'momentum'
    assert GearTorqueObserver(2.5e-3, 8000.0, 1e-4).discretization == 'momentum'
    assert SampledLoop.__dataclass_fields__['observer_form'].default == 'momentum'


def test_the_effective_parameter_file_has_no_yaml_aliases(config):
    """Every node has list parameters with the same default: written once each, no &id/*id
    (rcl refuses aliases), and no two nodes hold the same list object."""
    from backlash_control.params import params_yaml
    text = params_yaml(config)
    assert '&id' not in text and '*id' not in text
    nodes = config.nodes
    assert nodes['plant']['cpu_affinity'] is not nodes['speed_controller']['cpu_affinity']


def test_the_blocks_wall_clock_follows_the_plant(tmp_path, config):
    """Issue 24: newest-sample inputs wherever the plant runs on the wall clock, said once (by the
    backend); a file that states the contrary is refused, naming both."""
    blocks = [n for n in NODES if n != PLANT]
    assert [config.node(n)['wall_clock'] for n in blocks] == [False] * 3
    wall = config.with_overrides({PLANT: {'backend': 'sim_realtime'}})
    assert [wall.node(n)['wall_clock'] for n in blocks] == [True] * 3
    back = wall.with_overrides({PLANT: {'backend': 'sim'}})
    assert [back.node(n)['wall_clock'] for n in blocks] == [False] * 3
    assert 'wall_clock' not in config.node(PLANT)
    bad = tmp_path / 'bad.yaml'
    bad.write_text(CONFIG.read_text().replace(
        '    discretization: momentum', '    wall_clock: true\n    discretization: momentum'))
    assert 'wall_clock: true' in bad.read_text()
    with pytest.raises(ConfigError, match=r"gear_torque_observer.wall_clock: True, but the "
                                          r"plant's backend 'sim' runs in lockstep"):
        load_config(bad)


def test_the_observer_bandwidth_follows_the_period_where_a_file_leaves_it_out(config, tmp_path):
    """Issue 35: the shipped file leaves the bandwidth out, so at another period it is derived
    again (min(8000, 0.6 pi/Tc)); one a file states stays, and above Nyquist stays an error."""
    import math
    every = {n: {'control_period': 1e-3} for n in NODES}
    assert config.is_derived(OBSERVER, 'bandwidth')
    assert config.with_overrides(every).node(OBSERVER)['bandwidth'] == \
        pytest.approx(0.6 * math.pi / 1e-3)
    assert config.with_overrides({**every, OBSERVER: {'control_period': 1e-3,
                                                      'bandwidth': 900.0}}
                                 ).node(OBSERVER)['bandwidth'] == 900.0
    stated = load_config(_edit(tmp_path, 'Kpf: 0.5 ', 'Kpf: 0.5 '))
    assert not stated.is_derived(OBSERVER, 'bandwidth')
    with pytest.raises(ConfigError, match='bandwidth: 8000.0 rad/s must be below the Nyquist'):
        stated.with_overrides(every)


def test_the_bench_profile_is_layered_over_the_main_file(config):
    """config/bench.yaml names its base (`# layered over:`): 1 kHz, the levers, the bandwidth
    derived, everything else the main file's; socketcan.yaml layers over it in turn."""
    from backlash_control.params.files import params_layers
    bench_file = CONFIG.parent / 'bench.yaml'
    assert params_layers(bench_file) == [CONFIG.parent / 'testbench.yaml', bench_file]
    bench = load_config(bench_file)
    assert bench.control_period == 1e-3 and bench.node(PLANT)['backend'] == 'sim_realtime'
    assert bench.node(PLANT)['rt_priority'] == 50 and bench.node(PLANT)['loop_cpu'] == 1
    assert bench.node(OBSERVER)['bandwidth'] < 0.61 * 3141.6
    assert bench.model == config.model and 'bench.yaml over' in bench.source
    can = load_config(CONFIG.parent / 'socketcan.yaml')
    assert can.control_period == 1e-3 and can.node(PLANT)['backend'] == 'cia402'
    assert can.node(PLANT)['can.interface'] == 'socketcan'


def test_a_broken_chain_of_layers_is_named(tmp_path):
    top = _write(tmp_path, """\
        # layered over: missing.yaml
        plant:
          ros__parameters:
            rt_priority: 10
        """, 'top.yaml')
    with pytest.raises(ConfigError, match=r'top.yaml: layered over .*missing.yaml, which is not'):
        load_config(top)
    _write(tmp_path, """\
        # layered over: b.yaml
        plant:
          ros__parameters:
            rt_priority: 10
        """, 'a.yaml')
    _write(tmp_path, '# layered over: a.yaml\n', 'b.yaml')
    with pytest.raises(ConfigError, match='which is layered over it'):
        load_config(tmp_path / 'a.yaml')


def test_advice_names_only_the_levers_not_in_force():
    """A run that did not hold its rate is told what may hold it, never a lever it had."""
    from backlash_control.tools.workflows import rate_not_held
    timing = {'period_target_s': 1e-3, 'achieved_rate_hz': 1000.0,
              'command_age_one_fraction': 0.5, 'command_age_p50_periods': 1,
              'command_age_max_periods': 3}
    bare = rate_not_held(timing)
    assert bare.startswith('the loop did not hold 1,000 Hz') and bare.endswith('may hold it')
    assert all(w in bare for w in ('--composed', 'plant.loop_cpu', 'plant.rt_priority'))
    timing['levers'] = {'layout': 'owns the executor', 'loop_cpu': 1, 'sched_fifo_priority': 50}
    full = rate_not_held(timing)
    assert '--composed' not in full and 'plant.loop_cpu' not in full and 'rt_priority' not in full
    assert 'every lever was in force' in full and '--control-period 0.002' in full
    timing['levers']['refused'] = {'sched_fifo': 'Operation not permitted'}
    assert 'plant.rt_priority' in rate_not_held(timing)
