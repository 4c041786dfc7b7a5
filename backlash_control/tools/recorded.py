"""Recorded runs read back: the loop's messages turned into a run's columns, and a bag turned into
(recording, configuration, trajectory). No rclpy: rosbags' messages and rclpy's serve alike.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import numpy as np

from ..core.loop import COLUMNS, LoopTrace, Trajectory
from ..core.timebase import period_ns
from ..params import PLANT, load_config
from ..params.specs import is_lockstep
from ..ros import cdr
from ..ros.interfaces import (
    GEAR_TORQUE_ESTIMATE,
    JOINT_NAMES,
    JOINT_STATES,
    LOAD_TORQUE,
    LOOP,
    MOTOR_TORQUE_COMMAND,
    REFUSED_INPUTS,
    RUN_STATUS,
    SPEED_REFERENCE,
    TORQUE_REFERENCE,
    scalar_value,
    stamp_ns,
)
from .bag import BagError, check_run_topics, raw_messages, read_bag

#: One joint_states sample as the figures need it: its stamp and the three joints' values, in
#: :data:`JOINT_NAMES` order.
JOINT_ROW = np.dtype([('stamp_ns', '<i8'), ('position', '<f8', (3,)), ('velocity', '<f8', (3,)),
                      ('effort', '<f8', (3,))])
#: One number of a sample (its stamp: 0 for a std_msgs/Float64, which has none).
SCALAR_ROW = np.dtype([('stamp_ns', '<i8'), ('value', '<f8')])


def loop_row(iface, msg) -> tuple:
    """The row (:data:`JOINT_ROW` or :data:`SCALAR_ROW`) of one loop message of topic ``iface``:
    rclpy's, rosbags' and :mod:`~..ros.cdr`'s messages alike. ``ValueError`` naming the topic for
    one that does not carry what the loop's do."""
    if iface is JOINT_STATES:
        order = list(msg.name)
        try:
            at = [order.index(j) for j in JOINT_NAMES]
            return (stamp_ns(msg), [msg.position[i] for i in at], [msg.velocity[i] for i in at],
                    [msg.effort[i] for i in at])
        except (ValueError, IndexError):
            raise ValueError(f'joint_states must name the joints motor, gear and load, each with '
                             f'a position, velocity and effort; got {order}') from None
    stamp = stamp_ns(msg) if hasattr(msg, 'header') else 0
    return stamp, scalar_value(iface, msg)


@dataclass
class LoopColumns:
    """A run's loop messages as columns: per loop topic (by key) an array of rows
    (:data:`JOINT_ROW` for joint_states, :data:`SCALAR_ROW` for the rest), the i-th row being the
    topic's i-th message. Eight bytes a value where a list of messages held hundreds a message:
    what an hour's run is read into."""

    rows: dict[str, np.ndarray]

    @classmethod
    def from_messages(cls, topics: Mapping[str, Iterable]) -> LoopColumns:
        """The columns of message lists by topic key (a bag read back)."""
        return cls({i.key: rows_of(i, topics.get(i.key, ())) for i in LOOP})


def rows_of(iface, messages: Iterable, count: int | None = None) -> np.ndarray:
    """The rows of ``messages`` of topic ``iface`` (``count`` of them, if known: no list kept)."""
    dtype = JOINT_ROW if iface is JOINT_STATES else SCALAR_ROW
    if count is None:
        messages = list(messages)
        count = len(messages)
    rows = np.zeros(count, dtype=dtype)
    for k, msg in enumerate(messages):
        rows[k] = loop_row(iface, msg)
    return rows


def trajectory_from_topics(topics: Mapping[str, list], period: float,
                           info: dict[str, Any] | None = None,
                           lockstep: bool = True) -> Trajectory:
    """Rebuild the run's columns from the loop's messages, the i-th message of a topic being step
    i: :func:`trajectory_from_columns` of :meth:`LoopColumns.from_messages`.

    ``topics`` maps the loop's topic names to message lists; messages only need the fields of
    sensor_msgs/JointState (``name``, ``position``, ``velocity``, ``effort``) and std_msgs/Float64
    (``data``), so rclpy messages and messages read back from a bag serve alike; a scalar signal
    recorded as Float64 (bags before the loop was stamped) reads as well.
    """
    return trajectory_from_columns(LoopColumns.from_messages(topics), period, info, lockstep)


def trajectory_from_columns(loop: LoopColumns, period: float,
                            info: dict[str, Any] | None = None,
                            lockstep: bool = True) -> Trajectory:
    """The run's :class:`~..core.loop.Trajectory` of its loop columns. Only whole steps (every
    topic present) are kept.

    On the wall clock (``lockstep=False``) the controllers' messages do not belong to a step, so
    the command column is the torque the bridge applied over each period (the next sample's
    motor effort) and the estimate and the torque reference are NaN.
    """
    names = tuple(i.key for i in LOOP if i is not JOINT_STATES) if lockstep else (
        SPEED_REFERENCE.key, LOAD_TORQUE.key)
    n = min([len(loop.rows[JOINT_STATES.key])] + [len(loop.rows[c]) for c in names])
    if n == 0:
        return Trajectory({c: np.zeros(0) for c in COLUMNS}, info or {})
    js = loop.rows[JOINT_STATES.key][:n]
    pos, vel, eff = js['position'], js['velocity'], js['effort']
    cols = {'time': np.arange(n) * period,
            'theta_motor': pos[:, 0], 'omega_motor': vel[:, 0],
            'theta_gear': pos[:, 1], 'omega_gear': vel[:, 1],
            'theta_load': pos[:, 2], 'omega_load': vel[:, 2],
            'applied_torque_prev': eff[:, 0], 'gear_torque': eff[:, 1],
            'shaft_torque': eff[:, 2]}
    for c in names:
        cols[c] = loop.rows[c]['value'][:n]
    # Views of the columns, not copies: an hour's run is read back once. A wall-clock run's
    # controller columns are None until as_on_the_wall_clock fills them.
    columns: dict[str, Any] = {c: cols.get(c) for c in COLUMNS}
    traj = Trajectory(columns, info or {})
    return traj if lockstep else as_on_the_wall_clock(traj)


def as_on_the_wall_clock(traj: Trajectory) -> Trajectory:
    """``traj`` as a wall-clock recording has it: the command column is the torque the bridge
    applied over each period (the next sample's motor effort); the controllers' messages do not
    belong to a step, so the estimate and the torque reference are NaN."""
    cols = dict(traj.columns)
    cols['motor_torque_command'] = np.append(cols['applied_torque_prev'][1:], np.nan)
    unknown = np.broadcast_to(np.nan, traj.steps)      # read-only, no memory of its own
    cols['gear_torque_estimate'] = cols['torque_reference'] = unknown
    return Trajectory(cols, dict(traj.info))


#: The block that answers a sample on each loop output (:class:`~..core.loop.LoopTrace`).
TRACE_OUTPUTS = {'observer': GEAR_TORQUE_ESTIMATE, 'controller': TORQUE_REFERENCE,
                 'compensator': MOTOR_TORQUE_COMMAND}


def loop_trace(loop: LoopColumns, timing: Mapping[str, Any], period: float) -> LoopTrace:
    """What a wall-clock run did (:class:`~..core.loop.LoopTrace`), from its loop columns (the
    samples each block answered, by stamp: the bridge stamps sample k at k Tc on its schedule)
    and the bridge's timing (every period's command age). Raises ValueError for a run that does
    not hold them (a lockstep run, a bag from before the ages were recorded)."""
    js = loop.rows[JOINT_STATES.key]
    if not len(js) or 'command_age_runs' not in timing:
        raise ValueError('the run holds no per-period command ages (a lockstep run, or recorded '
                         'before they were)')
    step_ns = period_ns(period)
    t0 = int(js['stamp_ns'][0])
    steps = len(js)
    answered = {}
    for block, iface in TRACE_OUTPUTS.items():
        stamps = loop.rows[iface.key]['stamp_ns']
        k, rest = np.divmod(stamps - t0, step_ns)
        bad = np.flatnonzero((rest != 0) | (k < 0) | (k >= steps))
        if len(bad):
            raise ValueError(f'{iface.key}: a stamp {int(stamps[bad[0]])} ns is not a sample of '
                             'the run (stamps from before samples were stamped on the schedule)')
        mask = np.zeros(steps, dtype=bool)
        mask[k] = True
        answered[block] = mask
    trace = LoopTrace.from_ages(steps, timing['command_age_first_period'],
                                timing['command_age_runs'], answered,
                                timing.get('sample_age_runs'))
    # On the wall clock the launcher may miss the last moments of a run (it says so): the twin
    # replays the periods whose commands it holds.
    src = trace.sources
    missing = np.flatnonzero((src >= 0) & ~answered['compensator'][np.maximum(src, 0)])
    if len(missing):
        end = int(missing[0])
        trace = LoopTrace(src[:end], {b: a[:end] for b, a in trace.answered.items()},
                          None if trace.sample_ages is None else trace.sample_ages[:end])
    return trace


def recorded_trace(run, period: float) -> LoopTrace:
    """:func:`loop_trace` of a bag read back (:class:`~.bag.RecordedRun`, with
    ``testbench_status``): the timing is the bridge's last status, which it publishes when the
    run is done."""
    import json
    statuses = run.topics.get(RUN_STATUS.key, [])
    timing = json.loads(statuses[-1].data).get('timing', {}) if statuses else {}
    return loop_trace(LoopColumns.from_messages(run.topics), timing, period)


def refused_text(bag: str) -> str:
    """What the run's nodes refused, per refusing node's topic, as the bag counts it (its
    record), for a sentence: ``'; refused ...: plant/refused_commands 12'``."""
    topics = read_bag(bag, topics=[i.key for i in REFUSED_INPUTS.values()]).topics
    refused = {i.key: len(topics[i.key]) for i in REFUSED_INPUTS.values() if topics.get(i.key)}
    return ('; refused by the loop\'s nodes and recorded as they came: '
            + ', '.join(f'{t} {n}' for t, n in refused.items())) if refused else ''


def load_recorded_run(bag: str, params: str | None = None):
    """A bag read back: (RecordedRun, the run's configuration, its trajectory).

    The configuration is the one recorded in the bag; ``params`` serves for bags without it.
    """
    run = read_bag(bag, topics=['parameter_events'])
    check_run_topics(run)
    if run.invalid:
        raise BagError(f'{bag}: not a valid run: the recording holds {run.invalid}'
                       + refused_text(bag))
    cc = run.config()
    if cc is None and not params:
        raise BagError(f'{bag}: no backlash_control configuration recorded in the bag; '
                       'give the parameter file of the run with --params FILE')
    if cc is None:
        cc = load_config(params)
    try:
        traj = trajectory_from_columns(read_loop_columns(run), cc.control_period,
                                       lockstep=is_lockstep(cc.node(PLANT)))
    except (ValueError, AttributeError, TypeError) as exc:
        raise BagError(f'{bag}: the loop messages do not make a run: {exc}') from None
    return run, cc, traj


def read_loop_columns(run) -> LoopColumns:
    """The loop topics of the bag ``run`` (a :class:`~.bag.RecordedRun` read for its metadata)
    as columns, streamed from the file(s) and read by :mod:`..ros.cdr`: an hour's bag is read
    into its columns (eight bytes a value), never into a list of messages. ``BagError`` when a
    topic holds fewer messages than the metadata says."""
    by_key = {i.key: i for i in LOOP}
    rows = {k: np.zeros(run.message_counts.get(k, 0),
                        dtype=JOINT_ROW if by_key[k] is JOINT_STATES else SCALAR_ROW)
            for k in by_key}
    readers = {k: cdr.READERS[run.types[k]] for k in by_key}
    filled = dict.fromkeys(by_key, 0)
    for key, _, raw in raw_messages(run.path, by_key):
        k = filled[key]
        if k >= len(rows[key]):
            raise BagError(f'{run.path}: /{key} holds more messages than metadata.yaml says '
                           f'({len(rows[key])}); the bag is corrupt')
        rows[key][k] = loop_row(by_key[key], readers[key](bytes(raw)))
        filled[key] = k + 1
    for key, n in filled.items():
        if n != len(rows[key]):
            raise BagError(f'{run.path}: /{key} holds {n} messages, metadata.yaml says '
                           f'{len(rows[key])}; the bag is truncated or corrupt')
    return LoopColumns(rows)
