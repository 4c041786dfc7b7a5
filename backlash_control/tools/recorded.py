"""Recorded runs read back: the loop's messages turned into a run's columns, and a bag turned into
(recording, configuration, trajectory). No rclpy: rosbags' messages and rclpy's serve alike.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..core.loop import COLUMNS, Trajectory
from ..params import PLANT, load_config
from ..ros.interfaces import (JOINT_NAMES, JOINT_STATES, LOAD_TORQUE, LOOP, SPEED_REFERENCE,
                              scalar_value)
from .bag import REQUIRED_TOPICS, BagError, check_run_topics, read_bag


def trajectory_from_topics(topics: Mapping[str, list], period: float,
                           info: dict[str, Any] | None = None, lockstep: bool = True) -> Trajectory:
    """Rebuild the run's columns from the loop's messages, the i-th message of a topic being step i.

    ``topics`` maps the loop's topic names to message lists; messages only need the fields of
    sensor_msgs/JointState (``name``, ``position``, ``velocity``, ``effort``) and std_msgs/Float64
    (``data``), so rclpy messages and messages read back from a bag serve alike; a scalar signal
    recorded as Float64 (bags before the loop was stamped) reads as well. Only whole steps (every
    topic present) are kept.

    On the wall clock (``lockstep=False``) the controllers' messages do not belong to a step, so
    the command column is the torque the bridge applied over each period (the next sample's
    motor effort) and the estimate and the torque reference are NaN.
    """
    js = topics[JOINT_STATES.key]
    names = tuple(i.key for i in LOOP if i is not JOINT_STATES) if lockstep else (
        SPEED_REFERENCE.key, LOAD_TORQUE.key)
    by_key = {i.key: i for i in LOOP}
    floats = {c: topics[c] for c in names}
    n = min([len(js)] + [len(v) for v in floats.values()])
    if n == 0:
        return Trajectory({c: np.zeros(0) for c in COLUMNS}, info or {})
    order = list(js[0].name)
    try:
        im, ig, il = (order.index(j) for j in JOINT_NAMES)
    except ValueError:
        raise ValueError(f'joint_states must name the joints motor, gear and load, '
                         f'got {order}') from None
    pos = np.array([m.position for m in js[:n]], dtype=float)
    vel = np.array([m.velocity for m in js[:n]], dtype=float)
    eff = np.array([m.effort for m in js[:n]], dtype=float)
    cols = {'time': np.arange(n) * period,
            'theta_motor': pos[:, im], 'omega_motor': vel[:, im],
            'theta_gear': pos[:, ig], 'omega_gear': vel[:, ig],
            'theta_load': pos[:, il], 'omega_load': vel[:, il],
            'applied_torque_prev': eff[:, im], 'gear_torque': eff[:, ig],
            'shaft_torque': eff[:, il]}
    for c, msgs in floats.items():
        cols[c] = np.array([scalar_value(by_key[c], m) for m in msgs[:n]], dtype=float)
    if not lockstep:
        applied = np.append(eff[1:, im], np.nan)
        cols['motor_torque_command'] = applied
        cols['gear_torque_estimate'] = np.full(n, np.nan)
        cols['torque_reference'] = np.full(n, np.nan)
    return Trajectory({c: cols[c] for c in COLUMNS}, info or {})


def load_recorded_run(bag: str, params: str | None = None):
    """A bag read back: (RecordedRun, the run's configuration, its trajectory).

    The configuration is the one recorded in the bag; ``params`` serves for bags without it.
    """
    run = read_bag(bag, topics=list(REQUIRED_TOPICS) + ['parameter_events'])
    check_run_topics(run)
    if run.invalid:
        raise BagError(f'{bag}: not a valid run: the recording holds {run.invalid}')
    if run.params_yaml:
        cc = load_config(f'{bag} (recorded parameters)', text=run.params_yaml)
    elif params:
        cc = load_config(params)
    else:
        raise BagError(f'{bag}: no backlash_control configuration recorded in the bag; '
                       'give the parameter file of the run with --params FILE')
    try:
        traj = trajectory_from_topics(run.topics, cc.control_period,
                                      lockstep=cc.node(PLANT)['backend'] == 'sim')
    except (ValueError, AttributeError, TypeError) as exc:
        raise BagError(f'{bag}: the loop messages do not make a run: {exc}') from None
    return run, cc, traj
