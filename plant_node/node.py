"""Node ``plant``: the bench. Publishes ``joint_states``, ``speed_reference``, ``load_torque`` and
``/clock``; applies ``motor_torque_command``; plays the scenario.

Lockstep (backend ``sim``): the plant publishes sample k, waits for command k, applies it for one
period, and only then publishes sample k+1 — so one message per topic is in flight and every node
pairs its inputs by order alone. The run begins when ``~/start`` (std_srvs/Trigger) is called.
Before each step listed in ``hold_steps`` the plant holds (status ``held``) until ``~/start`` is
called again: the launcher changes parameters there, so a scheduled retune takes effect exactly at
that step whatever the DDS latency.
"""
from __future__ import annotations

import json
import math
import sys

from builtin_interfaces.msg import Time
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from backlash_control.errors import InputError
from backlash_control.params import PLANT
from backlash_control.ros_common import (JOINT_NAMES, JOINT_STATES, LOAD_TORQUE, LOOP_QOS,
                                         MOTOR_TORQUE_COMMAND, RUN_STATUS, SPEED_REFERENCE,
                                         declare_and_validate, node_main)
from backlash_control.testbench import ScenarioSignals, build_plant

from .backends import BACKENDS, PlantBackend

STATUS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


def stamp(step: int, period_ns: int) -> Time:
    """Simulation time of sample ``step`` as a ROS time, exact in integer nanoseconds."""
    ns = step * period_ns
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class PlantNode(Node):
    def __init__(self, **kwargs):
        super().__init__(PLANT, **kwargs)
        self.params = declare_and_validate(self, PLANT)
        p = self.params
        self.backend: PlantBackend = BACKENDS[p['backend']](build_plant(p), p['control_period'])
        self.signals = ScenarioSignals.from_params(p)
        self.period_ns = round(p['control_period'] * 1e9)
        self.step = 0
        self.hold_steps = set(p['hold_steps'])
        self.state = 'ready'
        self.rejected_commands = 0
        self.pub_clock = self.create_publisher(Clock, '/clock', LOOP_QOS)
        self.pub_ref = self.create_publisher(Float64, SPEED_REFERENCE, LOOP_QOS)
        self.pub_load = self.create_publisher(Float64, LOAD_TORQUE, LOOP_QOS)
        self.pub_js = self.create_publisher(JointState, JOINT_STATES, LOOP_QOS)
        self.pub_status = self.create_publisher(String, RUN_STATUS, STATUS_QOS)
        self.create_subscription(Float64, MOTOR_TORQUE_COMMAND, self.on_command, LOOP_QOS)
        self.create_service(Trigger, '~/start', self.on_start)
        self.publish_status()
        self.get_logger().info(f'backend {p["backend"]}: {self.signals.steps} steps of '
                               f'{p["control_period"]:g} s, waiting for ~/start')

    def publish_status(self) -> None:
        self.pub_status.publish(String(data=json.dumps({
            'state': self.state, 'step': self.step, 'steps': self.signals.steps,
            'rejected_commands': self.rejected_commands})))

    def on_start(self, request, response):
        if self.state not in ('ready', 'held'):
            response.success, response.message = False, f'already {self.state}'
            return response
        self.state = 'running'
        self.publish_status()
        self.publish_sample()
        response.success = True
        response.message = f'running from step {self.step} of {self.signals.steps}'
        return response

    def publish_sample(self) -> None:
        k = self.step
        t = stamp(k, self.period_ns)
        ref, dist = self.signals.at(k)
        m = self.backend.read()
        js = JointState()
        js.header.stamp = t
        js.name = list(JOINT_NAMES)
        js.position = list(m.positions)
        js.velocity = list(m.velocities)
        js.effort = list(m.efforts)
        # What the loop waits for goes out first; /clock and load_torque are for the record.
        self.pub_ref.publish(Float64(data=ref))
        self.pub_js.publish(js)
        self.pub_load.publish(Float64(data=dist))
        self.pub_clock.publish(Clock(clock=t))

    def on_command(self, msg: Float64) -> None:
        if self.state != 'running':
            self.get_logger().warning(f'motor_torque_command while {self.state}: ignored')
            return
        command = msg.data
        if not math.isfinite(command):
            self.rejected_commands += 1
            self.get_logger().error(f'step {self.step}: non-finite command {command!r} '
                                    'rejected, zero torque applied')
            command = 0.0
        _, dist = self.signals.at(self.step)
        try:
            self.backend.write(command, dist)
        except InputError as exc:
            self.get_logger().error(f'step {self.step}: {exc}')
            return
        self.step += 1
        if self.step in self.hold_steps and self.step < self.signals.steps:
            self.state = 'held'
            self.publish_status()
        elif self.step < self.signals.steps:
            self.publish_sample()
        else:
            self.state = 'done'
            self.publish_status()
            self.get_logger().info(f'run complete: {self.step} steps')

    def destroy_node(self):
        self.backend.close()
        return super().destroy_node()


def main(args=None):
    sys.exit(node_main(PlantNode, 'plant_node', args))
