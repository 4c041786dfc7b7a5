"""A foreign node on the run's domain: answers every joint_states sample with TORQUE N*m on
motor_torque_command, stamped like the sample, with rclpy's default QoS — as a stray teleop node,
a test script or a second testbench's compensator would. ``make faults`` and the tests start it
next to a run; the bridge must apply none of its torque.

    python bench/rogue.py [TORQUE]
"""
import sys

import rclpy
from sensor_msgs.msg import JointState

from backlash_control.ros.interfaces import JOINT_STATES, MOTOR_TORQUE_COMMAND

#: What the rogue commands (N*m) unless told.
TORQUE = 5.0


def main(argv=None) -> None:
    torque = float((argv or sys.argv[1:] or [TORQUE])[0])
    rclpy.init()
    node = rclpy.create_node('rogue')
    pub = node.create_publisher(JointState, MOTOR_TORQUE_COMMAND.topic, 10)

    def on_sample(m):
        c = JointState()
        c.header.stamp = m.header.stamp
        c.name = ['motor']
        c.effort = [torque]
        pub.publish(c)
    node.create_subscription(JointState, JOINT_STATES.topic, on_sample, 10)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass


if __name__ == '__main__':
    main()
