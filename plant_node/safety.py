"""Safety in the bridge, independent of the controllers (plain Python, no ROS).

Every period the plant hands the supervisor the command it has (or None) and the speeds it
measured; the supervisor returns the torque to apply:

- a NaN or infinite command is rejected, counted, and treated like a missing one;
- no fresh command for ``watchdog_periods`` periods trips the ``watchdog`` fault;
- a command beyond the torque limit is clipped to it (counted);
- a measured speed beyond the speed limit trips the ``overspeed`` fault;
- in a fault the torque is zero, and it stays so until :meth:`reset` — never by itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class SafetyCounters:
    """What the supervisor has seen since start (or since the last reset for ``missing_run``)."""

    commands: int = 0
    rejected_nonfinite: int = 0
    missing: int = 0
    limited: int = 0
    missing_run: int = 0
    faults: list[str] = field(default_factory=list)


class SafetySupervisor:
    """Torque limit, speed limit, command watchdog and a latched fault state.

    Parameters
    ----------
    torque_limit : float
        |Tm| (N*m) the bridge ever applies.
    speed_limit : float
        |w| (rad/s) of any measured joint beyond which the bridge trips.
    watchdog_periods : int
        Consecutive periods without a fresh finite command that trip the watchdog; 0 disables it
        (the lockstep simulation, where the plant waits for every command).
    """

    def __init__(self, torque_limit: float, speed_limit: float, watchdog_periods: int):
        if not torque_limit > 0 or not speed_limit > 0 or watchdog_periods < 0:
            raise ValueError('safety: torque_limit and speed_limit must be positive, '
                             'watchdog_periods >= 0')
        self.torque_limit = float(torque_limit)
        self.speed_limit = float(speed_limit)
        self.watchdog_periods = int(watchdog_periods)
        self.fault: str | None = None
        self.counters = SafetyCounters()

    def command(self, command: float | None, speeds=()) -> float:
        """The torque (N*m) to apply this period for ``command`` (None: nothing fresh arrived)."""
        c = self.counters
        for w in speeds:
            if math.isfinite(w) and abs(w) > self.speed_limit and self.fault is None:
                self._trip(f'overspeed: |{w:.6g}| rad/s > speed_limit {self.speed_limit:g} rad/s')
        if command is not None and not math.isfinite(command):
            c.rejected_nonfinite += 1
            command = None
        if command is None:
            c.missing += 1
            c.missing_run += 1
            if (self.watchdog_periods and c.missing_run >= self.watchdog_periods
                    and self.fault is None):
                self._trip(f'watchdog: no fresh motor_torque_command for {c.missing_run} '
                           'periods')
        else:
            c.commands += 1
            c.missing_run = 0
        if self.fault is not None:
            return 0.0
        if command is None:
            return 0.0 if self.watchdog_periods == 0 else self._held
        if abs(command) > self.torque_limit:
            c.limited += 1
            command = math.copysign(self.torque_limit, command)
        self._held = command
        return command

    _held = 0.0   # the last good command, held while the watchdog has not tripped yet

    def _trip(self, reason: str) -> None:
        self.fault = reason
        self.counters.faults.append(reason)
        self._held = 0.0

    def reset(self) -> str | None:
        """Clear the fault (an explicit operator action); returns the fault that was cleared."""
        cleared, self.fault = self.fault, None
        self.counters.missing_run = 0
        self._held = 0.0
        return cleared
