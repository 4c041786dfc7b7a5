"""``backlash-testbench run``: the four nodes as processes (or composed in one), one scenario.

The launcher is what ``ros2 launch`` would be on a ROS install, plus what a bench run needs. The
run protocol (:class:`TestbenchRun`): write the run's effective parameter file; start every node
(:class:`~.processes.ProcessSet`, the way ``ros2 run`` does, or composed in this process); wait
until every loop topic has the publishers and subscribers the interfaces table names; start the
plant; watch the run, applying scheduled retunes (:class:`~.retune.RetuneScheduler`) where the
plant holds; stop every process; and rebuild the run from the messages the bag tap
(:class:`~.bag_tap.BagTap`) received, to compute the same metrics as ``simulate``.

Long because the run protocol is one sequence with one set of invariants (which messages are the
run's, when the bag is complete, which failure the run reports), from start to the accounting at
its end; split, each part would have to know the others' state.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import interrupts
from ..core.timebase import period_ns, run_steps
from ..errors import ConfigError
from ..params import PLANT, TestbenchConfig, params_yaml, write_params_file
from ..params.specs import is_lockstep
from ..params.wiring import start_refusal
from ..ros.clocks import steady_timer
from ..ros.dds import dds_environment
from ..ros.executable import LIFELINE_ENV
from ..ros.interfaces import (
    CONTAINER,
    JOINT_STATES,
    LOOP,
    LOOP_RECORD,
    MOTOR_TORQUE_COMMAND,
    NODE_TABLE,
    REFUSED_COMMANDS,
)
from ..ros.readiness import publisher_names, reported_matches, unready_loop_topics
from .bag_tap import BagTap
from .lifecycle import bring_up
from .processes import InvalidRunError, LaunchError, ProcessSet, TrippedRunError, describe_exit
from .retune import Retune, RetuneScheduler
from .session import DomainClaim

if TYPE_CHECKING:
    from rclpy.executors import Executor
    from rclpy.task import Future

    from .recorded import LoopColumns

__all__ = ['LaunchError', 'Retune', 'RunResult', 'TestbenchRun', 'run_nodes', 'run_recorded']

START_TIMEOUT_S = 60.0      # processes up and matched
TRIPPED_QUIET_S = 2.0       # a tripped wall-clock run without a new command: it stopped there
START_ANSWER_S = 10.0       # the plant's answer to ~/start
STALL_TIMEOUT_S = 20.0      # no new sample in the run
GRAPH_CHECK_S = 1.0         # how often the run looks for publishers that are not its own
#: How long the launcher waits, after a wall-clock run, for plant samples it has not received:
#: a few of the writers' heartbeat periods (fastdds_localhost.xml), which is when they come again.
WALL_CLOCK_DRAIN_S = 5.0
HOUSEKEEPING_S = 0.01       # how often the run checks its processes, the bag and the plant
#: An interrupted run: how long the bridge's deactivation and the drain after it may take, s,
#: and the quiet that says the drain is over (three of the writers' 0.1 s heartbeats).
WIND_DOWN_S = 5.0
WIND_DOWN_QUIET_S = 0.3


@dataclass
class RunResult:
    """What a run produced: the loop's messages as columns, step count, timing, node exit codes,
    recording."""

    loop: LoopColumns
    steps: int
    wall_s: float
    loop_wall_s: float
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    executables: dict[str, str] = field(default_factory=dict)
    bag: str | None = None
    recording: dict[str, dict[str, int | None]] = field(default_factory=dict)
    retunes: list[dict[str, Any]] = field(default_factory=list)
    bridge: dict[str, Any] = field(default_factory=dict)


class TestbenchRun:
    """One run over DDS: start, match, run, watch, stop; optionally recorded to a bag."""

    def __init__(self, config: TestbenchConfig, composed: bool = False,
                 work_dir: Path | None = None, recorder=None, progress=None,
                 retunes: Sequence[Retune] = (), domain: DomainClaim | None = None, live=None,
                 keep_logs: bool = False):
        plant = config.node(PLANT)
        refusal = start_refusal(config)
        if refusal:
            raise ConfigError(f'{config.source}: {refusal}')
        self.progress = progress or (lambda msg: None)
        self.scheduler = RetuneScheduler(retunes, plant['control_period'], self.progress,
                                         run_steps(plant))
        holds = self.scheduler.hold_steps()
        config = config.with_command_token()      # the run's own key: only its nodes feed the loop
        # the launcher manages the bridge: it configures and activates it (lifecycle) once the
        # graph is matched, just before the run
        config = config.managed()
        self.config = config.with_overrides({PLANT: {'hold_steps': holds}}) if holds else config
        self.composed = composed
        #: the plant waits for each command (the simulation, or a CiA 402 drive stepped by one
        #: SYNC per command): /clock exists, the nodes run on simulation time, every loop topic
        #: carries one message per step
        self.lockstep = is_lockstep(plant)
        #: composed on the wall clock: the four nodes in a process of their own whose bridge loop
        #: owns the period (:mod:`..ros.container`); the recorder stays here, out of its way
        self.owning = composed and not self.lockstep
        self.work_dir = Path(work_dir or tempfile.mkdtemp(prefix='backlash_run_'))
        #: a folder of its own (not a bag's logs/): removed after a good run unless ``keep_logs``
        self._own_work_dir = work_dir is None
        self.keep_logs = keep_logs
        self.recorder = recorder
        self.steps = run_steps(plant)
        # how long a wall-clock run keeps recording after a controller died, for the bridge's
        # reaction (which should come after the watchdog time; a late one is still recorded)
        self.grace_s = 0.0 if self.lockstep else min(
            5.0, 2.0 + plant['watchdog_periods'] * plant['control_period'])
        self.tap = BagTap(recorder, period_ns(plant['control_period']), self._on_status,
                          self._on_diagnostics, live=live, lockstep=self.lockstep,
                          fed=self.owning)
        self.processes = ProcessSet(self.work_dir)
        self.executables: dict[str, str] = {}
        self.nodes: list = []
        self.status: dict[str, Any] = {}
        self._started = False
        self._t_run = time.monotonic()     # when the plant said it runs
        self.matches: dict[str, int] = {}  # loop topic -> subscribers its publisher matched
        self.domain = domain
        self._owns_domain = domain is None     # claimed (and released) by run() itself
        #: the launcher node's executor, from :meth:`_create_launcher_node` on
        self.executor: Executor | None = None
        self._tick: Future | None = None
        #: Why the recording is not this run alone (foreign publishers), once that is known.
        self.invalid: str | None = None
        self._preflight_said = False

    @property
    def _claim(self) -> DomainClaim:
        assert self.domain is not None, 'run() claims its domain before anything uses it'
        return self.domain

    @property
    def domain_id(self) -> int:
        """The run's ROS_DOMAIN_ID (claimed when it starts)."""
        return self._claim.domain

    @property
    def _executor(self) -> Executor:
        assert self.executor is not None, 'the launcher node is created before it is spun'
        return self.executor

    # ------------------------------------------------------------------ public
    def run(self) -> RunResult:
        """The run; its folder of node logs (when not a bag's) is removed after a good one unless
        ``keep_logs``, and kept and named after one that failed."""
        try:
            result = self._run()
        except BaseException:
            if self._own_work_dir:
                self.progress(f'the nodes\' logs are kept in {self.work_dir}')
            raise
        finally:
            self.tap.loop.close()           # the spool's files (read into the result by now)
        if self._own_work_dir:
            if self.keep_logs:
                self.progress(f'the nodes\' logs: {self.work_dir}')
            else:
                shutil.rmtree(self.work_dir, ignore_errors=True)
        return result

    def _run(self) -> RunResult:
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        t_start = time.perf_counter()
        self.work_dir.mkdir(parents=True, exist_ok=True)
        params_file = write_params_file(self.config, self.work_dir / 'params.yaml')
        if self._owns_domain:
            self.domain = DomainClaim()
        self.progress(f'ROS_DOMAIN_ID={self.domain_id}' + (
            '' if self._claim.chosen_by_user else
            ' (the first one no other run on this host holds; export it to reach these nodes)'))
        env = dds_environment()
        env[LIFELINE_ENV] = str(os.getpid())
        os.environ.update(env)
        os.environ.pop(LIFELINE_ENV)
        ros_args = ['--ros-args', '--params-file', str(params_file)]
        if self.lockstep:       # the simulation owns time: the nodes take theirs from /clock
            ros_args += ['-p', 'use_sim_time:=true']
        self.context = rclpy.Context()
        # Python's own SIGINT handling: Ctrl-C raises KeyboardInterrupt here, and the finally
        # below stops the nodes and finalizes the bag.
        rclpy.init(args=['backlash-testbench'] + (ros_args[:3] if self.composed and not self.owning
                                                  else []),
                   context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        codes: dict[str, int | None] = {}
        try:
            self._create_launcher_node()
            self._start_nodes(ros_args, env)
            self._wait_matched(t_start)
            self.tap.declare(self.launcher)
            bring_up(self.launcher, '/plant', self._spin,
                     lambda: self._check_processes('while the bridge was brought up'),
                     why=lambda: self.processes.tail(PLANT, CONTAINER.name))
            self._apply_retunes(0)
            self._start_plant()
            t_loop = time.perf_counter()
            self._watch()
            loop_wall = time.perf_counter() - t_loop
        except (KeyboardInterrupt, SystemExit):
            if self._started:
                self._wind_down()
            raise
        finally:
            codes = self.processes.stop()
            if self.executor is not None:
                self._drain()
                self.executor.shutdown()
            for n in self.nodes:
                n.destroy_node()
            rclpy.try_shutdown(context=self.context)
            if self._owns_domain:
                self._claim.release()
        if self.invalid is not None:
            raise InvalidRunError(f'{self.invalid} (ROS_DOMAIN_ID={self.domain_id}). The run '
                                  'is not valid: its topics carry messages that are not its own'
                                  + self._refused_text() + '.')
        foreign = self.tap.foreign_messages()
        if foreign:
            self.invalid = 'messages from another publisher: ' + json.dumps(foreign)
            raise InvalidRunError('messages that are not this run\'s arrived on ' + ', '.join(
                f'{t} ({n})' for t, n in sorted(foreign.items())) + ': another publisher on '
                f'ROS_DOMAIN_ID={self.domain_id}; the run is not valid')
        if self.status.get('foreign_commands') or (self.status.get('fault') or '').startswith(
                'foreign '):        # refused its commands, or tripped when it matched
            self.invalid = 'another publisher on motor_torque_command'
            raise InvalidRunError(f'another publisher on ROS_DOMAIN_ID={self.domain_id}'
                                  + self._refused_text() + '. The run is not valid.')
        if self.status.get('loop_error'):
            # the bridge's loop ended early on an error (a simulated bench that diverged after a
            # trip, say): said as the run's end, not as the counts that do not add up after it
            fault = self.status.get('fault')
            raise TrippedRunError(f'the bridge\'s {self.status["loop_error"]}'
                                  + (f' (latched before: {fault})' if fault and not
                                     fault.startswith('bridge error') else '')
                                  + '; zero torque from there on')
        failed = {n: c for n, c in codes.items() if c not in (0, None)}
        if failed:
            raise LaunchError('the run completed but ' + ', '.join(
                f'node {n} {describe_exit(c)} on shutdown' for n, c in failed.items()))
        refused = (self.status.get('preflight') or {}).get('refused')
        if refused:
            raise LaunchError(f'preflight: {refused}; the run was not started (--strict, '
                              'plant.preflight_strict)')
        try:
            loop = self.tap.loop.columns()
        except ValueError as exc:
            raise LaunchError(f'a loop message of this run cannot be read: {exc}') from None
        result = RunResult(loop, self.steps, time.perf_counter() - t_start, loop_wall,
                           exit_codes=codes, executables=self.executables,
                           retunes=self.scheduler.results,
                           bridge={k: self.status.get(k) for k in (
                               'backend', 'fault', 'fault_step', 'rejected_commands',
                               'missing_commands', 'limited_commands', 'foreign_commands',
                               'preflight', 'timing')})
        if self.recorder is not None:
            result.bag = str(self.recorder.path)
            result.recording = self.tap.recording_check(self.status.get('step', 0), self.lockstep)
        return result

    # ------------------------------------------------------------------ steps
    def _spin(self, timeout_sec: float) -> None:
        """One event of the executor, with Ctrl-C and SIGTERM held until it has returned: raised
        inside a callback the executor runs (a message being converted), the signal's exception
        came out as pybind11's "Unable to convert call argument" RuntimeError, a traceback instead
        of an interrupted run."""
        with interrupts.atomic():
            self._executor.spin_once(timeout_sec=timeout_sec)

    def _spin_housekeeping(self) -> None:
        """Every event until the next housekeeping tick (signals held, as :meth:`_spin`), in the
        executor's C++ loop: one Python round trip per event cost a lockstep run about a fifth
        of its speed. The tick is a timer's (HOUSEKEEPING_S): the executor's own timeout is not
        looked at while events keep coming, and a long lockstep run never returned."""
        from rclpy.task import Future
        tick = self._tick = Future()
        with interrupts.atomic():
            self._executor.spin_until_future_complete(tick, timeout_sec=1.0)

    def _on_tick(self) -> None:
        if self._tick is not None and not self._tick.done():
            self._tick.set_result(True)

    def _create_launcher_node(self) -> None:
        import rclpy
        from std_srvs.srv import Trigger

        from ..ros.executable import make_executor
        node = rclpy.create_node('testbench_launcher', context=self.context)
        self.launcher = node
        self.tap.subscribe(node)
        self.start_client = node.create_client(Trigger, '/plant/start')
        executor = self.executor = make_executor(self.context)
        executor.add_node(node)
        steady_timer(node, HOUSEKEEPING_S, self._on_tick)

    def _on_status(self, data: bytes) -> None:
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import String
        self.status.update(json.loads(deserialize_message(data, String).data))
        if self.status.get('t0_ns') is not None:
            self.tap.start_at(self.status['t0_ns'])
        preflight = self.status.get('preflight')
        if preflight and not self._preflight_said:
            self._preflight_said = True
            self.progress(preflight_text(preflight, self.config.control_period))

    def _on_diagnostics(self, data: bytes) -> None:
        """The loop nodes' matches (:mod:`..ros.readiness`), and the bridge's fault from
        /diagnostics too: a second way for it to reach the launcher."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from rclpy.serialization import deserialize_message
        for s in deserialize_message(data, DiagnosticArray).status:
            self.matches.update(reported_matches(s.values))
            if s.name == 'plant: safety' and s.level == DiagnosticStatus.ERROR \
                    and not self.status.get('fault'):
                values = {v.key: v.value for v in s.values}
                self.status['fault'] = s.message
                if values.get('fault_step', 'None') != 'None':
                    self.status['fault_step'] = int(values['fault_step'])

    def _start_nodes(self, ros_args: list[str], env: dict[str, str]) -> None:
        if self.owning:
            self.processes.start((CONTAINER,), ros_args, env)
            self.executables = {entry.name: self.processes.executables[CONTAINER.name]
                                for entry in NODE_TABLE}
            return
        if self.composed:       # the same node classes, loaded by name as a component container
            from rclpy.parameter import Parameter
            sim_time = [Parameter('use_sim_time', value=True)] if self.lockstep else []
            self.nodes = [entry.load()(context=self.context, parameter_overrides=sim_time)
                          for entry in NODE_TABLE]
            for n in self.nodes:
                self._executor.add_node(n)
            self.executables = {entry.name: 'composed' for entry in NODE_TABLE}
            return
        self.processes.start(NODE_TABLE, ros_args, env)
        self.executables = self.processes.executables

    def _check_processes(self, phase: str) -> None:
        exited = self.processes.first_exit()
        if exited is None:
            return
        name, code, tail = exited
        bridge = ''
        if (self.grace_s and name not in (PLANT, CONTAINER.name)
                and self.status.get('state') == 'running'):
            bridge = self._await_bridge_reaction()
        raise LaunchError(f'node {name} {describe_exit(code)} {phase}'
                          + (f':\n{tail}' if tail else '') + bridge)

    def _await_bridge_reaction(self) -> str:
        """A controller died on a wall-clock bench: keep recording until the bridge's safety
        has reacted (or the grace time is over), and say what it did."""
        end = time.monotonic() + self.grace_s
        while time.monotonic() < end and not self.status.get('fault'):
            self._spin(0.02)
        fault = self.status.get('fault')
        end = time.monotonic() + 0.25          # and a little of what follows, for the record
        while fault and time.monotonic() < end:
            self._spin(0.02)
        if fault:
            step = self.status.get('fault_step')
            step = self.status.get('step') if step is None else step
            return (f"\nthe bridge tripped at step {step}: {fault}; it "
                    "commands zero torque until ~/reset_fault")
        return f"\nthe bridge reported no fault within {self.grace_s:g} s"

    def _check_graph(self) -> None:
        """Exactly one publisher per loop topic: more means another bench (or a node left over
        from one) on this domain, and its messages would mix with this run's."""
        extra = [i.topic for i in self._loop_topics()
                 if self.launcher.count_publishers(i.topic) > 1]
        if not extra:
            return
        nodes = publisher_names(self.launcher, extra)
        where = f'{", ".join(extra)} (publishers: {", ".join(nodes)})'
        if self._started:
            # The loop's gates keep the stranger out (ros.seal); the run goes on to its
            # end, so that the bag holds all that happened, and fails then (run()).
            if self.invalid is None:
                self.progress(f'warning: another publisher on ROS_DOMAIN_ID='
                              f'{self.domain_id}: {where}; this run will not be valid')
            self.invalid = f'another publisher on the loop topics: {where}'
            return
        raise LaunchError(f'another publisher on ROS_DOMAIN_ID={self.domain_id}: {where}. Is '
                          'another testbench running there (with ROS_DOMAIN_ID unset a run takes '
                          'a free domain)? The plant was not started.')

    def _loop_topics(self) -> tuple:
        """The loop topics, and the container's batches of them when the run is recorded from
        those (the owning layout)."""
        return (*LOOP, LOOP_RECORD) if self.owning else LOOP

    def _wait_matched(self, t_start: float) -> None:
        """Every process up, every loop topic with its publishers and subscribers (the
        interfaces table's, plus this launcher), and the plant's start service."""
        node = self.launcher
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            self._spin(0.05)
            self._check_processes('while starting')
            self._check_graph()
            # the launcher subscribes to the loop topics, or to the container's batches of them
            missing = unready_loop_topics(node, self.matches, extra_subscribers=0 if self.owning
                                          else 1)
            if self.owning and node.count_publishers(LOOP_RECORD.topic) < 1:
                missing.append(LOOP_RECORD.topic)
            if not missing and self.start_client.service_is_ready():
                break
            if time.monotonic() > deadline:
                raise LaunchError(f'the nodes did not come up within {START_TIMEOUT_S:g} s '
                                  f'(topics not matched: {", ".join(missing) or "none"}; plant '
                                  f'start service ready: {self.start_client.service_is_ready()})')
        self.progress(f'all nodes up and matched after {time.perf_counter() - t_start:.2f} s')

    def _start_plant(self) -> None:
        from std_srvs.srv import Trigger

        from ..ros.loop_view import UNCHECKED
        self._started = True
        deadline = time.monotonic() + START_ANSWER_S
        while True:
            future = self.start_client.call_async(Trigger.Request())
            while not future.done():
                self._spin(0.05)
                self._check_processes('while starting the run')
                # Fast DDS drops a reply whose reader it has not matched yet: the plant's status
                # says it runs (a wall-clock run's clock is going: waiting for the reply until
                # the deadline, a loaded machine let a whole short run pass unwatched)
                if self.status.get('state') == 'running':
                    break
                if time.monotonic() > deadline:
                    raise LaunchError(f'the plant did not answer ~/start within '
                                      f'{START_ANSWER_S:g} s and its status does not say it runs')
            # the plant checks the loop's stability with the blocks' parameters before it starts:
            # until it has them it says so, and is asked again
            if not (future.done() and future.result().message.startswith(UNCHECKED)
                    and time.monotonic() < deadline):
                break
            self._spin(0.05)
        if future.done() and not future.result().success:
            raise LaunchError(f'plant refused to start: {future.result().message}')
        self._t_run = time.monotonic()

    def _apply_retunes(self, step: int) -> None:
        self.scheduler.apply(step, self.launcher, self._executor, self.tap,
                             check=lambda: self._check_processes('during a retune'))

    def _watch(self) -> None:
        steps = self.steps
        counts = self.tap.loop.counts
        last_count, last_heard, last_change = 0, 0, time.monotonic()
        next_graph_check = time.monotonic() + GRAPH_CHECK_S
        while True:
            self._spin_housekeeping()
            if self.status.get('state') == 'done':
                if self.lockstep and all(n >= steps for n in counts.values()):
                    self._await_refused()
                    self._check_graph()      # a stranger that came late is named too
                    return
                if not self.lockstep:
                    # On the wall clock nothing waits for the launcher: a sample it dropped
                    # (its socket overflowed while it was starved) comes again only when the
                    # writer's heartbeat asks, so wait for the plant's count, not for quiet;
                    # then report what did not arrive (the recording check fails then).
                    self._await_plant_samples(self.status.get('step', 0))
                    lost = self.status.get('step', 0) - counts[JOINT_STATES.topic]
                    if lost > 0:
                        self.progress(f'warning: the launcher missed {lost} of '
                                      f'{self.status.get("step")} samples of this wall-clock '
                                      'run; its metrics come from a record with gaps')
                    self._check_graph()      # a stranger that came late is named too
                    return
            now = time.monotonic()
            if self.recorder is not None:
                self.recorder.checkpoint()
            if now > next_graph_check:
                self._check_graph()
                next_graph_check = now + GRAPH_CHECK_S
            count = counts[MOTOR_TORQUE_COMMAND.topic]
            if count and not last_count:
                # on the wall clock the run's step 0 comes after the preflight
                preflight_s = 0.0 if self.lockstep else self.config.node(PLANT)['preflight_s']
                self.progress('the loop is closed: the first motor_torque_command came '
                              f'{(now - self._t_run - preflight_s) * 1e3:.0f} ms after '
                              + ('step 0 (after the preflight)' if preflight_s else 'the start'))
            if self.status.get('state') == 'held' and self.scheduler.due(self.status['step']):
                self._apply_retunes(self.status['step'])
                self.status['state'] = 'resuming'
                self._start_plant()
            # every loop message (the commands counted above, the preflight's samples too): a
            # new one says the loop is alive
            heard = self.tap.heard()
            if heard != last_heard:
                last_heard, last_change = heard, now
            last_count = count
            if self.processes.first_exit() is not None:
                self._check_processes(f'during the run, at step {count} of {steps} (received: '
                                      f'{self._received()})')
            # a tripped wall-clock chain may answer nothing more: its fault is said sooner
            tripped = self.status.get('fault') and not self.lockstep
            if now - last_change > (TRIPPED_QUIET_S if tripped else STALL_TIMEOUT_S):
                raise self._stopped_verdict(count)

    def _stopped_verdict(self, count: int) -> LaunchError:
        """Why a run stopped before its end, first cause first: another publisher on its topics
        (exit 4), the bridge's fault (exit 3; a tripped wall-clock chain may answer nothing
        more), and only when neither explains it, a stall (exit 2)."""
        steps = self.steps
        fault = self.status.get('fault')
        if (fault or '').startswith('foreign '):
            self._check_graph()            # the stranger by name, where the graph knows it now
        if self.invalid is not None or (fault or '').startswith('foreign '):
            what = self.invalid or 'another publisher on the loop topics'
            return InvalidRunError(f'{what} (ROS_DOMAIN_ID={self.domain_id}); the run '
                                   f'stopped at step {count} of {steps}' + self._refused_text()
                                   + '. The run is not valid.')
        if fault:
            at = self.status.get('fault_step')
            return TrippedRunError('the bridge tripped' + (f' at step {at}' if at is not None
                                                            else '')
                                   + f': {fault}; zero torque from then on, and the run stopped '
                                   f'at step {count} of {steps} (received: {self._received()})')
        return LaunchError(f'the run stalled at step {count} of {steps}: no message for '
                           f'{STALL_TIMEOUT_S:g} s (received: {self._received()})')

    def _received(self) -> str:
        """How many messages of each loop topic the launcher has, for an error message."""
        return ', '.join(f'{t}={n}' for t, n in self.tap.loop.counts.items())

    def _refused_text(self) -> str:
        """What the bridge did about commands that were not this run's, for an error."""
        refused = self.status.get('foreign_commands') or 0
        kept = (f' (the bag holds them on {REFUSED_COMMANDS.topic})' if self.recorder is not None
                else '')
        text = (f'; the bridge refused {refused} {MOTOR_TORQUE_COMMAND.topic} message(s) that '
                f'were not this run\'s compensator\'s and applied none{kept}' if refused else '')
        fault = self.status.get('fault')
        return text + (f'; the bridge tripped: {fault}' if fault else '')

    def _await_plant_samples(self, steps_done: int) -> None:
        """Spin until every topic the plant publishes holds ``steps_done`` messages, for at most
        :data:`WALL_CLOCK_DRAIN_S`."""
        expected = BagTap.published_counts(steps_done, lockstep=False)
        end = time.monotonic() + WALL_CLOCK_DRAIN_S
        while time.monotonic() < end and any(self.tap.loop.counts[t] < n
                                             for t, n in expected.items()):
            self._spin(0.02)
        self._await_refused()
        self._drain(quiet_s=0.1, limit_s=1.0, always=True)    # the controllers' last answers

    def _await_refused(self) -> None:
        """Into the bag: every command the bridge says it refused (its status's count)."""
        end = time.monotonic() + WALL_CLOCK_DRAIN_S
        while (self.tap.relaying and time.monotonic() < end
               and self.tap.refused < (self.status.get('foreign_commands') or 0)):
            self._spin(0.02)

    def _wind_down(self) -> None:
        """A run cut short by a signal to the launcher: the bridge deactivated first (it steps no
        more), then what is in flight taken in with the nodes still up, until every loop topic
        the protocol counts ends at the same step (a reader holding samples back for a lost
        datagram's repair gets them at the writer's next heartbeat), for at most
        :data:`WIND_DOWN_S`; the caller stops the nodes after. A second signal cuts it short."""
        from .lifecycle import bring_up
        try:
            bring_up(self.launcher, '/plant', self._spin, transitions=('deactivate',),
                     timeout_s=WIND_DOWN_S)
            counted = [t for t, n in BagTap.published_counts(0, self.lockstep).items()
                       if n is not None and t in self.tap.loop.counts]
            end = time.monotonic() + WIND_DOWN_S
            while time.monotonic() < end:
                self._drain(quiet_s=WIND_DOWN_QUIET_S, limit_s=WIND_DOWN_QUIET_S * 4,
                            always=True)
                if len({self.tap.loop.counts[t] for t in counted}) == 1:
                    break
        except BaseException as exc:  # noqa: BLE001 - a second signal, a bridge that is gone
            self.progress(f'the run was interrupted: the bridge was not wound down '
                          f'({type(exc).__name__}{": " + str(exc) if str(exc) else ""}); the '
                          'loop topics may end at different steps')
            return
        self.progress(f'the run was interrupted: the bridge stopped at step '
                      f'{self.status.get("step", "?")}, every loop topic taken in to its end')

    def _drain(self, quiet_s: float = 0.1, limit_s: float = 1.0, always: bool = False) -> None:
        """Take in what is still in flight (a run cut short by a signal), until quiet."""
        if self.recorder is None and not always:
            return
        end = time.monotonic() + limit_s
        last = self.tap.received()
        quiet_until = time.monotonic() + quiet_s
        while time.monotonic() < min(end, quiet_until):
            try:
                self._spin(0.02)
            except Exception:  # noqa: BLE001 - a context already shut down has nothing left
                return
            now_count = self.tap.received()
            if now_count != last:
                last, quiet_until = now_count, time.monotonic() + quiet_s


def preflight_text(preflight: dict, period: float) -> str:
    """The plant's preflight (:class:`plant_node.realtime.Preflight`'s figures), one line; a
    warning when it fell short."""
    held = preflight.get('rate_held_hz')
    text = (f'preflight: {preflight["seconds"]:g} s at {1.0 / period:,.0f} Hz, zero torque: age 1 '
            f'in {preflight["age_one_fraction"] * 100:.1f} % of the periods (p99 '
            f'{preflight["age_p99_periods"]}, max {preflight["age_max_periods"]})'
            + (f'; the chain answered 99 % within {preflight["answer_p99_s"] * 1e3:.3g} ms '
               f'(about {held:,.0f} Hz held)' if held else ''))
    said = preflight.get('cannot_hold') or preflight.get('shortfall')   # the graver first
    if said and not preflight.get('refused'):
        text += (f'\nwarning: preflight: {said}. The run goes on: a preflight only warns (run '
                 '--strict, plant.preflight_strict: true, refuses)')
    return text


def run_nodes(config: TestbenchConfig, composed: bool = False, work_dir: Path | None = None,
              progress=None, recorder=None, retunes: Sequence[Retune] = ()) -> RunResult:
    """Run one configured scenario over DDS; raise :class:`LaunchError` naming a failed node."""
    return TestbenchRun(config, composed, work_dir, recorder, progress, retunes).run()


def run_recorded(name: str, config: TestbenchConfig, composed: bool = False,
                 bag_dir: Path | None = None, compress: bool = False, retunes=(),
                 progress=None, live=None, keep_logs: bool = False, split=None) -> RunResult:
    """:func:`run_nodes`, recorded into ``bag_dir`` (None: not recorded; split into files as
    ``split``, a :class:`~.bag.BagSplit`, says), relayed to ``live`` (a
    :class:`~.live_view.LiveView`) if given.

    The bag is finalized whatever happens; afterwards each topic's published, received and
    written counts are printed and must agree, else :class:`~backlash_control.tools.bag.BagError`.
    """
    progress = progress or (lambda msg: None)
    # what can refuse the run does so before a bag exists: the retunes, the domain
    RetuneScheduler(retunes, config.control_period, progress, run_steps(config.node(PLANT)))
    with DomainClaim() as domain:
        return _run_recorded(name, config, composed, bag_dir, compress, retunes, progress, domain,
                             live, keep_logs, split)


def _run_recorded(name, config, composed, bag_dir, compress, retunes, progress,
                  domain, live, keep_logs, split) -> RunResult:
    from .. import __version__
    from .bag import META_FOREIGN, META_PARAMS, META_RUN, BagError, BagRecorder
    recorder = None
    if bag_dir is not None:
        recorder = BagRecorder(bag_dir, {
            META_PARAMS: params_yaml(config),
            META_RUN: json.dumps({'scenario': name,
                                  'mode': 'composed' if composed else 'processes',
                                  'control_period': config.control_period,
                                  'started': time.strftime('%Y-%m-%dT%H:%M:%S%z'),
                                  'backlash_control': __version__})}, compress=compress,
                               split=split)
    run = None
    try:
        run = TestbenchRun(config, composed, None if recorder is None else recorder.path / 'logs',
                           recorder, progress, retunes, domain, live, keep_logs)
        result = run.run()
    except BaseException:
        if recorder is not None:
            if recorder.failed is not None:       # a full disk: say that, not what it caused
                recorder.close()
                raise recorder.failed from None
            if run is not None and run.invalid:     # report and identify refuse such a bag
                recorder.set_custom(META_FOREIGN, run.invalid)
            recorder.close()
            progress(f'the bag holds the run up to this point: {recorder.path}')
        raise
    if recorder is None:
        return result
    recorder.close()
    progress(f'recorded {recorder.path}' + (f' in {len(recorder.files)} files'
                                            if len(recorder.files) > 1 else ''))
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
