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
import math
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
    # Fast DDS's shared-memory transport: a participant killed with SIGKILL can leave the others
    # blocked in publish until its lease expires, which would freeze the bridge exactly when its
    # watchdog must act. UDP loopback costs no measurable speed here (see README).
    env.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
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


def params_yaml(config: TestbenchConfig) -> str:
    """Every node's validated parameters, explicitly, as the text of a ROS 2 parameter file."""
    doc = {name: {'ros__parameters': _nested(config.node(name))} for name in NODES}
    return ('# effective parameters of this run, written by backlash-testbench run\n'
            + yaml.safe_dump(doc, sort_keys=False))


def write_params_file(config: TestbenchConfig, path: Path) -> Path:
    """:func:`params_yaml` into ``path``."""
    path.write_text(params_yaml(config))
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


@dataclass(frozen=True)
class Retune:
    """A parameter change at a given simulation time: ``TIME:NODE.NAME=VALUE``."""

    time: float
    node: str
    name: str
    value: str

    @classmethod
    def parse(cls, text: str) -> 'Retune':
        try:
            when, rest = text.split(':', 1)
            target, value = rest.split('=', 1)
            node, name = target.split('.', 1)
            t = float(when)
        except ValueError:
            raise LaunchError(f'--retune {text!r}: expected TIME:NODE.PARAMETER=VALUE, for '
                              'example 0.2:gear_torque_compensator.Kpf=0.5') from None
        if node not in NODES:
            raise LaunchError(f'--retune {text!r}: no node {node!r} (nodes: {", ".join(NODES)})')
        if not (math.isfinite(t) and t >= 0):
            raise LaunchError(f'--retune {text!r}: the time must be >= 0 s')
        return cls(t, node, name, value)


@dataclass
class RunResult:
    """What a run produced: per-topic messages, step count, timing, node exit codes, recording."""

    topics: dict[str, list]
    steps: int
    wall_s: float
    loop_wall_s: float
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    executables: dict[str, str] = field(default_factory=dict)
    bag: str | None = None
    recording: dict[str, dict[str, int | None]] = field(default_factory=dict)
    retunes: list[dict[str, Any]] = field(default_factory=list)
    bridge: dict[str, Any] = field(default_factory=dict)


def _describe_exit(code: int | None) -> str:
    if code is None:
        return 'is still running'
    if code < 0:
        return f'was killed by {signal.Signals(-code).name}'
    return f'exited with code {code}'


#: Topics recorded besides the loop: (topic, type).
EXTRA_TOPICS = (
    ('/clock', 'rosgraph_msgs/msg/Clock'),
    ('testbench_status', 'std_msgs/msg/String'),
    ('/parameter_events', 'rcl_interfaces/msg/ParameterEvent'),
    ('/rosout', 'rcl_interfaces/msg/Log'),
    ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray'),
)


def _rosbags_qos(profile):
    """The rosbags QoS record of an rclpy QoSProfile (for the bag's offered_qos_profiles)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    from .bag import qos
    return qos(reliable=profile.reliability == ReliabilityPolicy.RELIABLE,
               transient_local=profile.durability == DurabilityPolicy.TRANSIENT_LOCAL,
               depth=profile.depth, keep_all=profile.history == HistoryPolicy.KEEP_ALL)


class TestbenchRun:
    """One run over DDS: start, match, run, watch, stop; optionally recorded to a bag."""

    def __init__(self, config: TestbenchConfig, composed: bool = False,
                 work_dir: Path | None = None, recorder=None, progress=None,
                 retunes: list[Retune] = ()):
        period = config.node(PLANT)['control_period']
        self.retunes = sorted(((round(r.time / period), r) for r in retunes),
                              key=lambda sr: sr[0])
        holds = sorted({k for k, _ in self.retunes if k > 0})
        self.config = config.with_overrides({PLANT: {'hold_steps': holds}}) if holds else config
        self.composed = composed
        self.work_dir = Path(work_dir or tempfile.mkdtemp(prefix='backlash_run_'))
        self.recorder = recorder
        self.progress = progress or (lambda msg: None)
        plant = config.node(PLANT)
        self.steps = max(1, round(plant['scenario.duration'] / plant['control_period']))
        self.lockstep = plant['backend'] == 'sim'
        self.grace_s = 0.0 if self.lockstep else min(
            5.0, 0.5 + plant['watchdog_periods'] * plant['control_period'])
        self.period_ns = round(plant['control_period'] * 1e9)
        self.processes: dict[str, NodeProcess] = {}
        self.executables: dict[str, str] = {}
        self.nodes: list = []
        self.raw: dict[str, list[bytes]] = {t: [] for t, *_ in LOOP_GRAPH}
        self.clock_count = 0
        self.status: dict[str, Any] = {}
        self._early: list | None = []
        self._hold_step: int | None = None
        self._next_retune = 0
        self._param_clients: dict[str, Any] = {}
        self.retune_results: list[dict[str, Any]] = []
        self.parameter_events = 0

    # ------------------------------------------------------------------ public
    def run(self) -> RunResult:
        import rclpy
        from rclpy.serialization import deserialize_message
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64

        t_start = time.perf_counter()
        self.work_dir.mkdir(parents=True, exist_ok=True)
        params_file = write_params_file(self.config, self.work_dir / 'params.yaml')
        env = isolate_environment()
        os.environ.update(env)
        ros_args = ['--ros-args', '--params-file', str(params_file)]
        self.context = rclpy.Context()
        # Python's own SIGINT handling: Ctrl-C raises KeyboardInterrupt here, and the finally
        # below stops the nodes and finalizes the bag.
        rclpy.init(args=['backlash-testbench'] + (ros_args if self.composed else []),
                   context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.executor = None
        codes: dict[str, int | None] = {}
        try:
            self._create_launcher_node()
            self._start_nodes(ros_args, env)
            self._wait_matched(t_start)
            if self.recorder is not None:
                self._declare_bag_topics()
            self._apply_retunes(0)
            self._start_plant()
            t_loop = time.perf_counter()
            self._watch()
            loop_wall = time.perf_counter() - t_loop
        finally:
            codes = {name: p.stop() for name, p in self.processes.items()}
            if self.executor is not None:
                self._drain()
                self.executor.shutdown()
            for n in self.nodes:
                n.destroy_node()
            rclpy.try_shutdown(context=self.context)
        failed = {n: c for n, c in codes.items() if c not in (0, None)}
        if failed:
            raise LaunchError('the run completed but ' + ', '.join(
                f'node {n} {_describe_exit(c)} on shutdown' for n, c in failed.items()))
        types = {'sensor_msgs/msg/JointState': JointState, 'std_msgs/msg/Float64': Float64}
        topics = {t: [deserialize_message(b, types[tn]) for b in self.raw[t]]
                  for t, tn, *_ in LOOP_GRAPH}
        result = RunResult(topics, self.steps, time.perf_counter() - t_start, loop_wall,
                           exit_codes=codes, executables=self.executables,
                           retunes=self.retune_results,
                           bridge={k: self.status.get(k) for k in (
                               'backend', 'fault', 'rejected_commands', 'missing_commands',
                               'limited_commands', 'timing')})
        if self.recorder is not None:
            result.bag = str(self.recorder.path)
            result.recording = self.recording_check()
        return result

    def recording_check(self) -> dict[str, dict[str, int | None]]:
        """Per recorded topic: published (where the protocol fixes it), received, written."""
        written = self.recorder.written()
        published = self.published_counts()
        return {t: {'published': published.get(t), 'received': self.recorder.received[t],
                    'written': written[t]} for t in written}

    def _drain(self, quiet_s: float = 0.1, limit_s: float = 1.0, always: bool = False) -> None:
        """Take in what is still in flight (a run cut short by a signal), until quiet."""
        if self.recorder is None and not always:
            return

        def received():
            return sum(len(v) for v in self.raw.values())
        end = time.monotonic() + limit_s
        last = received()
        quiet_until = time.monotonic() + quiet_s
        while time.monotonic() < min(end, quiet_until):
            try:
                self.executor.spin_once(timeout_sec=0.02)
            except Exception:  # noqa: BLE001 - a context already shut down has nothing left
                return
            now_count = received()
            if now_count != last:
                last, quiet_until = now_count, time.monotonic() + quiet_s

    def published_counts(self) -> dict[str, int | None]:
        """Messages published per recorded topic, where the lockstep protocol fixes the number.

        The plant publishes one sample per step and every other loop node one message per sample;
        the plant's own step counter (``testbench_status``) confirms how many steps ran.
        """
        done = self.status.get('step', 0)
        if not self.lockstep:   # on the wall clock only the plant's own output is fixed
            plant_topics = ('joint_states', 'speed_reference', 'load_torque', '/clock')
            return {t: done for t in plant_topics}
        counts: dict[str, int | None] = {t: done for t, *_ in LOOP_GRAPH}
        counts['/clock'] = done
        return counts

    # ------------------------------------------------------------------ steps
    def _create_launcher_node(self) -> None:
        import rclpy
        from rclpy.qos import (DurabilityPolicy, QoSProfile, ReliabilityPolicy,
                               qos_profile_parameter_events)
        from rcl_interfaces.msg import Log, ParameterEvent
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64, String
        from std_srvs.srv import Trigger

        from .ros_common import LOOP_QOS, RUN_STATUS, make_executor

        node = rclpy.create_node('testbench_launcher', context=self.context)
        self.launcher = node
        types = {'sensor_msgs/msg/JointState': JointState, 'std_msgs/msg/Float64': Float64}
        rec = self.recorder
        period_ns = self.period_ns
        for topic, type_name, *_ in LOOP_GRAPH:
            store = self.raw[topic]
            if rec is None:
                callback = store.append
            else:
                def callback(data, store=store, topic=topic):
                    rec.write(topic, len(store) * period_ns, data)   # log time = sample time
                    store.append(data)
            node.create_subscription(types[type_name], topic, callback, LOOP_QOS, raw=True)
        status_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(String, RUN_STATUS, self._on_status, status_qos, raw=True)
        if rec is not None:
            from diagnostic_msgs.msg import DiagnosticArray
            node.create_subscription(DiagnosticArray, '/diagnostics',
                                     lambda d: self._record_now('/diagnostics', d), status_qos,
                                     raw=True)
        if rec is not None:
            node.create_subscription(Clock, '/clock', self._on_clock, LOOP_QOS, raw=True)
            node.create_subscription(ParameterEvent, '/parameter_events',
                                     self._on_parameter_event, qos_profile_parameter_events,
                                     raw=True)
            rosout_qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
            node.create_subscription(Log, '/rosout', lambda d: self._record_now('/rosout', d),
                                     rosout_qos, raw=True)
        self.start_client = node.create_client(Trigger, '/plant/start')
        self.executor = make_executor(self.context)
        self.executor.add_node(node)

    def _on_status(self, data: bytes) -> None:
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import String
        self.status.update(json.loads(deserialize_message(data, String).data))
        self._record_now('testbench_status', data)

    def _on_parameter_event(self, data: bytes) -> None:
        self.parameter_events += 1
        self._record_now('/parameter_events', data)

    def _on_clock(self, data: bytes) -> None:
        self.recorder.write('/clock', self.clock_count * self.period_ns, data)
        self.clock_count += 1

    def _record_now(self, topic: str, data: bytes) -> None:
        """Messages without a step of their own are logged at the latest sample time.

        Those that arrive before the bag's topics are declared (start-up logs, the plant's first
        status) wait in a buffer and are written at declaration.
        """
        if self.recorder is None:
            return
        step = self._hold_step if self._hold_step is not None else max(0, self.clock_count - 1)
        t_ns = step * self.period_ns
        if self._early is not None:
            self._early.append((topic, t_ns, data))
        else:
            self.recorder.write(topic, t_ns, data)

    def _start_nodes(self, ros_args: list[str], env: dict[str, str]) -> None:
        if self.composed:
            self.nodes = _composed_nodes(self.context)
            for n in self.nodes:
                self.executor.add_node(n)
            self.executables = {n: 'composed' for n in NODES}
            return
        for name in NODES:
            exe = find_executable(EXECUTABLES[name])
            self.executables[name] = str(exe)
            proc = NodeProcess(name, [str(exe)] + ros_args, self.work_dir / f'{name}.log')
            proc.start(env)
            self.processes[name] = proc

    def _check_processes(self, phase: str) -> None:
        for name, p in self.processes.items():
            code = p.returncode()
            if code is not None:
                tail = p.tail()
                bridge = ''
                if self.grace_s and name != PLANT and self.status.get('state') == 'running':
                    bridge = self._await_bridge_reaction()
                raise LaunchError(f'node {name} {_describe_exit(code)} {phase}'
                                  + (f':\n{tail}' if tail else '') + bridge)

    def _await_bridge_reaction(self) -> str:
        """A controller died on a wall-clock bench: keep recording until the bridge's safety
        has reacted (or the grace time is over), and say what it did."""
        end = time.monotonic() + self.grace_s
        while time.monotonic() < end and not self.status.get('fault'):
            self.executor.spin_once(timeout_sec=0.02)
        fault = self.status.get('fault')
        end = time.monotonic() + 0.25          # and a little of what follows, for the record
        while fault and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
        if fault:
            return (f"\nthe bridge tripped at step {self.status.get('step')}: {fault}; it "
                    "commands zero torque until ~/reset_fault")
        return f"\nthe bridge reported no fault within {self.grace_s:g} s"

    def _wait_matched(self, t_start: float) -> None:
        """Every process up, every loop topic with its publishers and subscribers, start service."""
        node = self.launcher
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            self.executor.spin_once(timeout_sec=0.05)
            self._check_processes('while starting')
            missing = [t for t, _, pubs, subs in LOOP_GRAPH
                       if node.count_publishers(t) < pubs or node.count_subscribers(t) < subs + 1]
            if not missing and self.start_client.service_is_ready():
                break
            if time.monotonic() > deadline:
                raise LaunchError(f'the nodes did not come up within {START_TIMEOUT_S:g} s '
                                  f'(topics not matched: {", ".join(missing) or "none"}; plant '
                                  f'start service ready: {self.start_client.service_is_ready()})')
        self.progress(f'all nodes up and matched after {time.perf_counter() - t_start:.2f} s')

    def _declare_bag_topics(self) -> None:
        """Bag connections with the QoS each topic's publishers offer."""
        node = self.launcher
        for topic, msgtype, *_ in tuple(LOOP_GRAPH) + EXTRA_TOPICS:
            offered = [_rosbags_qos(i.qos_profile)
                       for i in node.get_publishers_info_by_topic(topic)]
            self.recorder.add_topic(topic, msgtype, offered)
        early, self._early = self._early, None
        for topic, t_ns, data in early:
            self.recorder.write(topic, t_ns, data)

    def _start_plant(self) -> None:
        from std_srvs.srv import Trigger
        future = self.start_client.call_async(Trigger.Request())
        while not future.done():
            self.executor.spin_once(timeout_sec=0.05)
            self._check_processes('while starting the run')
        if not future.result().success:
            raise LaunchError(f'plant refused to start: {future.result().message}')

    def _watch(self) -> None:
        steps = self.steps
        last_count, last_change = 0, time.monotonic()
        while True:
            self.executor.spin_once(timeout_sec=0.05)
            if self.status.get('state') == 'done':
                if self.lockstep and all(len(v) >= steps for v in self.raw.values()):
                    return
                if not self.lockstep:
                    # On the wall clock nothing waits for the launcher: take what is still in
                    # flight, then report what did not arrive (the recording check fails then).
                    self._drain(quiet_s=0.3, limit_s=5.0, always=True)
                    lost = self.status.get('step', 0) - len(self.raw['joint_states'])
                    if lost > 0:
                        self.progress(f'warning: the launcher missed {lost} of '
                                      f'{self.status.get("step")} samples of this wall-clock '
                                      'run; its metrics come from a record with gaps')
                    return
            count = len(self.raw['motor_torque_command'])
            if self.status.get('state') == 'held' and self._next_retune < len(self.retunes):
                held = self.status['step']
                if self.retunes[self._next_retune][0] == held:
                    self._apply_retunes(held)
                    self.status['state'] = 'resuming'
                    self._start_plant()
            now = time.monotonic()
            if count != last_count:
                last_count, last_change = count, now
            self._check_processes(f'during the run, at step {count} of {steps}')
            if now - last_change > STALL_TIMEOUT_S:
                raise LaunchError(f'the run stalled at step {count} of {steps}: no message for '
                                  f'{STALL_TIMEOUT_S:g} s (received: ' + ', '.join(
                                      f'{t}={len(v)}' for t, v in self.raw.items()) + ')')


    def _apply_retunes(self, step: int) -> None:
        """Every change scheduled for ``step``, through the nodes' parameter services, while the
        plant holds before that step; waits until each accepted change's parameter event is in."""
        from .param_tool import ParamClient
        self._hold_step = step
        expected = self.parameter_events
        while self._next_retune < len(self.retunes) and self.retunes[self._next_retune][0] == step:
            r = self.retunes[self._next_retune][1]
            self._next_retune += 1
            client = self._param_clients.get(r.node)
            if client is None:
                client = ParamClient(self.launcher, self.executor, r.node,
                                     check=lambda: self._check_processes('during a retune'))
                client.wait_for_services()
                self._param_clients[r.node] = client
            try:
                res = client.set(r.name, r.value)
                ok, reason, old, new = res.successful, res.reason, res.old, res.new
            except BacklashControlError as exc:
                ok, reason, old, new = False, str(exc), None, None
            expected += ok
            self.retune_results.append({'time': step * self.period_ns * 1e-9, 'step': step,
                                        'node': r.node, 'name': r.name, 'value': r.value,
                                        'successful': ok, 'reason': reason, 'old': old,
                                        'new': new})
            word = f'accepted ({old} -> {new})' if ok else f'REJECTED: {reason}'
            self.progress(f'retune at t = {step * self.period_ns * 1e-9:.4f} s (step {step}): '
                          f'{r.node}.{r.name} = {r.value} {word}')
        deadline = time.monotonic() + 5.0
        while self.recorder is not None and self.parameter_events < expected \
                and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
        self._hold_step = None


def run_nodes(config: TestbenchConfig, composed: bool = False, work_dir: Path | None = None,
              progress=None, recorder=None, retunes: list[Retune] = ()) -> RunResult:
    """Run one configured scenario over DDS; raise :class:`LaunchError` naming a failed node."""
    return TestbenchRun(config, composed, work_dir, recorder, progress, retunes).run()


def run_recorded(name: str, config: TestbenchConfig, composed: bool = False,
                 bag_dir: Path | None = None, compress: bool = False, retunes=(),
                 progress=None) -> RunResult:
    """:func:`run_nodes`, recorded into ``bag_dir`` (None: not recorded).

    The bag is finalized whatever happens; afterwards each topic's published, received and
    written counts are printed and must agree, else :class:`~backlash_control.bag.BagError`.
    """
    from . import __version__
    from .bag import META_PARAMS, META_RUN, BagError, BagRecorder
    progress = progress or (lambda msg: None)
    recorder = None
    if bag_dir is not None:
        recorder = BagRecorder(bag_dir, {
            META_PARAMS: params_yaml(config),
            META_RUN: json.dumps({'scenario': name,
                                  'mode': 'composed' if composed else 'processes',
                                  'control_period': config.control_period,
                                  'started': time.strftime('%Y-%m-%dT%H:%M:%S%z'),
                                  'backlash_control': __version__})}, compress=compress)
    try:
        result = run_nodes(config, composed=composed, progress=progress, recorder=recorder,
                           retunes=retunes,
                           work_dir=None if recorder is None else recorder.path / 'logs')
    except BaseException:
        if recorder is not None:
            recorder.close()
            progress(f'the bag holds the run up to this point: {recorder.path}')
        raise
    if recorder is None:
        return result
    recorder.close()
    progress(f'recorded {recorder.path}')
    lost = []
    for topic, c in result.recording.items():
        ok = c['written'] == c['received'] and c['published'] in (None, c['written'])
        progress(f'  {topic:<24} published {"-" if c["published"] is None else c["published"]:>6}'
                 f'  received {c["received"]:>6}  written {c["written"]:>6}'
                 + ('' if ok else '  MISMATCH'))
        if not ok:
            lost.append(topic)
    if lost:
        raise BagError(f'{recorder.path}: recording does not match what was published on '
                       f'{", ".join(lost)}')
    return result


def _composed_nodes(context):
    """The same four node classes, in this process."""
    from plant_node.node import PlantNode

    from .compensator_node import GearTorqueCompensatorNode
    from .controller_node import SpeedControllerNode
    from .observer_node import GearTorqueObserverNode
    return [cls(context=context) for cls in (PlantNode, GearTorqueObserverNode,
                                             SpeedControllerNode, GearTorqueCompensatorNode)]
