"""Executable ``testbench_container``: the four nodes of the node table in one process, the
bridge's wall-clock loop owning the period — what ``run --composed`` starts on a wall-clock
backend.

ros2_control's pattern (one thread reads the hardware, updates the controllers, writes the
command, every period), kept as the nodes exchanging topics: at ``~/start`` the plant's loop runs
in this process's main thread, and until each period's deadline it runs the executor itself, so
the observer, the PID and the compensator answer the sample in the same thread and the command is
latched at the next deadline. No second thread hands the GIL back and forth with the loop, and
nothing else (the launcher's recorder) shares the process. The loop's messages reach a recorder
in another process in batches (:mod:`.loop_record`), so that no loop publish waits on a socket. In
lockstep the process spins as any node's does.

The nodes keep their own names and take their parameters from the same file (``--params-file``:
one section per node); the process's CPU affinity is the plant's ``cpu_affinity``. Their
parameter services run on a thread of their own (:mod:`.service_host`), so that a client's calls
take no time from the period.
"""
from __future__ import annotations

import sys
import time

import rclpy

from . import loop_record
from .executable import make_executor, node_main, spin_nodes, stopping
from .interfaces import CONTAINER, NODE_TABLE
from .service_host import ServiceHost


def compose() -> list:
    """The node table's nodes, the plant first, their loop recorded in this process
    (:func:`.loop_record.install`), their parameter services left to
    :class:`~.service_host.ServiceHost`;
    those already made are destroyed if one fails."""
    loop_record.install()
    nodes = []
    try:
        for entry in NODE_TABLE:
            nodes.append(entry.load()(start_parameter_services=False))
    except BaseException:
        for node in reversed(nodes):
            node.destroy_node()
        raise
    return nodes


def spin_owning(nodes: list) -> None:
    """Spin the nodes; the plant's wall-clock loop, once started, runs the executor until each of
    its deadlines (and stops at a signal)."""
    executor = make_executor()
    plant = nodes[0]

    def idle(deadline: float, done=None) -> None:
        """The executor's events until ``deadline`` (``time.perf_counter``), or until
        ``done()``."""
        while (left := deadline - time.perf_counter()) > 0 and not stopping():
            executor.spin_once(timeout_sec=left)
            if done is not None and done():
                return
        if stopping():
            plant.stop_loop()
    plant.own_the_period(idle)
    record = loop_record.installed()
    assert record is not None, 'compose() installs the loop record'
    batches = loop_record.BatchSender(plant, record)
    services = ServiceHost(nodes)
    services.start()
    try:
        spin_nodes(nodes, executor, between=plant.run_owned_loop)
    finally:
        if rclpy.ok():      # what the last batch had not sent (a run stopped by a signal)
            batches.send()
        services.stop()


def main(args=None):
    sys.exit(node_main(compose, CONTAINER.executable, args, spin=spin_owning))
