"""Runs recorded to bags, read back with rosbags and the mcap library, and reported (replay:
test_replay.py)."""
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
import yaml
from mcap.reader import make_reader

from backlash_control.core.metrics import run_metrics
from backlash_control.params import PLANT, load_config
from backlash_control.params.scenarios import CASE_NAMES, case_config
from backlash_control.params.wiring import simulate
from backlash_control.ros.interfaces import LOOP
from backlash_control.tools.bag import BagError, read_bag
from backlash_control.tools.bag_repair import repair_bag
from conftest import (
    CONFIG,
    ROOT,
    assert_same_metrics,
    bin_path,
    children_of,
    cmdline,
    isolated_env,
    wait_for_line,
)

EXE = bin_path('backlash-testbench')
REFERENCE = ROOT / 'bags' / 'reference'
LOOP_TOPICS = ('joint_states', 'speed_reference', 'load_torque', 'gear_torque_estimate',
               'torque_reference', 'motor_torque_command')


#: Made once and read by several tests: they run in one pytest-xdist worker (conftest).
SHARED_FIXTURES = ('recorded',)


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """One fig17 run in processes, recorded (shared by the round-trip tests)."""
    env = isolated_env()
    bag = tmp_path_factory.mktemp('rec') / 'fig17'
    res = subprocess.run([EXE, 'run', '--scenario', 'fig17', '--bag-dir', str(bag), '--json'],
                         capture_output=True, text=True, env=env, timeout=240,
                         start_new_session=True)
    assert res.returncode == 0, res.stderr[-3000:]
    return bag, json.loads(res.stdout), res.stderr


def report(*args, env=None):
    return subprocess.run([EXE, 'report', *map(str, args)], capture_output=True, text=True,
                          timeout=120, env=env)


def test_run_reports_its_bag_and_nothing_lost(recorded):
    bag, out, err = recorded
    assert out['bag'] == str(bag)
    for topic in LOOP_TOPICS + ('/clock',):
        c = out['recording'][topic]
        assert c['published'] == c['received'] == c['written'] == 3000, topic
    assert 'MISMATCH' not in err and 'published   3000' in err


def test_bag_is_rosbag2_v9_mcap_with_types_qos_and_configuration(recorded):
    bag, out, _ = recorded
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    topics = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    for name in ['/' + t for t in LOOP_TOPICS] + ['/clock', '/rosout', '/parameter_events',
                                                  '/testbench_status']:
        assert name in topics, name
    js = topics['/joint_states']
    assert js['message_count'] == 3000
    assert js['topic_metadata']['type'] == 'sensor_msgs/msg/JointState'
    assert js['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    qos = js['topic_metadata']['offered_qos_profiles'][0]
    assert qos['reliability'] == 'reliable' and qos['durability'] == 'transient_local'
    custom = meta['custom_data']
    assert 'gear_torque_compensator' in custom['backlash_control.params']
    assert json.loads(custom['backlash_control.run'])['scenario'] == 'fig17'


def test_every_node_s_status_is_in_the_bag(recorded):
    bag, _, _ = recorded
    run = read_bag(bag, topics=['diagnostics'])
    names = {s.name: s for d in run.topics['diagnostics'] for s in d.status}
    assert {'plant: safety', 'gear_torque_observer: gear torque estimate',
            'speed_controller: speed control',
            'gear_torque_compensator: gear torque compensation'} <= set(names), set(names)
    plant = names['plant: safety']
    assert plant.hardware_id.startswith('simulated bench (sim)')
    assert {v.key for v in plant.values} >= {'step', 'steps', 'missing_commands'}
    # what the run waited for before it started: each loop publisher matched to its table's
    # subscribers and the recorder
    from backlash_control.ros.interfaces import LOOP
    from backlash_control.ros.readiness import reported_matches
    reported = {}                # the most each reported (at the end the plant has gone)
    for st in (s for d in run.topics['diagnostics'] for s in d.status):
        for topic, n in reported_matches(st.values).items():
            reported[topic] = max(n, reported.get(topic, 0))
    assert reported == {i.topic: len(i.subscribers) + 1 for i in LOOP if i.subscribers}, reported
    # lockstep: the nodes run on /clock (use_sim_time), so they stamp in simulation time
    observer = [d for d in run.topics['diagnostics']
                if d.status[0].name.startswith('gear_torque_observer')]
    assert observer and all(d.header.stamp.sec < 1000 for d in observer)   # not since 1970
    assert any(d.header.stamp.sec + d.header.stamp.nanosec > 0 for d in observer)


def test_log_time_is_simulation_time(recorded):
    run = read_bag(recorded[0])
    for topic in LOOP_TOPICS + ('clock',):
        times = run.log_times[topic]
        assert times == [k * 100_000 for k in range(3000)], topic
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
              for m in run.topics['joint_states']]
    assert stamps == run.log_times['joint_states']


def test_mcap_library_reads_the_bag(recorded):
    from mcap.reader import make_reader
    bag = recorded[0]
    (mcap_file,) = bag.glob('*.mcap')
    counts = {}
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        for _, channel, _message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert {'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64',
            'rosgraph_msgs/msg/Clock'} <= schemas
    assert all(s.encoding == 'ros2msg' for s in summary.schemas.values())
    for topic in LOOP_TOPICS:
        assert counts['/' + topic] == 3000


def test_report_equals_the_live_run(recorded, tmp_path):
    bag, out, _ = recorded
    plot = tmp_path / 'report.png'
    res = report(bag, '--json', '--plot', plot)
    assert res.returncode == 0, res.stderr
    rep = json.loads(res.stdout)
    assert set(out) >= set(k for k in rep if k not in ('complete',))
    for key in ('scenario', 'steps', 'Kpf', 'gains', 'mode'):
        assert rep[key] == out[key], key
    assert_same_metrics(rep['metrics'], out['metrics'], rel=0)
    assert rep['complete'] is True
    assert plot.read_bytes()[:4] == b'\x89PNG'


def test_a_split_bag_reads_back_as_one_run(recorded, tmp_path):
    """Issue 36: `--max-bag-size` goes on in a new file as rosbag2 does (`<bag>_0.mcap`, ...,
    each finalized as it closes, metadata.yaml listing them); `report` and `bag info` read the
    files as one run, with the unsplit bag's figures."""
    bag, out, _ = recorded
    split = tmp_path / 'split'
    res = subprocess.run([EXE, 'run', '--scenario', 'fig17', '--bag-dir', str(split), '--json',
                          '--max-bag-size', '400000'], capture_output=True, text=True,
                         env=isolated_env(), timeout=240, start_new_session=True)
    assert res.returncode == 0, res.stderr[-3000:]
    files = sorted(p.name for p in split.glob('*.mcap'))
    assert len(files) >= 3 and 'split_0.mcap' in files, files
    meta = yaml.safe_load((split / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['relative_file_paths'] == [f'split_{i}.mcap' for i in range(len(files))]
    assert [f['path'] for f in meta['files']] == meta['relative_file_paths']
    assert sum(f['message_count'] for f in meta['files']) == meta['message_count']
    for path in split.glob('*.mcap'):           # each file whole on its own (a summary)
        with path.open('rb') as f:
            assert make_reader(f).get_summary() is not None, path
    whole, parts = (json.loads(report(b, '--json').stdout) for b in (bag, split))
    assert parts['complete'] is True
    assert_same_metrics(parts['metrics'], whole['metrics'], rel=0)
    info = subprocess.run([EXE, 'bag', 'info', str(split), '--json'], capture_output=True,
                          text=True, timeout=60)
    assert json.loads(info.stdout)['files'] == meta['relative_file_paths']
    assert json.loads(info.stdout)['messages']['joint_states'] == 3000


KILL_A_SPLIT_RECORDER = textwrap.dedent('''
    import os, signal, sys
    from backlash_control.tools.bag import BagRecorder, BagSplit
    rec = BagRecorder(sys.argv[1], {'backlash_control.run': '{"scenario": "test"}'},
                      split=BagSplit(max_bytes=30000))
    rec.add_topic('load_torque', 'std_msgs/msg/Float64')
    for k in range(5000):
        rec.write('load_torque', k * 100000, b'\\x00\\x01\\x00\\x00' + bytes(8))
        rec.checkpoint()
    rec.checkpoint(force=True)
    os.kill(os.getpid(), signal.SIGKILL)
''')


def test_a_split_bag_whose_recorder_was_killed_loses_only_what_it_held(tmp_path):
    """The closed files are whole; the open one keeps what reached the disk; repair rebuilds
    the bag, split as it was, from all of them in order."""
    bag = tmp_path / 'bag'
    res = subprocess.run([sys.executable, '-c', KILL_A_SPLIT_RECORDER, str(bag)])
    assert res.returncode == -signal.SIGKILL
    assert len(list(bag.glob('bag_*.mcap'))) >= 3
    with pytest.raises(BagError, match='bag repair'):
        read_bag(bag)
    assert repair_bag(bag) == {'load_torque': 5000}
    run = read_bag(bag)
    assert [m.data for m in run.topics['load_torque']] == [0.0] * 5000
    assert run.run_info == {'scenario': 'test'} and len(run.files) >= 3
    assert (bag / f'bag_{len(run.files) - 1}.mcap.unfinalized').is_file()


@pytest.mark.parametrize('scenario', CASE_NAMES)
def test_reference_bags_report_the_offline_metrics(scenario, config):
    cc = case_config(scenario, config)
    offline = run_metrics(simulate(cc), cc.node(PLANT))
    # warnings as errors: the shipped bags are what `make reference-bags` writes today (an old
    # parameter name in them printed a Python warning on every documented example)
    res = report(REFERENCE / scenario, '--json', env={**os.environ, 'PYTHONWARNINGS': 'error'})
    assert res.returncode == 0 and 'warning' not in res.stderr.lower(), res.stderr
    assert_same_metrics(json.loads(res.stdout)['metrics'], offline)


def test_an_old_parameter_name_is_one_line(tmp_path):
    """A file (or an old bag's parameters) with a renamed parameter: one line naming it, not
    Python's warning with its file, line and source line."""
    old = tmp_path / 'old.yaml'
    old.write_text(CONFIG.read_text().replace('torque_reference_limit: 10.0',
                                              'torque_limit: 10.0'))
    res = subprocess.run([EXE, 'design', '--params', str(old)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stderr.splitlines() == [
        f'backlash-testbench design: warning: {old}: speed_controller.torque_limit is now called '
        'torque_reference_limit; the old name still reads'], res.stderr


def test_a_bag_recorded_before_the_loop_was_stamped_still_reports(tmp_path):
    """The same run with its scalar loop topics as std_msgs/Float64 (bags of earlier versions)
    reports the same metrics."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    from backlash_control.ros.interfaces import LOOP, scalar_value
    from backlash_control.tools.bag import TYPESTORE
    ref = REFERENCE / 'fig16'
    custom = yaml.safe_load((ref / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']['custom_data']
    scalars = {'/' + i.key: i for i in LOOP if i.scalar is not None}
    Float64 = TYPESTORE.types['std_msgs/msg/Float64']
    old = tmp_path / 'old'
    with Reader(ref) as reader, Writer(old, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for key, value in custom.items():
            w.set_custom_data(key, value)
        out = {}
        for c in reader.connections:
            msgtype = 'std_msgs/msg/Float64' if c.topic in scalars else c.msgtype
            out[c.id] = w.add_connection(c.topic, msgtype, typestore=TYPESTORE,
                                         offered_qos_profiles=c.ext.offered_qos_profiles)
        for c, t, raw in reader.messages():
            if c.topic in scalars:
                value = scalar_value(scalars[c.topic], TYPESTORE.deserialize_cdr(raw, c.msgtype))
                raw = TYPESTORE.serialize_cdr(Float64(data=value), 'std_msgs/msg/Float64')
            w.write(out[c.id], t, raw)
    new, legacy = report(ref, '--json'), report(old, '--json')
    assert legacy.returncode == 0, legacy.stderr
    assert_same_metrics(json.loads(legacy.stdout)['metrics'], json.loads(new.stdout)['metrics'],
                        rel=0)


def _copy(bag, tmp_path, name='copy'):
    dst = tmp_path / name
    shutil.copytree(bag, dst)
    return dst, next(dst.glob('*.mcap'))


def test_truncated_bag_is_rejected(recorded, tmp_path):
    bag, mcap_file = _copy(recorded[0], tmp_path)
    os.truncate(mcap_file, mcap_file.stat().st_size // 2)
    res = report(bag)
    assert res.returncode == 2 and 'truncated or corrupt' in res.stderr
    assert 'Traceback' not in res.stderr


def test_corrupt_bag_is_rejected(recorded, tmp_path):
    bag, mcap_file = _copy(recorded[0], tmp_path)
    data = bytearray(mcap_file.read_bytes())
    data[:8] = b'NOTMCAP!'
    mcap_file.write_bytes(bytes(data))
    res = report(bag)
    assert res.returncode == 2 and str(bag) in res.stderr and 'Traceback' not in res.stderr
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2')
    res = report(bag)
    assert res.returncode == 2 and 'Traceback' not in res.stderr


def test_unfinalized_and_missing_bags_are_rejected(recorded, tmp_path):
    bag, _ = _copy(recorded[0], tmp_path)
    (bag / 'metadata.yaml').unlink()
    res = report(bag)
    assert res.returncode == 2 and 'metadata.yaml' in res.stderr
    res = report(tmp_path / 'nothing')
    assert res.returncode == 2 and 'no such bag' in res.stderr


def test_foreign_bags_are_rejected(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    String = ts.types['std_msgs/msg/String']
    Float64 = ts.types['std_msgs/msg/Float64']
    chatter = tmp_path / 'chatter'
    with Writer(chatter, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection('/chatter', 'std_msgs/msg/String', typestore=ts)
        w.write(c, 1, ts.serialize_cdr(String(data='hello'), 'std_msgs/msg/String'))
    res = report(chatter)
    assert res.returncode == 2 and '/joint_states' in res.stderr and 'missing' in res.stderr
    wrong = tmp_path / 'wrong'
    with Writer(wrong, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic in LOOP_TOPICS:
            c = w.add_connection('/' + topic, 'std_msgs/msg/Float64', typestore=ts)
            w.write(c, 1, ts.serialize_cdr(Float64(data=1.0), 'std_msgs/msg/Float64'))
    res = report(wrong)
    assert res.returncode == 2 and 'has type std_msgs/msg/Float64' in res.stderr


def test_existing_or_unwritable_bag_dir_is_refused_before_the_loop(spawn, tmp_path):
    existing = tmp_path / 'there'
    existing.mkdir()
    t0 = time.monotonic()
    res = spawn.run([EXE, 'run', '--scenario', 'fig13', '--bag-dir', str(existing)], timeout=60)
    assert res.returncode == 2 and 'exists already' in res.stderr
    assert 'all nodes up' not in res.stderr and time.monotonic() - t0 < 30
    locked = tmp_path / 'locked'
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):   # root ignores permission bits: use a read-only path
            target = Path('/proc/backlash_bag')
        else:
            target = locked / 'bag'
        res = spawn.run([EXE, 'run', '--scenario', 'fig13', '--bag-dir', str(target)], timeout=60)
        assert res.returncode == 2 and str(target.parent) in res.stderr
        assert 'all nodes up' not in res.stderr
    finally:
        locked.chmod(0o700)


def _long_params(tmp_path):
    long = tmp_path / 'long.yaml'
    long.write_text(CONFIG.read_text().replace('duration: 0.3 ', 'duration: 30.0 '))
    return long


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_to_the_launcher_leaves_a_valid_bag(spawn, tmp_path, sig):
    bag = tmp_path / 'bag'
    launcher = spawn.popen([EXE, 'run', '--scenario', 'fig16', '--params',
                            str(_long_params(tmp_path)), '--bag-dir', str(bag)])
    wait_for_line(launcher.stderr, 'all nodes up and matched', timeout=90)
    # long enough for some hundred steps even across one lost-datagram stall (Fast DDS recovers
    # a reliable sample at its next heartbeat, up to ~3 s later; seen once in CI)
    time.sleep(4.0)
    nodes = children_of(launcher.pid)
    launcher.send_signal(sig)
    _, err = launcher.communicate(timeout=60)
    assert launcher.returncode == 128 + sig, err
    assert 'Traceback' not in err
    run = read_bag(bag)
    n = len(run.topics['joint_states'])
    assert 100 < n < 300000
    # each topic is a gap-free prefix of the run: its samples are steps 0, 1, 2 ... in order,
    # and (issue 36) every loop topic ends at the same step: the launcher deactivates the bridge
    # first and drains with the nodes still up, so a reader holding samples back for a lost
    # datagram's repair (the writer's next heartbeat) gets them before the nodes stop
    period_ns = round(load_config(CONFIG).control_period * 1e9)
    for topic in ('joint_states', 'motor_torque_command'):
        steps = [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) // period_ns
                 for m in run.topics[topic]]
        assert steps == list(range(len(steps))), topic
    assert {len(run.topics[i.key]) for i in LOOP} == {n}, {i.key: len(run.topics[i.key])
                                                            for i in LOOP}
    assert 'the run was interrupted: the bridge stopped at step' in err
    time.sleep(0.5)
    assert not [p for p in nodes if os.path.exists(f'/proc/{p}')
                and open(f'/proc/{p}/stat').read().split()[2] != 'Z']
    res = report(bag, '--json')
    assert res.returncode == 0 and json.loads(res.stdout)['complete'] is False


def test_kill_9_of_a_node_leaves_a_readable_bag(spawn, tmp_path):
    bag = tmp_path / 'bag'
    launcher = spawn.popen([EXE, 'run', '--scenario', 'fig16', '--params',
                            str(_long_params(tmp_path)), '--bag-dir', str(bag)])
    wait_for_line(launcher.stderr, 'all nodes up and matched', timeout=90)
    # long enough for some hundred steps even across one lost-datagram stall (Fast DDS recovers
    # a reliable sample at its next heartbeat, up to ~3 s later; seen once in CI)
    time.sleep(4.0)
    (victim,) = [p for p in children_of(launcher.pid) if 'gear_torque_observer' in cmdline(p)]
    os.kill(victim, signal.SIGKILL)
    _, err = launcher.communicate(timeout=60)
    assert launcher.returncode != 0
    assert 'node gear_torque_observer was killed by SIGKILL during the run' in err
    assert f'the bag holds the run up to this point: {bag}' in err
    run = read_bag(bag)
    assert len(run.topics['joint_states']) > 100


def test_a_signal_waits_for_the_section_it_arrives_in():
    """SIGTERM inside a bag write ends the command after the write, never inside it."""
    from backlash_control import interrupts
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    interrupts.install()
    done = []
    try:
        with pytest.raises(SystemExit) as exit_:
            with interrupts.atomic():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)                    # the handler has run by now: deferred
                done.append('the rest of the write')
        assert done and exit_.value.code == 128 + signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):     # outside a section: at once
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
