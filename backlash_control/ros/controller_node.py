"""Node ``speed_controller``: ``joint_states`` + ``speed_reference`` -> ``torque_reference`` (Tm*).

A thin adapter around :class:`~backlash_control.core.pid.TwoDofPid`. Gains come from the
parameters, or from the CDM design of the model (and eq. 19) when ``gains_from_design`` is true.
Live changes are rejected when they would make the loop unstable (eq. 18, Hurwitz, and the
sampled loop with the observer and compensator as they are: :class:`~.loop_view.LoopView`).
"""
from __future__ import annotations

import sys

from std_msgs.msg import Float64

from ..errors import InputError
from ..params.specs import CONTROLLER
from ..params.wiring import build_controller, retune_controller
from .block_node import BlockNode, Pairing, node_main, publisher, subscription
from .interfaces import JOINT_STATES, SPEED_REFERENCE, TORQUE_REFERENCE


class SpeedControllerNode(BlockNode):
    def __init__(self, **kwargs):
        super().__init__(CONTROLLER, retune_controller, **kwargs)
        self.pid, design = build_controller(self.params)
        g = design.gains
        self.get_logger().info(
            f'gains ({design.source}): Kp={g.Kp:.6g} Ki={g.Ki:.6g} Kd={g.Kd:.6g} '
            f'b={g.setpoint_weight:g}' + ('; Kd adjusted by eq. (19)' if design.Kd_adjusted else ''))
        self.pairing = Pairing(('state', 'reference'), self.on_step)
        self.pub = publisher(self, TORQUE_REFERENCE)
        subscription(self, JOINT_STATES, lambda m: self.pairing.put('state', m))
        subscription(self, SPEED_REFERENCE, lambda m: self.pairing.put('reference', m.data))

    def on_step(self, state, reference: float) -> None:
        self.apply_pending(self.pid)
        try:
            i = list(state.name).index('motor')
            out = self.pid.update(reference, state.velocity[i])
        except (ValueError, IndexError, InputError) as exc:
            self.get_logger().error(f'malformed input, step skipped: {exc}')
            return
        self.pub.publish(Float64(data=out))


def main(args=None):
    sys.exit(node_main(SpeedControllerNode, 'speed_controller', args))
