"""Node ``gear_torque_compensator``: ``torque_reference`` + ``gear_torque_estimate`` ->
``motor_torque_command`` (std_msgs/Float64), Tm = Tm* + Kpf (T_hat_g - Kb Tm*).

Parameter ``Kpf`` may be changed while running; the change takes effect at the next step.
"""
from __future__ import annotations

import sys

from std_msgs.msg import Float64

from ..errors import InputError
from ..params.specs import COMPENSATOR
from ..params.wiring import build_compensator, retune_compensator
from .block_node import BlockNode, Pairing, node_main, publisher, subscription
from .interfaces import GEAR_TORQUE_ESTIMATE, MOTOR_TORQUE_COMMAND, TORQUE_REFERENCE


class GearTorqueCompensatorNode(BlockNode):
    def __init__(self, **kwargs):
        super().__init__(COMPENSATOR, retune_compensator, **kwargs)
        self.compensator = build_compensator(self.params)
        self.pairing = Pairing(('reference', 'estimate'), self.on_step)
        self.pub = publisher(self, MOTOR_TORQUE_COMMAND)
        subscription(self, TORQUE_REFERENCE, lambda m: self.pairing.put('reference', m.data))
        subscription(self, GEAR_TORQUE_ESTIMATE, lambda m: self.pairing.put('estimate', m.data))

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
