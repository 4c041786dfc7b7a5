"""Node ``gear_torque_observer``: ``joint_states`` -> ``gear_torque_estimate`` (std_msgs/Float64).

A thin adapter around :class:`~backlash_control.observer.GearTorqueObserver`: wm is the velocity of
joint ``motor``; the applied torque of the last period is that joint's effort.
"""
from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from .errors import InputError
from .params import OBSERVER
from .ros_common import (GEAR_TORQUE_ESTIMATE, JOINT_STATES, LOOP_QOS, declare_and_validate,
                         node_main, validating_callback)
from .testbench import build_observer


class GearTorqueObserverNode(Node):
    def __init__(self, **kwargs):
        super().__init__(OBSERVER, **kwargs)
        self.params = declare_and_validate(self, OBSERVER)
        self.observer = build_observer(self.params)
        self._pending = None
        self.add_on_set_parameters_callback(
            validating_callback(OBSERVER, self.params, self._accept))
        self.pub = self.create_publisher(Float64, GEAR_TORQUE_ESTIMATE, LOOP_QOS)
        self.sub = self.create_subscription(JointState, JOINT_STATES, self.on_joint_states,
                                            LOOP_QOS)

    def _accept(self, p):
        self._pending = p     # applied at the next step boundary, never mid-step

    def on_joint_states(self, msg: JointState) -> None:
        if self._pending is not None:
            self.observer.set_bandwidth(self._pending['bandwidth'])
            self._pending = None
        try:
            i = list(msg.name).index('motor')
            estimate = self.observer.step(msg.velocity[i], msg.effort[i])
        except (ValueError, IndexError, InputError) as exc:
            self.get_logger().error(f'malformed joint_states, step skipped: {exc}')
            return
        self.pub.publish(Float64(data=estimate))


def main(args=None):
    sys.exit(node_main(GearTorqueObserverNode, 'gear_torque_observer', args))
