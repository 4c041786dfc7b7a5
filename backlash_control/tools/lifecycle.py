"""A lifecycle node driven through the standard services, as a manager drives one (ros2_control's
controller manager its hardware components, ``ros2 lifecycle set`` by hand): each transition
requested on ``<node>/change_state``, its answer awaited, the state confirmed on
``<node>/get_state`` when an answer is lost.
"""
from __future__ import annotations

import time
from typing import Callable

from .processes import LaunchError

#: How long one transition may take (a drive's bring-up included), s.
TRANSITION_TIMEOUT_S = 20.0
#: Without an answer this long, the node's state is asked instead (Fast DDS drops a reply whose
#: reader the server has not matched yet), s.
ANSWER_WAIT_S = 3.0


def bring_up(node, node_name: str, spin: Callable[[float], None],
             check: Callable[[], None] = lambda: None,
             transitions: tuple[str, ...] = ('configure', 'activate'),
             why: Callable[[], str] = lambda: '',
             timeout_s: float = TRANSITION_TIMEOUT_S) -> None:
    """Take the lifecycle node ``node_name`` (``/plant``) through ``transitions`` with clients of
    ``node``; ``spin(timeout)`` runs the caller's executor, ``check()`` may raise (a process that
    died), ``why()`` says what the node logged; each transition within ``timeout_s``. Raises
    :class:`LaunchError` naming the transition that failed or was not answered."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    change = node.create_client(ChangeState, f'{node_name}/change_state')
    ask = node.create_client(GetState, f'{node_name}/get_state')
    try:
        for label in transitions:
            goal = _goal_state(label)
            deadline = time.monotonic() + timeout_s
            while not change.service_is_ready():
                _wait(spin, check, deadline, f'{node_name}/change_state service', timeout_s)
            request = ChangeState.Request()
            request.transition = Transition(id=getattr(Transition, f'TRANSITION_{label.upper()}'))
            future = change.call_async(request)
            asked_at = time.monotonic()
            while not future.done():
                _wait(spin, check, deadline, f'answer to lifecycle {label} of {node_name}',
                      timeout_s)
                if time.monotonic() - asked_at > ANSWER_WAIT_S and _state(ask, spin) == goal:
                    break
            if future.done() and not future.result().success:
                said = why()
                raise LaunchError(f'{node_name} refused lifecycle {label} (state now: '
                                  f'{_state(ask, spin) or "unknown"})' + (f':\n{said}' if said
                                                                         else ''))
    finally:
        node.destroy_client(change)
        node.destroy_client(ask)


def _goal_state(transition: str) -> str:
    return {'configure': 'inactive', 'activate': 'active', 'deactivate': 'inactive',
            'cleanup': 'unconfigured', 'shutdown': 'finalized'}[transition]


def _wait(spin, check, deadline: float, what: str, timeout_s: float) -> None:
    spin(0.05)
    check()
    if time.monotonic() > deadline:
        raise LaunchError(f'no {what} within {timeout_s:g} s')


def _state(ask, spin) -> str:
    """The node's lifecycle state label, or '' if it does not answer within a second."""
    from lifecycle_msgs.srv import GetState
    if not ask.service_is_ready():
        return ''
    future = ask.call_async(GetState.Request())
    end = time.monotonic() + 1.0
    while not future.done() and time.monotonic() < end:
        spin(0.05)
    return future.result().current_state.label if future.done() else ''
