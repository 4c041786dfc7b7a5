"""``/diagnostics`` as diagnostic_updater publishes it: one ``DiagnosticStatus`` per node and task,
named ``node: task``, with a hardware id, a level, a message and key-values, periodically
(``diagnostics_period``) and on events, so ``rqt_robot_monitor``, Foxglove's diagnostics panels and
the bag all see every node's state."""
from __future__ import annotations

import socket
from typing import Any, Iterable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR

#: What a software block runs on: this host.
HOST = socket.gethostname()


def status(name: str, task: str, hardware_id: str, level: int, message: str,
           values: Iterable[tuple[str, Any]]) -> DiagnosticStatus:
    """One status, ``name: task``; values as text (None as 'None', as diagnostic_updater)."""
    return DiagnosticStatus(level=level, name=f'{name}: {task}', hardware_id=hardware_id,
                            message=message,
                            values=[KeyValue(key=k, value=str(v)) for k, v in values])


def message(statuses: Iterable[DiagnosticStatus], stamp) -> DiagnosticArray:
    """The array to publish, stamped ``stamp`` (builtin_interfaces Time)."""
    msg = DiagnosticArray(status=list(statuses))
    msg.header.stamp = stamp
    return msg
