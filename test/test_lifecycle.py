"""Issue 25: the bridge is managed like hardware — an rclpy lifecycle node, driven through the
standard lifecycle services as ros2_control drives a hardware component: configure connects the
bench, activate enables it, deactivate is a quick stop (latched as a fault, the run stopped),
cleanup lets it go; ~/start is refused until it is active. Real processes, real services."""
import json
import sys
import textwrap

from backlash_control.params import load_config
from backlash_control.params.files import write_params_file
from backlash_control.params.specs import NODES, OBSERVER, PLANT
from conftest import CONFIG, ROOT, bin_path, wait_for_line

CLIENT = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from std_msgs.msg import String
    from std_srvs.srv import Trigger
    from backlash_control.ros.interfaces import RUN_STATUS
    rclpy.init()
    node = rclpy.create_node('lifecycle_probe')
    status = {}
    node.create_subscription(String, RUN_STATUS.topic,
                             lambda m: status.update(json.loads(m.data)),
                             RUN_STATUS.qos.to_rclpy())
    change = node.create_client(ChangeState, '/plant/change_state')
    get = node.create_client(GetState, '/plant/get_state')
    start = node.create_client(Trigger, '/plant/start')

    def call(client, request):
        assert client.wait_for_service(timeout_sec=60.0), client.srv_name
        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, timeout_sec=30.0)
        assert future.done(), client.srv_name
        return future.result()

    def state():
        return call(get, GetState.Request()).current_state.label

    def transition(name):
        return call(change, ChangeState.Request(
            transition=Transition(id=getattr(Transition, 'TRANSITION_' + name.upper())))).success

    out = {'initial': state(), 'start_unconfigured': call(start, Trigger.Request()).message}
    out['configure'] = transition('configure')
    out['after_configure'] = state()
    out['activate'] = transition('activate')
    out['after_activate'] = state()
    out['start'] = call(start, Trigger.Request()).success
    end = time.monotonic() + 30.0
    while status.get('state') != 'running' or status.get('step', 0) < 100:
        rclpy.spin_once(node, timeout_sec=0.05)
        assert time.monotonic() < end, status
    out['deactivate'] = transition('deactivate')
    end = time.monotonic() + 30.0
    while status.get('state') != 'done':
        rclpy.spin_once(node, timeout_sec=0.05)
        assert time.monotonic() < end, status
    out['status_after_deactivate'] = {k: status.get(k) for k in ('state', 'fault', 'step')}
    out['cleanup'] = transition('cleanup')
    out['after_cleanup'] = state()
    print(json.dumps(out), flush=True)
''')


def test_the_bridge_is_a_lifecycle_node_driven_by_the_standard_services(spawn, tmp_path):
    overrides = {n: {'control_period': 0.002} for n in NODES}
    overrides[PLANT].update({'backend': 'sim_realtime', 'initial_state': 'unconfigured',
                             'scenario.duration': 600.0, 'watchdog_periods': 1_000_000,
                             'first_command_timeout': 3600.0})
    overrides[OBSERVER]['bandwidth'] = 900.0
    params = write_params_file(load_config(CONFIG).with_overrides(overrides),
                               tmp_path / 'params.yaml')
    plant = spawn.popen([bin_path('plant_node'), '--ros-args', '--params-file', str(params)])
    wait_for_line(plant.stderr, 'waiting for /plant/change_state', timeout=60)
    res = spawn.run([sys.executable, '-c', CLIENT], timeout=180)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.splitlines()[-1])
    assert out['initial'] == 'unconfigured'
    assert 'not active' in out['start_unconfigured']
    assert out['configure'] and out['after_configure'] == 'inactive'
    assert out['activate'] and out['after_activate'] == 'active'
    assert out['start']
    # deactivate mid-run: a quick stop, latched as the fault, and the wall-clock loop ends
    after = out['status_after_deactivate']
    assert out['deactivate'] and after['state'] == 'done', after
    assert after['fault'] == 'deactivated (lifecycle): quick stop' and after['step'] >= 100
    assert out['cleanup'] and out['after_cleanup'] == 'unconfigured'
    assert plant.poll() is None                  # still up, unconfigured, for another configure


#: The abuse (bench/lifecycle_abuse.py), which ``make faults`` runs too.
ABUSE = ROOT / 'bench' / 'lifecycle_abuse.py'


def test_a_transition_the_bridge_does_not_have_is_refused_and_it_stays_up(spawn, tmp_path):
    """Issue 34, item 2: activate before configure, configure twice — refused with the reason,
    nothing changed; shutdown from active in a run is a quick stop, and a command arriving
    afterwards is ignored. The process holding the drive stays up and answers throughout."""
    overrides = {PLANT: {'initial_state': 'unconfigured', 'scenario.duration': 60.0,
                         'control_period': 0.001}}
    params = write_params_file(load_config(CONFIG).with_overrides(overrides),
                               tmp_path / 'params.yaml')
    plant = spawn.popen([bin_path('plant_node'), '--ros-args', '--params-file', str(params)])
    wait_for_line(plant.stderr, 'waiting for /plant/change_state', timeout=60)
    res = spawn.run([sys.executable, str(ABUSE)], timeout=180)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.splitlines()[-1])
    assert out['activate_first'] is False and out['after'] == 'unconfigured', out
    assert out['configure'] and out['configure_again'] is False, out
    assert out['after_configure'] == 'inactive' and out['activate'] and out['start'], out
    assert out['shutdown'] and out['after_shutdown'] == 'finalized', out
    assert out['status']['fault'] == 'deactivated (lifecycle): quick stop', out
    assert out['samples'] == [0, 1_000_000], out    # the command after it was not applied
    assert out['status']['step'] == 1 and out['status']['state'] == 'done', out
    assert plant.poll() is None
    plant.terminate()
    _, err = plant.communicate(timeout=30)
    assert "lifecycle: 'activate' is not a transition from 'unconfigured' (allowed: configure, " \
        "shutdown): refused, nothing changed" in err, err[-3000:]
    assert "lifecycle: 'configure' is not a transition from 'inactive'" in err, err[-3000:]
    assert 'Traceback' not in err and 'FATAL' not in err, err[-3000:]


RAISING = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from backlash_control.ros.executable import make_executor
    from plant_node.node import PlantNode
    rclpy.init(args=['--ros-args', '--params-file', sys.argv[1]])
    plant = PlantNode()
    def broken():
        raise ZeroDivisionError('a bug in a callback')
    plant.create_timer(0.05, broken)           # as any of the bridge's own would be made
    ex = make_executor()
    ex.add_node(plant)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    print(json.dumps({'fault': plant.safety.fault}), flush=True)
''')


def test_an_exception_in_a_bridge_callback_is_a_latched_fault_not_the_end(spawn, tmp_path):
    """Issue 34, item 2: whatever raises in one of the bridge's callbacks latches a fault (zero
    torque, one line) and the executor goes on: the process that holds the drive stays up."""
    params = write_params_file(load_config(CONFIG), tmp_path / 'params.yaml')
    res = spawn.run([sys.executable, '-c', RAISING, str(params)], timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.splitlines()[-1])
    assert out['fault'] == ('bridge error in the timer broken: ZeroDivisionError: a bug in a '
                            'callback'), out
    assert res.stderr.count('bridge error in the timer broken') == 1, res.stderr[-3000:]
    assert 'Traceback' not in res.stderr
