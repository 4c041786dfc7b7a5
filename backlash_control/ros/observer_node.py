"""Node ``gear_torque_observer``: ``joint_states`` -> ``gear_torque_estimate``, stamped with the
sample it was estimated from.

A thin adapter around :class:`~backlash_control.core.observer.GearTorqueObserver`: wm is the
velocity of joint ``motor``; the applied torque of the last period is that joint's effort.
``bandwidth`` may be changed while running.
"""
from __future__ import annotations

import sys

from ..errors import InputError
from ..params.specs import OBSERVER
from ..params.wiring import build_observer, retune_observer
from .block_node import BlockNode, ScalarPublisher
from .executable import node_main
from .interfaces import GEAR_TORQUE_ESTIMATE, JOINT_STATES, joint_sample, stamp_ns


class GearTorqueObserverNode(BlockNode):
    TASK = 'gear torque estimate'

    def __init__(self, **kwargs):
        super().__init__(OBSERVER, retune_observer, **kwargs)
        self.observer = build_observer(self.params)
        self.pub = ScalarPublisher(self, GEAR_TORQUE_ESTIMATE, self.sealer)
        self.loop_input(JOINT_STATES, self.on_joint_states)

    def on_joint_states(self, msg) -> None:
        self.apply_pending(self.observer)
        try:
            velocity, effort = joint_sample(msg)
            estimate = self.observer.step(velocity, effort, self.interval(stamp_ns(msg)))
        except (ValueError, InputError) as exc:
            self.dropped_malformed(f'malformed joint_states, step skipped: {exc}')
            return
        stamp = stamp_ns(msg)
        self.pub.publish(estimate, stamp)
        self.count_output(stamp)


def main(args=None):
    sys.exit(node_main(GearTorqueObserverNode, 'gear_torque_observer', args))
