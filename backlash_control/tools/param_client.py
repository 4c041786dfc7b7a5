"""Parameters of running nodes through the standard rcl_interfaces services.

``backlash-testbench param get|set|list`` (:mod:`backlash_control.cli.param`) works against any
ROS 2 node with this client. Unlike ``ros2 param set`` it exits non-zero and prints the node's
reason when a value is rejected, and it parses the value by the parameter's declared type (``1``
for a double is 1.0). The launcher uses the same client for scheduled retunes.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from ..errors import BacklashControlError
from ..params.files import load_yaml
from .parameter_events import parameter_value

SERVICE_TIMEOUT_S = 10.0
#: A read unanswered this long (s) is sent again (see :meth:`ParamClient._wait`).
RESEND_S = 2.0
#: A loop node that has just started may not have heard from its peers yet and refuses changes it
#: cannot check; a set retries that refusal for this long (s) before it reports it.
UNCHECKED_RETRY_S = 5.0


class ParamToolError(BacklashControlError):
    """The node cannot be reached, or has no such parameter."""


def _types():
    from rcl_interfaces.msg import ParameterType as T
    return T


def parse_value(text: str, ptype: int) -> Any:
    """The Python value of ``text`` for a parameter of ROS type ``ptype``; ValueError if unfit."""
    T = _types()
    if ptype == T.PARAMETER_DOUBLE:
        return float(text)                   # '1' -> 1.0, 'nan' -> nan (the node judges it)
    if ptype == T.PARAMETER_INTEGER:
        return int(text)
    if ptype == T.PARAMETER_BOOL:
        low = text.strip().lower()
        if low not in ('true', 'false'):
            raise ValueError(f'expected true or false, got {text!r}')
        return low == 'true'
    if ptype == T.PARAMETER_STRING:
        return text
    if ptype in (T.PARAMETER_DOUBLE_ARRAY, T.PARAMETER_INTEGER_ARRAY,
                 T.PARAMETER_BOOL_ARRAY, T.PARAMETER_STRING_ARRAY):
        items = load_yaml(text)
        if not isinstance(items, list):
            raise ValueError(f'expected a list like [1.0, 2.0], got {text!r}')
        cast = {T.PARAMETER_DOUBLE_ARRAY: float, T.PARAMETER_INTEGER_ARRAY: int,
                T.PARAMETER_BOOL_ARRAY: bool, T.PARAMETER_STRING_ARRAY: str}[ptype]
        return [cast(v) for v in items]
    raise ValueError(f'parameters of type {ptype} cannot be set from the command line')


@dataclass
class SetResult:
    """Outcome of one set: accepted or not, the node's reason, and the values before and after."""

    node: str
    name: str
    successful: bool
    reason: str
    old: Any
    new: Any


class ParamClient:
    """A parameter client of one remote node, driven by a given node and executor."""

    def __init__(self, node, executor, remote: str, check=None):
        from rclpy.parameter_client import AsyncParameterClient
        self.node = node
        self.executor = executor
        self.remote = remote.lstrip('/')
        self.client = AsyncParameterClient(node, self.remote)
        self._check = check or (lambda: None)

    def _wait(self, request, what: str, timeout: float = SERVICE_TIMEOUT_S,
              resend_s: float | None = RESEND_S):
        """The answer to ``request()`` (which sends it and returns its future).

        A request is sent again after ``resend_s`` without an answer (None: never): Fast DDS
        drops a reply whose reader the server has not matched yet, which happens to a client
        that has just appeared (seen in CI). Only for reads; a set is sent once.
        """
        deadline = time.monotonic() + timeout
        future, sent = request(), time.monotonic()
        while not future.done():
            self.executor.spin_once(timeout_sec=0.02)
            self._check()
            now = time.monotonic()
            if now > deadline:
                raise ParamToolError(f'/{self.remote} did not answer {what} within {timeout:g} s')
            if resend_s is not None and now - sent > resend_s:
                future, sent = request(), now
        return future.result()

    def wait_for_services(self, timeout: float = SERVICE_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout
        while not self.client.services_are_ready():
            self.executor.spin_once(timeout_sec=0.05)
            self._check()
            if time.monotonic() > deadline:
                raise ParamToolError(f'no node /{self.remote}: its parameter services did not '
                                     f'appear within {timeout:g} s (is it running, on '
                                     'this ROS_DOMAIN_ID?)')

    def list(self) -> list[str]:
        return sorted(self._wait(self.client.list_parameters, 'list_parameters').result.names)

    def describe(self, name: str):
        d = self._wait(lambda: self.client.describe_parameters([name]), 'describe_parameters')
        desc = d.descriptors[0] if d.descriptors else None
        if desc is None or desc.type == _types().PARAMETER_NOT_SET:
            raise ParamToolError(f'/{self.remote} has no parameter {name!r}')
        return desc

    def get(self, name: str) -> Any:
        """The value, or None for a parameter declared but not set (as ``ros2 param get``'s
        "Parameter not set")."""
        self.describe(name)
        values = self._wait(lambda: self.client.get_parameters([name]), 'get_parameters').values
        return parameter_value(values[0]) if values else None

    def set(self, name: str, text: str) -> SetResult:
        from rclpy.parameter import Parameter
        desc = self.describe(name)
        try:
            value = parse_value(text, desc.type)
        except ValueError as exc:
            return SetResult(self.remote, name, False, f'{text!r} is not a value for {name}: '
                             f'{exc}', None, None)
        from ..ros.loop_view import UNCHECKED
        old = self.get(name)
        ptype = Parameter.Type(desc.type)
        deadline = time.monotonic() + UNCHECKED_RETRY_S
        while True:
            res = self._wait(lambda: self.client.set_parameters([Parameter(name, ptype, value)]),
                             'set_parameters', resend_s=None).results[0]
            if res.successful or not res.reason.startswith(UNCHECKED) \
                    or time.monotonic() > deadline:
                break
            end = time.monotonic() + 0.1
            while time.monotonic() < end:
                self.executor.spin_once(timeout_sec=0.02)
                self._check()
        new = self.get(name)
        return SetResult(self.remote, name, bool(res.successful), res.reason, old, new)
