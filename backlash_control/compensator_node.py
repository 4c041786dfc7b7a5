"""Node ``gear_torque_compensator``: ``torque_reference`` + ``gear_torque_estimate`` ->
``motor_torque_command`` (std_msgs/Float64), Tm = Tm* + Kpf (T_hat_g - Kb Tm*).

Parameter ``Kpf`` may be changed while running; the change takes effect at the next step.
"""
from __future__ import annotations

import sys

from rclpy.node import Node
from std_msgs.msg import Float64

from .errors import InputError
from .params import COMPENSATOR
from .ros_common import (GEAR_TORQUE_ESTIMATE, LOOP_QOS, MOTOR_TORQUE_COMMAND, TORQUE_REFERENCE,
                         Pairing, declare_and_validate, node_main, validating_callback)
from .testbench import build_compensator


class GearTorqueCompensatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__(COMPENSATOR, **kwargs)
        self.params = declare_and_validate(self, COMPENSATOR)
        self.compensator = build_compensator(self.params)
        self._pending_Kpf = None
        self.add_on_set_parameters_callback(
            validating_callback(COMPENSATOR, self.params, self._accept))
        self.pairing = Pairing(('reference', 'estimate'), self.on_step)
        self.pub = self.create_publisher(Float64, MOTOR_TORQUE_COMMAND, LOOP_QOS)
        self.create_subscription(Float64, TORQUE_REFERENCE,
                                 lambda m: self.pairing.put('reference', m.data), LOOP_QOS)
        self.create_subscription(Float64, GEAR_TORQUE_ESTIMATE,
                                 lambda m: self.pairing.put('estimate', m.data), LOOP_QOS)

    def _accept(self, p):
        self._pending_Kpf = p['Kpf']

    def on_step(self, reference: float, estimate: float) -> None:
        if self._pending_Kpf is not None:
            self.compensator.set_Kpf(self._pending_Kpf)
            self._pending_Kpf = None
        try:
            out = self.compensator.update(reference, estimate)
        except InputError as exc:
            self.get_logger().error(f'non-finite input, step skipped: {exc}')
            return
        self.pub.publish(Float64(data=out))


def main(args=None):
    sys.exit(node_main(GearTorqueCompensatorNode, 'gear_torque_compensator', args))
