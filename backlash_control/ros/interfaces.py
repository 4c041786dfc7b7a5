"""The testbench's ROS interfaces, written once: every topic's name, type, QoS, publisher and
subscribers, and every node's executable and class.

The nodes create their publishers and subscriptions from this table, the launcher checks the graph
against it, the recorder declares the bag's topics from it and replay and the reports read bags
with it. Topic names are relative where a namespace should move the whole bench.

This module is plain data: it imports neither rclpy nor rosbags at module level (the bag reader
uses it on machines without ROS); :meth:`QosSpec.to_rclpy` and :meth:`QosSpec.to_rosbags` import
what they convert to.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from ..params.specs import COMPENSATOR, CONTROLLER, NODES, OBSERVER, PLANT

JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64 = 'std_msgs/msg/Float64'
#: Joints of ``joint_states``, in this order.
JOINT_NAMES = ('motor', 'gear', 'load')


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data, convertible to rclpy's and to the bag's (rosbags) record."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10
    keep_all: bool = False

    def to_rclpy(self):
        """The rclpy ``QoSProfile``."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        return QoSProfile(
            history=HistoryPolicy.KEEP_ALL if self.keep_all else HistoryPolicy.KEEP_LAST,
            depth=self.depth,
            reliability=(ReliabilityPolicy.RELIABLE if self.reliable
                         else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if self.transient_local
                        else DurabilityPolicy.VOLATILE))

    def to_rosbags(self):
        """The rosbags ``Qos`` record (a bag's ``offered_qos_profiles`` entry)."""
        from rosbags.interfaces import (
            Qos,
            QosDurability,
            QosHistory,
            QosLiveliness,
            QosReliability,
            QosTime,
        )
        zero = QosTime(sec=0, nsec=0)
        return Qos(history=QosHistory.KEEP_ALL if self.keep_all else QosHistory.KEEP_LAST,
                   depth=self.depth,
                   reliability=(QosReliability.RELIABLE if self.reliable
                                else QosReliability.BEST_EFFORT),
                   durability=(QosDurability.TRANSIENT_LOCAL if self.transient_local
                               else QosDurability.VOLATILE),
                   deadline=zero, lifespan=zero, liveliness=QosLiveliness.AUTOMATIC,
                   liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)

    @classmethod
    def from_profile(cls, profile: Any) -> 'QosSpec':
        """From an rclpy ``QoSProfile`` or a rosbags ``Qos`` (both name their policies alike)."""
        def policy(value) -> str:
            return getattr(value, 'name', str(value)).upper()
        return cls(reliable=policy(profile.reliability) == 'RELIABLE',
                   transient_local=policy(profile.durability) == 'TRANSIENT_LOCAL',
                   depth=int(profile.depth), keep_all=policy(profile.history) == 'KEEP_ALL')


#: Reliable and in order, so no step is lost; transient-local, so the recorder, whose match may
#: complete after the first message, still receives it, and any subscriber matches (a volatile one
#: too). In lockstep one message per topic is in flight; on the wall clock and in a replay faster
#: than real time the depth absorbs a slow reader's hiccups (10 kHz: 1 s; with 0.1 s a replay at
#: 10x lost estimates between the observer and a subscriber that fell 1,000 behind).
LOOP_QOS = QosSpec(reliable=True, transient_local=True, depth=10_000)
#: What a loop node's input asks for: volatile, so that a publisher with rclpy's default QoS (a
#: user's node, a joint_state_broadcaster) feeds it — which leaves a message sent before the match
#: lost, so the run starts only once every publisher has matched its table subscribers
#: (:mod:`.readiness`). KEEP_ALL: every message is kept until the node has taken it, and a
#: reliable publisher that runs ahead is held back (its unacknowledged messages wait) instead of
#: messages being overwritten in the subscriber's queue, which no publisher can see: a replay at
#: 10x lost half its joint states there and reported all sent. Publishers keep the last
#: ``depth``, so a wall-clock plant is never blocked by a slow reader.
LOOP_INPUT_QOS = QosSpec(reliable=True, transient_local=False, depth=10_000, keep_all=True)
#: What the tools' readers of the loop ask for (the recorder, a lockstep replay's answers):
#: transient-local as well, so nothing published before their match is lost to them.
LOOP_RECORDER_QOS = QosSpec(reliable=True, transient_local=True, depth=10_000, keep_all=True)
#: The loop's record in batches (:mod:`.loop_record`): reliable, and transient-local with the last
#: 1,000 batches (20 s), so a recorder that matches late still gets them.
LOOP_RECORD_QOS = QosSpec(reliable=True, transient_local=True, depth=1000)
#: Every loop input on the wall clock (the bridge's command, the blocks' inputs): only the newest
#: sample counts, as a drive latches the newest command at SYNC. With KEEP_ALL a chain slower than
#: the bridge fell behind without bound (command ages of thousands of periods), and a bridge that
#: kept a backlog of old commands applied them after the controller had died (the watchdog, fed
#: by them, tripped a second late). Lockstep and replays keep :data:`LOOP_INPUT_QOS`.
NEWEST_INPUT_QOS = QosSpec(reliable=True, transient_local=False, depth=1)
#: Status and diagnostics: a late subscriber still gets the latest few.
STATUS_QOS = QosSpec(reliable=True, transient_local=True, depth=10)
#: rclpy's ``qos_profile_parameter_events``.
PARAMETER_EVENTS_QOS = QosSpec(reliable=True, transient_local=False, depth=1000)
#: What the recorder asks of ``/rosout`` (the nodes' start-up lines arrive before it subscribes).
ROSOUT_QOS = QosSpec(reliable=True, transient_local=True, depth=1000)


@dataclass(frozen=True)
class Scalar:
    """How a loop signal that is one number travels: a JointState naming one ``joint``, the value
    the only entry of its ``field`` (``velocity`` rad/s or ``effort`` N*m), the header stamped with
    the sample it belongs to, so that a block pairs its inputs by sample, not by arrival."""

    joint: str
    field: str

    @property
    def unit(self) -> str:
        return {'velocity': 'rad/s', 'effort': 'N*m'}[self.field]


@dataclass(frozen=True)
class Interface:
    """One topic: name, message type, QoS, the node that publishes it and the nodes that
    subscribe (besides the launcher's recorder). ``publisher`` None: every node (ROS's own).
    ``scalar``: the topic carries one number of a sample (see :class:`Scalar`); ``legacy_types``:
    what older recordings of it hold (bags before the loop was stamped: std_msgs/Float64).
    ``subscriber_qos``: what subscribers ask for, when it differs from the publisher's ``qos``."""

    topic: str
    type: str
    qos: QosSpec
    publisher: str | None
    subscribers: tuple[str, ...] = ()
    scalar: Scalar | None = None
    legacy_types: tuple[str, ...] = ()
    subscriber_qos: QosSpec | None = None

    @property
    def input_qos(self) -> QosSpec:
        """The QoS a subscription to this topic asks for."""
        return self.subscriber_qos or self.qos

    @property
    def key(self) -> str:
        """The name without a leading slash, as bags read back key their topics."""
        return self.topic.lstrip('/')


JOINT_STATES = Interface('joint_states', JOINT_STATE, LOOP_QOS, PLANT, (OBSERVER, CONTROLLER),
                         subscriber_qos=LOOP_INPUT_QOS)
#: w* (rad/s): the velocity of joint ``motor`` the controller is asked for at this sample.
SPEED_REFERENCE = Interface('speed_reference', JOINT_STATE, LOOP_QOS, PLANT, (CONTROLLER,),
                            Scalar('motor', 'velocity'), (FLOAT64,), LOOP_INPUT_QOS)
#: The load disturbance (N*m), for the record only: nobody pairs it, a plain number serves.
LOAD_TORQUE = Interface('load_torque', FLOAT64, LOOP_QOS, PLANT, subscriber_qos=LOOP_INPUT_QOS)
#: T_hat_g (N*m) of joint ``gear``, stamped with the joint_states sample it was estimated from.
GEAR_TORQUE_ESTIMATE = Interface('gear_torque_estimate', JOINT_STATE, LOOP_QOS, OBSERVER,
                                 (COMPENSATOR,), Scalar('gear', 'effort'), (FLOAT64,),
                                 LOOP_INPUT_QOS)
#: Tm* (N*m) of joint ``motor``, stamped with its sample.
TORQUE_REFERENCE = Interface('torque_reference', JOINT_STATE, LOOP_QOS, CONTROLLER,
                             (COMPENSATOR,), Scalar('motor', 'effort'), (FLOAT64,),
                             LOOP_INPUT_QOS)
#: Tm (N*m) of joint ``motor``, stamped with the sample it was computed from (a drive applies it
#: after that sample).
MOTOR_TORQUE_COMMAND = Interface('motor_torque_command', JOINT_STATE, LOOP_QOS, COMPENSATOR,
                                 (PLANT,), Scalar('motor', 'effort'), (FLOAT64,),
                                 LOOP_INPUT_QOS)
#: What each loop node did not take of its inputs (:class:`~.seal.LoopGate`: no seal of this
#: run's, another publisher's seal, a stamp off the schedule), as it arrived: the bag holds what
#: was refused whatever QoS its sender used (the recorder's own reader matches this run's
#: publishers only). The plant's are the motor_torque_commands it did not apply.
REFUSED_COMMANDS = Interface('plant/refused_commands', JOINT_STATE, LOOP_QOS, PLANT)
REFUSED_INPUTS = {
    PLANT: REFUSED_COMMANDS,
    **{node: Interface(f'{node}/refused_inputs', JOINT_STATE, LOOP_QOS, node)
       for node in (OBSERVER, CONTROLLER, COMPENSATOR)},
}
#: The loop: in lockstep, exactly one message per topic and step, the i-th belonging to step i.
LOOP = (JOINT_STATES, SPEED_REFERENCE, LOAD_TORQUE, GEAR_TORQUE_ESTIMATE, TORQUE_REFERENCE,
        MOTOR_TORQUE_COMMAND)

CLOCK = Interface('/clock', 'rosgraph_msgs/msg/Clock', LOOP_QOS, PLANT)
RUN_STATUS = Interface('testbench_status', 'std_msgs/msg/String', STATUS_QOS, PLANT)
#: Every node's status (``node: task``), as diagnostic_updater publishes it.
DIAGNOSTICS = Interface('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', STATUS_QOS, None)
PARAMETER_EVENTS = Interface('/parameter_events', 'rcl_interfaces/msg/ParameterEvent',
                             PARAMETER_EVENTS_QOS, None)
ROSOUT = Interface('/rosout', 'rcl_interfaces/msg/Log', ROSOUT_QOS, None)
#: Recorded besides the loop.
EXTRA = (CLOCK, RUN_STATUS, PARAMETER_EVENTS, ROSOUT, DIAGNOSTICS, *REFUSED_INPUTS.values())
#: Every topic a run records, in the bag's order.
RECORDED = LOOP + EXTRA
#: The loop's messages in batches for a recorder in another process, from ``testbench_container``
#: only (:mod:`.loop_record`): its loop writers then have no reader outside their process. The
#: launcher records from it and writes each message to its own topic; it is not in the bag.
LOOP_RECORD = Interface('testbench_loop_record', 'std_msgs/msg/UInt8MultiArray', LOOP_RECORD_QOS,
                        PLANT, subscriber_qos=LOOP_RECORDER_QOS)


@dataclass(frozen=True)
class NodeEntry:
    """One node: its name, the executable ``ros2 run`` starts, and the class that implements it
    (``module:Class``; the executable's entry point is ``module:main``)."""

    name: str
    executable: str
    implementation: str

    @property
    def entry_point(self) -> str:
        """The console script as setup.py declares it: ``executable = module:main``."""
        return f'{self.executable} = {self.implementation.split(":")[0]}:main'

    def load(self) -> type:
        """The node class (the launcher composes nodes by name, as a component container does)."""
        module, cls = self.implementation.split(':')
        return getattr(importlib.import_module(module), cls)


NODE_TABLE = (
    NodeEntry(PLANT, 'plant_node', 'plant_node.node:PlantNode'),
    NodeEntry(OBSERVER, 'gear_torque_observer',
              'backlash_control.ros.observer_node:GearTorqueObserverNode'),
    NodeEntry(CONTROLLER, 'speed_controller',
              'backlash_control.ros.controller_node:SpeedControllerNode'),
    NodeEntry(COMPENSATOR, 'gear_torque_compensator',
              'backlash_control.ros.compensator_node:GearTorqueCompensatorNode'),
)
assert tuple(n.name for n in NODE_TABLE) == NODES
#: The four nodes in one process whose wall-clock loop owns the period (``run --composed`` on a
#: wall-clock backend; ``implementation`` is its composition, the node table's classes).
CONTAINER = NodeEntry('testbench_container', 'testbench_container',
                      'backlash_control.ros.container:compose')


def message_class(type_name: str) -> type:
    """The Python message class of ``pkg/msg/Name`` (raises LookupError if not installed)."""
    pkg, kind, name = type_name.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ImportError, AttributeError):
        raise LookupError(f'message type {type_name} is not installed here') from None


def stamp_ns(msg: Any) -> int:
    """A stamped message's header stamp in integer nanoseconds (a sample's identity)."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


#: The most joints a joint_states message may name (the loop's has three).
MAX_JOINTS = 16


def joint_sample(msg: Any, joint: str = 'motor') -> tuple[float, float]:
    """(velocity rad/s, effort N*m) of ``joint`` in a joint_states message, which must be well
    formed: distinct names, at most :data:`MAX_JOINTS`, each of position, velocity and effort
    empty or one value per name (sensor_msgs/JointState's rule), and ``joint`` with a velocity and
    an effort. Raises ``ValueError`` naming what is wrong."""
    names = list(msg.name)
    if len(names) > MAX_JOINTS or len(set(names)) != len(names):
        raise ValueError(f'{JOINT_STATES.topic}: {len(names)} names, {len(set(names))} distinct '
                         f'(at most {MAX_JOINTS}, each once)')
    lengths = {f: len(getattr(msg, f)) for f in ('position', 'velocity', 'effort')}
    bad = {f: n for f, n in lengths.items() if n not in (0, len(names))}
    if bad:
        raise ValueError(f'{JOINT_STATES.topic}: {len(names)} names but ' + ', '.join(
            f'{n} {f} values' for f, n in bad.items()))
    if joint not in names or not lengths['velocity'] or not lengths['effort']:
        raise ValueError(f'{JOINT_STATES.topic}: no velocity and effort of joint {joint!r} '
                         f'(names {names})')
    i = names.index(joint)
    return float(msg.velocity[i]), float(msg.effort[i])


def scalar_value(iface: Interface, msg: Any) -> float:
    """The number ``msg`` of topic ``iface`` carries (rclpy's and rosbags' messages alike).

    Raises ``ValueError`` naming the topic for a message that does not carry exactly one value of
    the expected joint. A std_msgs/Float64 (a recording older than stamped loop signals) gives
    its ``data``.
    """
    if iface.scalar is None or hasattr(msg, 'data'):
        return float(msg.data)
    names = list(msg.name)
    values = list(getattr(msg, iface.scalar.field))
    if names != [iface.scalar.joint] or len(values) != 1:
        raise ValueError(f'{iface.topic}: expected joint [{iface.scalar.joint!r}] with one '
                         f'{iface.scalar.field} value, got names {names} and {len(values)} values')
    return float(values[0])


def scalar_message(iface: Interface, value: float, stamp: Any, frame_id: str = '') -> Any:
    """The message carrying ``value`` on ``iface``, stamped ``stamp`` (a builtin_interfaces Time
    of rclpy), ``frame_id`` in its header (where the loop's seal goes: :mod:`.seal`)."""
    msg = message_class(iface.type)()
    if iface.scalar is None:
        msg.data = float(value)
        return msg
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.name = [iface.scalar.joint]
    setattr(msg, iface.scalar.field, [float(value)])
    return msg
