"""Replay accounts for what it sent; lockstep replay and what-if reproduce a recorded block bit for
bit. Real processes over DDS: the package's own observer, controller and compensator nodes."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from backlash_control.ros.executable import SHUTDOWN_GRACE_S
from backlash_control.tools.bag import read_bag
from backlash_control.tools.replay import SubscriberSeen, TopicAccount
from conftest import ROOT, assert_json_keys, bin_path, topic_values, wait_for_line

EXE = bin_path('backlash-testbench')
BAG = ROOT / 'bags' / 'reference' / 'fig16'

#: The README's subscriber: reliable, transient-local, depth 10,000, counting the estimates.
COLLECT = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from sensor_msgs.msg import JointState
    from backlash_control.ros.executable import make_executor
    from backlash_control.ros.interfaces import QosSpec
    n, out = int(sys.argv[1]), sys.argv[2]
    rclpy.init()
    node = rclpy.create_node('collect_estimates')
    got = []
    sub = node.create_subscription(JointState, 'gear_torque_estimate',
                                   lambda m: got.append(m.effort[0]),
                                   QosSpec(transient_local=True, depth=10000).to_rclpy())
    ex = make_executor()
    ex.add_node(node)
    while sub.get_publisher_count() < 1:
        ex.spin_once(timeout_sec=0.05)
    print('ready', flush=True)
    deadline = time.monotonic() + float(sys.argv[3])
    while len(got) < n and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    json.dump(got, open(out, 'w'))
''')


@pytest.fixture(scope='module')
def recorded():
    run = read_bag(BAG)
    return run, len(run.topics['joint_states'])


def _observer_and_collector(spawn, tmp_path, recorded, wait_s=120):
    run, n = recorded
    params = tmp_path / 'params.yaml'
    params.write_text(run.params_yaml)
    observer = spawn.popen([bin_path('gear_torque_observer'), '--ros-args', '--params-file',
                            str(params)])
    out = tmp_path / 'estimates.json'
    collector = spawn.popen([sys.executable, '-c', COLLECT, str(n), str(out), str(wait_s)])
    wait_for_line(collector.stdout, 'ready', timeout=60)
    return observer, collector, out


# ------------------------------------------------------------------ the account, without DDS
def test_the_account_names_who_missed_what():
    a = TopicAccount('/joint_states', to_publish=3000, published=3000)
    a.subscribers[b'1'] = SubscriberSeen('/gear_torque_observer', True, joined=0, left=1200)
    a.subscribers[b'2'] = SubscriberSeen('/late', True, joined=40)
    a.subscribers[b'3'] = SubscriberSeen('/viewer', False, joined=500)
    losses = a.losses()
    assert any('/gear_torque_observer left after about 1200 of 3000' in x
               and 'missed at least 1800' in x for x in losses)
    assert any('/late subscribed after about 40' in x for x in losses)
    assert not any('/viewer' in x for x in losses)          # best effort: not accounted
    assert 'best effort, not accounted: /viewer' in a.summary()
    a = TopicAccount('/joint_states', to_publish=3000, published=2000, acknowledged=False,
                     unacknowledged_by=['/gear_torque_observer'])
    assert len(a.losses()) == 2
    assert 'nobody subscribed within --wait 5 s' in TopicAccount('/x', 3, 3,
                                                                 waited_s=5).losses()[0]
    assert TopicAccount('/x', 3, 3).losses() == []          # nobody asked for: a warning only
    gone = TopicAccount('/joint_states', 3000, 3000)
    gone.subscribers[b'1'] = SubscriberSeen('/gear_torque_observer', True, joined=0, left=3000)
    assert 'left before the replay could confirm' in gone.losses()[0]
    ok = TopicAccount('/joint_states', 3000, 3000, acknowledged=True)
    ok.subscribers[b'1'] = SubscriberSeen('/gear_torque_observer', True, joined=0)
    assert ok.losses() == [] and 'every one acknowledged by /gear_torque_observer' in ok.summary()


def test_a_replay_reads_its_bag_a_pass_at_a_time():
    """A replay holds no list of the bag's messages (an hour's bag is 21 million): each pass
    reads the bag again, in log-time order, from the offset on, the counts known before."""
    from rosbags.rosbag2 import Reader

    from backlash_control.tools.bag import BagError
    from backlash_control.tools.bag_stream import Recording, recording
    with Reader(BAG) as reader:
        listed = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()
                  if c.topic in ('/joint_states', '/clock')]
        start = reader.start_time
    rec = recording(BAG, {'/joint_states', '/clock'})
    assert isinstance(rec, Recording) and len(rec) == len(listed)
    assert list(rec) == listed and list(rec) == listed          # a second pass, the same
    assert rec.span_s == pytest.approx((listed[-1][1] - listed[0][1]) * 1e-9)
    offset = listed[len(listed) // 2][1] - start
    later = recording(BAG, {'/joint_states'}, start_offset_ns=offset)
    expected = [m for m in listed if m[0] == '/joint_states' and m[1] - start >= offset]
    assert later.counts == {'/joint_states': len(expected)} and list(later) == expected
    with pytest.raises(BagError, match='outside the bag'):
        recording(BAG, None, start_offset_ns=10**12)
    with pytest.raises(BagError, match='no topic /nope'):
        recording(BAG, {'/nope'})


# ------------------------------------------------------------------ paced replay over DDS
@pytest.mark.parametrize('rate', [1, 10])
def test_the_readme_replay_loses_nothing(spawn, tmp_path, recorded, rate):
    """The README example at 1x and 10x: every estimate arrives (the observer holds the replay
    back instead of losing joint states), in order, equal to the recorded ones."""
    run, n = recorded
    observer, collector, out = _observer_and_collector(spawn, tmp_path, recorded)
    res = spawn.run([EXE, 'replay', str(BAG), '--topics', 'joint_states', '--wait', '30',
                     '--rate', str(rate), '--json'], timeout=180)
    assert res.returncode == 0, res.stderr
    assert f'/joint_states: {n} published, every one acknowledged by /gear_torque_observer' \
        in res.stderr, res.stderr
    assert 'LOST' not in res.stderr
    account = json.loads(res.stdout)               # the same account, as data
    assert_json_keys('replay', account)
    (topic,) = account['topics'].values()
    assert (topic['published'], topic['acknowledged'], account['losses']) == (n, True, [])
    assert '/gear_torque_observer' in [s['name'] for s in topic['subscribers'] if s['reliable']]
    collector.wait(timeout=150)
    assert json.loads(out.read_text()) == topic_values(run, 'gear_torque_estimate')
    assert observer.poll() is None


def test_a_subscriber_that_stops_taking_is_named_and_the_replay_fails(spawn, tmp_path, recorded):
    """An observer frozen (SIGSTOP) a second into a 3 s replay acknowledges nothing more: the
    replay names it and exits 1; with --allow-loss (and nobody answering discovery any more) it
    exits 0 and still lists the loss."""
    observer, collector, out = _observer_and_collector(spawn, tmp_path, recorded)
    args = [EXE, 'replay', str(BAG), '--topics', 'joint_states', '--wait', '30', '--ack-timeout',
            '3']
    replay = spawn.popen(args + ['--rate', '0.1'])
    wait_for_line(replay.stderr, 'replaying 3000 messages', timeout=60)
    time.sleep(1.0)          # about a third of the replay
    os.kill(observer.pid, signal.SIGSTOP)
    try:
        _, err = replay.communicate(timeout=120)
        assert replay.returncode == 1, err
        assert 'LOST: /joint_states: not acknowledged in time by /gear_torque_observer' \
            in err, err
        assert '--allow-loss accepts that' in err
        res = spawn.run(args + ['--wait', '3', '--allow-loss'], timeout=120)
        assert res.returncode == 0 and 'LOST: /joint_states' in res.stderr, res.stderr
    finally:
        os.kill(observer.pid, signal.SIGCONT)


def test_a_subscriber_that_leaves_is_named_with_what_it_missed(spawn, tmp_path, recorded):
    """The observer stopped (SIGINT) a second into the replay: named, with at least how many
    messages it missed, exit 1. Its reader acknowledges until the process is gone, which a node
    promises within SHUTDOWN_GRACE_S: the replay lasts longer than that (a 3 s one ended first
    under a loaded CI run)."""
    run, n = recorded
    observer, collector, out = _observer_and_collector(spawn, tmp_path, recorded)
    rate = 0.3 / (1.0 + SHUTDOWN_GRACE_S + 2.0)      # fig16 lasts 0.3 s
    replay = spawn.popen([EXE, 'replay', str(BAG), '--topics', 'joint_states', '--wait', '30',
                          '--rate', f'{rate:.4f}'])
    wait_for_line(replay.stderr, 'replaying 3000 messages', timeout=60)
    time.sleep(1.0)          # about a third of the replay
    observer.send_signal(signal.SIGINT)
    observer.wait(timeout=30)
    _, err = replay.communicate(timeout=120)
    assert replay.returncode == 1, err
    lost = [line for line in err.splitlines() if 'LOST' in line]
    assert any('/gear_torque_observer left' in x for x in lost), err
    counted = [x for x in lost if 'missed at least' in x]
    if counted:      # else the graph showed the departure only after the last message
        assert 0 < int(counted[0].split()[-1]) < n


def test_ctrl_c_ends_a_loop_with_its_account(spawn, tmp_path, recorded):
    """`--loop` ends with Ctrl-C: exit 130, and the account of what went out until then."""
    run, n = recorded
    _observer_and_collector(spawn, tmp_path, recorded)
    replay = spawn.popen([EXE, 'replay', str(BAG), '--topics', 'joint_states', '--wait', '30',
                          '--loop'])
    wait_for_line(replay.stderr, 'replaying 3000 messages', timeout=60)
    time.sleep(2.0)          # several passes over the 0.3 s bag
    replay.send_signal(signal.SIGINT)
    _, err = replay.communicate(timeout=60)
    assert replay.returncode == 130, err
    line = next(x for x in err.splitlines() if x.startswith('/joint_states: '))
    assert int(line.split()[1]) > n and 'every one acknowledged by /gear_torque_observer' in line
    assert 'LOST' not in err and 'replay interrupted' in err


# ------------------------------------------------------------------ lockstep replay and what-if
def test_lockstep_replay_equals_the_recorded_run(spawn, tmp_path, recorded):
    run, n = recorded
    observer, collector, out = _observer_and_collector(spawn, tmp_path, recorded)
    replayed = tmp_path / 'replayed'
    res = spawn.run([EXE, 'replay', str(BAG), '--lockstep', 'gear_torque_observer', '--json',
                     '--output', str(replayed)], timeout=180)
    assert res.returncode == 0, res.stderr
    assert f'lockstep: {n} samples' in res.stderr and f'gear_torque_estimate {n}' in res.stderr
    account = json.loads(res.stdout)
    assert_json_keys('replay --lockstep', account)
    assert (account['samples'], account['incomplete']) == (n, 0)
    assert set(account['answers'].values()) == {n}
    collector.wait(timeout=150)
    assert json.loads(out.read_text()) == topic_values(run, 'gear_torque_estimate')
    # issue 35: replay, then report — the recorded replay against the recorded run
    assert topic_values(read_bag(replayed), 'gear_torque_estimate') == \
        topic_values(run, 'gear_torque_estimate')
    res = spawn.run([EXE, 'report', str(replayed)], timeout=60)
    assert res.returncode == 0, res.stderr
    assert f'gear_torque_estimate: identical to the recorded run ({n} samples' in res.stdout
    res = spawn.run([EXE, 'replay', str(BAG), '--output', str(tmp_path / 'timed')], timeout=60)
    assert res.returncode == 2 and '--output records a lockstep replay' in res.stderr


def test_lockstep_replay_options(tmp_path):
    res = subprocess.run([EXE, 'replay', str(BAG), '--lockstep', 'gear_torque_observer',
                          '--rate', '3'], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and '--rate does not apply' in res.stderr
    res = subprocess.run([EXE, 'replay', str(BAG), '--lockstep', 'plant'],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and 'invalid choice' in res.stderr


@pytest.mark.parametrize('node,output', [('gear_torque_observer', 'gear_torque_estimate'),
                                         ('speed_controller', 'torque_reference'),
                                         ('gear_torque_compensator', 'motor_torque_command')])
def test_whatif_without_a_change_reproduces_the_recorded_outputs(spawn, tmp_path, recorded,
                                                                 node, output):
    run, n = recorded
    out_bag = tmp_path / 'whatif'
    res = spawn.run([EXE, 'whatif', str(BAG), '--node', node, '--output', str(out_bag),
                     '--json'], timeout=180)
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    cmp = report['outputs'][output]
    assert cmp['identical'] and cmp['samples'] == n and cmp['rms_difference'] == 0.0
    assert report['open_loop'] and 'open loop' in report['note']
    written = read_bag(out_bag)
    assert topic_values(written, output) == topic_values(run, output)     # bit for bit
    assert written.run_info['whatif'] == node
    # issue 35: report reads the bag whatif wrote (it refused it: "not a backlash_control run")
    res = spawn.run([EXE, 'report', str(out_bag), '--json'], timeout=60)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)['outputs'][output] == cmp


def test_whatif_with_a_changed_bandwidth_differs_and_says_by_how_much(spawn, tmp_path, recorded):
    run, n = recorded
    res = spawn.run([EXE, 'whatif', str(BAG), '--node', 'gear_torque_observer', '--set',
                     'gear_torque_observer.bandwidth=800', '--output', str(tmp_path / 'w'),
                     '--plot', str(tmp_path / 'w.png')], timeout=180)
    assert res.returncode == 0, res.stderr
    assert 'bandwidth 8000.0 -> 800.0' in res.stdout
    line = next(x for x in res.stdout.splitlines() if 'gear_torque_estimate:' in x)
    rms = float(line.split('RMS difference ')[1].split(',')[0])
    assert rms > 0.05              # a tenth of the bandwidth: a visibly slower estimate
    assert (tmp_path / 'w.png').stat().st_size > 10_000
    # slower observer: less of the estimate above the backlash band edge than recorded
    hf = line.split('recorded ')[1]
    hf_recorded, hf_whatif = float(hf.split(',')[0]), float(hf.split('what-if ')[1].split()[0])
    assert hf_whatif < hf_recorded


def test_whatif_errors(tmp_path):
    def whatif(*args):
        return subprocess.run([EXE, 'whatif', *map(str, args)], capture_output=True, text=True,
                              timeout=60)
    res = whatif(BAG, '--node', 'gear_torque_observer', '--set', 'gear_torque_observer.nope=1')
    assert res.returncode == 2 and "no node has a parameter 'nope'" in res.stderr
    res = whatif(BAG, '--node', 'gear_torque_observer', '--set',
                 'gear_torque_observer.bandwidth=-5')
    assert res.returncode == 2 and 'bandwidth' in res.stderr
    (tmp_path / 'exists').mkdir()
    res = whatif(BAG, '--node', 'gear_torque_observer', '--output', tmp_path / 'exists')
    assert res.returncode == 2 and 'already exists' in res.stderr
    res = whatif(tmp_path / 'none', '--node', 'gear_torque_observer')
    assert res.returncode == 2 and 'no such bag' in res.stderr


def test_replay_errors(tmp_path):
    res = subprocess.run([EXE, 'replay', str(BAG), '--topics', 'nope'],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and '/nope' in res.stderr
    res = subprocess.run([EXE, 'replay', str(tmp_path / 'none')], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2 and 'no such bag' in res.stderr


def test_whatif_on_a_wall_clock_cia402_run(spawn, tmp_path):
    """A bag from the bridge on the wall clock (CiA 402, emulated drive, 1 kHz): what-if with no
    change reproduces every recorded output of the compensator (stateless) and the observer (fed
    the joint states the live one answered: it skipped the others and integrated the intervals,
    issue 24) on the samples both hold."""
    bag = tmp_path / 'cia402'
    res = spawn.run([EXE, 'run', '--scenario', 'fig17', '--set', 'plant.backend=cia402',
                     '--set', '*.control_period=0.001', '--set',
                     'gear_torque_observer.bandwidth=2000.0', '--set',
                     'plant.watchdog_periods=1000', '--bag-dir', str(bag), '--json'], timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    for node, output in (('gear_torque_compensator', 'motor_torque_command'),
                         ('gear_torque_observer', 'gear_torque_estimate')):
        res = spawn.run([EXE, 'whatif', str(bag), '--node', node, '--output',
                         str(tmp_path / node), '--json'], timeout=180)
        assert res.returncode == 0, (node, res.stderr)
        cmp = json.loads(res.stdout)['outputs'][output]
        assert cmp['samples'] > 30 and cmp['not_recorded'] == 0, cmp   # of 300 periods
        assert cmp['peak_difference'] == 0.0, (node, cmp)
