"""``backlash-testbench run``: the four nodes as processes (or composed in one), one scenario.

The launcher is what ``ros2 launch`` would be on a ROS install, plus what a bench run needs: it
writes the run's effective parameter file, starts every node the way ``ros2 run`` does
(``<prefix>/lib/backlash_control/<executable> --ros-args --params-file FILE``), waits until every
loop topic has its publishers and subscribers, starts the plant, watches the run, stops every
process, and rebuilds the run from the messages it received to compute the same metrics as
``simulate``.
"""
from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import BacklashControlError
from .params import COMPENSATOR, CONTROLLER, NODES, OBSERVER, PLANT, TestbenchConfig

PACKAGE = 'backlash_control'
EXECUTABLES = {PLANT: 'plant_node', OBSERVER: 'gear_torque_observer',
               CONTROLLER: 'speed_controller', COMPENSATOR: 'gear_torque_compensator'}

#: (topic, message type name, publishers, subscribers other than the launcher)
LOOP_GRAPH = (
    ('joint_states', 'sensor_msgs/msg/JointState', 1, 2),
    ('speed_reference', 'std_msgs/msg/Float64', 1, 1),
    ('load_torque', 'std_msgs/msg/Float64', 1, 0),
    ('gear_torque_estimate', 'std_msgs/msg/Float64', 1, 1),
    ('torque_reference', 'std_msgs/msg/Float64', 1, 1),
    ('motor_torque_command', 'std_msgs/msg/Float64', 1, 1),
)

START_TIMEOUT_S = 60.0      # processes up and matched
STALL_TIMEOUT_S = 20.0      # no new sample in the run
STOP_TIMEOUT_S = 10.0       # SIGINT -> exit, then SIGKILL


class LaunchError(BacklashControlError):
    """A node failed, the graph never matched, or the run stalled; the message says which."""


def isolate_environment(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a run: the user's ROS_DOMAIN_ID kept, discovery limited to this host
    unless the user chose otherwise (a demo must not talk to the rest of a LAN)."""
    env = dict(os.environ if env is None else env)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return env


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


def _nested(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split('.')
        d = out
        for p in parents:
            d = d.setdefault(p, {})
        d[leaf] = value
    return out


def write_params_file(config: TestbenchConfig, path: Path) -> Path:
    """Every node's validated parameters, explicitly, as a ROS 2 parameter file."""
    doc = {name: {'ros__parameters': _nested(config.node(name))} for name in NODES}
    path.write_text('# effective parameters of this run, written by backlash-testbench run\n'
                    + yaml.safe_dump(doc, sort_keys=False))
    return path


def _die_with_parent():
    """In the child before exec: get SIGTERM if the launcher dies, so no node is left behind."""
    try:
        libc = ctypes.CDLL('libc.so.6', use_errno=True)
        libc.prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except OSError:
        pass


@dataclass
class NodeProcess:
    """One node started as a process, its output in a log file."""

    name: str
    command: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None

    def start(self, env: dict[str, str]) -> None:
        log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(self.command, stdout=log, stderr=subprocess.STDOUT, env=env,
                                     stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
        log.close()

    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def tail(self, lines: int = 6) -> str:
        try:
            text = self.log_path.read_text(errors='replace').strip().splitlines()
        except OSError:
            return ''
        return '\n'.join(text[-lines:])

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


@dataclass
class RunResult:
    """What a run produced: per-topic messages, step count, timing, node exit codes."""

    topics: dict[str, list]
    steps: int
    wall_s: float
    loop_wall_s: float
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    executables: dict[str, str] = field(default_factory=dict)


def _describe_exit(code: int | None) -> str:
    if code is None:
        return 'is still running'
    if code < 0:
        return f'was killed by {signal.Signals(-code).name}'
    return f'exited with code {code}'


def run_nodes(config: TestbenchConfig, composed: bool = False, work_dir: Path | None = None,
              progress=None) -> RunResult:
    """Run one configured scenario over DDS; raise :class:`LaunchError` naming a failed node."""
    import rclpy
    from rclpy.serialization import deserialize_message
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, String
    from std_srvs.srv import Trigger

    from .ros_common import LOOP_QOS, RUN_STATUS, make_executor

    t_start = time.perf_counter()
    work_dir = Path(work_dir or tempfile.mkdtemp(prefix='backlash_run_'))
    work_dir.mkdir(parents=True, exist_ok=True)
    params_file = write_params_file(config, work_dir / 'params.yaml')
    env = isolate_environment()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = env['ROS_AUTOMATIC_DISCOVERY_RANGE']
    ros_args = ['--ros-args', '--params-file', str(params_file)]
    steps = round(config.node(PLANT)['scenario.duration'] / config.node(PLANT)['control_period'])
    steps = max(1, steps)

    context = rclpy.Context()
    rclpy.init(args=['backlash-testbench'] + (ros_args if composed else []), context=context)
    processes: dict[str, NodeProcess] = {}
    codes: dict[str, int | None] = {}
    nodes = []
    executor = None
    types = {'sensor_msgs/msg/JointState': JointState, 'std_msgs/msg/Float64': Float64}
    raw: dict[str, list[bytes]] = {t: [] for t, *_ in LOOP_GRAPH}
    status = {'state': None}
    executables: dict[str, str] = {}
    try:
        launcher = rclpy.create_node('testbench_launcher', context=context)
        for topic, type_name, *_ in LOOP_GRAPH:
            launcher.create_subscription(types[type_name], topic, raw[topic].append, LOOP_QOS,
                                         raw=True)

        def on_status(msg):
            status.update(json.loads(msg.data))
        launcher.create_subscription(String, RUN_STATUS, on_status, QoSProfile(
            depth=10, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        start_client = launcher.create_client(Trigger, '/plant/start')
        executor = make_executor(context)
        executor.add_node(launcher)

        if composed:
            nodes = _composed_nodes(context)
            for n in nodes:
                executor.add_node(n)
            executables = {n: 'composed' for n in NODES}
        else:
            for name in NODES:
                exe = find_executable(EXECUTABLES[name])
                executables[name] = str(exe)
                proc = NodeProcess(name, [str(exe)] + ros_args, work_dir / f'{name}.log')
                proc.start(env)
                processes[name] = proc

        def check_processes(phase: str) -> None:
            for name, p in processes.items():
                code = p.returncode()
                if code is not None:
                    tail = p.tail()
                    raise LaunchError(f'node {name} {_describe_exit(code)} {phase}'
                                      + (f':\n{tail}' if tail else ''))

        # 1. every process up, every loop topic matched, the start service there
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            executor.spin_once(timeout_sec=0.05)
            check_processes('while starting')
            missing = [t for t, _, pubs, subs in LOOP_GRAPH
                       if launcher.count_publishers(t) < pubs
                       or launcher.count_subscribers(t) < subs + 1]
            if not missing and start_client.service_is_ready():
                break
            if time.monotonic() > deadline:
                raise LaunchError(f'the nodes did not come up within {START_TIMEOUT_S:g} s '
                                  f'(topics not matched: {", ".join(missing) or "none"}; '
                                  f'plant start service ready: {start_client.service_is_ready()})')
        if progress:
            progress(f'all nodes up and matched after {time.perf_counter() - t_start:.2f} s')

        # 2. start the plant and watch the run
        future = start_client.call_async(Trigger.Request())
        while not future.done():
            executor.spin_once(timeout_sec=0.05)
            check_processes('while starting the run')
        if not future.result().success:
            raise LaunchError(f'plant refused to start: {future.result().message}')
        t_loop = time.perf_counter()
        last_count, last_change = 0, time.monotonic()
        while True:
            executor.spin_once(timeout_sec=0.05)
            count = len(raw['motor_torque_command'])
            if all(len(v) >= steps for v in raw.values()):
                break
            now = time.monotonic()
            if count != last_count:
                last_count, last_change = count, now
            check_processes(f'during the run, at step {count} of {steps}')
            if now - last_change > STALL_TIMEOUT_S:
                raise LaunchError(f'the run stalled at step {count} of {steps}: no message for '
                                  f'{STALL_TIMEOUT_S:g} s (pending: '
                                  + ', '.join(f'{t}={len(v)}' for t, v in raw.items()) + ')')
        loop_wall = time.perf_counter() - t_loop
        topics = {t: [deserialize_message(b, types[tn]) for b in raw[t]]
                  for t, tn, *_ in LOOP_GRAPH}
        result = RunResult(topics, steps, time.perf_counter() - t_start, loop_wall,
                           executables=executables)
    finally:
        codes = {name: p.stop() for name, p in processes.items()}
        if executor is not None:
            executor.shutdown()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=context)
    failed = {n: c for n, c in codes.items() if c not in (0, None)}
    if failed:
        raise LaunchError('the run completed but ' + ', '.join(
            f'node {n} {_describe_exit(c)} on shutdown' for n, c in failed.items()))
    result.exit_codes = codes
    return result


def _composed_nodes(context):
    """The same four node classes, in this process."""
    from plant_node.node import PlantNode

    from .compensator_node import GearTorqueCompensatorNode
    from .controller_node import SpeedControllerNode
    from .observer_node import GearTorqueObserverNode
    return [cls(context=context) for cls in (PlantNode, GearTorqueObserverNode,
                                             SpeedControllerNode, GearTorqueCompensatorNode)]
