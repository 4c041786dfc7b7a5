"""The bridge's callbacks never end the process that holds the drive.

rclpy's executors let an exception out of a callback end ``spin``, and with it the bridge: a
wrong lifecycle call (``activate`` before ``configure``) or a bug in one callback would leave the
drive without the process that commands it. :class:`GuardedNode` wraps every callback the node
creates (subscriptions, services, timers, and the services rclpy and its lifecycle create for
it): an exception becomes a latched fault (zero torque, one line, the process up), and a
lifecycle transition the state machine does not allow is refused with its reason and changes
nothing.
"""
from __future__ import annotations

import functools
import weakref
from typing import Any, Callable

from lifecycle_msgs.msg import Transition
from rclpy.lifecycle import LifecycleNode

#: lifecycle_msgs/Transition ids by name (``activate``, ``unconfigured_shutdown``, ...).
_TRANSITIONS = {getattr(Transition, n): n[len('TRANSITION_'):].lower() for n in dir(Transition)
                if n.startswith('TRANSITION_') and n.isupper()}


class GuardedNode(LifecycleNode):
    """A lifecycle node whose callbacks fail into :meth:`callback_failed` instead of out of the
    executor, once :meth:`guard_services` has been called at the end of the subclass's
    construction (before that, an exception is the construction's: the executable reports it).
    Subclasses implement :meth:`callback_failed` (trip, zero torque, say it)."""

    _guarding = False

    def callback_failed(self, where: str, exc: Exception) -> None:
        raise NotImplementedError

    def guarded_callback(self, where: str, fn: Callable) -> Callable:
        """``fn`` as a callback of this node: an exception goes to :meth:`callback_failed`
        (and a service answers with its response marked failed)."""
        @functools.wraps(fn)        # rclpy reads the callback's signature (message info or not)
        def call(*args: Any) -> Any:
            try:
                return fn(*args)
            except Exception as exc:  # noqa: BLE001 - every exception: the drive's process stays
                if not self._guarding:
                    raise               # still being built: the executable reports it
                self.callback_failed(where, exc)
                return _failed_response(args)
        return call

    def create_subscription(self, msg_type, topic, callback, *args, **kwargs):
        guarded = self.guarded_callback(f'{topic} subscription', callback)
        return super().create_subscription(msg_type, topic, guarded, *args, **kwargs)

    def create_service(self, srv_type, srv_name, callback, *args, **kwargs):
        guarded = self.guarded_callback(f'{srv_name} service', callback)
        service = super().create_service(srv_type, srv_name, guarded, *args, **kwargs)
        self._guarded().add(service)
        return service

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        guarded = self.guarded_callback(f'timer {getattr(callback, "__name__", "")}', callback)
        return super().create_timer(timer_period_sec, guarded, *args, **kwargs)

    def _guarded(self) -> weakref.WeakSet:
        """The services whose callbacks are guarded already (:meth:`guard_services` may run
        again after more were created; rclpy creates some inside the node's own construction)."""
        try:
            return self._guarded_set
        except AttributeError:
            self._guarded_set: weakref.WeakSet = weakref.WeakSet()
            return self._guarded_set

    def guard_services(self) -> None:
        """Guard the services rclpy creates in the node's own construction (parameters, lifecycle);
        ``change_state`` refuses a transition the current state does not have, with its
        reason, before rclpy's state machine raises on it."""
        self._guarding = True
        guarded = self._guarded()
        change_state = getattr(self, '_service_change_state', None)
        for service in self.services:
            if service in guarded:
                continue
            callback = service.callback
            if service is change_state:
                callback = self._refusing_unknown_transitions(callback)
            service.callback = self.guarded_callback(f'{service.srv_name} service', callback)
            guarded.add(service)

    def _refusing_unknown_transitions(self, change_state: Callable) -> Callable:
        def call(request, response):
            state = self._state_machine.current_state[1]
            allowed = {t[1]: t[0] for t in self._state_machine.available_transitions}
            wanted = request.transition.label or next(
                (label for label, tid in allowed.items() if tid == request.transition.id), None)
            if wanted not in allowed:
                what = request.transition.label or _TRANSITIONS.get(
                    request.transition.id, f'transition id {request.transition.id}')
                self.get_logger().warning(
                    f'lifecycle: {what!r} is not a transition from {state!r} (allowed: '
                    f'{", ".join(sorted(allowed)) or "none"}): refused, nothing changed')
                response.success = False
                return response
            return change_state(request, response)
        return call


def _failed_response(args: tuple) -> Any:
    """A service's response after its callback failed: ``success`` false where it has one, and
    ``message`` saying so; a subscription's or timer's: None."""
    if len(args) != 2:
        return None
    response = args[1]
    if hasattr(response, 'success'):
        response.success = False
    if hasattr(response, 'message'):
        response.message = 'the bridge failed on this call (a latched fault; see its log)'
    return response
