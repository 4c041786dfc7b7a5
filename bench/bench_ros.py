"""Speed of the distributed loop (prints figures; asserts nothing).

    make bench

Measures, in the same run: the one-hop DDS latency between two processes (half a ping-pong round
trip, std_msgs/Float64, the loop's QoS and executor), then lockstep steps per second of a scenario
with the four nodes as processes and composed in one process. The loop's critical path is three
hops per step (plant -> observer or PID -> compensator -> plant), so the process-mode limit is
about 1 / (3 x one hop).
"""
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ECHO = r'''
import rclpy
from std_msgs.msg import Float64
from backlash_control.ros.executable import make_executor
from backlash_control.ros.interfaces import LOOP_QOS
rclpy.init()
node = rclpy.create_node('bench_echo')
pub = node.create_publisher(Float64, 'pong', LOOP_QOS.to_rclpy())
node.create_subscription(Float64, 'ping', lambda m: pub.publish(m), LOOP_QOS.to_rclpy())
ex = make_executor()
ex.add_node(node)
try:
    while rclpy.ok():
        ex.spin_once(timeout_sec=0.1)   # EventsExecutor.spin() busy-waits at 100 % CPU here
except (KeyboardInterrupt, Exception):
    pass
'''


def one_hop_latency(n=3000):
    import rclpy
    from std_msgs.msg import Float64

    from backlash_control.ros.executable import make_executor
    from backlash_control.ros.interfaces import LOOP_QOS
    echo = subprocess.Popen([sys.executable, '-c', ECHO], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    rclpy.init()
    node = rclpy.create_node('bench_ping')
    got = []
    pub = node.create_publisher(Float64, 'ping', LOOP_QOS.to_rclpy())
    node.create_subscription(Float64, 'pong', lambda m: got.append(time.perf_counter()),
                             LOOP_QOS.to_rclpy())
    ex = make_executor()
    ex.add_node(node)
    try:
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() < 1 or node.count_publishers('pong') < 1:
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise RuntimeError('echo process never matched')
        time.sleep(0.5)
        rtts = []
        for i in range(n):
            t0 = time.perf_counter()
            before = len(got)
            pub.publish(Float64(data=float(i)))
            while len(got) == before:
                ex.spin_once(timeout_sec=1.0)
            rtts.append(got[-1] - t0)
        return statistics.median(rtts[200:]) / 2
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        echo.terminate()
        echo.wait()


def run(mode_args, scenario='fig16'):
    exe = Path(sys.executable).parent / 'backlash-testbench'
    out = subprocess.run([str(exe), 'run', '--scenario', scenario, '--json', *mode_args],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def recorder_throughput():
    """Messages per second BagRecorder writes, on the real message mix of a recorded run."""
    import tempfile

    from rosbags.rosbag2 import Reader

    from backlash_control.tools.bag import BagRecorder
    ref = Path(__file__).resolve().parent.parent / 'bags' / 'reference' / 'fig16'
    with Reader(ref) as reader:
        conns = [(c.topic, c.msgtype) for c in reader.connections]
        msgs = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    with tempfile.TemporaryDirectory() as tmp:
        rec = BagRecorder(Path(tmp) / 'bag')
        for topic, msgtype in conns:
            rec.add_topic(topic, msgtype)
        t0 = time.perf_counter()
        for topic, t, data in msgs:
            rec.write(topic, t, data)
        rec.close()
        wall = time.perf_counter() - t0
    return len(msgs) / wall, len(msgs)


def main():
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', '97')
    rate, n = recorder_throughput()
    print(f'recorder throughput: {rate:,.0f} messages/s ({n} messages of a recorded fig16 run, '
          'written and finalized)')
    hop = one_hop_latency()
    unrecorded = max((run(['--no-record']) for _ in range(2)), key=lambda r: r['steps_per_s'])
    with tempfile.TemporaryDirectory() as tmp:
        procs = max((run(['--bag-dir', f'{tmp}/bag{i}']) for i in range(2)),
                    key=lambda r: r['steps_per_s'])
    composed = run(['--composed', '--no-record'])
    print(f'recording cost: {unrecorded["steps_per_s"]:,.0f} steps/s unrecorded, '
          f'{procs["steps_per_s"]:,.0f} recorded -> step time ratio '
          f'{unrecorded["steps_per_s"] / procs["steps_per_s"]:.2f} (aim: below 1.20; best of 2)')
    chain = 3 * hop
    step_p = 1.0 / procs['steps_per_s']
    print(f'one-hop DDS latency between two processes (median): {hop * 1e6:.0f} us '
          f'-> chain limit 3 hops = {chain * 1e6:.0f} us/step = {1 / chain:,.0f} steps/s')
    print(f'processes: {procs["steps_per_s"]:,.0f} steps/s ({step_p * 1e6:.0f} us/step), '
          f'{step_p / chain:.2f} x the chain limit (aim: within 1.5 x)')
    print(f'composed:  {composed["steps_per_s"]:,.0f} steps/s '
          f'({1e6 / composed["steps_per_s"]:.0f} us/step; aim: 10,000 steps/s)')
    print(f'metrics equal: {procs["metrics"] == composed["metrics"]}')


if __name__ == '__main__':
    main()
