"""Node ``gear_torque_compensator``: ``torque_reference`` + ``gear_torque_estimate`` ->
``motor_torque_command`` (std_msgs/Float64), Tm = Tm* + Kpf (T_hat_g - Kb Tm*).

Parameter ``Kpf`` may be changed while running; the change takes effect at the next step.
"""
from __future__ import annotations

import sys

from std_msgs.msg import Float64

from .errors import InputError
from .params import COMPENSATOR
from .ros_common import (GEAR_TORQUE_ESTIMATE, LOOP_QOS, MOTOR_TORQUE_COMMAND, TORQUE_REFERENCE,
                         BlockNode, Pairing, node_main)
from .testbench import build_compensator, retune_compensator


class GearTorqueCompensatorNode(BlockNode):
    def __init__(self, **kwargs):
        super().__init__(COMPENSATOR, retune_compensator, **kwargs)
        self.compensator = build_compensator(self.params)
        self.pairing = Pairing(('reference', 'estimate'), self.on_step)
        self.pub = self.create_publisher(Float64, MOTOR_TORQUE_COMMAND, LOOP_QOS)
        self.create_subscription(Float64, TORQUE_REFERENCE,
                                 lambda m: self.pairing.put('reference', m.data), LOOP_QOS)
        self.create_subscription(Float64, GEAR_TORQUE_ESTIMATE,
                                 lambda m: self.pairing.put('estimate', m.data), LOOP_QOS)

    def on_step(self, reference: float, estimate: float) -> None:
        self.apply_pending(self.compensator)
        try:
            out = self.compensator.update(reference, estimate)
        except InputError as exc:
            self.get_logger().error(f'non-finite input, step skipped: {exc}')
            return
        self.pub.publish(Float64(data=out))


def main(args=None):
    sys.exit(node_main(GearTorqueCompensatorNode, 'gear_torque_compensator', args))
