"""The loop's messages as published: encoded (byte for byte what rosbags writes, read back by
rclpy as the message) and read (as rclpy reads them; one that does not hold together refused),
and the container's loop record, framed into batches and read out of them.
The run it serves (the launcher recording from the batches) is in test_wall_clock."""
import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from backlash_control.ros import cdr, loop_record
from backlash_control.ros.interfaces import (
    LOOP,
    MOTOR_TORQUE_COMMAND,
    scalar_message,
    stamp_ns,
)

STORE = get_typestore(Stores.ROS2_JAZZY)

JOINT_STATES = [
    scalar_message(MOTOR_TORQUE_COMMAND, 1.25, Time(sec=3, nanosec=999_999_999), 'a7f3'),
    scalar_message(MOTOR_TORQUE_COMMAND, -0.0, Time(sec=-2, nanosec=1)),
    JointState(name=['motor', 'gear', 'load'], position=[0.1, 0.2, 0.3],
               velocity=[1.0, -2.0, math.inf], effort=[float('nan'), 5e-300, 0.0]),
    JointState(name=['m\u00f6tor', 'ab'], effort=[1.0, 2.0]),   # odd lengths, no position
    JointState(),
]


def rosbags_message(msg):
    """The same JointState as rosbags' class."""
    T = STORE.types
    return T['sensor_msgs/msg/JointState'](
        header=T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=msg.header.stamp.sec,
                                                   nanosec=msg.header.stamp.nanosec),
            frame_id=msg.header.frame_id),
        name=list(msg.name), position=np.array(msg.position, float),
        velocity=np.array(msg.velocity, float), effort=np.array(msg.effort, float))


@pytest.mark.parametrize('msg', JOINT_STATES)
def test_a_joint_state_is_encoded_as_rosbags_writes_it_and_rclpy_reads_it_back(msg):
    data = cdr.joint_state(msg)
    assert data == bytes(STORE.serialize_cdr(rosbags_message(msg), 'sensor_msgs/msg/JointState'))
    back = deserialize_message(data, JointState)
    assert back.header == msg.header and list(back.name) == list(msg.name)
    for field in ('position', 'velocity', 'effort'):
        np.testing.assert_array_equal(getattr(back, field), getattr(msg, field))


@pytest.mark.parametrize('value', [0.0, -1.5, 1e308, float('nan')])
def test_a_float64_is_encoded_as_rosbags_writes_it(value):
    data = cdr.float64(Float64(data=value))
    assert data == bytes(STORE.serialize_cdr(STORE.types['std_msgs/msg/Float64'](data=value),
                                             'std_msgs/msg/Float64'))
    np.testing.assert_array_equal(deserialize_message(data, Float64).data, value)


def test_every_loop_type_has_an_encoder():
    assert {i.type for i in LOOP} <= set(cdr.ENCODERS)


def test_a_batch_gives_back_its_messages_in_order_and_a_cut_one_is_refused():
    record = loop_record.LoopRecord()
    sent = [(LOOP[k % len(LOOP)].topic, bytes([k]) * k) for k in range(20)]
    for topic, data in sent:
        record.add(topic, data)
    batch = record.take()
    got = list(loop_record.frames(batch))
    assert [(t, d) for t, _, d in got] == sent
    times = [t for _, t, _ in got]
    assert times == sorted(times) and times[0] > 1.7e18       # wall time, ns
    assert record.take() == b''                                # taken: empty again
    for cut in (3, len(batch) - 1):
        with pytest.raises(ValueError, match='testbench_loop_record'):
            list(loop_record.frames(batch[:cut]))


@pytest.mark.parametrize('msg', JOINT_STATES)
def test_a_joint_state_is_read_as_rclpy_reads_it(msg):
    data = bytes(serialize_message(msg))        # rclpy's own, stray trailing bytes and all
    view = cdr.read_joint_state(data)
    assert (view.header.stamp.sec, view.header.stamp.nanosec, view.header.frame_id) == (
        msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id)
    assert view.name == list(msg.name) and view.raw == data
    for field in ('position', 'velocity', 'effort'):
        np.testing.assert_array_equal(getattr(view, field), getattr(msg, field))
    assert stamp_ns(view) == stamp_ns(msg) and view.header.frame_id == msg.header.frame_id


def test_a_joint_state_that_does_not_hold_together_is_refused_saying_where():
    data = cdr.joint_state(JOINT_STATES[2])
    for cut in range(len(data)):           # cut short anywhere before its last value
        with pytest.raises(ValueError):
            cdr.read_joint_state(data[:cut])
    with pytest.raises(ValueError, match='not CDR little-endian'):
        cdr.read_joint_state(b'\x00\x00' + data[2:])            # big-endian
    no_nul = bytearray(data)
    no_nul[16 + 1 - 1] = ord('x')                      # frame_id "" without its NUL
    with pytest.raises(ValueError, match='NUL'):
        cdr.read_joint_state(bytes(no_nul))
    huge = bytearray(data)
    huge[20:24] = (2**31).to_bytes(4, 'little')       # the name count
    with pytest.raises(ValueError, match='at most'):
        cdr.read_joint_state(bytes(huge))
