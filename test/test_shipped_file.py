"""The parameter file as it ships: complete, read-only and live parameters marked, a stable loop
as it is, and a loop that would start unstable refused unless a run says it means it."""
import re
import sys
import warnings

import pytest

from backlash_control.core.design import optimal_Kpf
from backlash_control.errors import ConfigError, RenamedParameterWarning
from backlash_control.params import load_config
from backlash_control.params.files import write_params_file
from backlash_control.params.scenarios import CASES, case_config
from backlash_control.params.specs import COMPENSATOR, CONTROLLER, NODE_SPECS, NODES, PLANT
from backlash_control.params.wiring import check_start
from backlash_control.tools import launcher
from conftest import CONFIG, bin_path, trigger_script, wait_for_line

KEY = re.compile(r'^(?P<indent>\s*)(?P<key>[A-Za-z_/*][\w/*.]*):')
COMMENTED = re.compile(r'^\s*#\s*(?P<key>[A-Za-z_][\w.]*):')
GROUP = re.compile(r'^\s*# (?P<group>read-only|live)\b')


def _sections(text: str) -> dict[str, dict[str, str]]:
    """Node section -> {dotted parameter: 'read-only' | 'live' | 'left out'}, from the file's text
    (its comments included, which a YAML reader drops)."""
    sections: dict[str, dict[str, str]] = {}
    section, group, path = None, None, []
    for line in text.splitlines():
        key, commented, mark = KEY.match(line), COMMENTED.match(line), GROUP.match(line)
        if mark:
            group = mark['group']
        elif key:
            depth = len(key['indent']) // 2
            if depth == 0:
                section, group, path = key['key'], None, []
                sections[section] = {}
                continue
            if depth == 1:               # ros__parameters
                continue
            path = path[:depth - 2] + [key['key']]
            value = line.split(':', 1)[1].split('#')[0].strip()
            if value:                    # a leaf
                sections[section]['.'.join(path)] = group
        elif commented and section is not None:
            sections[section].setdefault(commented['key'], 'left out')
    return sections


def test_every_declared_parameter_is_in_the_file_and_marked():
    sections = _sections(CONFIG.read_text())
    shared = sections['/**']
    for node in NODES:
        own = sections.get(node, {})
        for spec in NODE_SPECS[node]:
            where = own.get(spec.name, shared.get(spec.name))
            follows = spec.name == 'command_token' and node != PLANT
            if spec.name == 'Kpf' or follows:
                # no compensator section; a block's token follows the plant's: comments name both
                assert re.search(rf'#.*\b{spec.name}\b', CONFIG.read_text()), spec.name
                continue
            assert where is not None, f'{node}.{spec.name} is neither in the file nor named there'
            if where != 'left out':
                expected = 'read-only' if spec.read_only else 'live'
                assert where == expected, f'{node}.{spec.name}: marked {where}, is {expected}'


def test_the_shipped_file_runs_a_stable_loop_at_kpf_star(config):
    """Kpf left out: the compensator starts at Kpf* of the model, and the loop's start is allowed;
    nothing in the file is the paper's number."""
    assert config.node(COMPENSATOR)['Kpf'] == optimal_Kpf(config.model).Kpf
    assert 'Kpf:' not in re.sub(r'#.*', '', CONFIG.read_text())
    assert not config.node(PLANT)['allow_unstable_start']
    assert check_start(*(config.node(n) for n in NODES)) is None


def test_an_unstable_start_is_refused_unless_a_scenario_means_it(config):
    kpf0 = config.with_overrides({COMPENSATOR: {'Kpf': 0.0}})
    refusal = check_start(*(kpf0.node(n) for n in NODES))
    assert refusal and 'unstable' in refusal and 'allow_unstable_start' in refusal, refusal
    with pytest.raises(ConfigError, match='allow_unstable_start'):
        launcher.TestbenchRun(kpf0)          # refused before a process is started
    for case in CASES:                       # Figs. 14 and 15 are unstable on purpose
        cc = case_config(case, config)
        assert cc.node(PLANT)['allow_unstable_start'] == case.unstable_on_purpose, case.name
        assert check_start(*(cc.node(n) for n in NODES)) is None, case.name
        if case.unstable_on_purpose:
            said = cc.with_overrides({PLANT: {'allow_unstable_start': False}})
            assert check_start(*(said.node(n) for n in NODES)), case.name


def test_the_controllers_old_torque_limit_still_reads_with_a_warning(tmp_path):
    text = CONFIG.read_text().replace('torque_reference_limit: 10.0', 'torque_limit: 7.0')
    with pytest.warns(RenamedParameterWarning, match='speed_controller.torque_limit'):
        config = load_config(text=text)
    assert config.node(CONTROLLER)['torque_reference_limit'] == 7.0
    both = CONFIG.read_text().replace('torque_reference_limit: 10.0',
                                      'torque_reference_limit: 10.0\n    torque_limit: 7.0')
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RenamedParameterWarning)
        with pytest.raises(ConfigError, match="both 'torque_limit' and its new name"):
            load_config(text=both)


#: The four nodes, each its own process, as `ros2 run` starts them with the shipped file.
FOUR = ('plant_node', 'gear_torque_observer', 'speed_controller', 'gear_torque_compensator')


def test_ros2_run_of_the_four_nodes_with_the_shipped_file_runs_a_stable_loop(spawn, tmp_path):
    """The nodes as `ros2 run` starts them with config/testbench.yaml alone: the compensator's Kpf
    is Kpf*, ~/start is accepted, and the run ends done without a fault."""
    short = tmp_path / 'short.yaml'                  # the shipped file, a short run
    short.write_text(CONFIG.read_text().replace('duration: 0.3 ', 'duration: 0.02 '))
    procs = [spawn.popen([bin_path(exe), '--ros-args', '--params-file', str(short)])
             for exe in FOUR]
    res = spawn.run([sys.executable, '-c', trigger_script('/plant/start')], timeout=120)
    assert res.stdout.startswith('True running from step 0'), res.stdout + res.stderr
    got = spawn.run([bin_path('backlash-testbench'), 'param', 'get', COMPENSATOR, 'Kpf'],
                    timeout=60)
    assert float(got.stdout.strip()) == pytest.approx(optimal_Kpf(load_config(CONFIG).model).Kpf,
                                                      rel=1e-12), got.stdout + got.stderr
    assert all(p.poll() is None for p in procs)


def test_a_composed_bench_whose_loop_is_unstable_is_refused_by_the_plant(spawn, tmp_path):
    """The check is the plant's too, for nodes the launcher did not start: with Kpf = 0 stated,
    the container's autostart is refused with the reason, and nothing runs."""
    config = load_config(CONFIG).with_overrides({COMPENSATOR: {'Kpf': 0.0},
                                                 PLANT: {'autostart': True}})
    params = write_params_file(config, tmp_path / 'kpf0.yaml')
    proc = spawn.popen([bin_path('testbench_container'), '--ros-args', '--params-file',
                        str(params)])
    wait_for_line(proc.stderr, '~/start refused: the loop as configured is unstable', timeout=120)
    res = spawn.run([sys.executable, '-c', trigger_script('/plant/start')], timeout=120)
    assert res.stdout.startswith('False the loop as configured is unstable (Kpf = 0'), res.stdout
    assert proc.poll() is None


def test_the_socketcan_overlay_makes_a_real_bench_of_the_file():
    """config/socketcan.yaml over the bench profile over the main file (later file wins, as rcl
    reads several --params-file): a CiA 402 bridge on can0 at 1 kHz with no emulated drive, valid
    as a whole."""
    plant = load_config(CONFIG.parent / 'socketcan.yaml').node(PLANT)
    assert plant['backend'] == 'cia402' and plant['can.interface'] == 'socketcan'
    assert plant['control_period'] == 1e-3 and plant['rt_priority'] == 50
    assert plant['can.channel'] == 'can0' and not plant['can.emulate_drive']
