"""Node ``gear_torque_observer``: ``joint_states`` -> ``gear_torque_estimate`` (std_msgs/Float64).

A thin adapter around :class:`~backlash_control.observer.GearTorqueObserver`: wm is the velocity of
joint ``motor``; the applied torque of the last period is that joint's effort. ``bandwidth`` may be
changed while running.
"""
from __future__ import annotations

import sys

from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from .errors import InputError
from .params import OBSERVER
from .ros_common import GEAR_TORQUE_ESTIMATE, JOINT_STATES, LOOP_QOS, BlockNode, node_main
from .testbench import build_observer, retune_observer


class GearTorqueObserverNode(BlockNode):
    def __init__(self, **kwargs):
        super().__init__(OBSERVER, retune_observer, **kwargs)
        self.observer = build_observer(self.params)
        self.pub = self.create_publisher(Float64, GEAR_TORQUE_ESTIMATE, LOOP_QOS)
        self.create_subscription(JointState, JOINT_STATES, self.on_joint_states, LOOP_QOS)

    def on_joint_states(self, msg: JointState) -> None:
        self.apply_pending(self.observer)
        try:
            i = list(msg.name).index('motor')
            estimate = self.observer.step(msg.velocity[i], msg.effort[i])
        except (ValueError, IndexError, InputError) as exc:
            self.get_logger().error(f'malformed joint_states, step skipped: {exc}')
            return
        self.pub.publish(Float64(data=estimate))


def main(args=None):
    sys.exit(node_main(GearTorqueObserverNode, 'gear_torque_observer', args))
