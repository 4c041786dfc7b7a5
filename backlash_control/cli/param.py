"""``param get|set|list NODE [NAME] [VALUE]``: parameters of a running node."""
from __future__ import annotations

import math
from typing import Any

from ..tools.param_client import ParamClient, ParamToolError
from ..tools.session import tool_session


def _show(value: Any) -> str:
    if value is None:
        return 'not set'
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return repr(value) if isinstance(value, str) else str(value)


def cmd_param(args) -> int:
    """``backlash-testbench param get|set|list NODE [NAME] [VALUE]``."""

    with tool_session('testbench_param') as (node, executor):
        client = ParamClient(node, executor, args.node)
        client.wait_for_services(args.timeout)
        if args.action == 'list':
            for name in client.list():
                print(name)
            return 0
        if not args.name:
            raise ParamToolError(f'param {args.action} needs a parameter NAME')
        if args.action == 'get':
            print(_show(client.get(args.name)))
            return 0
        if args.value is None:
            raise ParamToolError('param set needs a VALUE')
        result = client.set(args.name, args.value)
        if not result.successful:
            print(f'rejected: /{result.node} {result.name} = {args.value}: {result.reason}')
            return 1
        print(f'set /{result.node} {result.name}: {_show(result.old)} -> {_show(result.new)}')
        return 0


def register(sub, parents) -> None:
    """The command's parser."""
    p = sub.add_parser('param', help='get, set or list parameters of a running node')
    p.add_argument('action', choices=('get', 'set', 'list'),
                   help='get NAME, set NAME VALUE (checked by the node), or list its parameters')
    p.add_argument('node', metavar='NODE', help='node name, e.g. gear_torque_compensator')
    p.add_argument('name', metavar='NAME', nargs='?', help='parameter name')
    p.add_argument('value', metavar='VALUE', nargs='?', help='new value (set), parsed by the '
                   'parameter\'s declared type')
    p.add_argument('--timeout', type=float, default=10.0, metavar='S',
                   help='how long to wait for the node\'s parameter services (default 10 s)')
    p.set_defaults(func=cmd_param)
