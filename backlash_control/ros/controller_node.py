"""Node ``speed_controller``: ``joint_states`` + ``speed_reference`` -> ``torque_reference`` (Tm*),
paired and stamped by sample.

A thin adapter around :class:`~backlash_control.core.pid.TwoDofPid`. Gains come from the
parameters, or from the CDM design of the model (and eq. 19) when ``gains_from_design`` is true.
Live changes are rejected when they would make the loop unstable (eq. 18, Hurwitz, and the
sampled loop with the observer and compensator as they are: :class:`~.loop_view.LoopView`).
"""
from __future__ import annotations

import sys

from ..errors import InputError
from ..params.specs import CONTROLLER
from ..params.wiring import build_controller, retune_controller
from .block_node import BlockNode, ScalarPublisher
from .executable import node_main
from .interfaces import JOINT_STATES, SPEED_REFERENCE, TORQUE_REFERENCE, joint_sample, stamp_ns
from .pairing import Pairing


class SpeedControllerNode(BlockNode):
    TASK = 'speed control'

    def __init__(self, **kwargs):
        super().__init__(CONTROLLER, retune_controller, **kwargs)
        self.pid, design = build_controller(self.params)
        g = design.gains
        self.get_logger().info(
            f'gains ({design.source}): Kp={g.Kp:.6g} Ki={g.Ki:.6g} Kd={g.Kd:.6g} '
            f'b={g.setpoint_weight:g}' + ('; Kd adjusted by eq. '
                                          '(19)' if design.Kd_adjusted else ''))
        self.pairing = Pairing(('state', 'reference'), self.on_step, self.report_mismatch,
                               newest=self.wall_clock)
        self.pub = ScalarPublisher(self, TORQUE_REFERENCE, self.sealer)
        self.loop_input(JOINT_STATES, lambda m: self.pairing.put('state', stamp_ns(m), m))
        self.pair_scalar(SPEED_REFERENCE, 'reference')

    def on_step(self, stamp: int, state, reference: float) -> None:
        self.apply_pending(self.pid)
        try:
            out = self.pid.update(reference, joint_sample(state)[0], self.interval(stamp))
        except (ValueError, InputError) as exc:
            self.dropped_malformed(f'malformed input, step skipped: {exc}')
            return
        self.pub.publish(out, stamp)
        self.count_output(stamp)


def main(args=None):
    sys.exit(node_main(SpeedControllerNode, 'speed_controller', args))
