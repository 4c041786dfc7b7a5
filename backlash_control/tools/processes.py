"""The nodes as processes: found as ``ros2 run`` finds them, started with their parameter file,
watched, and stopped (SIGINT, then SIGKILL), each with its output in a log file."""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from ..errors import BacklashControlError
from ..ros.interfaces import NodeEntry

PACKAGE = 'backlash_control'
STOP_TIMEOUT_S = 10.0       # SIGINT -> exit, then SIGKILL


class LaunchError(BacklashControlError):
    """A node failed, the graph never matched, or the run stalled; the message says which."""


class InvalidRunError(LaunchError):
    """The run went to its end but is not this run alone: another publisher's messages reached
    its topics (the bridge refused any torque of theirs). The command line exits with 4."""

    exit_code = 4


class TrippedRunError(LaunchError):
    """The run ended early because the bridge latched a fault (zero torque from then on): the
    fault, not the silence that followed it, is the verdict. The command line exits with 3."""

    exit_code = 3


def find_executable(name: str) -> Path:
    """Where ``ros2 run backlash_control NAME`` would find NAME, else the pip-installed script."""
    try:
        from ament_index_python.packages import get_package_prefix
        candidate = Path(get_package_prefix(PACKAGE)) / 'lib' / PACKAGE / name
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate
    except Exception:  # noqa: BLE001 - no ament index here: fall back to the Python environment
        pass
    candidate = Path(sys.executable).parent / name
    if candidate.is_file():
        return candidate
    raise LaunchError(f'executable {name!r} not found: neither in the ament index '
                      f'(<prefix>/lib/{PACKAGE}/{name}) nor beside {sys.executable}; '
                      'is backlash_control installed (make install, or colcon build)?')


def _die_with_parent():
    """In the child before exec: get SIGTERM if the launcher dies, so no node is left behind."""
    try:
        libc = ctypes.CDLL('libc.so.6', use_errno=True)
        libc.prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except OSError:
        pass


def describe_exit(code: int | None) -> str:
    """``exited with code 2``, ``was killed by SIGKILL``, ``is still running``."""
    if code is None:
        return 'is still running'
    if code < 0:
        return f'was killed by {signal.Signals(-code).name}'
    return f'exited with code {code}'


@dataclass
class NodeProcess:
    """One node started as a process, its output in a log file."""

    name: str
    command: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None

    def start(self, env: dict[str, str]) -> None:
        log = open(self.log_path, 'wb')
        # a process group of its own: Ctrl-C at the terminal reaches the launcher alone, which
        # winds the run down with its nodes still up and then stops them (they die with it too)
        self.proc = subprocess.Popen(self.command, stdout=log, stderr=subprocess.STDOUT, env=env,
                                     stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent,
                                     process_group=0)
        log.close()

    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def tail(self, lines: int = 6) -> str:
        """The node's own one-line error if it printed one (node_main's ``NAME: error: ...``),
        else the last ``lines`` lines of its log."""
        try:
            text = self.log_path.read_text(errors='replace').strip().splitlines()
        except OSError:
            return ''
        own = [t for t in text if t.startswith(f'{Path(self.command[0]).name}: ')
               and ' error: ' in t]
        return own[-1] if own else '\n'.join(text[-lines:])

    def stop(self) -> int | None:
        """SIGINT, wait, then SIGKILL; returns the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


class ProcessSet:
    """The nodes of a run, one process each."""

    def __init__(self, work_dir: Path):
        self.work_dir = Path(work_dir)
        self.processes: dict[str, NodeProcess] = {}
        self.executables: dict[str, str] = {}

    def start(self, entries: tuple[NodeEntry, ...], args: list[str], env: dict[str, str]) -> None:
        """Start every node of ``entries`` as ``<executable> ARGS``."""
        for entry in entries:
            exe = find_executable(entry.executable)
            self.executables[entry.name] = str(exe)
            proc = NodeProcess(entry.name, [str(exe)] + args, self.work_dir / f'{entry.name}.log')
            proc.start(env)
            self.processes[entry.name] = proc

    def tail(self, *names: str) -> str:
        """The last lines of the log of the first of ``names`` started here ('' if none)."""
        return next((self.processes[n].tail() for n in names if n in self.processes), '')

    def first_exit(self) -> tuple[str, int, str] | None:
        """(name, exit code, last lines of its log) of a node that has exited, else None."""
        for name, p in self.processes.items():
            code = p.returncode()
            if code is not None:
                return name, code, p.tail()
        return None

    def stop(self) -> dict[str, int | None]:
        """Stop every process; their exit codes."""
        return {name: p.stop() for name, p in self.processes.items()}
