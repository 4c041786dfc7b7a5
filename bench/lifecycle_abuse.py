"""Lifecycle abuse of a bridge started by hand (``plant_node``, lockstep, ``initial_state:
unconfigured``, a 1 ms period), through the standard lifecycle services: activate before
configure, configure twice, then a run whose bridge is shut down from active, and a command
arriving after that. The bridge must refuse what its state machine does not have, stop at once on
shutdown, apply nothing afterwards, and stay up answering. Prints one JSON line of what it saw;
``make faults`` and test_lifecycle judge it.

    python bench/lifecycle_abuse.py
"""
import json
import time

import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from backlash_control.ros.interfaces import JOINT_STATES, MOTOR_TORQUE_COMMAND, RUN_STATUS
from backlash_control.ros.seal import Sealer, run_key

#: The bridge's period this abuse expects (ns): its samples are stamped k times it.
PERIOD_NS = 1_000_000
#: How long any one thing may take (s).
WAIT_S = 30.0


class Abuser:
    """The lifecycle client, and a compensator of the run's own (sealed as nodes started by
    hand are)."""

    def __init__(self):
        self.node = rclpy.create_node('lifecycle_abuse')
        self.status: dict = {}
        self.samples: list[int] = []
        self.node.create_subscription(String, RUN_STATUS.topic,
                                      lambda m: self.status.update(json.loads(m.data)),
                                      RUN_STATUS.qos.to_rclpy())
        self.node.create_subscription(JointState, JOINT_STATES.topic,
                                      lambda m: self.samples.append(m.header.stamp.nanosec),
                                      JOINT_STATES.qos.to_rclpy())
        self.change = self.node.create_client(ChangeState, '/plant/change_state')
        self.get = self.node.create_client(GetState, '/plant/get_state')
        self.start = self.node.create_client(Trigger, '/plant/start')
        self.command = self.node.create_publisher(JointState, MOTOR_TORQUE_COMMAND.topic, 10)
        self.sealer = Sealer(run_key(''))

    def call(self, client, request):
        if not client.wait_for_service(timeout_sec=WAIT_S * 2):
            raise SystemExit(f'no {client.srv_name}')
        future = client.call_async(request)
        rclpy.spin_until_future_complete(self.node, future, timeout_sec=WAIT_S)
        if not future.done():
            raise SystemExit(f'{client.srv_name} did not answer')
        return future.result()

    def state(self) -> str:
        return self.call(self.get, GetState.Request()).current_state.label

    def transition(self, name: str) -> bool:
        transition = Transition(id=getattr(Transition, 'TRANSITION_' + name.upper()))
        return self.call(self.change, ChangeState.Request(transition=transition)).success

    def send(self, step: int) -> None:
        msg = JointState(name=['motor'], effort=[0.1])
        msg.header.stamp.nanosec = step * PERIOD_NS
        self.sealer.seal(MOTOR_TORQUE_COMMAND.key, msg)
        self.command.publish(msg)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.05)

    def wait(self, check, what: str) -> None:
        end = time.monotonic() + WAIT_S
        while not check():
            rclpy.spin_once(self.node, timeout_sec=0.05)
            if time.monotonic() > end:
                raise SystemExit(f'{what} within {WAIT_S:g} s; status {self.status}')


def main() -> int:
    rclpy.init()
    a = Abuser()
    out = {'activate_first': a.transition('activate'), 'after': a.state()}
    out['configure'] = a.transition('configure')
    out['configure_again'] = a.transition('configure')
    out['after_configure'] = a.state()
    out['activate'] = a.transition('activate')
    out['start'] = a.call(a.start, Trigger.Request()).success
    a.wait(lambda: a.command.get_subscription_count() > 0 and
           a.status.get('state') == 'running', 'no run')
    a.spin(0.5)                           # the bridge's volatile reader matches us too
    a.send(0)
    a.wait(lambda: PERIOD_NS in a.samples, 'command 0 not applied')    # step 1 was sampled
    out['shutdown'] = a.transition('active_shutdown')
    a.send(1)                             # the next command, to a bridge shut down
    a.spin(1.0)
    out['after_shutdown'] = a.state()
    out['samples'] = sorted(a.samples)
    a.wait(lambda: a.status.get('fault') is not None, 'no fault in the status')
    out['status'] = {k: a.status.get(k) for k in ('state', 'fault', 'step')}
    print(json.dumps(out), flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
