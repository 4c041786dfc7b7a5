"""Safety in the bridge, independent of the controllers (plain Python, no ROS).

Every period the plant hands the supervisor the command it has (or None) and the speeds it
measured; the supervisor returns the torque to apply:

- a NaN or infinite command is rejected, counted, and treated like a missing one;
- a missing command: the last good one is held, as a drive holds its setpoint;
- no fresh command for ``watchdog_timeout`` seconds of wall time, once the first command has
  arrived, trips the ``watchdog`` fault (time, not periods: a loop that runs late must not trip it
  by itself); no first command within ``first_command_timeout`` seconds of the start trips it too
  (a controller that died, or never connected, before it commanded anything);
- a command beyond the torque limit is clipped to it (counted);
- a measured speed beyond the speed limit trips the ``overspeed`` fault;
- a command from another publisher than the run's compensator is never applied; counted, and on
  the wall clock it trips the ``foreign command`` fault (:meth:`foreign_command`);
- in a fault the torque is zero, and it stays so until :meth:`reset` — never by itself.

Thread-safe: the bridge's loop calls :meth:`command` every period; the command's receiver calls
:meth:`arrived` for each message, and a watchdog thread of its own calls :meth:`check`, which trips
on the age of the last finite command *received* — so the watchdog bites even when the loop that
applies the commands is itself held up.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

from backlash_control.errors import ConfigError


@dataclass
class SafetyCounters:
    """What the supervisor has seen since start."""

    commands: int = 0
    rejected_nonfinite: int = 0
    missing: int = 0
    limited: int = 0
    #: commands from another publisher than the run's compensator (never applied)
    foreign: int = 0
    #: commands that were not one motor torque (dropped before the supervisor)
    malformed: int = 0
    faults: list[str] = field(default_factory=list)


class SafetySupervisor:
    """Torque limit, speed limit, command watchdog and a latched fault state.

    Parameters
    ----------
    torque_limit : float
        ``|Tm|`` (N*m) the bridge ever applies.
    speed_limit : float
        ``|w|`` (rad/s) of any measured joint beyond which the bridge trips.
    watchdog_timeout : float or None
        Seconds without a fresh finite command that trip the watchdog; None disables it (the
        lockstep simulation, where the plant waits for every command).
    first_command_timeout : float or None
        Seconds from :meth:`start` within which the first finite command must arrive, else the
        watchdog trips; None: wait for it for ever.
    """

    def __init__(self, torque_limit: float, speed_limit: float,
                 watchdog_timeout: float | None, first_command_timeout: float | None = None):
        if not torque_limit > 0 or not speed_limit > 0 or any(
                t is not None and not t > 0 for t in (watchdog_timeout, first_command_timeout)):
            raise ConfigError('safety: torque_limit, speed_limit, watchdog_timeout and '
                             'first_command_timeout must be positive')
        self.torque_limit = float(torque_limit)
        self.speed_limit = float(speed_limit)
        self.watchdog_timeout = watchdog_timeout
        self.fault: str | None = None
        #: the torque the last :meth:`command` returned was the fault's zero (decided with it, so
        #: a trip from another thread cannot fall between the two)
        self.zeroed = False
        self.counters = SafetyCounters()
        self._held = 0.0                  # the last good command
        self._last_fresh: float | None = None      # the last finite command applied
        self._last_arrival: float | None = None    # the last finite command received
        self.first_command_timeout = first_command_timeout
        self._started: float | None = None         # when the run (re)started without a command
        # when each caller last looked (watchdog thread, loop): a trip says how long before it the
        # previous look was, so a watchdog that itself ran late shows as such, not as slow to bite
        self._looked: dict[str, float] = {}
        self._lock = threading.RLock()

    def arrived(self, command: float, now: float) -> None:
        """A command was received at ``now`` (any thread); a non-finite one does not count."""
        if math.isfinite(command):
            with self._lock:
                self._last_arrival = now

    def start(self, now: float) -> None:
        """The run starts (or resumes) at ``now``: the first command is due within
        ``first_command_timeout`` unless one has already arrived."""
        with self._lock:
            if self._last_arrival is None:
                self._started = now

    def check(self, now: float) -> bool:
        """The watchdog on its own thread: trip if no finite command was received for longer than
        the timeout at ``now``, or none at all in the first ``first_command_timeout`` of the run;
        True while in a fault."""
        with self._lock:
            self._check_age(now, self._last_arrival, 'watchdog')
            self._check_first(now)
            return self.fault is not None

    def _check_first(self, now: float) -> None:
        if self.first_command_timeout is not None and self._last_arrival is None \
                and self._started is not None and now - self._started > self.first_command_timeout:
            self.trip(f'watchdog: no motor_torque_command in the first '
                      f'{(now - self._started) * 1e3:.0f} ms of the run (limit '
                      f'{self.first_command_timeout * 1e3:g} ms): is the compensator running '
                      'and matched?')

    def _check_age(self, now: float, last: float | None, caller: str) -> None:
        previous = self._looked.get(caller)
        self._looked[caller] = now
        if self.watchdog_timeout is not None and last is not None \
                and now - last > self.watchdog_timeout:
            before = '' if previous is None else \
                f'; the {caller}\'s previous check {(now - previous) * 1e3:.3f} ms before'
            self.trip(f'watchdog: no fresh motor_torque_command for {(now - last) * 1e3:.3f} ms '
                      f'(limit {self.watchdog_timeout * 1e3:g} ms{before})')

    @staticmethod
    def watchdog_trip_times(text: str) -> tuple[float, float | None] | None:
        """From a watchdog trip's reason (or any text holding it, a launcher's stderr): the
        silence it tripped on and how long before the trip its previous check ran (ms; None if
        it was the first check); None without such a reason."""
        head = 'no fresh motor_torque_command for '
        if head not in text:
            return None
        rest = text.split(head, 1)[1]
        silence = float(rest.split(' ms', 1)[0])
        reason = rest.split(')', 1)[0]
        if 'previous check ' not in reason:
            return silence, None
        return silence, float(reason.split('previous check ', 1)[1].split(' ms', 1)[0])

    def supervise(self, speeds) -> None:
        """The speed limit alone, in a period that applies no command (the preflight's)."""
        with self._lock:
            self._check_speeds(speeds)

    def _check_speeds(self, speeds) -> None:
        for w in speeds:
            if math.isfinite(w) and abs(w) > self.speed_limit:
                self.trip(f'overspeed: |{w:.6g}| rad/s > speed_limit {self.speed_limit:g} rad/s')

    def command(self, command: float | None, speeds=(), now: float = 0.0) -> float:
        """The torque (N*m) to apply this period for ``command`` (None: nothing fresh arrived);
        ``now`` is the wall time (s) of this period."""
        with self._lock:
            return self._command(command, speeds, now)

    def _command(self, command: float | None, speeds, now: float) -> float:
        c = self.counters
        self._check_speeds(speeds)
        if command is not None and not math.isfinite(command):
            c.rejected_nonfinite += 1
            command = None
        if command is None:
            c.missing += 1
            self._check_age(now, self._last_fresh, 'loop')
            self._check_first(now)
        else:
            c.commands += 1
            self._last_fresh = self._looked['loop'] = now
        self.zeroed = self.fault is not None
        if self.zeroed:
            return 0.0
        if command is None:
            return 0.0 if self.watchdog_timeout is None else self._held
        if abs(command) > self.torque_limit:
            c.limited += 1
            command = math.copysign(self.torque_limit, command)
        self._held = command
        return command

    def foreign_command(self, what: str, trip: bool) -> None:
        """A command that is not the run's compensator's arrived; the caller never passes it to
        :meth:`command`. Counted; with ``trip`` (a bridge on the wall clock, where nothing else
        tells the two apart) the bridge trips on it."""
        with self._lock:
            self.counters.foreign += 1
        if trip:
            self.trip(f'foreign command: {what}')

    def trip(self, reason: str) -> None:
        """Enter the fault state (latched) for ``reason``; a fault already there is kept."""
        with self._lock:
            if self.fault is None:
                self.fault = reason
                self.counters.faults.append(reason)
                self._held = 0.0

    def reset(self) -> str | None:
        """Clear the fault (an explicit operator action); returns the fault that was cleared.

        The watchdog re-arms at the next fresh command.
        """
        with self._lock:
            cleared, self.fault = self.fault, None
            self._held = 0.0
            self._last_fresh = self._last_arrival = self._started = None
            self._looked.clear()
            return cleared
