"""What every node of the testbench shares: parameters from the specs, validated on set, the
interfaces table turned into publishers and subscriptions, lockstep pairing (the process
they run in: :mod:`.executable`).

This is the imperative shell. Nodes hold a core object (plant, observer, PID, compensator) and only
move numbers between messages and that object.
"""
from __future__ import annotations

import threading
import warnings
from collections import Counter
from typing import Any, Callable

from builtin_interfaces.msg import Time
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSPolicyKind
from rclpy.qos_overriding_options import QoSOverridingOptions

from ..core.linear import prepare_zero_order_hold
from ..core.timebase import NewestSample, SampleSchedule, period_ns, update_interval
from ..errors import ConfigError, RenamedParameterWarning
from ..params.specs import (
    NODE_SPECS,
    QOS_OVERRIDE_PREFIX,
    RENAMED,
    ParamSpec,
    did_you_mean,
    validate_node,
)
from . import cdr, diagnostics, loop_record
from .clocks import steady_timer
from .interfaces import (
    DIAGNOSTICS,
    JOINT_STATE,
    NEWEST_INPUT_QOS,
    REFUSED_INPUTS,
    Interface,
    QosSpec,
    message_class,
    scalar_message,
    scalar_value,
    stamp_ns,
)
from .loop_view import LoopView, plain
from .pairing import Pairing
from .readiness import MatchWatch, matched_values
from .seal import LoopGate, Refusal, Sealer, run_key

_ROS_TYPES = {
    'double': ParameterType.PARAMETER_DOUBLE,
    'integer': ParameterType.PARAMETER_INTEGER,
    'bool': ParameterType.PARAMETER_BOOL,
    'string': ParameterType.PARAMETER_STRING,
    'double_array': ParameterType.PARAMETER_DOUBLE_ARRAY,
    'integer_array': ParameterType.PARAMETER_INTEGER_ARRAY,
}


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """A ``ParameterDescriptor`` from a spec: description with unit, closed ranges, read-only."""
    text = spec.description + (f' [{spec.unit}]' if spec.unit else '')
    if spec.low is not None or spec.high is not None:
        text += f'; range {spec.range_text()}'
    if spec.choices:
        text += f'; one of {", ".join(spec.choices)}'
    d = ParameterDescriptor(name=spec.name, type=_ROS_TYPES[spec.kind], description=text,
                            read_only=spec.read_only)
    # ROS ranges are closed; open bounds (J > 0) are enforced by the validation instead.
    low, high = spec.low, spec.high
    if low is None or high is None or spec.low_open or spec.high_open:
        return d
    if spec.kind == 'double':
        d.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high),
                                                     step=0.0)]
    elif spec.kind == 'integer':
        d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
    return d


def declare_and_validate(node: Node, node_kind: str) -> dict[str, Any]:
    """Declare every parameter of ``node_kind`` with its descriptor; return validated values.

    Raises :class:`ConfigError` naming the node and the parameter when a value is missing, of the
    wrong type, out of range or inconsistent with another.
    """
    specs = NODE_SPECS[node_kind]
    name = node.get_name()
    for spec in specs:
        try:
            if spec.default is None or spec.default == []:   # rclpy cannot type an empty list
                node.declare_parameter(spec.name, Parameter.Type.from_parameter_value(
                    _placeholder(spec)), descriptor(spec))
            else:
                node.declare_parameter(spec.name, spec.default, descriptor(spec))
        except ParameterException as exc:
            raise ConfigError(f'{name}.{spec.name}: {exc}') from None
        except Exception as exc:  # rclpy raises several unrelated types for a bad override
            raise ConfigError(f'{name}.{spec.name}: {type(exc).__name__}: {exc}') from None
    # rclpy ignores overrides nobody declares: a misspelt `Kpff:` in a parameter file would leave
    # Kpf at its default without a word, so a name the node does not know stops it (as offline).
    overrides = getattr(node, '_parameter_overrides', {})   # rclpy keeps them here, unexposed
    old_names = {old: overrides[old].value for old in RENAMED.get(node_kind, {})
                 if old in overrides}
    unknown = sorted(n for n in overrides if not node.has_parameter(n) and n not in old_names
                     and not n.startswith(QOS_OVERRIDE_PREFIX))
    if unknown:
        raise ConfigError(f'{name}: unknown parameter{"s" if len(unknown) > 1 else ""} '
                          + ', '.join(f'{u!r}{did_you_mean(u, [s.name for s in specs])}'
                                      for u in unknown))
    values = {old: plain(value) for old, value in old_names.items()}
    for spec in specs:
        try:
            values[spec.name] = plain(node.get_parameter(spec.name).value)
        except ParameterUninitializedException:
            continue   # validate_node reports it as missing, or derives it
    with warnings.catch_warnings(record=True) as caught:     # a renamed parameter: in the log
        warnings.simplefilter('always', RenamedParameterWarning)
        validated = validate_node(node_kind, values, source='ROS parameters')
    for w in caught:
        node.get_logger().warning(str(w.message))
    # what the node did not get but derived (Kpf*) or read under an old name: its parameter says it
    new_names = set(RENAMED.get(node_kind, {}).values())
    unset = [Parameter(s.name, value=validated[s.name]) for s in specs if s.name not in values
             and (s.derive is not None or s.name in new_names)]
    for param, result in zip(unset, node.set_parameters(unset)):
        if not result.successful:
            raise ConfigError(f'{name}.{param.name}: {result.reason}')
    return validated


def _placeholder(spec: ParamSpec):
    return {'double': 0.0, 'integer': 0, 'bool': False, 'string': '',
            'double_array': [0.0], 'integer_array': [0]}[spec.kind]


def validating_callback(node_kind: str, current: dict[str, Any],
                        accept: Callable[[dict[str, Any]], None]):
    """An on-set-parameters callback: check the new values with the specs, then hand them over.

    ``accept`` receives the full validated parameter set; it may raise ``ValueError`` to reject.
    A rejected change leaves both the parameter and the active value as they were.
    """
    def callback(params: list[Parameter]) -> SetParametersResult:
        # rclpy declares a publisher's or subscription's QoS override parameters (read-only)
        # when it creates one: nothing of the block changes
        params = [p for p in params if not p.name.startswith(QOS_OVERRIDE_PREFIX)]
        if not params:
            return SetParametersResult(successful=True)
        proposed = dict(current)
        for p in params:
            proposed[p.name] = plain(p.value)
        try:
            validated = validate_node(node_kind, proposed, source='parameter change')
            accept(validated)
        except (ConfigError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        current.update(validated)
        return SetParametersResult(successful=True)
    return callback


class BlockNode(Node):
    """A node around one core block of the loop: its parameters declared from the specs and
    validated, and accepted live changes handed to the block at the next step boundary, never
    mid-step.

    ``retune(block, params)`` applies a validated parameter set. A change the specs allow is still
    rejected when it would leave the sampled loop (this block with the other two as they are now,
    :class:`~.loop_view.LoopView`) unstable; the reason reaches the caller of set_parameters. A
    rejected change leaves parameter and block as they were.

    Every ``diagnostics_period`` the node publishes its status ``<node>: <TASK>`` on
    ``/diagnostics``: outputs, the last sample, inputs waiting for a partner, and what it dropped
    or refused (WARN while that grows).
    """

    #: What the block does, in its /diagnostics status name.
    TASK = 'block'
    #: The lockstep pairing of a block with two inputs (set before :meth:`pair_scalar`).
    pairing: Pairing | None = None

    def __init__(self, kind: str, retune: Callable[[Any, dict], None], **kwargs):
        super().__init__(kind, **kwargs)
        self.params = declare_and_validate(self, kind)
        #: newest-sample inputs, older samples skipped (the plant runs on the wall clock)
        self.wall_clock = self.params['wall_clock']
        self._period_ns = period_ns(self.params['control_period'])
        self._answered_ns: int | None = None       # the stamp of the sample answered last
        if self.wall_clock:
            # the loop check's first use must not stall a running loop
            prepare_zero_order_hold()
        self._retune = retune
        self._pending: dict[str, Any] | None = None
        # a change accepted on the parameter services' thread (testbench_container) and taken
        # at a step boundary in the loop's
        self._pending_lock = threading.Lock()
        self.loop = LoopView(self, kind, self.params)
        #: outputs, malformed_dropped, refused_inputs, rejected_parameter_changes
        self.counts: Counter = Counter()
        #: what this node publishes on the loop is sealed with the run's key (:mod:`.seal`)
        self._loop_key = loop_key(self)
        self.sealer = Sealer(self._loop_key)
        self._newest = NewestSample()
        self._pub_refused = publisher(self, REFUSED_INPUTS[kind])
        self._said: set[tuple[str, str]] = set()
        self.last_sample_ns: int | None = None
        self._reported: dict[str, int] = {}
        checked = validating_callback(kind, self.params, self._accept)

        def on_set(params):
            result = checked(params)
            if not result.successful:
                self.counts['rejected_parameter_changes'] += 1
            return result
        self.add_on_set_parameters_callback(on_set)
        self._pub_diagnostics = publisher(self, DIAGNOSTICS)
        steady_timer(self, self.params['diagnostics_period'], self.publish_diagnostics)
        self.publish_diagnostics()      # up (transient-local: a late listener still hears it)
        MatchWatch(self, self.publish_diagnostics)     # and each match, for who starts the run

    def _accept(self, params: dict[str, Any]) -> None:
        self.loop.check(params)
        with self._pending_lock:
            self._pending = params

    def count_output(self, stamp: int) -> None:
        """One output published for the sample stamped ``stamp`` (ns): the block answered it, and
        skipped the samples between it and the one answered before (wall clock)."""
        self.counts['outputs'] += 1
        if self.wall_clock:
            self.counts['skipped_samples'] += self._periods_since(stamp) - 1
        self.last_sample_ns = self._answered_ns = stamp

    def _periods_since(self, stamp: int) -> int:
        if self._answered_ns is None:
            return 1
        return max(1, round((stamp - self._answered_ns) / self._period_ns))

    def interval(self, stamp: int) -> float | None:
        """The time (s) the block's update for the sample stamped ``stamp`` (ns) integrates: None
        (one period) in lockstep and after the sample just before; on the wall clock after
        skipped samples, the periods since the sample answered last, from the stamps (a bridge
        stamps each sample with its period's place on the schedule, k Tc after the start, so
        their difference is whole periods)."""
        return update_interval(self._periods_since(stamp) if self.wall_clock else 1,
                               self.params['control_period'])

    def loop_input(self, iface: Interface, callback: Callable) -> None:
        """Subscribe to a loop input: every sample queued in lockstep, only the newest on the
        wall clock (:data:`~.interfaces.NEWEST_INPUT_QOS`); ``callback`` gets each message as
        :func:`read_loop_message` reads it that its gate takes (:class:`~.seal.LoopGate`: the
        run's seal, the one publisher followed, the schedule). One that cannot be read is
        reported and dropped; one the gate refuses is counted, said and recorded
        (:meth:`refused_input`), and changes nothing of the block."""
        gate = loop_gate(self, iface, not self.wall_clock, self._loop_key, self._newest)

        def take(msg) -> None:
            refusal = gate.admit(msg)
            if refusal is None:
                callback(msg)
            else:
                self.refused_input(iface, refusal, msg.raw)
        subscription(self, iface, read_loop_message(iface, take, lambda exc: (
            self.dropped_malformed(f'malformed {iface.topic} dropped: {exc}'))),
            raw=True, qos=NEWEST_INPUT_QOS if self.wall_clock else None, overridable=True)

    def refused_input(self, iface: Interface, refusal: Refusal, raw: bytes) -> None:
        """A loop message the gate refused: counted, recorded as it came on
        ``<node>/refused_inputs``, and said once for each topic and kind of refusal."""
        self.counts['refused_inputs'] += 1
        self._pub_refused.publish(raw)
        if (iface.topic, refusal.kind) not in self._said:
            self._said.add((iface.topic, refusal.kind))
            self.get_logger().error(f'refused: {refusal.text}; dropped, the block unchanged '
                                    f'(recorded on {REFUSED_INPUTS[self.get_name()].topic}; '
                                    'the count is in /diagnostics)')

    def dropped_malformed(self, text: str) -> None:
        """A malformed input, reported and dropped."""
        self.counts['malformed_dropped'] += 1
        self.get_logger().error(f'{text} ({self.counts["malformed_dropped"]} dropped so far)',
                                throttle_duration_sec=1.0)

    def publish_diagnostics(self) -> None:
        pairing = self.pairing
        troubles = {'malformed_dropped': self.counts['malformed_dropped'],
                    'refused_inputs': self.counts['refused_inputs'],
                    'unpaired_dropped': pairing.mismatches if pairing else 0,
                    'rejected_parameter_changes': self.counts['rejected_parameter_changes']}
        grew = [k for k, v in troubles.items() if v > self._reported.get(k, 0)]
        self._reported = troubles
        # skipped: samples a wall-clock block did not answer (newer ones came first)
        values = [('outputs', self.counts['outputs']),
                  ('skipped_samples', self.counts['skipped_samples']),
                  ('last_sample_s', None if self.last_sample_ns is None
                   else f'{self.last_sample_ns * 1e-9:.9f}'),
                  ('pending_inputs', pairing.pending() if pairing else {}), *troubles.items(),
                  *matched_values(self)]
        st = diagnostics.status(self.get_name(), self.TASK, diagnostics.HOST,
                                diagnostics.WARN if grew else diagnostics.OK,
                                ('since the last report: ' + ', '.join(grew)) if grew else 'ok',
                                values)
        self._pub_diagnostics.publish(diagnostics.message([st], self.get_clock().now().to_msg()))

    def pair_scalar(self, iface: Interface, name: str) -> None:
        """Subscribe to the scalar topic ``iface``; each value goes to ``self.pairing`` as
        ``name`` under its sample's stamp (a malformed message is reported and dropped)."""
        pairing = self.pairing
        assert pairing is not None, 'a block sets its pairing before it pairs its inputs'

        def callback(msg) -> None:
            try:
                value = scalar_value(iface, msg)
            except ValueError as exc:
                self.dropped_malformed(f'malformed message dropped: {exc}')
                return
            pairing.put(name, stamp_ns(msg), value)
        self.loop_input(iface, callback)

    def report_mismatch(self, text: str) -> None:
        """A message that could not be paired with its sample (at most one line a second)."""
        self.get_logger().warning(f'unpaired input: {text}', throttle_duration_sec=1.0)

    def apply_pending(self, block: Any) -> None:
        """Call at the start of a step: the latest accepted change takes effect now."""
        if self._pending is not None:
            with self._pending_lock:
                pending, self._pending = self._pending, None
            self._retune(block, pending)


#: What a user may override per topic of a node (rclpy's ``qos_overrides.<topic>.<publisher|
#: subscription>.<policy>`` parameters, read at start-up), e.g. a volatile subscription for a
#: publisher with rclpy's default QoS.
OVERRIDABLE_POLICIES = (QoSPolicyKind.RELIABILITY, QoSPolicyKind.DURABILITY,
                        QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH)


def _overriding(overridable: bool):
    return QoSOverridingOptions(OVERRIDABLE_POLICIES) if overridable else None


def publisher(node: Node, iface: Interface, overridable: bool = True):
    """A publisher of ``iface`` (its type and QoS from the interfaces table; a node's publishers
    take QoS overrides)."""
    return node.create_publisher(message_class(iface.type), iface.topic, iface.qos.to_rclpy(),
                                 qos_overriding_options=_overriding(overridable))


def loop_publisher(node: Node, iface: Interface):
    """A publisher of the loop topic ``iface``; in a process that records its own loop
    (:func:`.loop_record.install`: the container), one whose messages also go into that record."""
    pub = publisher(node, iface)
    record = loop_record.installed()
    return pub if record is None else loop_record.RecordedPublisher(pub, iface, record)


class ScalarPublisher:
    """The publisher of a loop signal that is one number (:class:`~.interfaces.Scalar`), writing
    each sample's stamp, value and seal (:class:`~.seal.Sealer`) into one message it keeps: a
    message built anew for every sample costs more than the rest of the publish. rclpy
    serializes a message before ``publish`` returns, so the next sample may overwrite it."""

    def __init__(self, node: Node, iface: Interface, sealer: Sealer):
        scalar = iface.scalar
        if scalar is None:
            raise ValueError(f'{iface.key} carries no scalar of a sample')
        self.publisher = loop_publisher(node, iface)
        self._msg = scalar_message(iface, 0.0, Time())
        self._values = getattr(self._msg, scalar.field)
        self._stamp = self._msg.header.stamp
        self._header = self._msg.header
        self._sealer = sealer
        self._topic = iface.key
        self._names = (scalar.joint,)
        self._is_velocity = scalar.field == 'velocity'

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()

    def publish(self, value: float, stamp: int) -> None:
        """``value`` for the sample stamped ``stamp`` (integer ns)."""
        sec, nanosec = divmod(stamp, 1_000_000_000)
        self._stamp.sec, self._stamp.nanosec = sec, nanosec
        self._values[0] = value
        held = (self._values[0],)            # as the message holds it (a float64)
        velocity, effort = (held, ()) if self._is_velocity else ((), held)
        self._header.frame_id = self._sealer.frame_id(self._topic, sec, nanosec, self._names, (),
                                                      velocity, effort)
        self.publisher.publish(self._msg)


def loop_key(node: Node) -> bytes:
    """The key ``node``'s loop messages are sealed with: the host's key and the run's
    ``command_token`` (:func:`~.seal.run_key`)."""
    return run_key(node.get_parameter('command_token').value)


def loop_gate(node: Node, iface: Interface, lockstep: bool, key: bytes,
              newest: NewestSample | None = None) -> LoopGate:
    """The gate of ``node``'s input ``iface`` (:class:`~.seal.LoopGate`), for the node's period
    and the run's ``key`` (:func:`loop_key`); ``newest``: shared by the node's inputs (lockstep's
    "now")."""
    schedule = SampleSchedule(period_ns(node.get_parameter('control_period').value), lockstep,
                              CLOCK_SLACK_NS, newest)
    return LoopGate(iface.key, key, schedule)


#: How far two system clocks may disagree before a wall-clock sample counts as stamped in the
#: future (:class:`~backlash_control.core.timebase.SampleSchedule`), ns.
CLOCK_SLACK_NS = 20_000_000


def read_loop_message(iface: Interface, callback: Callable[[Any], None],
                      malformed: Callable[[ValueError], None]) -> Callable[[bytes], None]:
    """A raw subscription's callback for the JointState topic ``iface`` that hands ``callback``
    the message read by :func:`.cdr.read_joint_state` (its fields named as rclpy's message names
    them; building rclpy's message was the largest part of a take), or ``malformed`` the reason
    it cannot be read."""
    assert iface.type == JOINT_STATE, iface

    def take(data: bytes) -> None:
        try:
            msg = cdr.read_joint_state(data)
        except ValueError as exc:
            malformed(exc)
            return
        callback(msg)
    return take


def subscription(node: Node, iface: Interface, callback: Callable, raw: bool = False,
                 qos: QosSpec | None = None, overridable: bool = False, event_callbacks=None):
    """A subscription to ``iface`` (its subscribers' QoS unless ``qos``); ``raw``: the callback
    gets the serialized bytes; ``overridable``: the node's QoS override parameters apply (the
    nodes' own inputs; not the tools'); ``event_callbacks``: rclpy's SubscriptionEventCallbacks."""
    return node.create_subscription(message_class(iface.type), iface.topic, callback,
                                    (qos or iface.input_qos).to_rclpy(), raw=raw,
                                    qos_overriding_options=_overriding(overridable),
                                    event_callbacks=event_callbacks)


def ros_time(stamp: int):
    """builtin_interfaces/Time of ``stamp`` ns: a sample's stamp, exact in integer nanoseconds."""
    return Time(sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)
