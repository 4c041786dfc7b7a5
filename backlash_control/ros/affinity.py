"""Which CPUs a process's threads run on: plain ``os`` calls (no rclpy), shared by an
executable's ``cpu_affinity`` (every thread) and the bridge's ``loop_cpu`` (its loop thread alone,
the others moved off that CPU)."""
from __future__ import annotations

import os


def move_threads(cpus: set[int], but: int | None = None) -> None:
    """Every thread of this process (DDS's included) onto ``cpus``, but the one whose native id is
    ``but``; threads they start later inherit it."""
    for task in os.listdir('/proc/self/task'):
        if int(task) != but:
            try:
                os.sched_setaffinity(int(task), cpus)
            except OSError:          # a thread that ended meanwhile
                pass
