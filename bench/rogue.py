"""A foreign node on the run's domain: answers every joint_states sample with TORQUE N*m on
motor_torque_command, stamped like the sample, with rclpy's default QoS — as a stray teleop node,
a test script or a second testbench's compensator would. ``make faults`` and the tests start it
next to a run; the bridge must apply none of its torque.

    python bench/rogue.py [TORQUE] [--join-after S] [--copy-seal | --stray TOPIC]

``--join-after S``: listen first, and create the publisher at the first sample stamped S seconds
or more after the first sample heard (the run's own time: sim time in lockstep, the schedule on
the wall clock), so a rogue started before the run joins it at a known point however slowly it
started. Prints ``rogue: listening`` once its subscription exists.

``--copy-seal``: each command carries the header.frame_id of the newest motor_torque_command the
rogue has heard (the run's seal, copied). ``--stray TOPIC`` (joint_states or speed_reference):
instead of commands, one message on TOPIC stamped with the wall clock, as any ROS node stamps
(joint_states: the three joints at 1 rad/s; speed_reference: 1 rad/s), then nothing.
"""
import argparse

import rclpy
from sensor_msgs.msg import JointState

from backlash_control.ros.interfaces import (
    JOINT_NAMES,
    JOINT_STATES,
    MOTOR_TORQUE_COMMAND,
    SPEED_REFERENCE,
    stamp_ns,
)

#: What a stray sends on each topic it can be told to.
STRAYS = {JOINT_STATES.topic: dict(name=list(JOINT_NAMES), position=[0.0] * 3,
                                   velocity=[1.0] * 3, effort=[1.0] * 3),
          SPEED_REFERENCE.topic: dict(name=['motor'], velocity=[1.0])}
#: Who subscribes to each: the stray goes out once all of them have matched it.
TABLE = {i.topic: i.subscribers for i in (JOINT_STATES, SPEED_REFERENCE)}

#: What the rogue commands (N*m) unless told.
TORQUE = 5.0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('torque', nargs='?', type=float, default=TORQUE, help='N*m')
    ap.add_argument('--join-after', type=float, default=None, metavar='S',
                    help='publish from the first sample stamped S s after the first heard '
                         '(default: publish from the start)')
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument('--copy-seal', action='store_true',
                      help="copy the run's seal (header.frame_id) from its commands")
    mode.add_argument('--stray', choices=sorted(STRAYS), default=None,
                      help='one wall-stamped message on this topic instead of commands')
    args = ap.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('rogue')
    topic = args.stray or MOTOR_TORQUE_COMMAND.topic
    pub = None if args.join_after is not None else node.create_publisher(JointState, topic, 10)
    first_ns = None
    seal = ['']
    sent = [0]
    if args.copy_seal:
        node.create_subscription(JointState, MOTOR_TORQUE_COMMAND.topic,
                                 lambda m: seal.__setitem__(0, m.header.frame_id), 10)

    def on_sample(m):
        nonlocal pub, first_ns
        first_ns = stamp_ns(m) if first_ns is None else first_ns
        if pub is None and stamp_ns(m) - first_ns >= args.join_after * 1e9:
            pub = node.create_publisher(JointState, topic, 10)
        if pub is None:
            return
        if args.stray:
            if sent[0] == 0 and pub.get_subscription_count() >= len(TABLE[args.stray]):
                c = JointState(**STRAYS[args.stray])
                c.header.stamp = node.get_clock().now().to_msg()
                pub.publish(c)
                sent[0] += 1
                print(f'rogue: sent one {args.stray}', flush=True)
            return
        c = JointState()
        c.header.stamp = m.header.stamp
        c.header.frame_id = seal[0]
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
