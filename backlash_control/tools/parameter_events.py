"""Recorded ``/parameter_events`` read back: the parameter values they carry and every change,
with the value it replaced (rclpy's messages and rosbags' alike)."""
from __future__ import annotations

from typing import Any

_PARAMETER_FIELDS = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
                     5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
                     8: 'double_array_value', 9: 'string_array_value'}


def parameter_value(msg) -> Any:
    """The Python value of an rcl_interfaces/ParameterValue (rclpy's or rosbags' message)."""
    field_name = _PARAMETER_FIELDS.get(msg.type)
    if field_name is None:
        return None
    value = getattr(msg, field_name)
    return value if msg.type <= 4 else [v.item() if hasattr(v, 'item') else v for v in value]


def parameter_changes(events: list, log_times: list[int],
                      initial: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Every changed parameter in recorded /parameter_events: time (s), node, name, old, new.

    ``initial`` gives each node's parameters at the start (the recorded configuration), so the
    first change of a parameter has its old value too.
    """
    current = {node: dict(params) for node, params in initial.items()}
    out = []
    for event, t_ns in zip(events, log_times):
        node = event.node.lstrip('/')
        values = current.setdefault(node, {})
        for p in event.changed_parameters:
            new = parameter_value(p.value)
            out.append({'time': t_ns * 1e-9, 'node': node, 'name': p.name,
                        'old': values.get(p.name), 'new': new})
            values[p.name] = new
    return out
