"""An executable's process: rclpy initialised from the command line, the node (or the composed
nodes) built and spun on rclpy's EventsExecutor, and stopped cleanly — by SIGINT, SIGTERM, or the
launcher's going (the lifeline) — with one line and exit code 2 for a bad parameter.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time
from typing import Any, Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from ..errors import BacklashControlError, ConfigError
from .affinity import move_threads
from .dds import apply_dds_environment


def make_executor(context=None):
    """The executor every process uses: rclpy's EventsExecutor (far less overhead per message)."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin_nodes(nodes: list[Node], executor=None, between: Callable[[], Any] | None = None) -> None:
    """Spin ``nodes`` in one executor (:func:`make_executor`'s unless given) until shutdown
    (SIGINT, SIGTERM), calling ``between()`` after each event."""
    executor = executor or make_executor()
    for n in nodes:
        executor.add_node(n)
    try:
        while rclpy.ok() and not _STOP.is_set():
            executor.spin_once(timeout_sec=0.1)   # EventsExecutor.spin() busy-waits here
            if between is not None:
                between()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: BLE001 - judged by whether shutdown caused it
        # A callback torn by the shutdown itself: the EventsExecutor then raises pybind11's
        # "Unable to convert call argument '0' to Python object" (twice in CI, after SIGINT).
        # A stop, not a failure, when the context is already shut down; anything else is real.
        if rclpy.ok():
            raise
        print(f'shutdown interrupted a callback: {type(exc).__name__}: {exc}', file=sys.stderr,
              flush=True)
    finally:
        executor.shutdown()


#: Set by the launcher for its nodes: the launcher's pid. A node whose parent is no longer that
#: process (the launcher died, even by SIGKILL) shuts down.
LIFELINE_ENV = 'BACKLASH_CONTROL_LIFELINE'
#: A node that was told to stop and is still there after this long exits hard: nothing may keep
#: a node alive after its launcher or a SIGTERM (a shutdown stuck in DDS, for one).
SHUTDOWN_GRACE_S = 8.0


#: Set by a signal or the lifeline: :func:`spin_nodes` stops after the callback under way.
_STOP = threading.Event()


def _shut_down(reason: str) -> None:
    """Stop spinning once the callback under way has returned (the node is then destroyed and the
    context shut down, in :func:`node_main`); if that does not finish in time, exit anyway.

    Not the context's shutdown here: a signal handler runs inside whatever callback the main
    thread is in, which then went on against an invalid context (a FATAL and a stack on every
    plain SIGTERM)."""
    if _STOP.is_set():
        return
    _STOP.set()

    def hard_exit():
        print(f'{reason}: shutdown did not finish within {SHUTDOWN_GRACE_S:g} s; exiting',
              file=sys.stderr, flush=True)
        os._exit(143)
    timer = threading.Timer(SHUTDOWN_GRACE_S, hard_exit)
    timer.daemon = True
    timer.start()


def _watch_lifeline() -> None:
    """With :data:`LIFELINE_ENV` naming this process's parent: shut down when the parent goes."""
    try:
        parent = int(os.environ.get(LIFELINE_ENV, ''))
    except ValueError:
        return
    if parent != os.getppid():
        return                          # started some other way: no lifeline

    def watch():
        while os.getppid() == parent:
            time.sleep(0.2)
        _shut_down('the launcher is gone')
    threading.Thread(target=watch, name='lifeline', daemon=True).start()


def pin_process(cpus) -> None:
    """Every thread of this process (DDS's included) on ``cpus`` only (the ``cpu_affinity``
    parameter; empty: leave it). A CPU this process may not use is a :class:`ConfigError`."""
    if not cpus:
        return
    allowed = os.sched_getaffinity(0)
    if not set(cpus) <= allowed:
        raise ConfigError(f'cpu_affinity {list(cpus)}: this process may run on CPUs '
                          f'{sorted(allowed)} only')
    move_threads(set(cpus))
    os.sched_setaffinity(0, set(cpus))      # and the threads started from now on


def stopping() -> bool:
    """A signal or the lifeline asked this process to stop (:func:`spin_nodes` then returns)."""
    return _STOP.is_set()


def usage(factory: Callable, executable: str) -> str:
    """What ``EXECUTABLE --help`` prints: how it is started, what it is (the first paragraph of
    its node class's docstring, or of a composition's module), where its parameters are
    described."""
    source = factory if isinstance(factory, type) else sys.modules.get(factory.__module__)
    doc = (getattr(source, '__doc__', None) or '').strip().split('\n\n')[0]
    return (f'usage: {executable} [--ros-args --params-file FILE [--params-file OVERLAY ...] '
            '[-p NAME:=VALUE ...]]\n\n'
            + ' '.join(doc.split()) + '\n\n'
            'A ROS 2 node of backlash_control: give it the package\'s parameter file, e.g.\n'
            f'  {executable} --ros-args --params-file config/testbench.yaml\n'
            '(ros2 run backlash_control ' + executable + ' --ros-args ... from a ROS install). '
            'Every parameter: docs/reference/parameters.md; the whole bench from one command: '
            'backlash-testbench run|bench --help.')


def node_main(factory: Callable[[], Node | list[Node]], executable: str, args=None,
              spin: Callable[[list[Node]], None] = spin_nodes) -> int:
    """``main`` of an executable: init with the command line (``--ros-args``), build the node (or
    the nodes, composed), ``spin`` them, clean up.

    A bad parameter stops the node before it does anything, with one line naming the parameter and
    exit code 2. SIGINT and SIGTERM stop it cleanly with exit code 0; a node started by the
    launcher also stops when the launcher dies (:data:`LIFELINE_ENV`), and one whose shutdown hangs
    exits after :data:`SHUTDOWN_GRACE_S`.
    """
    argv = sys.argv if args is None else args
    ours = argv[1:argv.index('--ros-args')] if '--ros-args' in argv else argv[1:]
    if '-h' in ours or '--help' in ours:
        print(usage(factory, executable))
        return 0
    apply_dds_environment()
    try:
        # no rclpy signal handlers: theirs shuts the context down from another thread and then
        # raises KeyboardInterrupt wherever the main thread is, inside a callback too (pybind11's
        # "Unable to convert call argument" traceback, exit code 1). Ours shuts down, raises
        # nothing.
        rclpy.init(args=sys.argv if args is None else args,
                   signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:   # a parameter file rcl cannot open or parse, bad --ros-args
        reason = ' '.join(str(exc).split(', at ')[0].split())
        print(f'{executable}: error: {reason}', file=sys.stderr, flush=True)
        return 2
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _: _shut_down(signal.Signals(signum).name))
    _watch_lifeline()
    nodes: list[Node] = []
    try:
        made = factory()
        nodes = made if isinstance(made, list) else [made]
        # composed nodes share one process: the first one's (the plant's) affinity
        pin_process(getattr(nodes[0], 'params', {}).get('cpu_affinity'))
    except ConfigError as exc:
        print(f'{executable}: parameter error: {exc}', file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    except BacklashControlError as exc:       # e.g. a drive that cannot be brought up
        print(f'{executable}: error: {exc}', file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    try:
        spin(nodes)
    except BacklashControlError as exc:      # e.g. the simulated bench diverged mid-run
        print(f'{executable}: error: {exc}', file=sys.stderr, flush=True)
        return 2
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
