"""The parameter services of the nodes whose loop owns the period, on a thread of their own.

In ``testbench_container`` the bridge's loop runs the process's executor between its deadlines,
so every callback of its nodes runs in the loop's thread: a client that gets, sets and describes
parameters in a loop took that thread's time from the period. The services that rclpy would put
on each node (``<node>/get_parameters``, ``set_parameters``, ...) are put instead on one node of
their own, spun by a second executor in a thread of its own (moved off the loop's CPU with the
process's other threads when the loop takes ``loop_cpu``). They are rclpy's own
``ParameterService`` working on each node's parameters, so a client sees the same services under
the same names; an accepted change still reaches its block at the next step boundary
(:meth:`~.block_node.BlockNode.apply_pending`).

The loop's own services (the bridge's ``~/start``, ``~/stop``, ``~/reset_fault`` and its
lifecycle) stay with the loop: an operator's few calls, each a state change of the loop itself.
"""
from __future__ import annotations

import threading
from typing import Any, Callable

import rclpy
from rclpy.node import Node
from rclpy.parameter_service import ParameterService

from .executable import make_executor

#: The node that hosts the services (not a loop node: no parameters of its own to serve).
HOST_NAME = 'testbench_container_services'


class ParametersOf:
    """What rclpy's ``ParameterService`` asks of a node: the parameter API of ``node``, its
    services created on ``host``, each callback guarded as ``node`` guards its own."""

    def __init__(self, node: Node, host: Node):
        self._node = node
        self._host = host

    def get_name(self) -> str:
        return self._node.get_name()

    def create_service(self, srv_type, srv_name: str, callback: Callable, **kwargs):
        guard = getattr(self._node, 'guarded_callback', None)
        return self._host.create_service(
            srv_type, srv_name, guard(f'{srv_name} service', callback) if guard
            else _logged(self._node, srv_name, callback), **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._node, name)


def _logged(node: Node, srv_name: str, callback: Callable) -> Callable:
    """``callback`` whose exception is one line in ``node``'s log and an unchanged response,
    never the end of the services' thread."""
    def call(request, response):
        try:
            return callback(request, response)
        except Exception as exc:  # noqa: BLE001 - a service thread that died would answer none
            node.get_logger().error(f'{srv_name}: {type(exc).__name__}: {exc}')
            return response
    return call


class ServiceHost:
    """The parameter services of ``nodes`` (made with ``start_parameter_services=False``) on a
    node and a thread of their own; :meth:`start` once, :meth:`stop` before the nodes go."""

    def __init__(self, nodes: list[Node]):
        self.node = rclpy.create_node(HOST_NAME, namespace=nodes[0].get_namespace(),
                                      start_parameter_services=False)
        self._proxies = [ParametersOf(n, self.node) for n in nodes]
        # ParameterService keeps a weak reference to what it serves: the proxies live here
        self._services = [ParameterService(p) for p in self._proxies]
        self._executor = make_executor()
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name='parameter_services',
                                        daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and rclpy.ok():
            try:
                self._executor.spin_once(timeout_sec=0.1)
            except Exception as exc:  # noqa: BLE001 - a shutdown tearing a call, or a bug:
                if not rclpy.ok():    # said, and the services go on
                    return
                self.node.get_logger().error(f'parameter services: {type(exc).__name__}: {exc}')

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._executor.shutdown()
        self.node.destroy_node()
