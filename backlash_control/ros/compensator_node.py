"""Node ``gear_torque_compensator``: ``torque_reference`` + ``gear_torque_estimate`` ->
``motor_torque_command``, Tm = Tm* + Kpf (T_hat_g - Kb Tm*).

The two inputs are paired by the sample they were computed from (their header stamps), and the
command carries that stamp on, sealed as the run's (the plant applies no other:
:mod:`~backlash_control.ros.seal`). ``Kpf`` may be changed while running; the change takes
effect at the next step.
"""
from __future__ import annotations

import sys

from ..errors import InputError
from ..params.specs import COMPENSATOR
from ..params.wiring import build_compensator, retune_compensator
from .block_node import BlockNode, ScalarPublisher
from .executable import node_main
from .interfaces import GEAR_TORQUE_ESTIMATE, MOTOR_TORQUE_COMMAND, TORQUE_REFERENCE
from .pairing import Pairing


class GearTorqueCompensatorNode(BlockNode):
    TASK = 'gear torque compensation'

    def __init__(self, **kwargs):
        super().__init__(COMPENSATOR, retune_compensator, **kwargs)
        self.compensator = build_compensator(self.params)
        self.pairing = Pairing(('reference', 'estimate'), self.on_step, self.report_mismatch,
                               newest=self.wall_clock)
        self.pub = ScalarPublisher(self, MOTOR_TORQUE_COMMAND, self.sealer)
        self.pair_scalar(TORQUE_REFERENCE, 'reference')
        self.pair_scalar(GEAR_TORQUE_ESTIMATE, 'estimate')

    def on_step(self, stamp: int, reference: float, estimate: float) -> None:
        self.apply_pending(self.compensator)
        try:
            out = self.compensator.update(reference, estimate)
        except InputError as exc:
            self.dropped_malformed(f'non-finite input, step skipped: {exc}')
            return
        self.pub.publish(out, stamp)
        self.count_output(stamp)


def main(args=None):
    sys.exit(node_main(GearTorqueCompensatorNode, 'gear_torque_compensator', args))
