"""QoS that interoperates: a subscriber with rclpy's default QoS receives every node's outputs, a
publisher with rclpy's default QoS feeds every node's inputs, and a QoS override (rclpy's
qos_overrides parameters) changes what a node asks for; overrides are checked and kept in a run's
effective parameter file."""
import json
import sys
import textwrap

import pytest
import yaml

from backlash_control.errors import ConfigError
from backlash_control.params import load_config
from backlash_control.params.files import params_yaml
from conftest import CONFIG, bin_path, wait_for_line

EXE = bin_path('backlash-testbench')

#: Counts, with rclpy's default QoS (reliable, volatile, depth 10), what each loop topic carries.
DEFAULT_LISTENER = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from rclpy.qos import QoSProfile
    from backlash_control.ros.executable import make_executor
    from backlash_control.ros.interfaces import LOOP, message_class
    rclpy.init()
    node = rclpy.create_node('default_qos_listener')
    counts = {i.key: 0 for i in LOOP}
    for i in LOOP:
        node.create_subscription(message_class(i.type), i.topic,
                                 lambda m, k=i.key: counts.__setitem__(k, counts[k] + 1),
                                 QoSProfile(depth=10))
    ex = make_executor()
    ex.add_node(node)
    print('ready', flush=True)
    end = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    print(json.dumps(counts), flush=True)
''')


def test_a_default_qos_subscriber_hears_every_loop_topic(spawn, tmp_path):
    listener = spawn.popen([sys.executable, '-c', DEFAULT_LISTENER, '25'])
    wait_for_line(listener.stdout, 'ready', timeout=60)
    # composed: the publishers and their QoS are the nodes' own in either layout
    res = spawn.run([EXE, 'run', '--scenario', 'fig13', '--composed', '--no-record', '--json'],
                    timeout=240)
    assert res.returncode == 0, res.stderr[-3000:]
    out, _ = listener.communicate(timeout=60)
    counts = json.loads(out.strip().splitlines()[-1])
    assert all(n > 100 for n in counts.values()), counts


#: Feeds NODE's inputs with rclpy's default QoS (reliable, volatile, depth 10), samples stamped
#: k ms, and counts its answers (read as the recorder reads them). The plant answers a command
#: with the next sample, so it is fed one command per joint state it publishes.
DEFAULT_PUBLISHER = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    from backlash_control.ros.block_node import ros_time
    from backlash_control.ros.executable import make_executor
    from backlash_control.ros.interfaces import (JOINT_STATES, LOOP_RECORDER_QOS, message_class,
                                                 scalar_message, stamp_ns)
    from backlash_control.ros.seal import Sealer, run_key
    from backlash_control.tools.replay import node_inputs, node_outputs
    target, wait_s, n = sys.argv[1], float(sys.argv[2]), 20
    sealer = Sealer(run_key(''))        # what a node started by hand takes
    rclpy.init()
    node = rclpy.create_node('default_qos_publisher')
    ex = make_executor()
    ex.add_node(node)
    pubs = {i.topic: node.create_publisher(message_class(i.type), i.topic, QoSProfile(depth=10))
            for i in node_inputs(target)}
    answer = next(o for o in node_outputs(target) if o.subscribers)
    got = []
    def sample(iface, k):
        stamp = ros_time(k * 100_000)      # the shipped file's period: each sample in turn
        if iface is JOINT_STATES:
            msg = JointState(name=['motor', 'gear', 'load'], position=[0.0] * 3,
                             velocity=[0.01 * k] * 3, effort=[0.0] * 3)
            msg.header.stamp = stamp
        else:
            msg = scalar_message(iface, 0.01 * k, stamp)
        sealer.seal(iface.key, msg)
        return msg
    def on_answer(msg):
        got.append(msg)
        if target == 'plant' and len(got) <= n:     # the command for the sample just received
            (pub,) = pubs.values()
            iface = next(iter(node_inputs(target)))
            cmd = scalar_message(iface, 0.0, msg.header.stamp)
            sealer.seal(iface.key, cmd)
            pub.publish(cmd)
    answers = node.create_subscription(message_class(answer.type), answer.topic, on_answer,
                                       LOOP_RECORDER_QOS.to_rclpy())
    end = time.monotonic() + wait_s
    while time.monotonic() < end and min(p.get_subscription_count() for p in pubs.values()) < 1:
        ex.spin_once(timeout_sec=0.05)
    matched = min(p.get_subscription_count() for p in pubs.values())
    # Our side has matched the node's input; give the node's side time to match ours too (a
    # volatile sample sent before it has is lost to it: CI once got 19 answers of 20): wait until
    # we also see its output, then a little longer.
    while matched and time.monotonic() < end and answers.get_publisher_count() < 1:
        ex.spin_once(timeout_sec=0.05)
    settle = time.monotonic() + 0.5
    while matched and time.monotonic() < settle:
        ex.spin_once(timeout_sec=0.05)
    if matched and target == 'plant':
        start = node.create_client(Trigger, '/plant/start')
        while not start.service_is_ready():
            ex.spin_once(timeout_sec=0.05)
        start.call_async(Trigger.Request())
    warm = 0
    if matched and target != 'plant':
        # one sample after another until the node answers one (its side has matched ours too),
        # then the n counted ones: each the next sample, as the run's plant sends them
        k = 0
        while not got and time.monotonic() < end:
            for iface in node_inputs(target):
                pubs[iface.topic].publish(sample(iface, k))
            k += 1
            ex.spin_once(timeout_sec=0.1)
        warm = len(got)
        for j in range(k, k + n):
            for iface in node_inputs(target):
                pubs[iface.topic].publish(sample(iface, j))
            ex.spin_once(timeout_sec=0.005)
    end = time.monotonic() + 20
    while matched and time.monotonic() < end and len(got) < warm + n:
        ex.spin_once(timeout_sec=0.05)
    print(json.dumps({'matched': matched, 'answers': len(got) - warm}), flush=True)
''')


def _node(spawn, tmp_path, name: str, durability: str | None = None):
    """``name`` alone; with ``durability``, a QoS override of its first input's subscription."""
    files = ['--params-file', str(CONFIG)]
    if durability:
        from backlash_control.tools.replay import node_inputs
        topic = '/' + node_inputs(name)[0].key
        extra = tmp_path / 'qos.yaml'
        extra.write_text(f'{name}:\n  ros__parameters:\n    qos_overrides:\n'
                         f'      {topic}:\n        subscription:\n'
                         f'          durability: {durability}\n')
        files += ['--params-file', str(extra)]
    exe = 'plant_node' if name == 'plant' else name
    return spawn.popen([bin_path(exe), '--ros-args', *files])


@pytest.mark.parametrize('name', ['gear_torque_observer', 'speed_controller',
                                  'gear_torque_compensator', 'plant'])
def test_a_default_qos_publisher_feeds_every_node(spawn, tmp_path, name):
    _node(spawn, tmp_path, name)
    probe = spawn.run([sys.executable, '-c', DEFAULT_PUBLISHER, name, '30'], timeout=90)
    result = json.loads(probe.stdout.strip().splitlines()[-1])
    assert result['matched'] == 1 and result['answers'] >= 20, (result, probe.stderr[-2000:])


def test_an_override_to_transient_local_shuts_a_default_qos_publisher_out(spawn, tmp_path):
    """The override is applied: a transient-local input does not match a volatile publisher."""
    _node(spawn, tmp_path, 'gear_torque_observer', durability='transient_local')
    probe = spawn.run([sys.executable, '-c', DEFAULT_PUBLISHER, 'gear_torque_observer', '5'],
                      timeout=90)
    assert json.loads(probe.stdout.strip().splitlines()[-1]) == {'matched': 0, 'answers': 0}


def _with_observer(key, value) -> str:
    """config/testbench.yaml with one more observer parameter, as text."""
    doc = yaml.safe_load(CONFIG.read_text())
    doc['gear_torque_observer']['ros__parameters'][key] = value
    return yaml.safe_dump(doc)


@pytest.mark.parametrize('key,value,needle', [
    ('qos_overrides./joint_states.subscription.durability', 'sometimes', "'sometimes' is not one"),
    ('qos_overrides./joint_states.subscription.lifespan', 1, "policy 'lifespan'"),
    ('qos_overrides./joint_states.reader.durability', 'volatile', 'publisher.subscription'),
    ('qos_overrides./joint_states.publisher.depth', 0, 'positive integer'),
])
def test_a_bad_override_is_refused_by_name(key, value, needle):
    with pytest.raises(ConfigError, match=needle) as err:
        load_config(CONFIG, text=_with_observer(key, value))
    assert f'gear_torque_observer.{key}' in str(err.value)


def test_an_override_stays_in_the_effective_parameter_file():
    """What `run` writes for its nodes (and into the bag) keeps the override."""
    key = 'qos_overrides./joint_states.subscription.durability'
    config = load_config(CONFIG, text=_with_observer(key, 'volatile'))
    again = load_config(CONFIG, text=params_yaml(config))
    assert again.node('gear_torque_observer')[key] == 'volatile'
