"""Real-time scheduling of a node: SCHED_FIFO for a thread or for every thread of its process.

A node's process has more threads than its executor: DDS receives and sends on threads of its own
(Fast DDS: one per transport, plus event and discovery threads), and a message waits for whichever
of them the scheduler runs last. Raising only one thread (the plant's loop, as the bridge once did)
left the rest queued behind the machine's other work: p99 jitter 0.42 ms, 11 % of periods without
a fresh command at 1 kHz (issue 13's table); every thread of every process of the chain
(``chrt -a -f``) gave 73-131 us and 0.2-1 %. Threads a FIFO thread creates later inherit its
policy, so the process-wide call is made once the node is up. Plain OS calls, no ROS.
"""
from __future__ import annotations

import os


def set_thread_fifo(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for the calling thread (0: leave it); the reason if refused."""
    if not priority:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return str(exc)
    return None


def set_process_fifo(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for every thread of this process now (0: leave them), as
    ``chrt -a -f -p``; the reason if the system refused (e.g. no CAP_SYS_NICE, or an RT
    runtime limit for the group)."""
    if not priority:
        return None
    try:
        tids = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:       # a thread that has ended since the listing
            continue
        except (OSError, AttributeError) as exc:
            return str(exc)
    return None


def scheduling_of_this_thread() -> str:
    """'SCHED_FIFO 50' or 'ordinary': the calling thread's, for diagnostics (a node's executor)."""
    try:
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            return f'SCHED_FIFO {os.sched_getparam(0).sched_priority}'
    except (OSError, AttributeError):
        pass
    return 'ordinary'
