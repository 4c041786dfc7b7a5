"""Node ``plant``: the bench or its hardware bridge. Publishes ``joint_states``,
``speed_reference``, ``load_torque``, ``/diagnostics`` and, in lockstep (where the simulation owns
time), ``/clock``; applies ``motor_torque_command``; plays the scenario; keeps the machine safe
whatever the controllers send. Samples are stamped with the simulation time in lockstep and with
the node's clock on the wall clock.

Backends (parameter ``backend``):

- ``sim`` — lockstep: the plant publishes sample k, waits for command k, applies it for one period,
  and only then publishes sample k+1, so every node pairs its inputs by order alone.
- ``sim_realtime`` and ``cia402`` — the wall clock at the control rate, as hardware runs: at each
  period the plant publishes the sample and applies the latest command it has, fresh or not.

``~/stop`` (std_srvs/Trigger) stops the bench at once (zero torque; CiA 402: quick stop), latched
as a fault until ``~/reset_fault``.

The run begins when ``~/start`` (std_srvs/Trigger) is called, or with ``autostart`` by itself once
every loop topic has its publisher and subscribers (``ros2 launch``). A run whose sampled loop
(the three blocks' parameters as they are, fetched like a block's live check does) is unstable is
refused unless ``allow_unstable_start``; a bridge with none of the blocks on the graph starts
unchecked, with a warning. Before each step listed in
``hold_steps`` a lockstep plant holds (status ``held``) until ``~/start`` is called again: the
launcher changes parameters there, so a scheduled retune takes effect exactly at that step.

Only the run's compensator commands the motor: a command that is not sealed as the run's, that
another publisher sealed than the one the bridge follows, or that is stamped off the run's
schedule (:mod:`backlash_control.ros.seal`) is refused (counted, recorded on
``plant/refused_commands``); on the wall clock the bridge trips on it, and on a second publisher
on any loop topic.

Safety (``plant_node.safety``): torque limit, speed limit, command watchdog, NaN rejection; a fault
is published on ``/diagnostics`` and in ``testbench_status``, and only ``~/reset_fault`` clears it.

The wall-clock loop runs on a thread of its own, or — in ``testbench_container``
(:mod:`backlash_control.ros.container`) — in the caller that owns the executor, which it runs
between its deadlines.

Long because the bridge is one state machine (ready, running, held, done; a fault latched across
them; two kinds of loop) whose parts share that state; split, each would reach into the others.
"""
from __future__ import annotations

import json
import sys
import threading
import time

from rclpy.clock import Clock as SystemClock
from rclpy.clock import ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from backlash_control.core.loop import CommandDelay, ScenarioSignals
from backlash_control.core.timebase import period_ns
from backlash_control.errors import BacklashControlError, ConfigError, InputError
from backlash_control.params.specs import COMPENSATOR, CONTROLLER, OBSERVER, PLANT, is_lockstep
from backlash_control.params.wiring import check_start, loop_refusal
from backlash_control.ros import diagnostics
from backlash_control.ros.block_node import (
    ScalarPublisher,
    declare_and_validate,
    loop_gate,
    loop_key,
    loop_publisher,
    publisher,
    read_loop_message,
    ros_time,
    subscription,
    validating_callback,
)
from backlash_control.ros.clocks import steady_timer
from backlash_control.ros.executable import node_main
from backlash_control.ros.interfaces import (
    CLOCK,
    DIAGNOSTICS,
    JOINT_NAMES,
    JOINT_STATES,
    LOAD_TORQUE,
    LOOP,
    MOTOR_TORQUE_COMMAND,
    NEWEST_INPUT_QOS,
    REFUSED_COMMANDS,
    RUN_STATUS,
    SPEED_REFERENCE,
    scalar_value,
    stamp_ns,
)
from backlash_control.ros.loop_view import LOOP_NODES, UNCHECKED, LoopView
from backlash_control.ros.readiness import (
    MatchWatch,
    matched_values,
    output_matches,
    publisher_names,
    reported_matches,
    unready_loop_topics,
)
from backlash_control.ros.seal import Sealer

from .backends import PlantBackend
from .guarded import GuardedNode
from .realtime import (
    CommandAge,
    FreezeGuard,
    PeriodClock,
    Preflight,
    Watchdog,
    apply_levers,
    sleep_until,
)
from .registry import BACKENDS, unconfigured
from .safety import SafetySupervisor

#: How often the executor reports what the wall-clock loop found (a fault, the end), s.
REPORT_PERIOD_S = 0.02
#: The loop that owns the executor: a chain this many samples behind gets until it answers the
#: current one, for at most CHAIN_WAIT_PERIODS periods or CHAIN_WAIT_S, whichever is longer (a
#: pass of the chain takes about a millisecond, longer on a loaded machine, whatever the rate)
#: (:meth:`PlantNode._chain_turn`).
CHAIN_BEHIND_PERIODS = 2
CHAIN_WAIT_PERIODS = 10
CHAIN_WAIT_S = 0.02
#: How often an ``autostart`` plant looks at the graph (s).
AUTOSTART_POLL_S = 0.1


def make_backend(p) -> PlantBackend:
    """The backend the ``backend`` parameter names (:data:`~.registry.BACKENDS`), from validated
    plant parameters: a drive's bus open, nothing read from it yet
    (:meth:`~.backends.PlantBackend.connect`, then ``enable``)."""
    return BACKENDS[p['backend']](p)


class PlantNode(GuardedNode):
    """The ROS adapter of the bench: samples out, commands in, the scenario played, safety kept.

    Parameters are validated like the other nodes', live too: the model, the backend and the
    bridge's settings are read-only; ``scenario.*`` may change only before ``~/start`` (a change
    mid-run would mean nothing to a run already under way, so it is rejected with that reason).
    """

    def __init__(self, **kwargs):
        super().__init__(PLANT, **kwargs)
        self.params = declare_and_validate(self, PLANT)
        p = self.params
        self.lockstep = is_lockstep(p)
        self._system_clock = SystemClock(clock_type=ClockType.SYSTEM_TIME)
        # the lockstep twin of a drive: the command of sample k applied from sample k + d
        self.delay = CommandDelay(p['command_delay_periods'])
        self.signals = ScenarioSignals.from_params(p)
        self.period = p['control_period']
        self.period_ns = period_ns(self.period)
        self.step = 0
        self.hold_steps = set(p['hold_steps'])
        self.state = 'ready'
        self.safety = SafetySupervisor(
            p['model.torque_limit'], p['speed_limit'],
            None if self.lockstep else p['watchdog_periods'] * self.period,
            None if self.lockstep else p['first_command_timeout'])
        self.timing: dict = {}
        # wall-clock backends: the newest command and the stamp of the sample it was computed from
        self._latest: tuple[float, int] | None = None
        self._newest_stamp = -1      # of the newest command taken
        self._t0_ns = 0              # wall clock: the system time of step 0 on the schedule
        #: the same, once the loop has set it (the status says it: a sample older is the
        #: preflight's)
        self.t0_ns: int | None = None
        self._command_age = CommandAge()
        self._period_clock: PeriodClock | None = None    # a wall-clock run's, once it runs
        #: why the wall-clock loop ended before its last step (an exception in a period)
        self.loop_error: str | None = None
        self._preflight = Preflight(0 if self.lockstep else round(p['preflight_s'] / self.period))
        #: the preflight's figures once it is over (:meth:`Preflight.summary`)
        self.preflight: dict | None = None
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        #: what the wall-clock loop does until each deadline: sleep, on a thread of its own
        #: (None); or run the process's executor, in the caller of run_owned_loop
        self._idle = None
        self._loop_wanted = threading.Event()
        self._reported_fault: tuple[str, int | None] | None = None    # (fault, fault_step)
        #: the first period the bridge applied zero torque for the fault (None: not yet)
        self.fault_step: int | None = None
        self._speeds = (0.0, 0.0, 0.0)             # last measured, for the speed limit
        self._backend_lock = threading.Lock()      # the loop and the watchdog both command it
        self._watchdog: Watchdog | None = None
        self._loop_ended = False
        self.pub_clock = publisher(self, CLOCK) if self.lockstep else None
        key = loop_key(self)
        self.sealer = Sealer(key)
        self._command_gate = loop_gate(self, MOTOR_TORQUE_COMMAND, self.lockstep, key)
        self.pub_ref = ScalarPublisher(self, SPEED_REFERENCE, self.sealer)
        self.pub_load = loop_publisher(self, LOAD_TORQUE)
        self.pub_js = loop_publisher(self, JOINT_STATES)
        self._sample_msgs = (JointState(name=list(JOINT_NAMES)), Float64(), Clock())
        self.pub_status = publisher(self, RUN_STATUS)
        self.pub_diag = publisher(self, DIAGNOSTICS)
        self.backend: PlantBackend = unconfigured(p)
        self._active = False                       # lifecycle: activated, and not deactivated
        self._transition_error = ''
        self.pub_refused = publisher(self, REFUSED_COMMANDS)
        subscription(self, MOTOR_TORQUE_COMMAND,
                     read_loop_message(MOTOR_TORQUE_COMMAND, self.on_command, self._malformed),
                     raw=True, qos=None if self.lockstep else NEWEST_INPUT_QOS, overridable=True,
                     event_callbacks=SubscriptionEventCallbacks(matched=self._on_command_matched))
        self.add_on_set_parameters_callback(validating_callback(PLANT, self.params,
                                                                self._accept_change))
        #: the three blocks' parameters, for the stability check of a run's start (none where
        #: an unstable start is allowed: nothing to check)
        self.loop_view = None if p['allow_unstable_start'] else LoopView(self, PLANT, self.params)
        self.create_service(Trigger, '~/start', self.on_start)
        self._autostart = None
        if p['autostart']:
            self._matches: dict[str, int] = {}      # what the other loop nodes report
            subscription(self, DIAGNOSTICS, self._on_diagnostics)
            self._autostart = steady_timer(self, AUTOSTART_POLL_S, self._start_when_matched)
        self.create_service(Trigger, '~/reset_fault', self.on_reset_fault)
        self.create_service(Trigger, '~/stop', self.on_stop)
        self.create_service(Trigger, '~/status', self.on_status)
        steady_timer(self, p['diagnostics_period'], self.publish_diagnostics)
        if not self.lockstep:
            steady_timer(self, 0.5, self._publish_periodic)
            # The loop thread only samples and commands; what it found is logged and published
            # from here, on the executor, so neither a log line nor a status message can hold
            # up a period (a trip used to be reported from the loop, which then stalled once).
            steady_timer(self, REPORT_PERIOD_S, self._report_from_loop)
        self.publish_status()
        self.publish_diagnostics()
        MatchWatch(self, self.publish_diagnostics)
        self.guard_services()
        self._come_up(p['initial_state'])
        self.get_logger().info(f'backend {p["backend"]}: {self.signals.steps} steps of '
                               f'{self.period:g} s, {p["initial_state"]}' + (
                                   ', waiting for ~/start' if self._active else
                                   ': waiting for /plant/change_state'))

    def _accept_change(self, params) -> None:
        """A validated change of the scenario (read-only parameters never get here)."""
        if self.state != 'ready':
            raise ValueError(f'the plant is {self.state}: scenario parameters take effect only '
                             'before ~/start (restart the node for another run)')
        self.signals = ScenarioSignals.from_params(params)

    # ------------------------------------------------------------------ reporting
    def status_text(self) -> str:
        """The run's status as JSON: what ``testbench_status`` carries and ``~/status`` answers."""
        c = self.safety.counters
        load = self._bus_load()
        return json.dumps({
            'state': self.state, 'step': self.step, 'steps': self.signals.steps,
            'backend': self.params['backend'], 'fault': self.safety.fault,
            'rejected_commands': c.rejected_nonfinite, 'missing_commands': c.missing,
            'limited_commands': c.limited, 'foreign_commands': c.foreign,
            'fault_step': self.fault_step, 'loop_error': self.loop_error,
            't0_ns': self.t0_ns, 'preflight': self.preflight,
            'timing': self.timing, 'bus_load': None if load is None else load.as_dict()})

    def publish_status(self) -> None:
        self.pub_status.publish(String(data=self.status_text()))

    def on_status(self, request, response):
        """The status now, asked (``bench status``): not the last one published, which a new
        reader of the latched topic may get only after older ones."""
        response.success, response.message = True, self.status_text()
        return response

    def hardware_id(self) -> str:
        """What the bench is (the backend says): the simulation, or the drive (interface,
        channel, node id, the PDOs' path)."""
        return self.backend.hardware_id()

    def publish_diagnostics(self) -> None:
        s = self.safety
        c = s.counters
        t = self.timing
        timing = [(k, t[k]) for k in ('achieved_rate_hz', 'jitter_p99_s', 'jitter_max_s',
                                      'missed_deadlines') if k in t] + self._live_counts()
        status = diagnostics.status(
            'plant', 'safety', self.hardware_id(),
            diagnostics.ERROR if s.fault else diagnostics.OK,
            s.fault or 'ok',
            (('step', self.step), ('steps', self.signals.steps), ('state', self.state),
             ('fault_step', self.fault_step),
             ('rejected_nonfinite_commands', c.rejected_nonfinite),
             ('missing_commands', c.missing), ('limited_commands', c.limited),
             ('foreign_commands', c.foreign), ('malformed_commands', c.malformed),
             ('faults', '; '.join(c.faults)), *timing, *matched_values(self)))
        self.pub_diag.publish(diagnostics.message([status], self._stamp()))

    def _live_counts(self) -> list[tuple[str, object]]:
        """A wall-clock run's counts so far (periods run, loop seconds, periods whose command
        age is known and those at age 1): a listener takes differences for any window (``make
        soak``'s minute by minute) without the bridge keeping one."""
        clock = self._period_clock
        if clock is None or not clock.timing.ticks or self.step < 0:
            return []
        timing, ages = clock.timing, self._command_age.histogram
        return [('periods', timing.ticks), ('loop_s', timing.span_s),
                ('age_known_periods', ages.n), ('age_one_periods', ages.counts.get(1, 0))]

    def _report_fault(self) -> None:
        """Log, publish and put in the status a fault the first time it is seen, and publish
        again once the loop has applied zero torque for it (``fault_step``): a trip from the
        watchdog's thread is seen before the loop's next period, and a record that ends soon
        after the trip (a controller died) must still say at which step the torque went."""
        fault = self.safety.fault
        if not fault or (fault, self.fault_step) == self._reported_fault:
            return
        if self._reported_fault is None or self._reported_fault[0] != fault:
            at = self.step if self.fault_step is None else self.fault_step
            self.get_logger().error(f'FAULT at step {at}: {fault}; zero torque '
                                    'until ~/reset_fault')
        self._reported_fault = (fault, self.fault_step)
        self.publish_diagnostics()
        self.publish_status()

    def _publish_periodic(self) -> None:
        """Wall clock: diagnostics and the status twice a second, so that a listener that missed
        an event (a fault) hears it again (once, a fault's status never reached the launcher while
        its diagnostics did)."""
        self.publish_diagnostics()
        if self.state == 'running':
            self.publish_status()

    def _report_from_loop(self) -> None:
        """Executor side of the wall-clock loop: a stranger on the loop, its fault, its end."""
        if self.state == 'running' and self.safety.fault is None:
            crowded = self._crowded_loop_topics()
            if crowded:
                self.safety.trip(f'foreign publisher: {crowded}; the run has one on each')
        self._report_fault()
        if self._loop_ended and self.state == 'running':
            self._finish()

    def _halt(self) -> None:
        """The watchdog tripped (its own thread): zero torque now, not at the next period."""
        with self._backend_lock:
            self.backend.halt()

    def callback_failed(self, where: str, exc: Exception) -> None:
        """A callback raised (:class:`~.guarded.GuardedNode`): a latched fault, zero torque now,
        one line; the process stays up and answers."""
        reason = f'bridge error in the {where}: {type(exc).__name__}: {exc}'
        first = self.safety.fault is None
        self.safety.trip(reason)
        try:
            self._halt()
        except Exception as halt_exc:  # noqa: BLE001 - the fault is latched; say both
            reason += f' (and halting the backend: {type(halt_exc).__name__}: {halt_exc})'
        if first:
            self.get_logger().error(f'{reason}; zero torque until ~/reset_fault')

    # ------------------------------------------------------------------ services
    def _on_diagnostics(self, msg) -> None:
        for st in msg.status:
            self._matches.update(reported_matches(st.values))

    def _start_when_matched(self) -> None:
        """``autostart``: start once every loop topic is ready (:mod:`backlash_control.ros.
        readiness`), as the launcher checks before it calls ~/start."""
        if self.state != 'ready':
            self._autostart.cancel()
            return
        if not self._active or unready_loop_topics(self, {**self._matches,
                                                          **output_matches(self)}):
            return          # not yet activated (a launch file drives the lifecycle) or matched
        if self.loop_view is not None and not self.loop_view.complete:
            return          # the blocks' parameters not known yet: the start could not be checked
        self._autostart.cancel()
        self.get_logger().info('autostart: every loop topic matched, starting the run')
        self.on_start(Trigger.Request(), Trigger.Response())

    def on_start(self, request, response):
        if not self._active:
            response.success = False
            response.message = ('the bridge is not active (lifecycle: configure and activate it '
                                'through /plant/change_state first)')
            return response
        if self.state not in ('ready', 'held'):
            response.success, response.message = False, f'already {self.state}'
            return response
        refusal = self._start_refusal() if self.state == 'ready' else None
        if refusal:
            response.success, response.message = False, refusal
            if not refusal.startswith(UNCHECKED):     # a caller retries that one
                self.get_logger().error(f'~/start refused: {refusal}')
            return response
        self.state = 'running'
        self.publish_status()
        if self.lockstep:
            self.publish_sample()
        else:
            # The loop thread shares the GIL with the executor and, on CAN, python-can's
            # notifier threads: hand it over every 0.2 ms, not every 5 ms (CPython's default),
            # or a period can wait a whole switch interval.
            sys.setswitchinterval(2e-4)
            if not self._preflight.periods:     # else at step 0, once the preflight is over
                self.safety.start(time.perf_counter())
            prio = self.params['rt_priority']
            self._watchdog = Watchdog(self.period, self.safety.check, self._halt,
                                      priority=min(99, prio + 1) if prio else 0)
            self._watchdog.start()
            if self._idle is None:
                self._thread = threading.Thread(target=self._wall_clock_loop, name='plant_loop',
                                                daemon=True)
                self._thread.start()
            else:
                self._loop_wanted.set()    # the owner runs it once this callback has returned
        response.success = True
        response.message = f'running from step {self.step} of {self.signals.steps}'
        return response

    def _crowded_loop_topics(self) -> str:
        """The loop topics with more than one publisher, named with their publishers ('' if
        none): each has one, the run's; a second is somebody else's (a stray node, a second copy
        of one of the run's), whose messages the gates refuse."""
        crowded = [i.topic for i in LOOP if self.count_publishers(i.topic) > 1]
        return '; '.join(f'{self.count_publishers(t)} publishers on {t} '
                         f'({", ".join(publisher_names(self, [t]))})' for t in crowded)

    def _bus_load(self):
        """The loop's share of the CAN bus (:class:`plant_node.can_bus.BusLoad`), or None (no
        bus, a lockstep bench, or the mapping not read yet)."""
        return getattr(self.backend, 'bus_load', None)

    def _start_refusal(self) -> str | None:
        """Why the run must not start (the loop's frames more than the CAN bus carries; a loop
        topic with a second publisher; a block on another period or model; its sampled loop
        unstable, or the blocks' parameters not known yet:
        :data:`~backlash_control.ros.loop_view.UNCHECKED`), or None. A bridge with none of the
        three blocks on the graph starts unchecked, with a warning."""
        load = self._bus_load()
        verdict = load.verdict() if load is not None else None
        if verdict and verdict[0] == 'refuse':
            return verdict[1]
        crowded = self._crowded_loop_topics()
        if crowded:
            return f'{crowded}: the run has one on each (stop the others first)'
        if self.loop_view is None:
            return None
        ns = self.get_namespace()
        if not any(n in LOOP_NODES and s == ns for n, s in self.get_node_names_and_namespaces()):
            # a bridge alone (bring-up, a controller of the user's own): no loop of ours to check
            self.get_logger().warning('starting without a stability check: no '
                                      f'{", ".join(LOOP_NODES)} on the graph')
            return None
        try:
            loop = self.loop_view.current()
        except ConfigError as exc:
            return str(exc)
        return loop_refusal(self.params, loop)

    def on_stop(self, request, response):
        """The user's stop: zero torque now (CiA 402: quick stop), latched as the fault
        ``stop requested`` (published, recorded) until ``~/reset_fault``."""
        self.safety.trip('stop requested (~/stop)')
        with self._backend_lock:
            self.backend.halt()
        self.get_logger().warning(f'stop requested at step {self.step}: zero torque until '
                                  '~/reset_fault')
        self._report_fault()
        response.success, response.message = True, f'stopped at step {self.step}'
        return response

    def on_reset_fault(self, request, response):
        cleared = self.safety.reset()
        try:
            self.backend.reset()
        except Exception as exc:  # noqa: BLE001 - report the drive's refusal
            response.success, response.message = False, f'drive reset failed: {exc}'
            return response
        self._reported_fault = None
        self.fault_step = None
        self.get_logger().info(f'fault reset by request (was: {cleared})')
        self.publish_diagnostics()
        self.publish_status()
        response.success, response.message = True, f'cleared: {cleared}'
        return response

    # ------------------------------------------------------------------ lifecycle
    # Managed like a ros2_control hardware component: configure connects the bench (a drive:
    # the bus opened, its PDO mapping read, CST mode), activate enables it, deactivate is a
    # quick stop, cleanup lets it go. The standard services (/plant/change_state, ...) drive it.
    def _come_up(self, target: str) -> None:
        """At start-up: to ``initial_state`` by the node's own transitions; a bench that cannot
        be brought up is a :class:`BacklashControlError` (the executable's exit code 2)."""
        for state, transition in (('inactive', self.trigger_configure),
                                  ('active', self.trigger_activate)):
            if target == 'unconfigured':
                return
            if transition() != TransitionCallbackReturn.SUCCESS:
                raise BacklashControlError(self._transition_error)
            if target == state:
                return

    def _transition(self, what: str, action) -> TransitionCallbackReturn:
        try:
            action()
        except Exception as exc:  # noqa: BLE001 - a transition that fails says why, once
            self._transition_error = f'lifecycle {what} failed: {type(exc).__name__}: {exc}'
            self.get_logger().error(self._transition_error)
            return TransitionCallbackReturn.FAILURE
        self.publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        def connect():
            self.backend = make_backend(self.params)
            try:
                self.backend.connect()
            except BaseException:
                self.backend.close()
                self.backend = unconfigured(self.params)
                raise
        return self._transition('configure', connect)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        def enable():
            self.backend.enable()
            self._stop.clear()              # a deactivation before it stopped no loop of this
            self._active = True
            load = self._bus_load()
            if load is not None:            # the mapping is known now: say what the loop takes
                verdict = load.verdict()
                log = self.get_logger()
                (log.warning if verdict else log.info)(verdict[1] if verdict else load.text())
            self.publish_status()
        return self._transition('activate', enable)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('deactivate', self._quick_stop)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('cleanup', self._let_go)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('shutdown', self._let_go)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._let_go()
        return TransitionCallbackReturn.SUCCESS

    def _quick_stop(self) -> None:
        """Deactivated: zero torque now (CiA 402: quick stop); a run under way is stopped and
        the stop latched as a fault, as ``~/stop`` does."""
        self._active = False
        if self.state in ('running', 'held'):
            self.safety.trip('deactivated (lifecycle): quick stop')
            if self.lockstep:
                self.state = 'done'     # the run ends here (the wall-clock loop ends itself)
            self._report_fault()
        with self._backend_lock:
            self.backend.halt()
        self.stop_loop()

    def _let_go(self) -> None:
        """Cleanup, shutdown or an error: stopped, then the bench released."""
        self._quick_stop()
        with self._backend_lock:
            self.backend.close()
            self.backend = unconfigured(self.params)

    # ------------------------------------------------------------------ the loop
    def own_the_period(self, idle) -> None:
        """Hand the wall-clock loop to the caller (``testbench_container``): ~/start starts no
        thread, the caller's :meth:`run_owned_loop` runs the loop, and ``idle(deadline)`` runs the
        process's executor until each deadline, so the chain answers each sample in this thread."""
        self._idle = idle

    def run_owned_loop(self) -> None:
        """Run the wall-clock loop here, to its end, if ~/start has asked for it."""
        if self._loop_wanted.is_set():
            self._loop_wanted.clear()
            self._wall_clock_loop()

    def _chain_turn(self, clock: PeriodClock) -> None:
        """The loop that owns the executor, after its period's work: the chain's events until it
        has answered this sample, or the next deadline (half a period at least, so that a loop
        whose own work fills the period leaves the chain time). A chain that has answered none
        of the last CHAIN_BEHIND_PERIODS samples gets until it answers this one (at most
        CHAIN_WAIT_PERIODS or CHAIN_WAIT_S), as a cyclic executive runs its update to the end:
        the period overruns (missed periods are skipped and counted), so a machine too slow for
        the rate runs the loop slower with fresh commands — the report says the rate was not
        held — instead of publishing samples the chain never gets to answer (a block's two
        inputs, each the newest, then rarely belong to one sample). Once tripped, it waits for
        nobody."""
        stamp = self._sample_ns()
        now = time.perf_counter()
        if (stamp - self._newest_stamp >= CHAIN_BEHIND_PERIODS * self.period_ns
                and self.safety.fault is None):     # a tripped bridge waits for nobody
            until = now + max(CHAIN_WAIT_PERIODS * self.period, CHAIN_WAIT_S)
        else:
            until = max(clock.deadline(self.step + 1), now + 0.5 * self.period)
        self._idle(until, lambda: self._newest_stamp >= stamp)

    def stop_loop(self) -> None:
        """End the wall-clock loop at its next period (shutdown)."""
        self._stop.set()

    def _stamp(self):
        """Now: in lockstep the simulation's time of this step (exact in ns, what /clock says);
        on the wall clock the system clock (not the node's clock: with use_sim_time and no
        /clock, which a wall-clock bench has not, it reads 0)."""
        if self.lockstep:
            return ros_time(self.step * self.period_ns)
        return self._system_clock.now().to_msg()

    def _sample_ns(self) -> int:
        """The time sample ``step`` belongs to, integer ns: in lockstep the simulation's; on the
        wall clock its period's place on the schedule, k Tc after the loop started (system
        time), as a drive samples at each SYNC. Stamps are then whole periods apart however late
        a period ran (its lateness is in the timing figures), and a block that skipped samples
        integrates whole periods."""
        return (0 if self.lockstep else self._t0_ns) + self.step * self.period_ns

    def publish_sample(self) -> None:
        k = self.step
        stamp = self._sample_ns()
        ref, dist = self.signals.at(k) if k >= 0 else (0.0, 0.0)    # k < 0: the preflight
        m = self.backend.read()
        # the sample written into the messages kept for it (block_node.ScalarPublisher's reason)
        js, load, clock = self._sample_msgs
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        js.position, js.velocity, js.effort = m.positions, m.velocities, m.efforts
        js.header.frame_id = self.sealer.frame_id(JOINT_STATES.key, *divmod(stamp, 1_000_000_000),
                                                  JOINT_NAMES, m.positions, m.velocities,
                                                  m.efforts)
        load.data = dist
        # What the loop waits for goes out first; load_torque is for the record, and /clock
        # exists where the simulation owns time (lockstep) only.
        self.pub_ref.publish(ref, stamp)
        self.pub_js.publish(js)
        if k >= 0:                      # the preflight's samples belong to no run
            self.pub_load.publish(load)
        if self.pub_clock is not None:
            clock.clock = js.header.stamp
            self.pub_clock.publish(clock)
        self._speeds = m.velocities
        if not self.lockstep:
            (self._command_age if k >= 0 else self._preflight.age).sampled(stamp, k, m.age)

    def _apply(self, command: float | None) -> None:
        """One period: the supervisor's torque (or none, in a fault) to the backend."""
        if command is not None:     # the experiment's torque offset; NaN stays NaN (rejected)
            command = command + self.signals.torque_offset(self.step)
        torque = self.safety.command(command, self._speeds, time.perf_counter())
        if self.backend.faulted():
            self.safety.trip('drive fault (statusword)')
        if self.safety.zeroed and self.fault_step is None:
            self.fault_step = self.step
        _, dist = self.signals.at(self.step)
        with self._backend_lock:
            self.backend.write(torque, dist, enabled=self.safety.fault is None)

    def _apply_preflight(self) -> None:
        """A preflight period: it times the chain and the bench holds still — zero torque, the
        speed limit checked, the watchdog not yet armed (at step 0) and no command counted."""
        self.safety.supervise(self._speeds)
        if self.backend.faulted():
            self.safety.trip('drive fault (statusword)')
        if self.safety.fault is not None and self.fault_step is None:
            self.fault_step = self.step
        with self._backend_lock:
            self.backend.write(0.0, 0.0, enabled=self.safety.fault is None)

    def _on_command_matched(self, info) -> None:
        """Publishers on motor_torque_command came or went: more than one is somebody else's
        (the run has one compensator). On the wall clock the bridge trips on it, before the
        stranger's first command can arrive; in lockstep its commands are dropped by the token."""
        if info.current_count <= 1:
            return
        names = publisher_names(self, [MOTOR_TORQUE_COMMAND.topic])
        what = (f'{info.current_count} publishers on {MOTOR_TORQUE_COMMAND.topic} '
                f'({", ".join(names) or "not yet discovered"}); the run has one')
        if self.lockstep:
            self.get_logger().warning(f'{what}: commands without the run\'s token are dropped')
        else:
            self.safety.trip(f'foreign publisher: {what}')

    def _refuse(self, msg, why: str) -> None:
        """A command the gate refused: recorded as it came, counted, never applied; on the wall
        clock a trip."""
        self.safety.foreign_command(f'{why}: refused', trip=not self.lockstep)
        self.pub_refused.publish(msg.raw)             # as it came
        self.get_logger().error(f'{why}: refused ({self.safety.counters.foreign} so far)',
                                throttle_duration_sec=1.0)

    def _malformed(self, exc: ValueError) -> None:
        self.safety.counters.malformed += 1
        self.get_logger().error(f'malformed command dropped: {exc} '
                                f'({self.safety.counters.malformed} so far)',
                                throttle_duration_sec=1.0)

    def on_command(self, msg) -> None:
        """A motor_torque_command (as :func:`~backlash_control.ros.block_node.read_loop_message`
        reads it)."""
        refusal = self._command_gate.admit(msg)
        if refusal is not None:
            self._refuse(msg, refusal.text)
            return
        try:
            value = scalar_value(MOTOR_TORQUE_COMMAND, msg)
        except ValueError as exc:
            self._malformed(exc)
            return
        if not self.lockstep:
            stamp = stamp_ns(msg)
            # a command for a preflight sample is timed, never applied nor counted as fresh
            preflight = bool(self._preflight.periods) and stamp < self._t0_ns
            if preflight:
                self._preflight.answered(stamp, time.perf_counter())
            with self._lock:
                if stamp < self._newest_stamp:
                    return         # never one older than a command already taken
                self._newest_stamp = stamp
                self._latest = (value, stamp)
            if not preflight:
                self.safety.arrived(value, time.perf_counter())
            return
        if self.state != 'running' or not self._active:
            self.get_logger().warning(f'motor_torque_command while {self.state}'
                                      f'{"" if self._active else " (not active)"}: ignored',
                                      throttle_duration_sec=1.0)
            return
        expected = self.step * self.period_ns
        if stamp_ns(msg) != expected:
            # a command for another sample (a stranger, a duplicate) must not move the run on
            self.get_logger().warning(
                f'step {self.step}: motor_torque_command for the sample at '
                f'{stamp_ns(msg) * 1e-9:.6f} s, not this step\'s {expected * 1e-9:.6f} s: ignored',
                throttle_duration_sec=1.0)
            return
        try:
            self._apply(self.delay.push(value))
        except InputError as exc:
            self.get_logger().error(f'step {self.step}: {exc}')
            return
        self._report_fault()
        self.step += 1
        if self.step in self.hold_steps and self.step < self.signals.steps:
            self.state = 'held'
            self.publish_status()
        elif self.step < self.signals.steps:
            self.publish_sample()
        else:
            self._finish()

    def _wall_clock_loop(self) -> None:
        """Wall-clock backends, every period: latch the newest fresh command (or none), sample,
        then apply the latched command. Latched before the sample goes out, as a drive latches
        its RPDO at SYNC: the command applied in period k was computed from a sample before k
        (age >= 1), even when the loop thread is held up between publishing and applying."""
        levers = {'layout': 'loop thread' if self._idle is None else 'owns the executor',
                  **apply_levers(self.params['rt_priority'], self.params['loop_cpu'])}
        for name, reason in levers['refused'].items():
            self.get_logger().warning(f'{name}: refused ({reason}); running without it')
        clock = PeriodClock(self.period, self._idle or sleep_until,
                            skip_missed=self._idle is not None)
        self._period_clock = clock
        # The preflight's periods come first, k = -P .. -1, on the run's own schedule: the blocks
        # see one unbroken sequence of samples, and step 0 is due P periods from now.
        preflight = self._preflight.periods
        clock.t0 += preflight * self.period
        self.step = -preflight
        self._t0_ns = self._system_clock.now().nanoseconds + preflight * self.period_ns
        self.t0_ns = self._t0_ns
        self.publish_status()           # says t0_ns: what is older is the preflight's
        guard = FreezeGuard(self.params['freeze_timeout_s'])
        try:
            while self.step < self.signals.steps and not self._stop.is_set():
                began = clock.wait(self.step)
                guard.alive(began)
                if self._stop.is_set():
                    break
                with self._lock:
                    latest, self._latest = self._latest, None
                if preflight and latest is not None and self.step >= 0 \
                        and latest[1] < self._t0_ns:
                    latest = None       # the preflight's: the run applies none of its commands
                self.publish_sample()
                if self.step < 0:
                    self._preflight.sent(self._sample_ns(), began)
                    self._preflight.age.applied(self.step, None if latest is None else latest[1])
                    self._apply_preflight()
                else:
                    self._command_age.applied(self.step, None if latest is None else latest[1])
                    self._apply(None if latest is None else latest[0])
                clock.done(began)
                if self._idle is not None:
                    self._chain_turn(clock)
                self.step += 1
                if self.step == 0 and preflight:
                    if not self._end_preflight(clock):
                        break
        except Exception as exc:  # noqa: BLE001 - the bridge must report, not die silently
            if not self.context.ok():
                return            # shutting down (SIGINT/SIGTERM): nothing left to publish to
            # said and kept whatever was latched before: a fault already there keeps its place
            # as the fault, and the run must still say why it ended before its last step
            self.loop_error = (f'loop stopped at step {self.step} of {self.signals.steps}: '
                               f'{type(exc).__name__}: {exc}')
            self.get_logger().error(f'the {self.loop_error}')
            self.safety.trip(f'bridge error: {type(exc).__name__}: {exc}')
        finally:
            # before the summaries: over a long run they hold the GIL for a tenth of a second
            # and more, which the watchdog, still armed, took for a chain that had stopped
            if self._watchdog is not None:
                self._watchdog.stop()
            guard.stop()
        self.timing = {**clock.summary(), **self._command_age.summary(), 'levers': levers}
        self._loop_ended = True   # the executor reports the end (_report_from_loop)

    def _end_preflight(self, clock: PeriodClock) -> bool:
        """The preflight's figures (``self.preflight``, in the status); whether the run goes on:
        not when ``preflight_strict`` and the chain fell short, cannot hold the rate at all
        (``cannot_hold``) or its measured delay makes the loop unstable. The run's timing starts
        afresh at step 0."""
        delay = None
        try:
            loop = self.loop_view.current() if self.loop_view is not None \
                and self.loop_view.complete else None
        except ConfigError:         # the blocks' parameters no longer hold together: unchecked
            loop = None
        if loop is not None:
            delay = lambda periods: check_start(        # noqa: E731 - one use, here
                self.params, loop[OBSERVER], loop[CONTROLLER], loop[COMPENSATOR], periods,
                advice=False)
        self.preflight = self._preflight.summary(self.period, delay,
                                                 self.params['watchdog_periods'] * self.period)
        # A preflight that ran late must not make the run catch up, period after period: step
        # 0 moves on to the next whole period from now (the stamps stay on one grid; the
        # launcher knows the preflight by stamps older than the t0 it was told first).
        late = time.perf_counter() - clock.deadline(0)
        if late > self.period:
            behind = int(late / self.period)
            clock.t0 += behind * self.period
            self._t0_ns += behind * self.period_ns
            self.t0_ns = self._t0_ns
            self.preflight['run_moved_periods'] = behind
        clock.restart()
        self.safety.start(time.perf_counter())    # the first command is due from here
        refusal = (self.preflight.get('cannot_hold') or self.preflight.get('shortfall')) \
            if self.params['preflight_strict'] else None
        if refusal:
            self.preflight['refused'] = refusal
            self.get_logger().error(f'preflight: {refusal}; not started')
        return not refusal

    def _finish(self) -> None:
        self.state = 'done'
        self.publish_status()
        self.publish_diagnostics()
        extra = ''
        t = self.timing
        if 'achieved_rate_hz' in t:       # none when no period ran (a strict preflight refused)
            extra = (f'; achieved {t["achieved_rate_hz"]:.1f} Hz, period p50 '
                     f'{t["period_p50_s"] * 1e6:.0f} us, jitter p99 {t["jitter_p99_s"] * 1e6:.0f} '
                     f'us, max {t["jitter_max_s"] * 1e6:.0f} us, missed deadlines '
                     f'{t["missed_deadlines"]}')
        self.get_logger().info(f'run complete: {self.step} steps{extra}')

    def destroy_node(self):
        self.stop_loop()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._watchdog is not None:
            self._watchdog.stop()
        self.backend.close()
        self.backend = unconfigured(self.params)
        return super().destroy_node()


def main(args=None):
    sys.exit(node_main(PlantNode, 'plant_node', args))
