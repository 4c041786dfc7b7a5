"""The one table of every node's parameters: type, unit, range, read-only, meaning.

Each parameter is described once, by a :class:`ParamSpec`; the offline loader validates files with
it and the nodes turn the same specs into ``ParameterDescriptor`` s and on-set checks, so the
offline check and the live check cannot drift apart.

Long because it is the one table of every parameter, with the checks that read it: split, a
parameter would have two homes.
"""
from __future__ import annotations

import difflib
import functools
import math
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from ..core.design import optimal_Kpf
from ..core.excitation import EXCITATION_KINDS
from ..core.model import PlantModel
from ..core.observer import DEFAULT_DISCRETIZATION, DISCRETIZATIONS
from ..core.timebase import MAX_RUN_STEPS, MIN_CONTROL_PERIOD, run_steps
from ..errors import ConfigError, RenamedParameterWarning

#: Node names, as the executables name their nodes and the parameter file addresses them.
PLANT = 'plant'
OBSERVER = 'gear_torque_observer'
CONTROLLER = 'speed_controller'
COMPENSATOR = 'gear_torque_compensator'
NODES = (PLANT, OBSERVER, CONTROLLER, COMPENSATOR)

#: rad/s, the observer bandwidth g of method.md (well above the mesh mode near 1460 rad/s), which a
#: file that leaves ``bandwidth`` out gets where the control period allows it.
NOMINAL_OBSERVER_BANDWIDTH = 8000.0
#: Otherwise the bandwidth is this x pi/Tc: a discrete observer near the Nyquist rate pi/Tc is all
#: phase lag.
OBSERVER_BANDWIDTH_PER_NYQUIST = 0.6


def observer_bandwidth_at(period: float, bandwidth: float = NOMINAL_OBSERVER_BANDWIDTH) -> float:
    """The observer bandwidth (rad/s) at control period ``period`` (s): ``bandwidth``, or
    :data:`OBSERVER_BANDWIDTH_PER_NYQUIST` x pi/period where that is lower."""
    return min(bandwidth, OBSERVER_BANDWIDTH_PER_NYQUIST * math.pi / period)


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its ROS type, range and meaning.

    ``default`` of ``None`` means required: a file that lacks it is an error, unless ``derive``
    computes the value from the node's other (validated) values. ``low``/``high`` are inclusive
    bounds unless ``low_open``/``high_open`` say otherwise. ``choices`` restricts strings.
    ``derived_from`` says in words what ``derive`` computes (for the parameter reference).
    """

    name: str
    kind: str
    description: str
    unit: str = ''
    default: Any = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] = ()
    length: int | None = None
    read_only: bool = False
    derive: Callable[[Mapping[str, Any]], Any] | None = None
    derived_from: str = ''

    def range_text(self) -> str:
        """The admissible range in interval notation, for error messages."""
        if self.low is None and self.high is None:
            return 'any finite value'
        lo = '-inf' if self.low is None else repr(self.low)
        hi = 'inf' if self.high is None else repr(self.high)
        left = '(' if self.low_open or self.low is None else '['
        right = ')' if self.high_open or self.high is None else ']'
        return f'{left}{lo}, {hi}{right}'

    def check(self, value: Any) -> Any:
        """Return ``value`` if it is admissible, else raise :class:`ValueError` saying why."""
        if self.kind == 'double':
            if isinstance(value, bool) or not isinstance(value, float):
                raise ValueError(f'expected a double (write 10.0, not 10), got {value!r}')
            self._check_number(value)
        elif self.kind == 'integer':
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f'expected an integer, got {value!r}')
            self._check_number(value)
        elif self.kind == 'bool':
            if not isinstance(value, bool):
                raise ValueError(f'expected true or false, got {value!r}')
        elif self.kind == 'string':
            if not isinstance(value, str):
                raise ValueError(f'expected a string, got {value!r}')
            if self.choices and value not in self.choices:
                raise ValueError(f'expected one of {", ".join(self.choices)}, got {value!r}')
        elif self.kind == 'double_array':
            if not isinstance(value, (list, tuple)) or not all(
                    isinstance(v, float) and not isinstance(v, bool) for v in value):
                raise ValueError(f'expected a list of doubles, got {value!r}')
            if self.length is not None and len(value) != self.length:
                raise ValueError(f'expected {self.length} values, got {len(value)}')
            for v in value:
                self._check_number(v)
            value = list(value)
        elif self.kind == 'integer_array':
            if not isinstance(value, (list, tuple)) or not all(
                    isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise ValueError(f'expected a list of integers, got {value!r}')
            for v in value:
                self._check_number(v)
            value = list(value)
        return value

    def _check_number(self, value: float) -> None:
        if not math.isfinite(value):
            raise ValueError(f'must be finite, got {value!r}')
        bad_low = self.low is not None and (
            value <= self.low if self.low_open else value < self.low)
        bad_high = self.high is not None and (
            value >= self.high if self.high_open else value > self.high)
        if bad_low or bad_high:
            raise ValueError(f'{value!r} is outside {self.range_text()}')


#: Physical bounds of a bench's model (a servo testbench, from a few grams of gear to a heavy
#: flywheel): values beyond them are typing errors, not benches, and are refused by name.
INERTIA_RANGE = (1e-9, 1e3)         # kg*m^2
STIFFNESS_MAX = 1e9                 # N*m/rad
DAMPING_MAX = 1e4                   # N*m*s/rad
TORQUE_MAX = 1e5                    # N*m

#: How a CiA 402 bridge packs its per-period PDO frames (``can.pdo_codec``).
PDO_CODECS = ('struct', 'canopen')


def _inertia(name: str, what: str) -> ParamSpec:
    return ParamSpec(name, 'double', what, 'kg*m^2', low=INERTIA_RANGE[0], high=INERTIA_RANGE[1],
                     read_only=True)


def _non_negative(name: str, what: str, unit: str, high: float = DAMPING_MAX) -> ParamSpec:
    return ParamSpec(name, 'double', what, unit, low=0.0, high=high, read_only=True)


#: What every node shares (the ``/**`` section): the nominal model and the control period.
SHARED_SPECS = (
    ParamSpec('control_period', 'double', 'control period Tc (a bench samples at 1 MHz at most)',
              's', low=MIN_CONTROL_PERIOD, high=1.0, read_only=True),
    _inertia('model.J_motor', 'motor plus motor-side gear inertia Jm'),
    _inertia('model.J_gear', 'load-side gear inertia Jg'),
    _inertia('model.J_load', 'load inertia Jl'),
    ParamSpec('model.K_shaft', 'double', 'shaft stiffness Ks', 'N*m/rad', low=0.0, low_open=True,
              high=STIFFNESS_MAX, read_only=True),
    _non_negative('model.c_shaft', 'shaft damping cs', 'N*m*s/rad'),
    ParamSpec('model.K_gear', 'double', 'gear mesh stiffness Kg in contact', 'N*m/rad', low=0.0,
              low_open=True, high=STIFFNESS_MAX, read_only=True),
    _non_negative('model.c_gear', 'gear mesh contact damping cg', 'N*m*s/rad'),
    _non_negative('model.B_motor', 'motor viscous friction Bm', 'N*m*s/rad'),
    _non_negative('model.B_load', 'load viscous friction Bl', 'N*m*s/rad'),
    _non_negative('model.backlash', 'total backlash (dead-zone width) delta_theta', 'rad',
                  high=0.5),
    ParamSpec('model.torque_limit', 'double', 'drive torque limit |Tm|', 'N*m', low=0.0,
              low_open=True, high=TORQUE_MAX, read_only=True),
    ParamSpec('input_bound.speed', 'double', 'largest |speed| a block takes as a measurement; '
              'beyond it an input is rejected like NaN', 'rad/s', low=0.0, low_open=True,
              default=1.0e4, read_only=True),
    ParamSpec('input_bound.torque', 'double', 'largest |torque| a block takes as an input; '
              'beyond it an input is rejected like NaN', 'N*m', low=0.0, low_open=True,
              default=1.0e4, read_only=True),
)

PLANT_SPECS = (
    ParamSpec('backend', 'string', 'plant backend: sim (lockstep simulation), sim_realtime '
              '(simulation on the wall clock), cia402 (CANopen CiA 402 drive)',
              choices=('sim', 'sim_realtime', 'cia402'), default='sim', read_only=True),
    ParamSpec('speed_limit', 'double', 'any measured joint speed beyond this trips a fault',
              'rad/s', low=0.0, low_open=True, default=1000.0, read_only=True),
    ParamSpec('watchdog_periods', 'integer', 'wall-clock backends: watchdog_periods x '
              'control_period of wall time without a fresh finite command (after the first one) '
              'trips the watchdog fault', low=1, high=1000000, default=10, read_only=True),
    ParamSpec('freeze_timeout_s', 'double', 'wall-clock backends: the bridge process stopped '
              'altogether this long (a native call that holds the GIL and never returns stops '
              'the watchdog thread too) makes it write every thread\'s traceback to its log and '
              'exit, so the run fails saying where it hung and the drive loses its bridge '
              '(0: off)', 's', low=0.0, high=3600.0, default=5.0, read_only=True),
    ParamSpec('first_command_timeout', 'double', 'wall-clock backends: no finite '
              'motor_torque_command at all this long after the start trips the watchdog fault '
              '(a controller that never connected)', 's', low=0.0, low_open=True, high=3600.0,
              default=5.0, read_only=True),
    ParamSpec('preflight_s', 'double', 'wall-clock backends: before step 0, this long of the loop '
              'at zero torque and reference, on the run\'s schedule, measures the command age the '
              'chain gives (reported in testbench_status; not recorded as the run); 0: none. The '
              'run command sets 1 s', 's', low=0.0, high=60.0, default=0.0, read_only=True),
    ParamSpec('preflight_strict', 'bool', 'wall-clock backends: refuse to run when the preflight '
              'gave the previous sample\'s command in fewer than 99 % of its periods, or its '
              'measured delay makes the sampled loop unstable (else a warning)', default=False,
              read_only=True),
    ParamSpec('rt_priority', 'integer', 'wall-clock backends: SCHED_FIFO priority of the plant '
              'loop thread, the watchdog thread one above (1-98; 0: ordinary scheduling); needs '
              'CAP_SYS_NICE, else a warning',
              low=0, high=98, default=0, read_only=True),
    ParamSpec('loop_cpu', 'integer', 'wall-clock backends: the CPU the plant loop thread runs on '
              'alone, the process\'s other threads (DDS\'s, the executor\'s, the watchdog) moved '
              'to the others it may use (-1: leave it to the scheduler); refused with a warning '
              'when not allowed', low=-1, high=4095, default=-1, read_only=True),
    ParamSpec('can.interface', 'string', 'python-can interface (socketcan on a bench, virtual '
              'for the emulated drive)', default='virtual', read_only=True),
    ParamSpec('can.channel', 'string', 'CAN channel (can0 ...)', default='backlash_vcan',
              read_only=True),
    ParamSpec('can.bitrate', 'integer', 'CAN bit rate', 'bit/s', low=10000, high=1000000,
              default=1000000, read_only=True),
    ParamSpec('can.node_id', 'integer', 'CANopen node id of the drive', low=1, high=127,
              default=1, read_only=True),
    ParamSpec('can.eds_file', 'string', "the drive's EDS file ('' for the built-in emulated "
              'drive dictionary)', default='', read_only=True),
    ParamSpec('can.lockstep', 'bool', 'step the (emulated) drive in lockstep with the '
              'controllers, one SYNC per command, instead of on the wall clock: deterministic, '
              'for comparing the CAN path with the simulation', default=False, read_only=True),
    ParamSpec('can.emulate_drive', 'bool', 'start the emulated drive (the simulated bench behind '
              'a CiA 402 object dictionary) on the same bus', default=True, read_only=True),
    ParamSpec('can.pdo_codec', 'string', 'how the per-period PDO frames are packed: struct '
              "(precompiled codecs from the drive's mapping; canopen's path where they cannot "
              "express it) or canopen (its per-variable path throughout)", choices=PDO_CODECS,
              default='struct', read_only=True),
    ParamSpec('substeps', 'integer', 'RK4 substeps per control period', low=1, high=10000,
              default=10, read_only=True),
    ParamSpec('rigid_gear', 'bool', 'simulate a rigid gear (two-inertia plant, no backlash)',
              default=False, read_only=True),
    # A real bench's imperfections (core/imperfections.py), all off by default: the ideal bench.
    ParamSpec('friction.coulomb_motor', 'double', 'Coulomb friction on the motor', 'N*m', low=0.0,
              high=TORQUE_MAX, default=0.0, read_only=True),
    ParamSpec('friction.coulomb_load', 'double', 'Coulomb friction on the load', 'N*m', low=0.0,
              high=TORQUE_MAX, default=0.0, read_only=True),
    ParamSpec('friction.stribeck_ratio', 'double', 'breakaway over Coulomb friction Fs/Fc '
              '(1: no Stribeck rise)', low=1.0, high=10.0, default=1.0, read_only=True),
    ParamSpec('friction.stribeck_speed', 'double', 'Stribeck speed ws: the rise decays to half '
              'at this speed', 'rad/s', low=0.0, low_open=True, high=1.0e3, default=0.1,
              read_only=True),
    ParamSpec('friction.smoothing_speed', 'double', 'regularisation band of the sign function '
              'at zero speed (must be resolved by the RK4 substeps)', 'rad/s', low=0.0,
              low_open=True, high=1.0e3, default=0.01, read_only=True),
    ParamSpec('current_loop_bandwidth', 'double', 'first-order lag from the torque command to '
              'the motor torque (0: instantaneous)', 'rad/s', low=0.0, high=1.0e7, default=0.0,
              read_only=True),
    ParamSpec('sensor.encoder_counts_motor', 'integer', 'motor encoder resolution; speed from '
              'the difference of counts over one period (0: exact angle and speed)', 'counts/rev',
              low=0, high=2**40, default=0, read_only=True),
    ParamSpec('sensor.encoder_counts_load', 'integer', 'load encoder resolution, likewise',
              'counts/rev', low=0, high=2**40, default=0, read_only=True),
    ParamSpec('sensor.speed_noise', 'double', 'standard deviation of white noise on each '
              'measured speed', 'rad/s', low=0.0, high=1.0e3, default=0.0, read_only=True),
    ParamSpec('sensor.noise_seed', 'integer', 'seed of the speed noise (a run is repeatable)',
              low=0, high=2**63 - 1, default=0, read_only=True),
    ParamSpec('drive.torque_steps', 'integer', 'simulated bench: the torque command and the '
              'load torque applied in steps of model.torque_limit / torque_steps, as a digital '
              "drive's objects carry them (CiA 402: 1000, per mille of the rated torque; 0: "
              'exact); a CiA 402 run\'s twin sets it', low=0, high=2**31 - 1, default=0,
              read_only=True),
    ParamSpec('drive.counts_per_rev', 'integer', 'simulated bench: angles and speeds reported '
              "rounded to 2 pi / counts_per_rev rad and rad/s, as a drive's position and "
              'velocity objects carry them (the CiA 402 bridge: 2^20; 0: exact)', 'counts/rev',
              low=0, high=2**40, default=0, read_only=True),
    ParamSpec('command_delay_periods', 'integer', 'lockstep: periods from the sample a command is '
              'computed from to the period it is applied in (0: the same period; 1: the next, '
              'as a drive does: the twin of a wall-clock bench)', low=0, high=100, default=0,
              read_only=True),
    ParamSpec('scenario.speed_reference', 'double', 'speed reference step height', 'rad/s'),
    ParamSpec('scenario.reference_time', 'double', 'time of the speed reference step', 's',
              low=0.0),
    ParamSpec('scenario.disturbance_torque', 'double', 'load disturbance torque step', 'N*m'),
    ParamSpec('scenario.disturbance_time', 'double', 'time of the load disturbance step', 's',
              low=0.0),
    ParamSpec('scenario.duration', 'double', 'length of the run', 's', low=0.0, low_open=True,
              high=3600.0),
    ParamSpec('scenario.excitation.kind', 'string', 'identification excitation: none, chirp '
              '(log torque sweep), prbs (binary torque sequence), reversal (speed triangle whose '
              'torque crosses the backlash)', choices=EXCITATION_KINDS,
              default='none'),
    ParamSpec('scenario.excitation.start', 'double', 'time the excitation begins (after the '
              'speed bias and the preload have settled)', 's', low=0.0, default=0.0),
    ParamSpec('scenario.excitation.torque_amplitude', 'double', 'chirp/prbs: amplitude of the '
              'torque added to the command', 'N*m', low=0.0, default=0.0),
    ParamSpec('scenario.excitation.frequency_low', 'double', 'chirp/prbs: lowest excited '
              'frequency', 'Hz', low=0.0, low_open=True, default=1.0),
    ParamSpec('scenario.excitation.frequency_high', 'double', 'chirp/prbs: highest excited '
              'frequency (below the Nyquist frequency)', 'Hz', low=0.0, low_open=True,
              default=500.0),
    ParamSpec('scenario.excitation.speed_amplitude', 'double', 'reversal: amplitude of the speed '
              'triangle added to the reference', 'rad/s', low=0.0, default=0.0),
    ParamSpec('scenario.excitation.reversal_period', 'double', 'reversal: period of the speed '
              'triangle (two torque reversals per period)', 's', low=0.0, low_open=True,
              default=1.0),
    ParamSpec('hold_steps', 'integer_array', 'steps before which the plant holds until ~/start is '
              'called again (scheduled retunes)', low=1, default=[], read_only=True),
    ParamSpec('autostart', 'bool', 'start the run by itself once every loop topic has its '
              'publisher and subscribers (ros2 launch); false: wait for ~/start', default=False,
              read_only=True),
    ParamSpec('allow_unstable_start', 'bool', 'start a run whose sampled loop is unstable (the '
              'observer, PID and compensator as configured, the bench in contact): false refuses '
              'it, naming the unstable mode; the Figs. 14 and 15 scenarios set it, on purpose',
              default=False, read_only=True),
    ParamSpec('initial_state', 'string', 'the bridge\'s lifecycle state once it is up: active '
              '(configured and activated by itself, as ros2_control brings up a hardware '
              'component), inactive, or unconfigured (a manager — the run launcher — drives '
              'it through /plant/change_state)', choices=('unconfigured', 'inactive', 'active'),
              default='active', read_only=True),
)

OBSERVER_SPECS = (
    ParamSpec('bandwidth', 'double', 'gear torque observer bandwidth g', 'rad/s', low=0.0,
              low_open=True, derive=lambda p: observer_bandwidth_at(p['control_period']),
              derived_from=f'min({NOMINAL_OBSERVER_BANDWIDTH:g} rad/s, '
              f'{OBSERVER_BANDWIDTH_PER_NYQUIST:g} pi/control_period): method.md\'s g where the '
              'rate allows it'),
    ParamSpec('discretization', 'string',
              'momentum: filtered momentum balance, exact for a held torque (default); zoh: '
              'method.md form, wm held over the period (biased while the motor accelerates)',
              choices=DISCRETIZATIONS, default=DEFAULT_DISCRETIZATION, read_only=True),
)

CONTROLLER_SPECS = (
    ParamSpec('gains_from_design', 'bool', 'design Kp, Ki, Kd by CDM from the model'),
    ParamSpec('gamma', 'double_array', 'CDM stability indices (gamma1, gamma2, gamma3)', length=3,
              low=1.0, low_open=True),
    ParamSpec('adjust_Kd', 'bool', 'apply eq. (19) when eq. (17) holds'),
    ParamSpec('Kd_margin', 'double', 'margin m of eq. (19), Kd = -(1 - m) Jmn', low=0.0, high=1.0,
              high_open=True),
    ParamSpec('Kp', 'double', 'proportional gain (manual gains)', 'N*m*s/rad', low=0.0,
              high=1.0e6),
    ParamSpec('Ki', 'double', 'integral gain (manual gains)', 'N*m/rad', low=0.0, high=1.0e9),
    ParamSpec('Kd', 'double', 'derivative gain (manual gains)', 'N*m*s^2/rad', low=-1.0e3,
              high=1.0e3),
    ParamSpec('setpoint_weight', 'double', 'setpoint weight b of the proportional term', low=0.0,
              high=1.0),
    ParamSpec('derivative_filter', 'double', 'time constant of the first-order D-term filter', 's',
              low=0.0, default=0.0),
    ParamSpec('torque_reference_limit', 'double', 'output saturation of the torque reference '
              'Tm* (the drive\'s own limit is model.torque_limit)', 'N*m', low=0.0,
              low_open=True),
)


@functools.lru_cache(maxsize=32)
def _kpf_star(model: PlantModel) -> float:
    return optimal_Kpf(model).Kpf


COMPENSATOR_SPECS = (
    ParamSpec('Kpf', 'double', 'gear torque compensation gain (0: off, 1: full)', low=0.0,
              high=1.0, derive=lambda p: _kpf_star(PlantModel.from_params(p)),
              derived_from='Kpf*, the minimum of Z(Kpf) on the nominal model (eq. 15), computed '
              'at start'),
)

#: Parameters that were renamed: node -> {old name: new name}. A file with the old name still
#: reads (with a :class:`~backlash_control.errors.RenamedParameterWarning`).
RENAMED: dict[str, dict[str, str]] = {
    CONTROLLER: {'torque_limit': 'torque_reference_limit'},
}

#: What every block of the loop (observer, controller, compensator) has. ``wall_clock`` follows
#: the plant's backend (:func:`follow_the_plant`): a parameter file need not say it.
BLOCK_SPECS = (
    ParamSpec('wall_clock', 'bool', 'the plant runs on the wall clock (sim_realtime, cia402 '
              'without can.lockstep): each loop input keeps only the newest sample and the block '
              'answers the newest one it has, skipping (and counting) older ones; false '
              '(lockstep, replay): every sample is queued and answered. Follows the plant\'s '
              'backend unless stated', default=False, read_only=True),
)

#: The run's token: every loop node has it (a block's follows the plant's,
#: :func:`follow_the_plant`).
COMMAND_TOKEN_SPECS = (
    ParamSpec('command_token', 'string', 'the run\'s token: every loop message is sealed '
              '(header.frame_id) with a key made of it and this host\'s loop key file, and a '
              'loop input takes only messages whose seal holds, from the one publisher it '
              'follows, stamped on the run\'s schedule; any other is dropped, counted, recorded '
              'on <node>/refused_inputs (the plant\'s on plant/refused_commands) and, on the '
              'wall clock, trips the bridge. The launcher and the launch file draw a fresh one '
              'for every run (a left-over node of another run cannot seal for this one); nodes '
              'started by hand share \'\'. It keeps every node but the run\'s own off the loop, '
              'not a process of the same user on the same host (which can read the key file)',
              default='', read_only=True),
)

NODE_STATUS_SPECS = (
    ParamSpec('diagnostics_period', 'double', 'period of the node\'s /diagnostics status', 's',
              low=0.0, low_open=True, high=60.0, default=1.0, read_only=True),
    ParamSpec('cpu_affinity', 'integer_array', 'CPUs the node\'s process (every thread) may run '
              'on, e.g. [1] to give the bridge a core of its own ([]: any); a node run as its own '
              'process only (composed nodes share one)', low=0, high=4095, default=[],
              read_only=True),
)

NODE_SPECS: dict[str, tuple[ParamSpec, ...]] = {
    PLANT: SHARED_SPECS + PLANT_SPECS + COMMAND_TOKEN_SPECS + NODE_STATUS_SPECS,
    OBSERVER: (SHARED_SPECS + OBSERVER_SPECS + BLOCK_SPECS + COMMAND_TOKEN_SPECS
               + NODE_STATUS_SPECS),
    CONTROLLER: (SHARED_SPECS + CONTROLLER_SPECS + BLOCK_SPECS + COMMAND_TOKEN_SPECS
                 + NODE_STATUS_SPECS),
    COMPENSATOR: (SHARED_SPECS + COMPENSATOR_SPECS + BLOCK_SPECS + COMMAND_TOKEN_SPECS
                  + NODE_STATUS_SPECS),
}


def did_you_mean(name: str, known) -> str:
    """`` (did you mean 'Kpf'?)`` when a known name is close to ``name``, else ''."""
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.75)
    return f' (did you mean {close[0]!r}?)' if close else ''


#: rclpy's QoS override parameters ``qos_overrides.<topic>.<publisher|subscription>.<policy>``
#: the nodes accept for their loop topics (read once, at start-up), and their values.
QOS_OVERRIDE_PREFIX = 'qos_overrides.'
QOS_OVERRIDE_VALUES = {'reliability': ('reliable', 'best_effort'),
                       'durability': ('volatile', 'transient_local'),
                       'history': ('keep_last', 'keep_all'), 'depth': None}


def check_qos_override(node: str, key: str, value: Any, source: str) -> Any:
    """One ``qos_overrides.…`` entry, checked; raises naming ``source`` and the key."""
    where = f'{source}: {node}.{key}'
    try:
        topic, entity, policy = key[len(QOS_OVERRIDE_PREFIX):].rsplit('.', 2)
    except ValueError:
        raise ConfigError(f'{where}: expected qos_overrides.<topic>.<publisher|subscription>.'
                          '<policy>') from None
    if not topic.startswith('/') or entity not in ('publisher', 'subscription'):
        raise ConfigError(f'{where}: expected qos_overrides./<topic>.<publisher|subscription>.'
                          '<policy> (a fully qualified topic)')
    if policy not in QOS_OVERRIDE_VALUES:
        raise ConfigError(f'{where}: policy {policy!r} cannot be overridden here (one of '
                          f'{", ".join(QOS_OVERRIDE_VALUES)})')
    choices = QOS_OVERRIDE_VALUES[policy]
    if choices is None:
        if type(value) is not int or value < 1:
            raise ConfigError(f'{where}: a depth is a positive integer, got {value!r}')
    elif value not in choices:
        raise ConfigError(f'{where}: {value!r} is not one of {", ".join(choices)}')
    return value


def validate_node(node: str, values: Mapping[str, Any], source: str,
                  specs: tuple[ParamSpec, ...] | None = None) -> dict[str, Any]:
    """Check ``values`` against the node's specs; fill defaults; raise naming ``source`` and key.

    Unknown keys are errors too: a misspelt ``Kfp`` must not silently leave ``Kpf`` at its default.
    rclpy's QoS overrides (:data:`QOS_OVERRIDE_PREFIX`) are checked and kept.
    """
    specs = NODE_SPECS[node] if specs is None else specs
    known = {s.name: s for s in specs}
    values = _renamed(node, values, source)
    qos = {k: check_qos_override(node, k, v, source) for k, v in values.items()
           if k.startswith(QOS_OVERRIDE_PREFIX)}
    for key in values:
        if key not in known and key not in qos:
            raise ConfigError(f'{source}: {node}.{key}: unknown '
                              f'parameter{did_you_mean(key, known)}'
                              f' (known: {", ".join(sorted(known))})')
    out: dict[str, Any] = {}
    derived = []
    for spec in specs:
        if spec.name not in values and spec.derive is not None:
            derived.append((spec, spec.derive))
            continue
        if spec.name not in values:
            if spec.default is None:
                raise ConfigError(f'{source}: {node}.{spec.name}: missing ({spec.description})')
            # a list default is copied: one node's value must never be another's object
            out[spec.name] = list(spec.default) if isinstance(spec.default, list) else spec.default
            continue
        try:
            out[spec.name] = spec.check(values[spec.name])
        except ValueError as exc:
            raise ConfigError(f'{source}: {node}.{spec.name}: {exc}') from None
    for spec, derive in derived:           # from the values checked above
        value = derive(out)
        out[spec.name] = spec.check(float(value) if spec.kind == 'double' else value)
    _check_combinations(node, out, source)
    out.update(qos)
    return out


def _renamed(node: str, values: Mapping[str, Any], source: str) -> Mapping[str, Any]:
    """``values`` with the old names of :data:`RENAMED` read as the new ones (a warning each)."""
    renamed = {old: new for old, new in RENAMED.get(node, {}).items() if old in values}
    if not renamed:
        return values
    out = dict(values)
    for old, new in renamed.items():
        if new in values:
            raise ConfigError(f'{source}: {node}: both {old!r} and its new name {new!r} are given '
                              f'(keep {new!r})')
        warnings.warn(f'{source}: {node}.{old} is now called {new}; the old name still reads',
                      RenamedParameterWarning, stacklevel=3)
        out[new] = out.pop(old)
    return out


def is_lockstep(plant: Mapping[str, Any]) -> bool:
    """Whether the plant waits for each command (``sim``, or CiA 402 with one SYNC per command)."""
    return plant['backend'] == 'sim' or (plant['backend'] == 'cia402' and plant['can.lockstep'])


#: What a block takes from the plant rather than from its own file: name -> the value, from the
#: plant's validated parameters (and how the plant's side is called in an error message).
FOLLOWS_THE_PLANT: dict[str, tuple[Callable[[Mapping[str, Any]], Any], str]] = {
    'wall_clock': (lambda plant: not is_lockstep(plant), 'backend'),
    'command_token': (lambda plant: plant['command_token'], 'command_token'),
}


def follow_the_plant(node: str, values: Mapping[str, Any], plant: Mapping[str, Any],
                     source: str) -> dict[str, Any]:
    """A block's raw ``values`` with what :data:`FOLLOWS_THE_PLANT` (``wall_clock`` from the
    plant's backend, ``command_token`` from the plant's) when they do not state it; a stated value
    that contradicts the plant's raises, naming both."""
    out = dict(values)
    if node == PLANT:
        return out
    for name, (derive, plant_side) in FOLLOWS_THE_PLANT.items():
        if not any(s.name == name for s in NODE_SPECS[node]):
            continue
        value = derive(plant)
        stated = values.get(name, value)
        if stated != value:
            if name == 'wall_clock':
                runs = 'on the wall clock' if value else 'in lockstep'
                said = f'the plant\'s backend {plant["backend"]!r} runs {runs}'
            else:
                said = f'the plant\'s {plant_side} is {plant[plant_side]!r}'
            raise ConfigError(f'{source}: {node}.{name}: {stated!r}, but {said} (leave {name} '
                              'out: it follows the plant)')
        out[name] = value
    return out


def _check_combinations(node: str, p: Mapping[str, Any], source: str) -> None:
    """Checks that involve more than one parameter."""
    if node == OBSERVER:
        nyquist = math.pi / p['control_period']
        if p['bandwidth'] >= nyquist:
            raise ConfigError(
                f'{source}: {node}.bandwidth: {p["bandwidth"]!r} rad/s must be below the Nyquist '
                f'rate pi/control_period = {nyquist:.6g} rad/s')
    kind = p.get('scenario.excitation.kind', 'none')
    if node == PLANT and kind in ('chirp', 'prbs'):
        nyquist_hz = 0.5 / p['control_period']
        lo, hi = p['scenario.excitation.frequency_low'], p['scenario.excitation.frequency_high']
        if not lo < hi < nyquist_hz:
            raise ConfigError(
                f'{source}: {node}.scenario.excitation: frequency_low {lo!r} Hz < frequency_high '
                f'{hi!r} Hz < Nyquist frequency {nyquist_hz:g} Hz must hold')
    if node == PLANT and p['command_delay_periods'] and not is_lockstep(p):
        raise ConfigError(f'{source}: {node}.command_delay_periods: {p["command_delay_periods"]!r}'
                          f': only a lockstep plant takes a command delay; the {p["backend"]} '
                          'bridge on the wall clock has its own (one period)')
    if node == PLANT and run_steps(p) > MAX_RUN_STEPS:
        raise ConfigError(f'{source}: {node}.scenario.duration: {p["scenario.duration"]!r} s at '
                          f'control_period {p["control_period"]!r} s is {run_steps(p):,} steps, '
                          f'more than a run may take ({MAX_RUN_STEPS:,}: an hour at 10 kHz is '
                          '36,000,000)')
    if node == PLANT and kind != 'none' and \
            p['scenario.excitation.start'] >= p['scenario.duration']:
        raise ConfigError(f'{source}: {node}.scenario.excitation.start: '
                          f'{p["scenario.excitation.start"]!r} s is not before the end of the run '
                          f'({p["scenario.duration"]!r} s)')
    if node == CONTROLLER:
        g1, g2, g3 = p['gamma']
        if 1.0 - 1.0 / (g2 * g3) - 1.0 / (g1 * g2) <= 0.0:
            raise ConfigError(f'{source}: {node}.gamma: {p["gamma"]!r} gives no CDM solution '
                              '(needs 1/(g2*g3) + 1/(g1*g2) < 1)')
