"""The bare chain: the loop's topology in rclpy with nothing else, the physical limit the product
is measured against (``make bench``; asserts nothing).

plant -> observer and PID -> compensator -> plant, one-joint ``sensor_msgs/JointState`` stamped by
sample, callbacks that forward and pair by stamp but do no control work, the EventsExecutor,
keep-last 1, volatile, reliable, unrecorded. The plant's loop thread keeps the period on the wall
clock: at period k it applies the newest command it has (the age: k minus the sample that command
was computed from), then publishes sample k.

    python bare_chain.py ROLE RATE_HZ SECONDS     ROLE: plant, observer, controller, compensator,
                                                  composed (all four in this process), or owning
                                                  (composed, the plant's loop runs the executor)

RATE_HZ 0: lockstep instead (sample k + 1 goes out when the command for k is back), SECONDS
then the number of steps. ``BARE_LEVERS=PRIORITY,CPU`` runs the loop thread at SCHED_FIFO PRIORITY
on CPU alone, as the product's ``plant.rt_priority`` and ``plant.loop_cpu`` do (the same function).
The plant (or ``composed``) prints its figures as one JSON line and exits; the others spin until
SIGINT.
"""
import json
import os
import sys
import threading
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from backlash_control.ros.dds import apply_dds_environment
from backlash_control.ros.executable import make_executor
from plant_node.realtime import apply_levers

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)


def stamp_of(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def joint_state(stamp: int, value: float = 0.0) -> JointState:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    m.name = ['motor']
    m.velocity = [value]
    m.effort = [value]
    return m


def paired(node, inputs, output):
    """Subscribe to ``inputs``; publish on ``output`` once every input has a sample's stamp."""
    pub = node.create_publisher(JointState, output, QOS)
    pending: dict[int, set] = {}

    def on(name):
        def callback(msg):
            stamp = stamp_of(msg)
            got = pending.setdefault(stamp, set())
            got.add(name)
            if len(got) == len(inputs):
                for old in [s for s in pending if s <= stamp]:
                    del pending[old]
                pub.publish(joint_state(stamp))
        return callback
    for name in inputs:
        node.create_subscription(JointState, name, on(name), QOS)


def observer(node):
    paired(node, ('joint_states',), 'gear_torque_estimate')


def controller(node):
    paired(node, ('joint_states', 'speed_reference'), 'torque_reference')


def compensator(node):
    paired(node, ('torque_reference', 'gear_torque_estimate'), 'motor_torque_command')


def spin_until(executor, deadline: float) -> None:
    """Run the executor's events until ``deadline`` (``time.perf_counter``)."""
    while (left := deadline - time.perf_counter()) > 0:
        executor.spin_once(timeout_sec=left)


class Plant:
    def __init__(self, node, rate_hz: float, seconds: float):
        self.node = node
        self.period_ns = round(1e9 / rate_hz) if rate_hz else 0
        self.steps = int(seconds * rate_hz)
        self.js = node.create_publisher(JointState, 'joint_states', QOS)
        self.ref = node.create_publisher(JointState, 'speed_reference', QOS)
        self.latest: int | None = None
        self.lock = threading.Lock()
        self.ages: list[int] = []
        self.levers: dict = {}
        node.create_subscription(JointState, 'motor_torque_command', self.on_command, QOS)

    def on_command(self, msg):
        with self.lock:
            self.latest = stamp_of(msg)

    def matched(self) -> bool:
        return (self.js.get_subscription_count() >= 2 and self.ref.get_subscription_count() >= 1
                and self.node.count_publishers('motor_torque_command') >= 1)

    def loop(self, wait=None):
        levers = os.environ.get('BARE_LEVERS')
        if levers:
            priority, cpu = (int(x) for x in levers.split(','))
            self.levers = apply_levers(priority, cpu)
        t0 = time.perf_counter()
        stamp0 = time.time_ns()
        steps = {}
        source = None
        for k in range(self.steps):
            deadline = t0 + k * self.period_ns * 1e-9
            if wait is not None:
                wait(deadline)
            elif (delay := deadline - time.perf_counter()) > 0:
                time.sleep(delay)
            with self.lock:
                latest, self.latest = self.latest, None
            if latest is not None:
                source = steps.get(latest, source)
            if source is not None:
                self.ages.append(k - source)
            stamp = stamp0 + k * self.period_ns
            steps[stamp] = k
            self.ref.publish(joint_state(stamp))
            self.js.publish(joint_state(stamp))

    def owned_loop(self, executor):
        """The loop thread owns the executor: between two periods it runs the chain's events
        itself (no second thread handing the GIL back and forth)."""
        self.loop(wait=lambda deadline: spin_until(executor, deadline))

    def lockstep(self, executor, steps: int) -> dict:
        """Sample k + 1 out once the command for sample k is back; steps per second."""
        t0 = time.perf_counter()
        for k in range(steps):
            stamp = k * 1_000_000
            self.ref.publish(joint_state(stamp))
            self.js.publish(joint_state(stamp))
            while self.latest != stamp:
                executor.spin_once(timeout_sec=1.0)
        return {'steps': steps, 'steps_per_s': steps / (time.perf_counter() - t0)}

    def summary(self) -> dict:
        ages = sorted(self.ages) or [0]
        return {'periods': self.steps, 'age_one_fraction': ages.count(1) / len(ages),
                'age_p50': ages[len(ages) // 2], 'age_p99': ages[int(0.99 * len(ages))],
                'age_max': ages[-1], 'levers': self.levers}


def main(role: str, rate_hz: float, seconds: float) -> None:
    apply_dds_environment()
    rclpy.init()
    executor = make_executor()
    together = role in ('composed', 'owning')
    roles = ('observer', 'controller', 'compensator') if together else (role,)
    plant = None
    for r in roles + (('plant',) if together else ()):
        node = rclpy.create_node(f'bare_{r}')
        executor.add_node(node)
        if r == 'plant':
            plant = Plant(node, rate_hz, seconds)
        else:
            globals()[r](node)
    try:
        if plant is None:
            while rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
            return
        end = time.monotonic() + 60.0
        while not plant.matched() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        time.sleep(0.5)                 # the matches of the other readers complete too
        if rate_hz == 0:
            print(json.dumps(plant.lockstep(executor, int(seconds))), flush=True)
            return
        if role == 'owning':
            plant.owned_loop(executor)
            print(json.dumps(plant.summary()), flush=True)
            return
        sys.setswitchinterval(2e-4)     # as the product's bridge does: the GIL every 0.2 ms
        thread = threading.Thread(target=plant.loop, name='bare_plant_loop')
        thread.start()
        wait = float(os.environ.get('BARE_SPIN_TIMEOUT', '0.01'))
        while thread.is_alive():
            executor.spin_once(timeout_sec=wait)
        print(json.dumps(plant.summary()), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main(sys.argv[1], float(sys.argv[2]), float(sys.argv[3]))
