"""Safety in the bridge, independent of the controllers (plain Python, no ROS).

Every period the plant hands the supervisor the command it has (or None) and the speeds it
measured; the supervisor returns the torque to apply:

- a NaN or infinite command is rejected, counted, and treated like a missing one;
- a missing command: the last good one is held, as a drive holds its setpoint;
- no fresh command for ``watchdog_timeout`` seconds of wall time, once the first command has
  arrived, trips the ``watchdog`` fault (time, not periods: a loop that runs late must not trip it
  by itself);
- a command beyond the torque limit is clipped to it (counted);
- a measured speed beyond the speed limit trips the ``overspeed`` fault;
- in a fault the torque is zero, and it stays so until :meth:`reset` — never by itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from backlash_control.errors import ConfigError


@dataclass
class SafetyCounters:
    """What the supervisor has seen since start."""

    commands: int = 0
    rejected_nonfinite: int = 0
    missing: int = 0
    limited: int = 0
    faults: list[str] = field(default_factory=list)


class SafetySupervisor:
    """Torque limit, speed limit, command watchdog and a latched fault state.

    Parameters
    ----------
    torque_limit : float
        |Tm| (N*m) the bridge ever applies.
    speed_limit : float
        |w| (rad/s) of any measured joint beyond which the bridge trips.
    watchdog_timeout : float or None
        Seconds without a fresh finite command that trip the watchdog; None disables it (the
        lockstep simulation, where the plant waits for every command).
    """

    def __init__(self, torque_limit: float, speed_limit: float,
                 watchdog_timeout: float | None):
        if not torque_limit > 0 or not speed_limit > 0 or (
                watchdog_timeout is not None and not watchdog_timeout > 0):
            raise ConfigError('safety: torque_limit, speed_limit and watchdog_timeout must be '
                             'positive')
        self.torque_limit = float(torque_limit)
        self.speed_limit = float(speed_limit)
        self.watchdog_timeout = watchdog_timeout
        self.fault: str | None = None
        self.counters = SafetyCounters()
        self._held = 0.0                  # the last good command
        self._last_fresh: float | None = None

    def command(self, command: float | None, speeds=(), now: float = 0.0) -> float:
        """The torque (N*m) to apply this period for ``command`` (None: nothing fresh arrived);
        ``now`` is the wall time (s) of this period."""
        c = self.counters
        for w in speeds:
            if math.isfinite(w) and abs(w) > self.speed_limit:
                self.trip(f'overspeed: |{w:.6g}| rad/s > speed_limit {self.speed_limit:g} rad/s')
        if command is not None and not math.isfinite(command):
            c.rejected_nonfinite += 1
            command = None
        if command is None:
            c.missing += 1
            if (self.watchdog_timeout is not None and self._last_fresh is not None
                    and now - self._last_fresh > self.watchdog_timeout):
                self.trip(f'watchdog: no fresh motor_torque_command for '
                          f'{(now - self._last_fresh) * 1e3:.3f} ms '
                          f'(limit {self.watchdog_timeout * 1e3:g} ms)')
        else:
            c.commands += 1
            self._last_fresh = now
        if self.fault is not None:
            return 0.0
        if command is None:
            return 0.0 if self.watchdog_timeout is None else self._held
        if abs(command) > self.torque_limit:
            c.limited += 1
            command = math.copysign(self.torque_limit, command)
        self._held = command
        return command

    def trip(self, reason: str) -> None:
        """Enter the fault state (latched) for ``reason``; a fault already there is kept."""
        if self.fault is None:
            self.fault = reason
            self.counters.faults.append(reason)
            self._held = 0.0

    def reset(self) -> str | None:
        """Clear the fault (an explicit operator action); returns the fault that was cleared.

        The watchdog re-arms at the next fresh command.
        """
        cleared, self.fault = self.fault, None
        self._held = 0.0
        self._last_fresh = None
        return cleared
