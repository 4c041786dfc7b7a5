"""Time as ROS does it: /clock only where the simulation owns time (lockstep), wall-clock runs
stamped and logged in wall time, replay --clock for recorded lockstep runs, and node timers that
keep their pace under use_sim_time."""
import json
import sys
import textwrap
import time

from backlash_control.ros.interfaces import stamp_ns
from backlash_control.tools.bag import read_bag
from conftest import CONFIG, ROOT, bin_path, wait_for_line

EXE = bin_path('backlash-testbench')
REFERENCE = ROOT / 'bags' / 'reference' / 'fig13'


def test_a_wall_clock_run_is_stamped_and_logged_in_wall_time(spawn, tmp_path):
    bag = tmp_path / 'wall'
    before = time.time_ns()
    res = spawn.run([EXE, 'run', '--scenario', 'fig13', '--set', 'plant.backend=sim_realtime',
                     '--set', '*.control_period=0.001', '--set',
                     'gear_torque_observer.bandwidth=2000.0', '--set',
                     'plant.watchdog_periods=1000', '--bag-dir', str(bag), '--json'], timeout=240)
    after = time.time_ns()
    assert res.returncode == 0, res.stderr[-3000:]
    run = read_bag(bag)
    assert 'clock' not in run.topics                 # nobody publishes /clock on the wall clock
    js = run.topics['joint_states']
    stamps = [stamp_ns(m) for m in js]
    assert before < stamps[0] < stamps[-1] < after   # the node's clock, not k*Tc since 1970
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    # ~1 kHz of wall time between samples (loose: a loaded machine is late now and then)
    assert 0.5e-3 < (stamps[-1] - stamps[0]) / (len(stamps) - 1) * 1e-9 < 5e-3
    logs = run.log_times['joint_states']
    assert before < logs[0] and logs[-1] < after     # logged when it arrived, wall time
    # a stamp is its period's place on the schedule (k Tc from the start), so periods the loop
    # skipped when the machine held it up put later samples that much behind the wall clock
    skipped_ns = json.loads(res.stdout)['bridge']['timing'].get('skipped_periods', 0) * 1_000_000
    assert all(0 <= log - s < 1_000_000_000 + skipped_ns for log, s in zip(logs, stamps))


def test_a_lockstep_run_keeps_simulation_time_and_its_clock():
    run = read_bag(REFERENCE)
    period_ns = round(run.run_info['control_period'] * 1e9)
    js = run.topics['joint_states']
    assert [stamp_ns(m) for m in js] == [k * period_ns for k in range(len(js))]
    assert [c.clock.sec * 10**9 + c.clock.nanosec for c in run.topics['clock']] == [
        k * period_ns for k in range(len(js))]


CLOCK_LISTENER = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from backlash_control.ros.interfaces import JOINT_STATES
    rclpy.init()
    node = rclpy.create_node('clock_listener')
    got = []
    node.create_subscription(Clock, '/clock', lambda m: got.append(
        m.clock.sec * 10**9 + m.clock.nanosec), 100)
    # a subscriber of the replayed topic, so that replay --wait waits for this process
    node.create_subscription(JointState, JOINT_STATES.topic, lambda m: None,
                             JOINT_STATES.input_qos.to_rclpy())
    print('ready', flush=True)
    end = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps(got), flush=True)
''')


def test_replay_clock_republishes_a_lockstep_run_s_time(spawn):
    listener = spawn.popen([sys.executable, '-c', CLOCK_LISTENER, '20'])
    wait_for_line(listener.stdout, 'ready', timeout=60)
    res = spawn.run([EXE, 'replay', str(REFERENCE), '--topics', 'joint_states', '--clock',
                     '--rate', '0.5', '--wait', '30'], timeout=120)
    assert res.returncode == 0, res.stderr
    got = json.loads(listener.communicate(timeout=60)[0].strip().splitlines()[-1])
    recorded = read_bag(REFERENCE).log_times['joint_states']
    assert got and set(got) <= set(recorded) and got == sorted(got)


DIAGNOSTICS_LISTENER = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from backlash_control.ros.interfaces import DIAGNOSTICS
    rclpy.init()
    node = rclpy.create_node('diagnostics_listener')
    got = []
    node.create_subscription(DiagnosticArray, DIAGNOSTICS.topic,
                             lambda m: got.extend(s.name for s in m.status),
                             DIAGNOSTICS.qos.to_rclpy())
    end = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps(got), flush=True)
''')


def test_node_timers_keep_their_pace_under_use_sim_time(spawn, tmp_path):
    """use_sim_time with no /clock (time stands still): diagnostics still come every period."""
    extra = tmp_path / 'sim_time.yaml'
    extra.write_text('gear_torque_observer:\n  ros__parameters:\n    use_sim_time: true\n'
                     '    diagnostics_period: 0.2\n')
    spawn.popen([bin_path('gear_torque_observer'), '--ros-args', '--params-file', str(CONFIG),
                 '--params-file', str(extra)])
    listener = spawn.popen([sys.executable, '-c', DIAGNOSTICS_LISTENER, '6'])
    got = json.loads(listener.communicate(timeout=60)[0].strip().splitlines()[-1])
    assert got.count('gear_torque_observer: gear torque estimate') >= 10, got


#: Starts a lone plant and prints the stamps of the first 20 samples it publishes.
STAMPS = textwrap.dedent('''
    import json, time
    import rclpy
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    from backlash_control.ros.executable import make_executor
    from backlash_control.ros.interfaces import JOINT_STATES, LOOP_RECORDER_QOS, stamp_ns
    rclpy.init()
    node = rclpy.create_node('stamp_probe')
    got = []
    node.create_subscription(JointState, JOINT_STATES.topic, lambda m: got.append(stamp_ns(m)),
                             LOOP_RECORDER_QOS.to_rclpy())
    start = node.create_client(Trigger, '/plant/start')
    ex = make_executor()
    ex.add_node(node)
    while not start.service_is_ready():
        ex.spin_once(timeout_sec=0.05)
    start.call_async(Trigger.Request())
    end = time.monotonic() + 30
    while len(got) < 20 and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    print(json.dumps(got[:20]))
''')


def test_a_wall_clock_plant_stamps_in_wall_time_even_under_use_sim_time(spawn):
    """use_sim_time with no /clock (a wall-clock bench has none): the node's clock would read 0;
    the samples carry the system clock's time."""
    before = time.time_ns()
    spawn.popen([bin_path('plant_node'), '--ros-args', '--params-file', str(CONFIG),
                 '-p', 'plant:backend:=sim_realtime', '-p', 'plant:control_period:=0.002',
                 '-p', 'plant:use_sim_time:=true', '-p', 'plant:watchdog_periods:=100000',
                 '-p', 'plant:first_command_timeout:=3600.0'])
    res = spawn.run([sys.executable, '-c', STAMPS], timeout=120)
    after = time.time_ns()
    assert res.returncode == 0, res.stderr[-3000:]
    stamps = json.loads(res.stdout.strip().splitlines()[-1])
    assert len(stamps) == 20 and all(before < s < after for s in stamps), stamps[:3]
