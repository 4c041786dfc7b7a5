"""A foreign node on the run's domain: answers every joint_states sample with TORQUE N*m on
motor_torque_command, stamped like the sample, with rclpy's default QoS — as a stray teleop node,
a test script or a second testbench's compensator would. ``make faults`` and the tests start it
next to a run; the bridge must apply none of its torque.

    python bench/rogue.py [TORQUE] [--join-after S]

``--join-after S``: listen first, and create the publisher at the first sample stamped S seconds
or more after the first sample heard (the run's own time: sim time in lockstep, the schedule on
the wall clock), so a rogue started before the run joins it at a known point however slowly it
started. Prints ``rogue: listening`` once its subscription exists.
"""
import argparse

import rclpy
from sensor_msgs.msg import JointState

from backlash_control.ros.interfaces import JOINT_STATES, MOTOR_TORQUE_COMMAND, stamp_ns

#: What the rogue commands (N*m) unless told.
TORQUE = 5.0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('torque', nargs='?', type=float, default=TORQUE, help='N*m')
    ap.add_argument('--join-after', type=float, default=None, metavar='S',
                    help='publish from the first sample stamped S s after the first heard '
                         '(default: publish from the start)')
    args = ap.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('rogue')
    pub = None if args.join_after is not None else node.create_publisher(
        JointState, MOTOR_TORQUE_COMMAND.topic, 10)
    first_ns = None

    def on_sample(m):
        nonlocal pub, first_ns
        first_ns = stamp_ns(m) if first_ns is None else first_ns
        if pub is None and stamp_ns(m) - first_ns >= args.join_after * 1e9:
            pub = node.create_publisher(JointState, MOTOR_TORQUE_COMMAND.topic, 10)
        if pub is not None:
            c = JointState()
            c.header.stamp = m.header.stamp
            c.name = ['motor']
            c.effort = [args.torque]
            pub.publish(c)
    node.create_subscription(JointState, JOINT_STATES.topic, on_sample, 10)
    print('rogue: listening', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass


if __name__ == '__main__':
    main()
