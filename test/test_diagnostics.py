"""Every node's /diagnostics, as diagnostic_updater publishes it: periodic, ``node: task``, a
hardware id, a level and key-values; over DDS from the real nodes (in a run's bag: test_bags, and
the drive's hardware id: test_bridge's CiA 402 run)."""
import json
import sys
import textwrap

from conftest import CONFIG, bin_path

#: Feeds a live observer good and malformed joint states and a bad parameter change, and prints
#: the diagnostics statuses it hears (JSON lines).
PROBE = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from backlash_control.ros.block_node import ros_time
    from backlash_control.ros.executable import make_executor
    from backlash_control.ros.interfaces import DIAGNOSTICS, GEAR_TORQUE_ESTIMATE, JOINT_STATES
    from backlash_control.ros.seal import Sealer, run_key
    sealer, step = Sealer(run_key('')), [0]     # the run's own plant (by hand)
    def sample(**fields):
        msg = JointState(**fields)
        msg.header.stamp = ros_time(step[0] * 100_000)
        step[0] += 1
        sealer.seal(JOINT_STATES.key, msg)
        return msg
    rclpy.init()
    node = rclpy.create_node('probe')
    heard = []
    node.create_subscription(DiagnosticArray, DIAGNOSTICS.topic,
                             lambda m: heard.extend(m.status), DIAGNOSTICS.qos.to_rclpy())
    pub = node.create_publisher(JointState, JOINT_STATES.topic, JOINT_STATES.qos.to_rclpy())
    client = node.create_client(SetParameters, '/gear_torque_observer/set_parameters')
    ex = make_executor()
    ex.add_node(node)
    def spin(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
    while pub.get_subscription_count() < 1 or not client.service_is_ready():
        spin(0.05)
    # Our writer matched the observer's reader, but its volatile reader may not have matched our
    # writer yet and would lose what came before: warm up until one sample is answered.
    answers = []
    node.create_subscription(JointState, GEAR_TORQUE_ESTIMATE.topic, answers.append,
                             GEAR_TORQUE_ESTIMATE.qos.to_rclpy())
    while not answers:
        pub.publish(sample(name=['motor', 'gear', 'load'], position=[0.0] * 3,
                           velocity=[0.0] * 3, effort=[0.0] * 3))
        spin(0.1)
    spin(0.5)                     # every warm-up sample sent is answered by now
    warmed = len(answers)
    for k in range(5):
        pub.publish(sample(name=['motor', 'gear', 'load'], position=[0.0] * 3,
                           velocity=[0.1 * k] * 3, effort=[0.0] * 3))
    last_good_s = (step[0] - 1) * 100_000 * 1e-9
    pub.publish(sample(name=['elbow'], velocity=[1.0], effort=[0.0]))   # no motor joint
    pub.publish(JointState(name=['motor', 'gear', 'load'], position=[0.0] * 3,
                           velocity=[9.0] * 3, effort=[0.0] * 3))        # not the run's: no seal
    future = client.call_async(SetParameters.Request(parameters=[
        Parameter('bandwidth', value=-1.0).to_parameter_msg()]))
    spin(1.5)
    print(json.dumps({'refused': not future.result().results[0].successful,
                      'warm_up_answers': warmed, 'last_good_s': last_good_s}), flush=True)
    for s in heard:
        print(json.dumps({'name': s.name, 'level': int.from_bytes(s.level, 'little')
                          if isinstance(s.level, bytes) else int(s.level),
                          'hardware_id': s.hardware_id, 'message': s.message,
                          'values': {v.key: v.value for v in s.values}}), flush=True)
''')


def test_a_node_reports_what_it_did_dropped_and_refused(spawn, tmp_path):
    params = tmp_path / 'diag.yaml'
    params.write_text('gear_torque_observer:\n  ros__parameters:\n    diagnostics_period: 0.2\n')
    spawn.popen([bin_path('gear_torque_observer'), '--ros-args', '--params-file', str(CONFIG),
                 '--params-file', str(params)])
    probe = spawn.popen([sys.executable, '-c', PROBE])
    out, err = probe.communicate(timeout=120)
    assert probe.returncode == 0, err[-2000:]
    lines = [json.loads(x) for x in out.splitlines()]
    assert lines[0]['refused'] is True
    warm = lines[0]['warm_up_answers']
    ours = [s for s in lines[1:] if s['name'] == 'gear_torque_observer: gear torque estimate']
    assert len(ours) >= 4, lines             # the first at start-up, then every 0.2 s
    assert all(s['hardware_id'] for s in ours)
    last = ours[-1]['values']
    assert last['outputs'] == str(warm + 5) and last['malformed_dropped'] == '1'
    assert last['rejected_parameter_changes'] == '1' and last['refused_inputs'] == '1'
    assert abs(float(last['last_sample_s']) - lines[0]['last_good_s']) < 1e-9
    warned = [s for s in ours if s['level'] == 1]
    assert warned and 'malformed_dropped' in warned[0]['message']
    assert ours[-1]['level'] == 0            # back to OK once nothing more went wrong
