"""Plant backends: what ``plant_node`` talks to — the simulated bench or a CiA 402 drive.

The split follows ros2_control's hardware interface: ``read()`` returns what the sensors say at the
current sample, ``write()`` hands over the commands for the next period. A backend owns the period;
the node owns the loop and the scenario.
"""
from __future__ import annotations

import socket
from dataclasses import dataclass
from typing import NoReturn, Protocol, runtime_checkable

from backlash_control.core.plant import ThreeInertiaPlant


@dataclass(frozen=True)
class Measurement:
    """One sample of the bench, SI units.

    ``positions`` and ``velocities`` are (motor, gear, load) in rad and rad/s. ``efforts`` are
    (applied motor torque Tm held over the period that ended at this sample, gear mesh torque Tg,
    shaft torque Ts), N*m; a real drive that cannot measure Tg or Ts reports NaN for them.
    ``age`` is how many periods older than the period it is read in the sample is: 0, unless the
    drive had not yet answered the last SYNCs (the bridge then reads what it answered before).
    """

    positions: tuple[float, float, float]
    velocities: tuple[float, float, float]
    efforts: tuple[float, float, float]
    age: int = 0


@runtime_checkable
class PlantBackend(Protocol):
    """The hardware interface of the bench."""

    period: float

    def connect(self) -> None:
        """Talk to the hardware (a drive: read its PDO mapping, set its mode); nothing moves."""

    def enable(self) -> None:
        """Ready to apply torque (a drive: through its state machine to Operation Enabled)."""

    def read(self) -> Measurement:
        """The bench's state at the current sample."""

    def write(self, motor_torque: float, load_torque: float, enabled: bool = True) -> None:
        """Commands for the next period: motor torque (saturated by the drive) and load torque.

        ``enabled=False``: the bridge is in a fault; the bench applies no torque, the motor's
        nor the load machine's (a bench's emergency stop takes both off: a load that kept
        pushing would spin the stopped bench up until something gave way).
        """

    def halt(self) -> None:
        """Zero torque now, from any thread, between two periods (the watchdog's reaction); the
        next :meth:`write` comes with ``enabled=False``."""

    def reset(self) -> None:
        """Back to normal operation after a fault (the drive's own fault reset, if any)."""

    def faulted(self) -> bool:
        """True while the drive itself reports a fault."""

    def close(self) -> None:
        """Release the hardware (zero torque first)."""

    def hardware_id(self) -> str:
        """What the bench is, as /diagnostics names it (``DiagnosticStatus.hardware_id``)."""


def drive_id(interface: str, channel: str, node_id: int) -> str:
    """A CiA 402 drive by its bus and node id, as its hardware id begins."""
    return f'CiA 402 drive: {interface} {channel}, node {node_id}'


class Unconfigured:
    """The bridge's backend before lifecycle ``configure`` and after ``cleanup``: nothing to stop,
    nothing to read; ``hardware_id`` says what will be configured."""

    period = 0.0

    def __init__(self, hardware_id: str = 'not configured yet'):
        self._hardware_id = hardware_id

    def hardware_id(self) -> str:
        return self._hardware_id

    def _refuse(self) -> NoReturn:
        raise RuntimeError('the bridge is not configured (lifecycle configure first)')

    def enable(self) -> None:
        self._refuse()

    def connect(self) -> None:
        self._refuse()

    def read(self) -> Measurement:
        self._refuse()

    def write(self, motor_torque: float, load_torque: float, enabled: bool = True) -> None:
        self._refuse()

    def halt(self) -> None:
        pass

    reset = close = halt

    def faulted(self) -> bool:
        return False


#: Backends on the wall clock (the others are stepped in lockstep by the controllers).
WALL_CLOCK_BACKENDS = ('sim_realtime', 'cia402')


class SimBackend:
    """The simulated bench: ``write()`` integrates exactly one period (backends ``sim``, lockstep,
    and ``sim_realtime``, on the wall clock)."""

    def __init__(self, plant: ThreeInertiaPlant, period: float, name: str = 'sim'):
        self.plant = plant
        self.period = float(period)
        self.name = name

    def hardware_id(self) -> str:
        return f'simulated bench ({self.name}) on {socket.gethostname()}'

    def connect(self) -> None:
        pass

    def enable(self) -> None:
        pass                    # the simulated bench is always ready

    def read(self) -> Measurement:
        s = self.plant.measurement()
        return Measurement((s.theta_motor, s.theta_gear, s.theta_load),
                           (s.omega_motor, s.omega_gear, s.omega_load),
                           (self.plant.applied_torque, s.gear_torque, s.shaft_torque))

    def write(self, motor_torque: float, load_torque: float, enabled: bool = True) -> None:
        if not enabled:             # a fault: neither machine applies torque
            motor_torque = load_torque = 0.0
        self.plant.advance(motor_torque, load_torque, self.period)

    def halt(self) -> None:
        pass                    # the simulated bench only moves in write(), which then brakes

    def reset(self) -> None:
        pass

    def faulted(self) -> bool:
        return False

    def close(self) -> None:
        pass

