"""The hardware bridge over DDS: wall-clock backends, the watchdog, reactions, CiA 402 closing the
loop. Wall-clock runs are not deterministic; each check states its tolerance."""
import json
import os
import signal
import sys
import textwrap
import time

import numpy as np
import pytest

from backlash_control.ros.interfaces import LOOP
from backlash_control.tools.bag import read_bag
from conftest import (
    CONFIG,
    bin_path,
    children_of,
    cmdline,
    trigger_script,
    wait_for_line,
)

EXE = bin_path('backlash-testbench')
AT_1KHZ = ['--set', '*.control_period=0.001', '--set', 'gear_torque_observer.bandwidth=2000.0']
#: The kill tests' watchdog (periods at 1 kHz): long enough that a chain starved by a loaded
#: machine does not trip it before the kill (10 ms did, at step 4 of a run beside two test
#: workers), short enough that the torque held after the kill cannot overspeed the bench first
#: (200 ms did).
KILL_WATCHDOG_PERIODS = 50


def test_a_run_whose_bridge_tripped_says_so_first_and_exits_3(spawn):
    """The observer frozen (SIGSTOP) for 1 s of a wall-clock run: the watchdog trips, the run
    goes on to its end at zero torque, and its summary's first line, stderr and the exit status
    (3) say so (issue 25: such a run used to exit 0, the trip only in --json)."""
    # 8 s: on a loaded machine the first command can come seconds into the run (4 s runs had
    # ended, and taken the observer with them, by the time the test looked for it)
    launcher = spawn.popen([EXE, 'run', '--scenario', 'fig16', '--no-record', '--twin',
                            '--set', 'plant.backend=sim_realtime', *AT_1KHZ,
                            '--set', 'plant.scenario.duration=8.0',
                            '--set', f'plant.watchdog_periods={KILL_WATCHDOG_PERIODS}'])
    wait_for_line(launcher.stderr, 'the loop is closed', timeout=90)
    (victim,) = [p for p in children_of(launcher.pid) if 'gear_torque_observer' in cmdline(p)]
    os.kill(victim, signal.SIGSTOP)
    time.sleep(1.0)
    os.kill(victim, signal.SIGCONT)
    out, err = launcher.communicate(timeout=120)
    assert launcher.returncode == 3, err[-3000:]
    first = out.splitlines()[0]
    assert first.startswith('FAULT in fig16: the bridge tripped at step ') and 'watchdog' in first
    assert f'backlash-testbench: {first}' in err and 'Traceback' not in err
    # issue 35: a tripped run is never "within its twin" (its metrics are of a stopped bench)
    assert 'against the lockstep twin: the bench tripped at step' in out
    assert 'the run is not compared with its twin (no verdict)' in out
    assert 'within its twin' not in out


BRIDGE_CLIENT = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    from backlash_control.ros.executable import make_executor
    from std_msgs.msg import String
    from backlash_control.ros.interfaces import (LOOP_QOS, MOTOR_TORQUE_COMMAND, RUN_STATUS,
                                                 STATUS_QOS, scalar_message, stamp_ns)
    from backlash_control.ros.seal import Sealer, run_key
    rclpy.init()
    node = rclpy.create_node('reactions')
    ex = make_executor()
    ex.add_node(node)
    applied, diags = [], []
    newest, answered = [None], [None]         # the newest sample's stamp, and the last answered
    def on_sample(m):
        applied.append(m.effort[0])
        newest[0] = m
    node.create_subscription(JointState, 'joint_states', on_sample, LOOP_QOS.to_rclpy())
    sealer = Sealer(run_key(''))              # as the run's compensator, started by hand
    node.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda m: diags.append(m.status[0]), STATUS_QOS.to_rclpy())
    status = [{}]
    node.create_subscription(String, RUN_STATUS.topic,
                             lambda m: status.__setitem__(0, json.loads(m.data)),
                             RUN_STATUS.qos.to_rclpy())
    pub = node.create_publisher(JointState, 'motor_torque_command', LOOP_QOS.to_rclpy())
    start = node.create_client(Trigger, '/plant/start')
    reset = node.create_client(Trigger, '/plant/reset_fault')
    def spin(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.002)
    def command(value):
        # as the run's compensator answers: once for each new sample, stamped like it, sealed
        give_up = time.monotonic() + 5
        while newest[0] is None or stamp_ns(newest[0]) == answered[0]:
            if time.monotonic() > give_up:
                sys.exit(f'no new joint_states for 5 s; plant status {status[0]}')
            spin(0.0005)
        msg = scalar_message(MOTOR_TORQUE_COMMAND, value, newest[0].header.stamp)
        sealer.seal(MOTOR_TORQUE_COMMAND.key, msg)
        pub.publish(msg)
        answered[0] = stamp_ns(newest[0])
    def call(client):
        while not client.service_is_ready():
            spin(0.05)
        f = client.call_async(Trigger.Request())
        while not f.done():
            spin(0.01)
        return f.result()
''')

REACTIONS = BRIDGE_CLIENT + textwrap.dedent('''
    while pub.get_subscription_count() < 1:
        spin(0.05)
    call(start)
    def feed(value, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            command(value)
    out = {}
    feed(2.0, 0.3); out['normal'] = applied[-1]
    # A NaN is kept as the newest command for a few periods, then a good one (so the watchdog
    # never sees silence), until the plant's status counts a rejection: a NaN fed for a fixed
    # time was replaced by the next good one before a starved plant had read it.
    def publish_and_wait(value, samples=3):
        command(value)
        seen, give_up = len(applied), time.monotonic() + 10
        while len(applied) < seen + samples:
            if time.monotonic() > give_up:
                sys.exit(f'no joint_states for 10 s; plant status {status[0]}')
            spin(0.002)
    t_nan, out['after_nan'] = time.monotonic(), []
    while status[0].get('rejected_commands', 0) < 1 and time.monotonic() - t_nan < 30:
        publish_and_wait(float('nan'))
        out['after_nan'].append(applied[-1])
        publish_and_wait(2.0)
    feed(2.0, 0.2)
    feed(50.0, 0.3); out['over_limit'] = applied[-1]
    feed(-50.0, 0.3)    # as long back (clipped alike): the bench near standstill again, so that
    feed(0.5, 0.05)     # the small torque held below cannot overspeed it before the watchdog
    spin(1.5); out['stale'] = applied[-1]
    spin(0.6)
    lvl = lambda s: s.level if isinstance(s.level, int) else ord(s.level)
    out['diag_fault'] = [(lvl(s), s.message, {v.key: v.value for v in s.values}) for s in diags]
    r = call(reset); out['reset'] = (r.success, r.message)
    feed(1.0, 0.6); out['after_reset'] = applied[-1]
    out['diag_last'] = [(lvl(s), s.message) for s in diags[-3:]]
    print(json.dumps(out))
''')


FIRST_COMMAND = BRIDGE_CLIENT + textwrap.dedent('''
    t0 = time.monotonic()
    call(start)
    error = lambda s: (s.level if isinstance(s.level, int) else ord(s.level)) == 2
    while not any(error(s) for s in diags) and time.monotonic() - t0 < 30:
        spin(0.05)
    errors = [s.message for s in diags if error(s)]
    print(json.dumps({'after_s': time.monotonic() - t0, 'errors': errors, 'applied': applied[-1]}))
''')


def test_a_run_without_any_command_trips_the_first_command_watchdog(spawn):
    """The bridge started with no compensator at all: it trips once first_command_timeout has
    passed without a command, instead of running open loop to the end."""
    plant = spawn.popen([bin_path('plant_node'), '--ros-args', '--params-file', str(CONFIG),
                         '-p', 'plant:backend:=sim_realtime', '-p', 'plant:control_period:=0.002',
                         '-p', 'plant:scenario.duration:=30.0',
                         '-p', 'plant:first_command_timeout:=0.5'])
    res = spawn.run([sys.executable, '-c', FIRST_COMMAND], timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out['errors'] and 'no motor_torque_command in the first' in out['errors'][0], out
    assert 0.5 <= out['after_s'] < 20.0 and out['applied'] == 0.0
    assert plant.poll() is None


def test_nan_over_limit_and_stale_commands(spawn, tmp_path):
    plant = spawn.popen([bin_path('plant_node'), '--ros-args', '--params-file', str(CONFIG),
                         '-p', 'plant:backend:=sim_realtime', '-p', 'plant:control_period:=0.002',
                         '-p', 'plant:scenario.duration:=30.0', '-p',
                         'plant:watchdog_periods:=500',
                         '-p', 'plant:scenario.speed_reference:=0.0',
                         '-p', 'plant:scenario.disturbance_torque:=0.0'])
    res = spawn.run([sys.executable, '-c', REACTIONS], timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out['normal'] == 2.0
    assert out['after_nan'] and set(out['after_nan']) == {2.0}  # NaN rejected: 2.0 held
    assert out['over_limit'] == 10.0                     # clipped to the torque limit
    # 1.5 s without a command: the watchdog (1 s: a feeder or a plant starved for 200 ms on a
    # loaded machine tripped a 200 ms one in the phases before, once in CI) has tripped
    assert out['stale'] == 0.0
    errors = [d for d in out['diag_fault'] if d[0] == 2]
    assert errors and errors[-1][1].startswith('watchdog')
    values = errors[-1][2]
    assert int(values['rejected_nonfinite_commands']) >= 1
    assert int(values['limited_commands']) >= 10
    assert out['reset'][0] and 'watchdog' in out['reset'][1]
    assert out['after_reset'] == 1.0                     # cleared only by the explicit reset
    assert out['diag_last'][-1] == [0, 'ok']
    assert plant.poll() is None


def _run(spawn, *settings, bag=None):
    args = [a for kv in settings for a in ('--set', kv)]
    record = ['--no-record'] if bag is None else ['--bag-dir', str(bag)]
    res = spawn.run([EXE, 'run', '--scenario', 'fig17', *args, *record, '--json'], timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout)


@pytest.mark.parametrize('bus', [
    ('plant.can.interface=virtual',),                          # the drive in the bridge's process
    ('plant.can.interface=backlash_udp', 'plant.can.channel=0'),   # the drive as a process
], ids=['in-process', 'drive-process'])
def test_fig17_over_cia402_in_lockstep_matches_the_simulation(spawn, config, bus, tmp_path):
    """The CAN path alone, without wall-clock noise: the emulated drive stepped by one SYNC per
    command, in the bridge's process (python-can's virtual bus) or in a process of its own
    (UDP on the loopback). The run is its twin to rounding: the simulation with the drive's
    resolution (torque in per mille of the limit, 2^20 counts per revolution); the gear side is
    not measured, its metrics are None. The drive is named in the bridge's /diagnostics hardware
    id, as recorded."""
    from backlash_control.core.metrics import run_metrics
    from backlash_control.params import PLANT
    from backlash_control.params.scenarios import case_config
    from backlash_control.params.wiring import simulate, twin_config
    cc = case_config('fig17', config)
    exact = run_metrics(simulate(cc), cc.node(PLANT))
    twin_cc = twin_config(cc.with_overrides({PLANT: {'backend': 'cia402',
                                                     'can.lockstep': True}}))
    twin = run_metrics(simulate(twin_cc), twin_cc.node(PLANT))
    can = _run(spawn, 'plant.backend=cia402', 'plant.can.lockstep=true', *bus,
               bag=tmp_path / 'cia402')
    assert can['steps'] == 3000 and can['bridge']['fault'] is None
    # in lockstep every loop topic and /clock carry one message a step, all of them recorded
    for topic in [i.topic for i in LOOP] + ['/clock']:
        c = can['recording'][topic]
        assert c['published'] == c['received'] == c['written'] == 3000, (topic, c)
    diagnostics = read_bag(tmp_path / 'cia402', topics=['diagnostics']).topics['diagnostics']
    ids = list(dict.fromkeys(s.hardware_id for d in diagnostics for s in d.status
                             if s.name == 'plant: safety'))
    where = ('virtual backlash_vcan' if bus == ('plant.can.interface=virtual',)
             else 'backlash_udp 0')
    # the bridge's lifecycle, in order: up unconfigured, configured, enabled (the run)
    drive = f'CiA 402 drive: {where}, node 1, PDOs by '
    seen = [drive + '(not configured yet)', drive + 'canopen (not enabled yet)',
            drive + 'struct codecs']
    assert ids[-1] == seen[-1] and ids == [i for i in seen if i in ids], ids
    m = can['metrics']
    for key in ('overshoot_pct', 'settling_time_s', 'disturbance_dip', 'recovery_time_s',
                'backlash_vib_speed', 'backlash_vib_torque', 'shaft_vib'):
        assert m[key] == pytest.approx(twin[key], rel=1e-9, abs=1e-12), key
    # ... and the drive's resolution is what the twin adds: without it, 0.1-1 % off
    assert abs(m['disturbance_dip'] / exact['disturbance_dip'] - 1) > 1e-3
    assert m['tooth_impacts'] is None and m['gap_time_fraction'] is None
    # canopen's own PDO path carries the same integers: test_safety, on the backend itself
    # the drive process went with the bridge (this run's: on its ROS domain; another worker's
    # drive-process run may be up meanwhile)
    assert not [p for p in os.listdir('/proc') if p.isdigit()
                and 'plant_node.emulated_drive' in cmdline(int(p))
                and _domain_of(int(p)) == spawn.env['ROS_DOMAIN_ID']]


def _domain_of(pid: int) -> str | None:
    """ROS_DOMAIN_ID in the environment of process ``pid`` (None: gone or unset)."""
    try:
        with open(f'/proc/{pid}/environ', 'rb') as f:
            env = dict(v.split(b'=', 1) for v in f.read().split(b'\0') if b'=' in v)
    except OSError:
        return None
    value = env.get(b'ROS_DOMAIN_ID')
    return None if value is None else value.decode()


def test_cia402_on_the_wall_clock_closes_the_loop(spawn):
    """The drive as hardware runs it, 1 kHz, SCHED_FIFO loop: it comes up, runs and reports its
    timing. On this 2-core machine late commands make such runs differ widely from one to the
    next (README), so only what holds every time is checked."""
    res = spawn.run([EXE, 'run', '--scenario', 'fig17', '--no-record', '--json', '--twin',
                     *[a for kv in ('plant.backend=cia402', 'plant.rt_priority=50',
                                    '*.control_period=0.001',
                                    'gear_torque_observer.bandwidth=2000.0',
                                    'plant.watchdog_periods=1000',
                                    # 2 s: on a loaded machine the chain's first command can
                                    # take longer than fig17's 0.3 s
                                    'plant.scenario.duration=2.0') for a in ('--set', kv)]],
                    timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout)
    t = out['bridge']['timing']
    assert 'command_age_p50_periods' in t, f'no command reached the bridge: {t}'
    # a bridge applies a command from the period after its sample at the earliest: age >= 1
    # (how close to 1 it stays is make bench's figure: on this machine, tens of periods)
    assert 1 <= t['command_age_p50_periods'] <= t['command_age_max_periods']
    assert t['commands_for_unknown_samples'] == 0
    # every period's age is in the run's record (issue 24), and the report says if the rate held
    assert sum(n for _, n in t['command_age_runs']) + t['command_age_first_period'] \
        == t['periods']
    # ... and how many periods behind each sample was (the drive's answer to the last SYNC late)
    assert sum(n for _, n in t['sample_age_runs']) == t['periods']
    assert t['stale_samples'] == sum(n for a, n in t['sample_age_runs'] if a)
    assert 'command age (periods from a sample' in res.stderr
    assert out['rate_held'] == ('the loop did not hold' not in res.stderr)
    # the twin: the run that happened (each period's recorded age, each block's skipped samples)
    # in lockstep, compared metric by metric (within is make bench's)
    twin = out['twin']
    assert twin['command_delay_periods']['recorded'] is True
    assert twin['command_delay_periods']['p50'] == t['command_age_p50_periods']
    assert [r['metric'] for r in twin['comparison']] == ['backlash_vib_speed', 'shaft_vib',
                                                         'overshoot_pct']
    assert all(r['reference'] is not None and r['run'] is not None for r in twin['comparison'])
    assert out['bridge']['backend'] == 'cia402'
    assert out['steps'] == t['periods'] == 2000, res.stderr[-3000:]
    # paced by the wall clock: never ahead of the schedule (a late tick is followed by quick
    # ones that catch up, so single periods can be short). How close to 1 kHz a 0.3 s run gets
    # is speed, for make bench: in a loaded CI run one stall left this one at 532 Hz.
    assert t['period_target_s'] == 0.001 and 0 < t['achieved_rate_hz'] <= 1000.0 * 1.02
    assert out['metrics']['tooth_impacts'] is None


def test_udp_loopback_bus_carries_frames_between_two_ends():
    import can

    from plant_node.udp_can import UdpLoopbackBus
    a = UdpLoopbackBus('0')                          # learns its peer from the hello
    b = UdpLoopbackBus(f'0:{a.port}')
    try:
        with pytest.raises(can.CanOperationError, match='no peer'):
            a.send(can.Message(arbitration_id=0x80, data=b'', is_extended_id=False))
        b.hello()
        assert a.wait_for_peer(2.0)
        sent = can.Message(arbitration_id=0x201, data=bytes([0x0F, 0, 0xE8, 0x03]),
                           is_extended_id=False)
        a.send(sent)
        got = b.recv(2.0)
        assert got.arbitration_id == 0x201 and bytes(got.data) == bytes(sent.data)
        assert not got.is_extended_id and got.dlc == 4
        b.send(can.Message(arbitration_id=0x1ABCDE, data=b'\x01', is_extended_id=True))
        back = a.recv(2.0)
        assert back.is_extended_id and back.arbitration_id == 0x1ABCDE
        assert a.recv(0.05) is None
    finally:
        a.shutdown()
        b.shutdown()
    with pytest.raises(ValueError, match='backlash_udp channel'):
        UdpLoopbackBus('can0')
    plugin = can.Bus(interface='backlash_udp', channel='0')     # the entry point of setup.py
    assert isinstance(plugin, UdpLoopbackBus)
    plugin.shutdown()


CALL_STOP = trigger_script('/plant/stop')


@pytest.mark.parametrize('backend', ['sim_realtime', 'cia402'])
def test_stop_zeroes_the_torque_at_once_and_latches(spawn, tmp_path, backend):
    """Issue 25: a stop a user can call. ~/stop mid-run: zero torque from the next period
    (CiA 402: quick stop), latched as the fault 'stop requested' and recorded. The run is long
    and interrupted once the stop is in (a loaded CI run took 7.7 s to start the caller and find
    the service); that a tripped run exits 3 is test_a_run_whose_bridge_tripped_says_so_first."""
    bag = tmp_path / 'bag'
    launcher = spawn.popen([EXE, 'run', '--scenario', 'fig16', '--bag-dir', str(bag),
                            '--set', f'plant.backend={backend}', *AT_1KHZ,
                            '--set', 'plant.scenario.duration=60.0',
                            '--set', 'plant.watchdog_periods=1000'])
    wait_for_line(launcher.stderr, 'the loop is closed', timeout=90)
    res = spawn.run([sys.executable, '-c', CALL_STOP], timeout=90)
    assert res.returncode == 0 and res.stdout.startswith('True stopped at step'), res.stderr
    time.sleep(1.5)                  # a second of stopped bench in the bag, and its status
    launcher.send_signal(signal.SIGINT)
    _, err = launcher.communicate(timeout=120)
    assert launcher.returncode == 130, err[-3000:]
    run = read_bag(bag, topics=['joint_states', 'testbench_status'])
    statuses = [json.loads(m.data) for m in run.topics['testbench_status']]
    assert statuses[-1]['fault'] == 'stop requested (~/stop)', statuses[-1]
    k = next(s['fault_step'] for s in reversed(statuses) if s['fault_step'] is not None)
    applied = np.array([m.effort[0] for m in run.topics['joint_states']])
    assert np.any(applied[:k] != 0.0)
    if backend == 'sim_realtime':     # a sample's effort: the torque over the period before it
        assert len(applied) > k + 100 and np.all(applied[k + 1:] == 0.0), applied[k - 2:k + 4]
    else:
        # the drive's torque actual comes from the TPDO of an earlier SYNC: 3 periods late here,
        # dozens when the drive's process is starved (a loaded CI run), so in the drive's own
        # time: once the stop has reached it, zero to the end (latched); the torque actual is in
        # permille of the rated torque, so a small torque before it may read 0.0 too
        after = applied[k:]
        moving = np.nonzero(after)[0]
        stopped = moving[-1] + 1 if len(moving) else 0
        assert len(after) - stopped > 100, after[max(0, stopped - 20):stopped + 5]
