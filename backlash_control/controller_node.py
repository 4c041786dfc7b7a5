"""Node ``speed_controller``: ``joint_states`` + ``speed_reference`` -> ``torque_reference`` (Tm*).

A thin adapter around :class:`~backlash_control.pid.TwoDofPid`. Gains come from the parameters, or
from the CDM design of the model (and eq. 19) when ``gains_from_design`` is true.
"""
from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from .design import speed_controller_design
from .errors import InputError
from .params import CONTROLLER, PlantModel
from .ros_common import (JOINT_STATES, LOOP_QOS, SPEED_REFERENCE, TORQUE_REFERENCE, Pairing,
                         declare_and_validate, node_main, validating_callback)
from .testbench import build_controller


class SpeedControllerNode(Node):
    def __init__(self, **kwargs):
        super().__init__(CONTROLLER, **kwargs)
        self.params = declare_and_validate(self, CONTROLLER)
        self.pid, design = build_controller(self.params)
        g = design.gains
        self.get_logger().info(
            f'gains ({design.source}): Kp={g.Kp:.6g} Ki={g.Ki:.6g} Kd={g.Kd:.6g} '
            f'b={g.setpoint_weight:g}' + ('; Kd adjusted by eq. (19)' if design.Kd_adjusted else ''))
        self._pending = None
        self.add_on_set_parameters_callback(
            validating_callback(CONTROLLER, self.params, self._accept))
        self.pairing = Pairing(('state', 'reference'), self.on_step)
        self.pub = self.create_publisher(Float64, TORQUE_REFERENCE, LOOP_QOS)
        self.create_subscription(JointState, JOINT_STATES,
                                 lambda m: self.pairing.put('state', m), LOOP_QOS)
        self.create_subscription(Float64, SPEED_REFERENCE,
                                 lambda m: self.pairing.put('reference', m.data), LOOP_QOS)

    def _accept(self, p):
        self._pending = speed_controller_design(PlantModel.from_params(p), p).gains

    def on_step(self, state: JointState, reference: float) -> None:
        if self._pending is not None:
            self.pid.set_gains(self._pending)
            self._pending = None
        try:
            i = list(state.name).index('motor')
            out = self.pid.update(reference, state.velocity[i])
        except (ValueError, IndexError, InputError) as exc:
            self.get_logger().error(f'malformed input, step skipped: {exc}')
            return
        self.pub.publish(Float64(data=out))


def main(args=None):
    sys.exit(node_main(SpeedControllerNode, 'speed_controller', args))
