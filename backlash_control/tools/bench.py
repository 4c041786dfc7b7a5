"""The bench by hand, without a ROS install: bring the nodes up, start a run, stop, reset a latched
fault, ask the state, take the nodes down (``backlash-testbench bench up|start|stop|reset|status|
down``).

Each step goes through what a ROS install's ``ros2`` command would use: the nodes are started as
``ros2 run`` starts them (their executables, ``--ros-args --params-file``), the bridge is brought
up through the standard lifecycle services (``/plant/change_state``, ``/plant/get_state``), and
the run is driven through the bridge's own ``~/start``, ``~/stop`` and ``~/reset_fault``
(``std_srvs/srv/Trigger``); the run's state is asked of the bridge's ``~/status``. So
``status``, ``start``, ``stop`` and ``reset`` work on nodes started any way, ``ros2 launch`` too;
``up`` and ``down`` keep what they started in a state directory of their own.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..errors import BacklashControlError
from ..params import TestbenchConfig
from ..params.files import write_params_file
from ..ros.interfaces import CONTAINER, NODE_TABLE
from .lifecycle import bring_up
from .processes import NodeProcess, find_executable
from .session import tool_session

#: How long ``bench up`` waits for the bridge's lifecycle services after starting the nodes, s.
UP_TIMEOUT_S = 30.0
#: How long a service answer may take (``start``: the stability check with the blocks'
#: parameters first), s.
ANSWER_TIMEOUT_S = 15.0
#: ``down``: SIGINT, then SIGKILL after this long, s.
DOWN_TIMEOUT_S = 10.0
#: The bridge's own services (``std_srvs/srv/Trigger``), by the command that calls each.
TRIGGERS = {'start': 'start', 'stop': 'stop', 'reset': 'reset_fault'}


class BenchError(BacklashControlError):
    """The bench is not there, or a step of the procedure could not be taken."""


class BenchRefused(BenchError):
    """The bridge answered and refused (a start it calls unstable, a reset the drive refused)."""

    exit_code = 1


def state_dir(domain: str | None = None) -> Path:
    """Where ``bench up`` keeps what it started on this ROS domain:
    ``$ROS_HOME/backlash_control/bench/domain-<N>`` (``~/.ros`` without ``ROS_HOME``)."""
    domain = os.environ.get('ROS_DOMAIN_ID', '0') if domain is None else domain
    home = Path(os.environ.get('ROS_HOME') or Path.home() / '.ros')
    return home / 'backlash_control' / 'bench' / f'domain-{domain.strip() or "0"}'


@dataclass
class BenchState:
    """What ``bench up`` started: one process per node (or the container), their logs, the
    parameter file they were given."""

    domain: str
    layout: str
    params_file: str
    pids: dict[str, int] = field(default_factory=dict)
    logs: dict[str, str] = field(default_factory=dict)
    commands: dict[str, list[str]] = field(default_factory=dict)

    @staticmethod
    def path(directory: Path) -> Path:
        return directory / 'bench.json'

    def save(self, directory: Path) -> None:
        self.path(directory).write_text(json.dumps(asdict(self), indent=2))

    @classmethod
    def load(cls, directory: Path) -> 'BenchState | None':
        try:
            return cls(**json.loads(cls.path(directory).read_text()))
        except FileNotFoundError:
            return None
        except (OSError, ValueError, TypeError) as exc:
            raise BenchError(f'{cls.path(directory)}: not a bench state file ({exc}); remove it '
                             'once no node of it runs') from None

    def tail(self, name: str) -> str:
        """The node's own error line from its log, else its last lines
        (:meth:`~.processes.NodeProcess.tail`)."""
        return NodeProcess(name, self.commands[name], Path(self.logs[name])).tail()

    def alive(self) -> dict[str, int]:
        """The processes of this bench still running (by pid, checked against the command)."""
        return {n: pid for n, pid in self.pids.items() if _running(pid, self.commands.get(n))}


def _running(pid: int, command: list[str] | None) -> bool:
    try:
        cmdline = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
    except OSError:
        return False
    # the pid is ours only while it runs our command (a recycled pid runs something else); a
    # console script runs as `python SCRIPT ...`
    return not command or command[0].encode() in cmdline[:2]


def up(config: TestbenchConfig, composed: bool, progress: Callable[[str], None],
       directory: Path | None = None) -> BenchState:
    """Start the nodes of ``config`` detached from this process, as ``ros2 run`` starts them, and
    bring the bridge up (configure, activate) through its lifecycle services. Raises
    :class:`BenchError` if a bench of this domain is up already, or a node died or the bridge
    refused (every process started is stopped again)."""
    directory = state_dir() if directory is None else directory
    old = BenchState.load(directory)
    if old is not None and old.alive():
        raise BenchError(f'a bench is up on ROS_DOMAIN_ID={old.domain} already (pids '
                         f'{", ".join(map(str, old.alive().values()))}): '
                         'backlash-testbench bench down first')
    directory.mkdir(parents=True, exist_ok=True)
    params = write_params_file(config.managed().with_command_token(), directory / 'params.yaml')
    entries = (CONTAINER,) if composed else NODE_TABLE
    state = BenchState(os.environ.get('ROS_DOMAIN_ID', '0'),
                       'composed' if composed else 'processes', str(params))
    for entry in entries:
        command = [str(find_executable(entry.executable)), '--ros-args', '--params-file',
                   str(params)]
        log = directory / f'{entry.name}.log'
        with open(log, 'wb') as out:
            # a session of its own: the nodes outlive this command, and Ctrl-C in its terminal
            proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
        state.pids[entry.name], state.logs[entry.name] = proc.pid, str(log)
        state.commands[entry.name] = command
    state.save(directory)
    progress(f'started {", ".join(f"{n} (pid {p})" for n, p in state.pids.items())}; logs in '
             f'{directory}')

    def died() -> None:
        gone = [n for n in state.pids if n not in state.alive()]
        if gone:
            raise BenchError(f'{gone[0]} exited during bring-up: {state.tail(gone[0])}')

    try:
        with tool_session('testbench_bench') as (node, executor):
            bring_up(node, '/plant', lambda t: executor.spin_once(timeout_sec=t), died,
                     why=lambda: state.tail(entries[0].name))
    except BaseException:
        down(directory, progress)
        raise
    progress('the bridge is active (configured and activated through /plant/change_state)')
    return state


def down(directory: Path | None = None, progress: Callable[[str], None] = lambda _: None) -> \
        dict[str, str]:
    """Stop every process ``up`` started on this domain (SIGINT, then SIGKILL after
    :data:`DOWN_TIMEOUT_S`) and forget them; the logs stay. Returns how each ended. The bridge's
    SIGINT is a quick stop before it lets the drive go."""
    directory = state_dir() if directory is None else directory
    state = BenchState.load(directory)
    if state is None:
        raise BenchError(f'no bench was brought up on this ROS domain ({directory} has none): '
                         'nothing to take down')
    ended: dict[str, str] = {}
    for pid in state.alive().values():
        try:
            os.kill(pid, signal.SIGINT)
        except ProcessLookupError:     # it ended meanwhile
            pass
    deadline = time.monotonic() + DOWN_TIMEOUT_S
    for name, pid in state.pids.items():
        while _running(pid, state.commands.get(name)) and time.monotonic() < deadline:
            time.sleep(0.05)
        if _running(pid, state.commands.get(name)):
            os.kill(pid, signal.SIGKILL)
            ended[name] = f'killed (SIGKILL) after no exit within {DOWN_TIMEOUT_S:g} s'
        else:
            ended[name] = 'stopped'
        _reap(pid)
    BenchState.path(directory).unlink()
    progress('down: ' + ', '.join(f'{n} {e}' for n, e in ended.items()) + f'; logs in {directory}')
    return ended


def _reap(pid: int) -> None:
    try:
        os.waitpid(pid, os.WNOHANG)     # our child only when up and down run in one process
    except ChildProcessError:
        pass


def trigger(which: str, timeout: float = ANSWER_TIMEOUT_S) -> str:
    """Call the bridge's ``~/start``, ``~/stop`` or ``~/reset_fault`` (``which``: a key of
    :data:`TRIGGERS`); the bridge's answer. Raises :class:`BenchRefused` with its reason when it
    refuses, :class:`BenchError` when nobody answers."""
    from ..ros.loop_view import UNCHECKED
    service = f'/plant/{TRIGGERS[which]}'
    deadline = time.monotonic() + timeout
    with tool_session('testbench_bench') as (node, executor):
        while True:
            answer = _call(node, executor, service, timeout)
            # a bridge just up may not have heard the blocks' parameters yet: ask again
            if answer.success or not answer.message.startswith(UNCHECKED) \
                    or time.monotonic() > deadline:
                break
            _spin_for(executor, 0.2)
    if not answer.success:
        raise BenchRefused(f'{service} refused: {answer.message}')
    return answer.message


def _call(node, executor, service: str, timeout: float, kind=None):
    """The answer of ``service`` (a ``std_srvs/srv/Trigger`` unless ``kind`` says otherwise) to
    an empty request; :class:`BenchError` when it does not appear or answer within ``timeout``."""
    if kind is None:
        from std_srvs.srv import Trigger
        kind = Trigger
    client = node.create_client(kind, service)
    try:
        _wait_for(client.service_is_ready, executor, timeout,
                  f'no {service} service within {timeout:g} s (is the bridge running, on this '
                  'ROS_DOMAIN_ID?)')
        future = client.call_async(kind.Request())
        _wait_for(future.done, executor, timeout, f'{service} did not answer within {timeout:g} s')
        return future.result()
    finally:
        node.destroy_client(client)


def _spin_for(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


def _wait_for(done: Callable[[], bool], executor, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not done():
        executor.spin_once(timeout_sec=0.05)
        if time.monotonic() > deadline:
            raise BenchError(what)


def status(timeout: float = ANSWER_TIMEOUT_S) -> dict[str, Any]:
    """The bridge's lifecycle state (``/plant/get_state``) and its run status now
    (``/plant/status``: the run state, step, the fault latched and its step, the preflight, the
    CAN bus load), each asked of the bridge."""
    from lifecycle_msgs.srv import GetState
    with tool_session('testbench_bench') as (node, executor):
        lifecycle = _call(node, executor, '/plant/get_state', timeout, GetState).current_state
        run = json.loads(_call(node, executor, '/plant/status', timeout).message)
    return {'lifecycle': lifecycle.label, 'state': run.get('state'), 'step': run.get('step'),
            'steps': run.get('steps'), 'backend': run.get('backend'), 'fault': run.get('fault'),
            'fault_step': run.get('fault_step'), 'preflight': run.get('preflight'),
            'bus_load': run.get('bus_load')}


def status_text(s: dict[str, Any]) -> str:
    """:func:`status` as the lines ``bench status`` prints."""
    lines = [f'lifecycle: {s["lifecycle"]}']
    if s['state'] is None:
        lines.append('run: no status from the bridge yet')
    else:
        lines.append(f'run: {s["state"]} at step {s["step"]} of {s["steps"]} ({s["backend"]})')
    load = s.get('bus_load')
    if load:
        lines.append(load['text'])
    at = f' (at step {s["fault_step"]})' if s.get('fault_step') is not None else ''
    lines.append(f'fault: {s["fault"]}{at}' if s['fault'] else 'fault: none')
    return '\n'.join(lines)

