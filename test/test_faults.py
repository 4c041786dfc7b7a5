"""Faults a hostile user found, each over real processes: the watchdog trips whatever the loop
does, nodes die with their launcher, a killed recorder's bag is repaired, runs never hear each
other, and a foreign publisher makes a run fail with one clear line."""
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from backlash_control.tools.bag import BagError, BagRecorder, read_bag
from backlash_control.tools.bag_repair import repair_bag
from conftest import (
    CONFIG,
    ROOT,
    assert_watchdog_bit_in_time,
    bin_path,
    children_of,
    cmdline,
    wait_for_line,
)
from plant_node.realtime import Watchdog
from plant_node.safety import SafetySupervisor

EXE = bin_path('backlash-testbench')
#: A watchdog (periods at 1 kHz) that only the kill trips.
KILL_WATCHDOG_PERIODS = 50
WALL_CLOCK_1KHZ = ['--set', 'plant.backend=sim_realtime', '--set', '*.control_period=0.001',
                   '--set', 'gear_torque_observer.bandwidth=1800.0',
                   '--set', 'plant.rt_priority=50']      # a bridge runs real time (we are root)


# ------------------------------------------------------------------ without processes
def test_watchdog_thread_trips_while_the_loop_stands_still():
    """Nothing calls command() (a loop held up): the thread alone trips on the command age."""
    safety = SafetySupervisor(10.0, 100.0, watchdog_timeout=0.01)
    halted = []
    dog = Watchdog(0.001, safety.check, lambda: halted.append(time.perf_counter()))
    safety.arrived(1.0, time.perf_counter())
    t0 = time.perf_counter()
    dog.start()
    try:
        deadline = t0 + 2.0
        while not halted and time.perf_counter() < deadline:
            time.sleep(0.001)
    finally:
        dog.stop()
    assert halted and safety.fault.startswith('watchdog')
    assert halted[0] - t0 < 0.5            # 10 ms + a period, with room for a loaded machine
    assert safety.command(2.0, (), time.perf_counter()) == 0.0      # latched
    safety.arrived(float('nan'), time.perf_counter())                # a NaN is no sign of life
    safety.reset()
    assert not safety.check(time.perf_counter())                     # disarmed until a command


def test_recorder_counts_messages_of_topics_it_does_not_know(tmp_path):
    rec = BagRecorder(tmp_path / 'bag')
    rec.write('torque_reference', 0, b'\x00\x01\x00\x00' + bytes(8))
    rec.close()
    assert rec.foreign == {'torque_reference': 1}


KILL_MYSELF = textwrap.dedent('''
    import os, signal, sys
    from backlash_control.ros.interfaces import LOOP_QOS
    from backlash_control.tools.bag import BagRecorder
    rec = BagRecorder(sys.argv[1], {'backlash_control.run': '{"scenario": "test"}'})
    rec.add_topic('load_torque', 'std_msgs/msg/Float64', [LOOP_QOS.to_rosbags()])
    for k in range(5000):
        rec.write('load_torque', k * 100000, b'\\x00\\x01\\x00\\x00' + bytes(8))
    rec.checkpoint(force=True)
    for k in range(5000, 5100):              # in memory only: lost with the writer
        rec.write('load_torque', k * 100000, b'\\x00\\x01\\x00\\x00' + bytes(8))
    os.kill(os.getpid(), signal.SIGKILL)
''')


def test_a_bag_whose_writer_was_killed_is_repaired(tmp_path):
    bag = tmp_path / 'bag'
    res = subprocess.run([sys.executable, '-c', KILL_MYSELF, str(bag)], capture_output=True)
    assert res.returncode == -signal.SIGKILL
    with pytest.raises(BagError, match='bag repair'):
        read_bag(bag)
    assert repair_bag(bag)['load_torque'] == 5000
    run = read_bag(bag)
    assert len(run.topics['load_torque']) == 5000 and run.run_info == {'scenario': 'test'}
    assert (bag / 'bag.mcap.unfinalized').is_file()           # the damaged file is kept
    with pytest.raises(BagError, match='nothing to repair'):
        repair_bag(bag)


def test_a_finalized_bag_cut_short_is_repaired_and_random_bytes_are_not(tmp_path):
    """Issue 25 item 9: repair refused a truncated bag that still had its metadata.yaml, and
    said "repaired" (exit 0, the file renamed) for random bytes."""
    import shutil
    bag = tmp_path / 'fig16'
    shutil.copytree(ROOT / 'bags' / 'reference' / 'fig16', bag)
    whole = read_bag(bag)
    mcap = bag / 'fig16.mcap'
    with mcap.open('r+b') as f:
        f.truncate(mcap.stat().st_size // 2)
    with pytest.raises(BagError, match='truncated or corrupt'):
        read_bag(bag)
    counts = repair_bag(bag)
    run = read_bag(bag)
    n = len(run.topics['joint_states'])
    assert counts['joint_states'] == n and 0 < n < len(whole.topics['joint_states'])
    assert run.params_yaml == whole.params_yaml                 # its configuration kept
    assert (bag / 'fig16.mcap.unfinalized').is_file() and (bag / 'metadata.yaml.damaged').is_file()
    noise = tmp_path / 'noise'
    noise.mkdir()
    (noise / 'noise.mcap').write_bytes(np.random.default_rng(1).bytes(2000))
    with pytest.raises(BagError, match='not an MCAP file.*left as it is'):
        repair_bag(noise)
    assert [f.name for f in noise.iterdir()] == ['noise.mcap']


# ------------------------------------------------------------------ over processes
def test_kill_9_of_the_compensator_trips_the_watchdog_every_time(spawn, tmp_path):
    """The hostile user's run, twice: fig17 on the wall clock at 1 kHz, the compensator killed,
    the bridge at a real-time priority and then as any process. Each try trips at the watchdog's
    first check past the limit, applies zero torque from the fault on, keeps publishing, and the
    launcher names the killed node (the wall-clock latency is `make faults`' figure: twenty tries
    held to 10 ms + one period + 5 ms)."""
    for attempt, priority in enumerate((50, 0)):
        bag = tmp_path / f'bag{attempt}'
        launcher = spawn.popen([EXE, 'run', '--scenario', 'fig17', *WALL_CLOCK_1KHZ,
                                '--set', f'plant.rt_priority={priority}',
                                '--set', 'plant.scenario.duration=5.0',
                                '--set', f'plant.watchdog_periods={KILL_WATCHDOG_PERIODS}',
                                '--bag-dir', str(bag)])
        # killed while it commands the drive (one killed before its first command is the
        # first-command timeout's case: test_safety)
        said = wait_for_line(launcher.stderr, 'the loop is closed', timeout=90)
        t_closed = time.monotonic()
        time.sleep(1.0 + 0.3 * attempt)
        victims = [p for p in children_of(launcher.pid) if 'gear_torque_compensator' in cmdline(p)]
        if not victims:         # the run is over already: say how
            _, err = launcher.communicate(timeout=60)
            pytest.fail(f'no compensator left to kill {time.monotonic() - t_closed:.1f} s after '
                        f'{said!r}; exit {launcher.returncode}:\n{err[-3000:]}')
        (victim,) = victims
        os.kill(victim, signal.SIGKILL)
        _, err = launcher.communicate(timeout=60)
        assert launcher.returncode != 0
        assert 'node gear_torque_compensator was killed by SIGKILL during the run' in err, err
        assert 'the bridge tripped at step' in err and 'watchdog' in err, err[-2000:]
        run = read_bag(bag, topics=['joint_states', 'diagnostics'])
        faulted = [s for d in run.topics['diagnostics'] for s in d.status if s.level == 2]
        steps = [v.value for s in faulted for v in s.values if v.key == 'fault_step']
        fault_step = int(next(v for v in steps if v != 'None'))  # the first zero-torque period
        assert_watchdog_bit_in_time(faulted[0].message, limit_ms=KILL_WATCHDOG_PERIODS * 1.0)
        applied = np.array([m.effort[0] for m in run.topics['joint_states']])
        assert np.any(applied[:fault_step] != 0.0)              # it tripped after commanding
        assert np.all(applied[fault_step + 1:] == 0.0)
        assert len(applied) > fault_step + 20                   # and it kept publishing after


def test_kill_9_of_the_launcher_takes_its_nodes_and_leaves_a_repairable_bag(spawn, tmp_path):
    bag = tmp_path / 'bag'
    args = [EXE, 'run', '--scenario', 'fig16', '--set', 'plant.scenario.duration=30.0']
    launcher = spawn.popen(args + ['--bag-dir', str(bag)])
    wait_for_line(launcher.stderr, 'the loop is closed', timeout=90)
    # steps on disk: the recorder has closed two chunks since (one checkpoint every 0.5 s)
    (mcap,) = bag.glob('*.mcap')
    sizes = {mcap.stat().st_size}
    deadline = time.monotonic() + 60
    while len(sizes) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
        sizes.add(mcap.stat().st_size)
    assert len(sizes) == 3, 'the recorder wrote nothing for 60 s'
    nodes = children_of(launcher.pid)
    assert len(nodes) == 4
    os.kill(launcher.pid, signal.SIGKILL)
    launcher.wait(10)
    deadline = time.monotonic() + 15
    while any(os.path.exists(f'/proc/{p}') and cmdline(p) for p in nodes) \
            and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in nodes if os.path.exists(f'/proc/{p}') and cmdline(p)]
    res = spawn.run([EXE, 'report', str(bag)], timeout=60)
    assert res.returncode == 2 and 'bag repair' in res.stderr
    res = spawn.run([EXE, 'bag', 'repair', str(bag)], timeout=60)
    assert res.returncode == 0, res.stderr
    res = spawn.run([EXE, 'report', str(bag), '--json'], timeout=60)
    assert res.returncode == 0, res.stderr
    assert 'incomplete run' in res.stderr
    # the next run on the same domain is not disturbed by anything the killed one left
    res = spawn.run(args[:4] + ['--composed', '--no-record'], timeout=240)
    assert res.returncode == 0, res.stderr[-3000:]


def test_two_runs_on_one_domain_never_mix(spawn):
    """A second run on a domain a run holds is refused; the first goes on (it is still running
    when it is interrupted afterwards, and ends as an interrupted run does)."""
    first = spawn.popen([EXE, 'run', '--scenario', 'fig16', '--composed', '--no-record',
                         '--set', 'plant.scenario.duration=30.0'])   # runs until interrupted
    wait_for_line(first.stderr, 'ROS_DOMAIN_ID=', timeout=60)
    res = spawn.run([EXE, 'run', '--scenario', 'fig16', '--composed', '--no-record'], timeout=120)
    assert res.returncode == 2
    assert 'is taken by another backlash-testbench run' in res.stderr
    assert 'Traceback' not in res.stderr
    assert first.poll() is None, first.stderr.read()[-2000:]
    first.send_signal(signal.SIGINT)
    _, err = first.communicate(timeout=120)
    assert first.returncode == 128 + signal.SIGINT, err[-2000:]
    assert 'Traceback' not in err


def test_without_a_domain_concurrent_runs_take_different_ones(spawn):
    env = {k: v for k, v in spawn.env.items() if k != 'ROS_DOMAIN_ID'}
    runs = [subprocess.Popen([EXE, 'run', '--scenario', 'fig16', '--composed', '--no-record'],
                             env=env, cwd=spawn.cwd, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
            for _ in range(2)]
    spawn.procs.extend(runs)
    domains = []
    for p in runs:
        _, err = p.communicate(timeout=180)
        assert p.returncode == 0, err[-2000:]
        domains.append(err.split('ROS_DOMAIN_ID=')[1].split()[0])
    assert domains[0] != domains[1]


def test_a_foreign_publisher_is_refused_with_one_line(spawn):
    """A plant left running on the domain (not a run of ours, so it holds no claim)."""
    spawn.popen([bin_path('plant_node'), '--ros-args', '--params-file', str(CONFIG)])
    up = spawn.run([EXE, 'param', 'get', 'plant', 'backend'], timeout=60)   # it is up: answers
    assert up.returncode == 0, up.stderr
    res = spawn.run([EXE, 'run', '--scenario', 'fig16', '--no-record'], timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert 'another publisher on ROS_DOMAIN_ID=' in res.stderr and '/plant' in res.stderr
    assert 'Traceback' not in res.stderr


def test_pairing_is_by_sample_whatever_arrives():
    """Item 12: pairs by stamp; strangers, duplicates and late messages are reported, and the
    pairing of every later step is untouched."""
    from backlash_control.ros.pairing import Pairing
    done, said = [], []
    p = Pairing(('reference', 'estimate'), lambda k, **v: done.append((k, v['reference'],
                                                                       v['estimate'])),
                                                                       said.append)
    p.put('estimate', 0, 'e0')
    p.put('reference', 0, 'r0')
    p.put('reference', 5, 'stranger')          # a sample that never comes
    p.put('reference', 10, 'r10')
    p.put('reference', 10, 'r10 again')        # a duplicate: the first counts
    p.put('estimate', 10, 'e10')
    p.put('estimate', 0, 'late')               # after its step was done
    p.put('reference', 20, 'r20')
    p.put('estimate', 20, 'e20')
    assert done == [(0, 'r0', 'e0'), (10, 'r10', 'e10'), (20, 'r20', 'e20')]
    assert p.mismatches == 3 and len(said) == 3
    assert 'a second reference' in said[0] and 'never got estimate' in said[1]
    assert 'after that step was done' in said[2]
    assert p.pending() == {'reference': 0, 'estimate': 0}


def test_scalar_signals_read_new_and_old_messages_and_name_a_bad_one():
    from types import SimpleNamespace as NS

    from backlash_control.ros.interfaces import TORQUE_REFERENCE, scalar_value
    assert scalar_value(TORQUE_REFERENCE, NS(name=['motor'], effort=[1.5], velocity=[])) == 1.5
    assert scalar_value(TORQUE_REFERENCE, NS(data=2.5)) == 2.5      # a bag of Float64 scalars
    for bad in (NS(name=['gear'], effort=[1.0]), NS(name=['motor'], effort=[]),
                NS(name=['motor', 'gear'], effort=[1.0, 2.0])):
        with pytest.raises(ValueError, match="torque_reference: expected joint \\['motor'\\]"):
            scalar_value(TORQUE_REFERENCE, bad)


FEED_COMPENSATOR = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from sensor_msgs.msg import JointState
    from backlash_control.ros.block_node import ros_time
    from backlash_control.ros.executable import make_executor
    from backlash_control.ros.interfaces import (GEAR_TORQUE_ESTIMATE, LOOP_QOS,
        MOTOR_TORQUE_COMMAND, TORQUE_REFERENCE, scalar_message, scalar_value, stamp_ns)
    from backlash_control.ros.seal import Sealer, run_key
    sealer = Sealer(run_key(''))     # the run's own observer and PID (by hand)
    def sealed(iface, value, k):
        msg = scalar_message(iface, value, ros_time(k * 100_000))
        sealer.seal(iface.key, msg)
        return msg
    rclpy.init()
    node = rclpy.create_node('feed_compensator')
    ref = node.create_publisher(JointState, TORQUE_REFERENCE.topic, LOOP_QOS.to_rclpy())
    est = node.create_publisher(JointState, GEAR_TORQUE_ESTIMATE.topic, LOOP_QOS.to_rclpy())
    got = []
    node.create_subscription(JointState, MOTOR_TORQUE_COMMAND.topic, lambda m: got.append(
        (stamp_ns(m), scalar_value(MOTOR_TORQUE_COMMAND, m))), LOOP_QOS.to_rclpy())
    ex = make_executor()
    ex.add_node(node)
    def spin(s):
        end = time.monotonic() + s
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
    while ref.get_subscription_count() < 1 or est.get_subscription_count() < 1:
        spin(0.05)
    spin(0.5)
    for k in range(11):
        ref.publish(sealed(TORQUE_REFERENCE, 1.0 + k, k))
        if k != 4:      # the reference of sample 4 never gets its estimate
            est.publish(sealed(GEAR_TORQUE_ESTIMATE, 0.1 * k, k))
        spin(0.02)
    end = time.monotonic() + 30
    while len(got) < 10 and time.monotonic() < end:
        spin(0.05)
    spin(0.3)
    print(json.dumps(got), flush=True)
''')


def test_an_unpaired_torque_reference_shifts_nothing(spawn, config, tmp_path):
    """Item 12 over DDS: the compensator pairs by stamp, says so once, and every command is the
    compensation of its own sample's pair."""
    import json

    from backlash_control.params import COMPENSATOR
    from backlash_control.params.wiring import build_compensator
    kpf = tmp_path / 'kpf.yaml'
    kpf.write_text('gear_torque_compensator:\n  ros__parameters:\n    Kpf: 0.8\n')
    node = spawn.popen([bin_path('gear_torque_compensator'), '--ros-args', '--params-file',
                        str(CONFIG), '--params-file', str(kpf)])
    res = spawn.run([sys.executable, '-c', FEED_COMPENSATOR], timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    got = [tuple(x) for x in json.loads(res.stdout.strip().splitlines()[-1])]
    comp = build_compensator({**config.node(COMPENSATOR), 'Kpf': 0.8})
    assert got == [(k * 100_000, comp.update(1.0 + k, 0.1 * k)) for k in range(11) if k != 4]
    node.send_signal(signal.SIGINT)
    err = node.communicate(timeout=30)[1]
    assert ('unpaired input: reference for the sample at 0.000400000 s never got estimate'
            in err), err


def test_a_wall_clock_bridge_adds_its_command_delay_to_the_live_check(spawn, tmp_path):
    """Item 10: Fig. 17's Kpf = 0.5 at 1 kHz with the zoh observer is stable in lockstep (spectral
    radius 0.979) but not with the bridge's one period of command delay (1.015): against a
    sim_realtime plant the compensator refuses it and says why."""
    rate = tmp_path / '1khz.yaml'
    rate.write_text('/**:\n  ros__parameters:\n    control_period: 0.001\n'
                    'plant:\n  ros__parameters:\n    backend: sim_realtime\n'
                    'gear_torque_observer:\n  ros__parameters:\n    bandwidth: 1885.0\n'
                    '    discretization: zoh\n')
    for exe in ('plant_node', 'gear_torque_observer', 'speed_controller',
                'gear_torque_compensator'):
        spawn.popen([bin_path(exe), '--ros-args', '--params-file', str(CONFIG),
                     '--params-file', str(rate)])
    # once the plant's services are up for us they are for the compensator's view too (polled
    # every 50 ms); the margin covers a loaded machine
    res = spawn.run([EXE, 'param', 'get', 'plant', 'backend'], timeout=60)
    assert res.returncode == 0 and 'sim_realtime' in res.stdout, res.stderr
    time.sleep(2.0)
    res = spawn.run([EXE, 'param', 'set', 'gear_torque_compensator', 'Kpf', '0.5'], timeout=60)
    assert res.returncode == 1 and 'command delay 1' in res.stdout, res.stdout + res.stderr


# ------------------------------------------------------------------ hostile values
def test_a_huge_finite_input_is_rejected_and_leaves_every_block_finite(config):
    from backlash_control.errors import InputError
    from backlash_control.params import COMPENSATOR, CONTROLLER, OBSERVER
    from backlash_control.params.wiring import build_compensator, build_controller, build_observer
    observer = build_observer(config.node(OBSERVER))
    pid, _ = build_controller(config.node(CONTROLLER))
    compensator = build_compensator(config.node(COMPENSATOR))
    observer.step(10.0, 0.5)
    before = observer.estimate
    for call in (lambda: observer.step(1e308, 0.5), lambda: observer.step(10.0, -1e308),
                 lambda: pid.update(100.0, 1e308), lambda: compensator.update(1e308, 0.0)):
        with pytest.raises(InputError, match='beyond the input bound'):
            call()
    assert observer.estimate == before
    assert np.isfinite(observer.step(10.0, 0.5)) and np.isfinite(pid.update(100.0, 10.0))
    assert np.isfinite(compensator.update(1.0, 0.5))


def test_absurd_models_are_refused_by_name_and_a_diverging_run_says_so(config):
    from backlash_control.errors import ConfigError, SimulationError
    from backlash_control.params import PLANT
    from backlash_control.params.scenarios import case_config
    from backlash_control.params.wiring import simulate
    with pytest.raises(ConfigError, match=r'plant\.model\.J_gear: 1e-300 is outside'):
        config.with_overrides({PLANT: {'model.J_gear': 1e-300}})
    with pytest.raises(ConfigError, match=r'plant\.model\.K_gear: 1e\+300 is outside'):
        config.with_overrides({PLANT: {'model.K_gear': 1e300}})
    stiff = case_config('fig14', config.with_overrides({PLANT: {'model.K_gear': 1.0e9}}))
    with pytest.raises(SimulationError, match='diverged at t = .* substeps'):
        simulate(stiff)


def test_nodes_refuse_unknown_parameters_and_unreadable_files(spawn, tmp_path):
    typo = tmp_path / 'typo.yaml'
    typo.write_text('gear_torque_compensator:\n  ros__parameters:\n    Kpff: 0.5\n')
    res = spawn.run([bin_path('gear_torque_compensator'), '--ros-args', '--params-file',
                     str(CONFIG), '--params-file', str(typo)], timeout=60)
    assert res.returncode == 2 and "'Kpff' (did you mean 'Kpf'?)" in res.stderr, res.stderr
    res = spawn.run([bin_path('gear_torque_observer'), '--ros-args', '--params-file',
                     str(tmp_path / 'missing.yaml')], timeout=60)
    assert res.returncode == 2 and 'gear_torque_observer: error:' in res.stderr
    assert 'Traceback' not in res.stderr
    late = spawn.run([EXE, 'run', '--scenario', 'fig16', '--no-record',
                      '--retune', '5.0:gear_torque_compensator.Kpf=0.5'], timeout=60)
    assert late.returncode == 2 and 'it would never happen' in late.stderr
    assert 'all nodes up' not in late.stderr


def test_bad_input_to_the_tools_is_one_line_and_exit_2(tmp_path):
    """The probe's tracebacks (item 13), each now one clear line naming the thing."""
    import shutil

    from conftest import ROOT

    def tool(*args):
        res = subprocess.run([EXE, *args], capture_output=True, text=True, cwd=tmp_path,
                             timeout=120)
        assert res.returncode == 2 and 'Traceback' not in res.stderr, res.stderr[-2000:]
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr
        return res.stderr
    noise = tmp_path / 'noise.yaml'
    noise.write_bytes(bytes(range(128, 256)) * 3)
    assert 'not UTF-8 text' in tool('simulate', '--params', str(noise))
    assert 'outside the bag' in tool('replay', str(ROOT / 'bags/reference/fig13'),
                                     '--start-offset', '100')
    assert 'cannot write the plot' in tool('design', '--plot', '/proc/no/good')
    a_file = tmp_path / 'afile'
    a_file.write_text('')
    with pytest.raises(BagError, match='not a folder'):
        BagRecorder(a_file / 'bag')
    bag = tmp_path / 'copy'
    shutil.copytree(ROOT / 'bags/reference/fig13', bag)
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information:\n  version: [\n  ::\n')
    assert 'cannot read the bag' in tool('report', str(bag))
    res = subprocess.run([EXE, 'design', '--plot', str(tmp_path / 'good')], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0 and f'wrote {tmp_path / "good.png"}' in res.stderr
    assert (tmp_path / 'good.png').is_file()


def test_a_run_leaves_no_folder_behind_unless_asked_or_failed(ros_env, tmp_path):
    """Issue 25 item 6: every unrecorded run left /tmp/backlash_run_* (78 had piled up)."""
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    env = {**ros_env, 'TMPDIR': str(tmp)}
    short = ['run', '--scenario', 'fig16', '--no-record', '--set', 'plant.scenario.duration=0.02']

    def run(*args):
        return subprocess.run([EXE, *short, *args], env=env, cwd=tmp_path, capture_output=True,
                              text=True, timeout=180, start_new_session=True)

    def folders():
        return sorted(tmp.glob('backlash_run_*'))

    res = run('--composed')
    assert res.returncode == 0, res.stderr[-2000:]
    assert folders() == []
    res = run('--composed', '--keep-logs')
    assert res.returncode == 0, res.stderr[-2000:]
    (kept,) = folders()
    assert f"the nodes' logs: {kept}" in res.stderr and (kept / 'params.yaml').is_file()
    # a node that cannot start (a CAN channel that is not there): its log is kept and named
    res = run('--set', 'plant.backend=cia402', '--set', 'plant.can.emulate_drive=false',
              '--set', 'plant.can.interface=socketcan', '--set', 'plant.can.channel=nosuchcan0')
    assert res.returncode == 2 and 'nosuchcan0' in res.stderr, res.stderr[-2000:]
    failed = [f for f in folders() if f != kept]
    assert len(failed) == 1 and f"the nodes' logs are kept in {failed[0]}" in res.stderr
    assert 'nosuchcan0' in (failed[0] / 'plant.log').read_text()


WAIT_FOR_NODES = textwrap.dedent('''
    import sys, time
    import rclpy
    rclpy.init()
    node = rclpy.create_node('wait_for_nodes')
    wanted = set(sys.argv[1:])
    deadline = time.monotonic() + 60
    while not wanted <= set(node.get_node_names()) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    print('up' if wanted <= set(node.get_node_names()) else 'missing', flush=True)
''')


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_a_lone_node_stops_on_a_signal_without_a_fatal_or_a_stack(spawn, sig):
    """Issue 25 item 8: a plain SIGTERM of a node started by hand, alone, printed FATAL and a
    stack (the signal handler shut the context down inside the timer callback that polls for its
    peers, which went on against it)."""
    from backlash_control.ros.interfaces import NODE_TABLE
    for e in NODE_TABLE:
        p = spawn.popen([bin_path(e.executable), '--ros-args', '--params-file', str(CONFIG)])
        res = spawn.run([sys.executable, '-c', WAIT_FOR_NODES, e.name], timeout=90)
        assert res.stdout.strip() == 'up', res.stderr[-2000:]
        p.send_signal(sig)
        out, err = p.communicate(timeout=30)
        assert p.returncode == 0, (e.name, err[-2000:])
        for bad in ('FATAL', 'Traceback', 'Exception', 'interrupted'):
            assert bad not in out + err, (e.name, out[-2000:] + err[-2000:])


def test_joint_states_whose_arrays_disagree_with_their_names_are_refused():
    from types import SimpleNamespace as NS

    from backlash_control.ros.interfaces import MAX_JOINTS, joint_sample
    good = NS(name=['motor', 'gear', 'load'], position=[0.0] * 3, velocity=[1.0, 2.0, 3.0],
              effort=[4.0, 5.0, 6.0])
    assert joint_sample(good) == (1.0, 4.0)
    assert joint_sample(NS(**{**vars(good), 'position': []})) == (1.0, 4.0)  # empty: not given
    for bad, words in (({'velocity': [1.0]}, '3 names but 1 velocity values'),
                       ({'effort': [0.0] * 10 ** 6}, '3 names but 1000000 effort values'),
                       ({'name': ['motor'] * 3}, '3 names, 1 distinct'),
                       ({'name': [f'j{i}' for i in range(MAX_JOINTS + 1)]}, 'at most 16'),
                       ({'name': ['gear', 'load', 'x']}, "no velocity and effort of joint")):
        with pytest.raises(ValueError, match=words):
            joint_sample(NS(**{**vars(good), **bad}))


FLOOD = textwrap.dedent('''
    import sys, time
    import rclpy
    from sensor_msgs.msg import JointState
    from backlash_control.ros.block_node import ros_time
    from backlash_control.ros.interfaces import JOINT_STATES, LOOP_QOS
    from backlash_control.ros.seal import Sealer, run_key
    sealer = Sealer(run_key(''))     # the run's own plant (by hand), gone wrong
    rclpy.init()
    node = rclpy.create_node('flood')
    pub = node.create_publisher(JointState, JOINT_STATES.topic, LOOP_QOS.to_rclpy())
    while pub.get_subscription_count() < 1:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)
    for k in range(500):     # three names, one velocity
        m = JointState(name=['motor', 'gear', 'load'], velocity=[1.0], effort=[0.0, 0.0, 0.0])
        m.header.stamp = ros_time(k * 100_000)
        sealer.seal(JOINT_STATES.key, m)
        pub.publish(m)
    time.sleep(2.0)
''')


def test_500_malformed_inputs_give_a_few_lines_with_a_count(spawn):
    """Issue 25 item 9: each bogus input was one ERROR line (500 for 500)."""
    observer = spawn.popen([bin_path('gear_torque_observer'), '--ros-args', '--params-file',
                            str(CONFIG)])
    res = spawn.run([sys.executable, '-c', FLOOD], timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    observer.send_signal(signal.SIGINT)
    _, err = observer.communicate(timeout=30)
    lines = [x for x in err.splitlines() if 'malformed joint_states' in x]
    assert 1 <= len(lines) <= 5, err[-3000:]
    assert '3 names but 1 velocity values' in lines[0] and 'dropped so far' in lines[0]


@pytest.fixture
def small_disk(tmp_path):
    """A 200 KB tmpfs (root only: mount)."""
    mnt = tmp_path / 'small'
    mnt.mkdir()
    res = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=200k', 'tmpfs', str(mnt)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f'cannot mount a small tmpfs here: {res.stderr.strip()}')
    yield mnt
    subprocess.run(['umount', '-l', str(mnt)], check=False)


def test_a_full_disk_is_one_line_and_leaves_a_repairable_bag(spawn, small_disk):
    """Issue 25 item 4: --bag-dir on a 200 KB tmpfs gave two chained tracebacks and exit 1."""
    bag = small_disk / 'bag'
    res = spawn.run([EXE, 'run', '--scenario', 'fig16', '--composed', '--bag-dir', str(bag)],
                    timeout=180)
    assert res.returncode == 2, res.stderr[-3000:]
    assert 'Traceback' not in res.stderr, res.stderr[-3000:]
    (line,) = [x for x in res.stderr.splitlines() if 'cannot write the bag' in x]
    assert 'No space left on device' in line and f'bag repair {bag}' in line
    with pytest.raises(BagError, match='bag repair'):
        read_bag(bag)
    subprocess.run(['mount', '-o', 'remount,size=20m', str(small_disk)], check=True)
    counts = repair_bag(bag)        # what reached the disk before it was full (the cut falls
    assert sum(counts.values()) > 0  # anywhere in a record: one failed CI run cut a header)
    assert {t: len(m) for t, m in read_bag(bag).topics.items()} == counts
