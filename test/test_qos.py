"""QoS that interoperates: a subscriber with rclpy's default QoS receives every node's outputs,
and with a QoS override (rclpy's qos_overrides parameters) a node takes its input from a publisher
with rclpy's default QoS; overrides are checked and kept in a run's effective parameter file."""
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
    from backlash_control.ros.block_node import make_executor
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
    res = spawn.run([EXE, 'run', '--scenario', 'fig13', '--no-record', '--json'], timeout=240)
    assert res.returncode == 0, res.stderr[-3000:]
    out, _ = listener.communicate(timeout=60)
    counts = json.loads(out.strip().splitlines()[-1])
    assert all(n > 100 for n in counts.values()), counts


#: Publishes joint states with rclpy's default QoS and listens (default QoS) for estimates.
DEFAULT_PUBLISHER = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from backlash_control.ros.block_node import make_executor
    from backlash_control.ros.interfaces import GEAR_TORQUE_ESTIMATE, JOINT_STATES
    rclpy.init()
    node = rclpy.create_node('default_qos_publisher')
    got = []
    node.create_subscription(JointState, GEAR_TORQUE_ESTIMATE.topic, got.append, QoSProfile(depth=10))
    pub = node.create_publisher(JointState, JOINT_STATES.topic, QoSProfile(depth=10))
    ex = make_executor()
    ex.add_node(node)
    end = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < end and pub.get_subscription_count() < 1:
        ex.spin_once(timeout_sec=0.05)
    matched = pub.get_subscription_count()
    if matched:
        time.sleep(0.5)
        for k in range(1, 21):
            pub.publish(JointState(name=['motor', 'gear', 'load'], position=[0.0] * 3,
                                   velocity=[0.01 * k] * 3, effort=[0.0] * 3))
            ex.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 10
        while time.monotonic() < end and len(got) < 20:
            ex.spin_once(timeout_sec=0.05)
    print(json.dumps({'matched': matched, 'estimates': len(got)}), flush=True)
''')


def _observer(spawn, tmp_path, override: bool):
    files = ['--params-file', str(CONFIG)]
    if override:
        extra = tmp_path / 'qos.yaml'
        extra.write_text('gear_torque_observer:\n  ros__parameters:\n    qos_overrides:\n'
                         '      /joint_states:\n        subscription:\n'
                         '          durability: volatile\n')
        files += ['--params-file', str(extra)]
    return spawn.popen([bin_path('gear_torque_observer'), '--ros-args', *files])


def test_with_an_override_a_default_qos_publisher_feeds_a_node(spawn, tmp_path):
    _observer(spawn, tmp_path, override=True)
    probe = spawn.run([sys.executable, '-c', DEFAULT_PUBLISHER, '30'], timeout=90)
    result = json.loads(probe.stdout.strip().splitlines()[-1])
    assert result == {'matched': 1, 'estimates': 20}, (result, probe.stderr[-2000:])


def test_without_it_a_default_qos_publisher_does_not_match(spawn, tmp_path):
    """What the README says: the loop's inputs are transient-local by default (lockstep)."""
    _observer(spawn, tmp_path, override=False)
    probe = spawn.run([sys.executable, '-c', DEFAULT_PUBLISHER, '5'], timeout=90)
    assert json.loads(probe.stdout.strip().splitlines()[-1]) == {'matched': 0, 'estimates': 0}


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
