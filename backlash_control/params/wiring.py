"""The blocks built from validated parameters: the same objects offline and inside the nodes.

``build_*`` turn one node's validated parameters into its core block, ``retune_*`` hand a validated
live change to a running block (between steps), and :func:`simulate` runs a whole configuration
offline with the loop of :mod:`backlash_control.core.loop`.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any, Mapping

from ..core.compensator import GearTorqueCompensator, ideal_gear_torque_ratio
from ..core.design import ControllerDesign, check_stable, speed_controller_design
from ..core.imperfections import CIA402_RESOLUTION, DriveResolution, Friction, Sensors
from ..core.inputs import InputBounds
from ..core.loop import LoopTrace, ScenarioSignals, Trajectory, run_loop, run_trace
from ..core.model import PlantModel
from ..core.observer import GearTorqueObserver
from ..core.pid import TwoDofPid
from ..core.plant import ThreeInertiaPlant
from ..core.sampled import SampledLoop, SampledStability, check_sampled_stable, sampled_stability
from .config import TestbenchConfig
from .specs import COMPENSATOR, CONTROLLER, OBSERVER, PLANT, is_lockstep


def build_plant(p: Mapping[str, Any]) -> ThreeInertiaPlant:
    """The simulated bench from validated ``plant`` parameters."""
    return ThreeInertiaPlant(PlantModel.from_params(p), substeps=p['substeps'],
                             rigid_gear=p['rigid_gear'], bounds=InputBounds.from_params(p),
                             friction=Friction.from_params(p),
                             current_loop_bandwidth=p['current_loop_bandwidth'],
                             sensors=Sensors.from_params(p),
                             resolution=DriveResolution.from_params(p))


def build_observer(p: Mapping[str, Any]) -> GearTorqueObserver:
    """The gear torque observer from validated ``gear_torque_observer`` parameters."""
    return GearTorqueObserver(p['model.J_motor'], p['bandwidth'], p['control_period'],
                              p['discretization'], InputBounds.from_params(p))


def build_controller(p: Mapping[str, Any]) -> tuple[TwoDofPid, ControllerDesign]:
    """The PID (and how its gains were chosen) from validated ``speed_controller`` parameters."""
    design = speed_controller_design(PlantModel.from_params(p), p)
    pid = TwoDofPid(design.gains, p['control_period'], p['torque_reference_limit'],
                    p['derivative_filter'], InputBounds.from_params(p))
    return pid, design


def build_compensator(p: Mapping[str, Any]) -> GearTorqueCompensator:
    """The compensator from validated ``gear_torque_compensator`` parameters (Kb from the
    model)."""
    return GearTorqueCompensator(p['Kpf'], ideal_gear_torque_ratio(p['model.J_motor'],
                                                                   p['model.J_gear']),
                                 InputBounds.from_params(p))


# Live retuning: how validated new parameters reach a running block (applied between steps).
def retune_observer(observer: GearTorqueObserver, p: Mapping[str, Any]) -> None:
    observer.set_bandwidth(p['bandwidth'])


def retune_controller(pid: TwoDofPid, p: Mapping[str, Any]) -> None:
    pid.set_gains(speed_controller_design(PlantModel.from_params(p), p).gains)
    pid.torque_limit = p['torque_reference_limit']
    pid.derivative_filter = p['derivative_filter']


def retune_compensator(compensator: GearTorqueCompensator, p: Mapping[str, Any]) -> None:
    compensator.set_Kpf(p['Kpf'])


def command_delay_periods(plant: Mapping[str, Any]) -> int:
    """Periods from the sample a command is computed from to the period it is applied in: the
    plant's ``command_delay_periods`` in lockstep, 1 on the wall clock (the bridge applies the
    latest command from its next period on)."""
    return plant['command_delay_periods'] if is_lockstep(plant) else 1


def twin_config(config: TestbenchConfig) -> TestbenchConfig:
    """The lockstep twin of ``config``'s run: the simulated bench (``sim``) with the run's delay
    from a sample to the period its command is applied in (:func:`command_delay_periods`: one
    period for a wall-clock bridge) and, for a CiA 402 run, the drive's resolution
    (:data:`~backlash_control.core.imperfections.CIA402_RESOLUTION`: without it the twin's shaft
    vibration at 1 kHz is 7-8 % off the run's). A lockstep ``sim`` run is its own twin."""
    plant = config.node(PLANT)
    twin: dict[str, Any] = {'backend': 'sim',
                            'command_delay_periods': command_delay_periods(plant)}
    if plant['backend'] == 'cia402':
        twin.update({'drive.torque_steps': CIA402_RESOLUTION.torque_steps,
                     'drive.counts_per_rev': CIA402_RESOLUTION.counts_per_rev})
    return config.with_overrides({PLANT: twin})


def sampled_loop(observer: Mapping[str, Any], controller: Mapping[str, Any],
                 compensator: Mapping[str, Any], command_delay_periods: int = 0) -> SampledLoop:
    """The sampled loop of three nodes' validated parameters (the controller's model and
    period)."""
    model = PlantModel.from_params(controller)
    return SampledLoop(model, speed_controller_design(model, controller).gains,
                       controller['control_period'], compensator['Kpf'], observer['bandwidth'],
                       observer['discretization'], controller['derivative_filter'],
                       command_delay_periods)


def loop_mismatch(plant: Mapping[str, Any], blocks: Mapping[str, Mapping[str, Any]]) -> str | None:
    """Why four nodes started from different files cannot run one loop, in one line, or None:
    a block whose control period is not the plant's (each would step on its own grid), or blocks
    that disagree on the design model (the observer's nominal inertia, the PID's design and the
    compensator's Kpf* from different benches). The plant's own model may differ on purpose (a
    simulated mismatch between the bench and the design)."""
    for name, p in blocks.items():
        if p['control_period'] != plant['control_period']:
            return (f'{name}.control_period is {p["control_period"]:g} s, the plant\'s '
                    f'{plant["control_period"]:g} s: every node of the loop runs at one period '
                    '(start them from the same parameter files)')
    names = list(blocks)
    for first, other in zip(names, names[1:]):
        differ = sorted(k for k in blocks[first] if k.startswith('model.')
                        and blocks[first][k] != blocks[other].get(k))
        if differ:
            k = differ[0]
            return (f'{first}.{k} is {blocks[first][k]!r}, {other}.{k} {blocks[other].get(k)!r}: '
                    'the blocks are designed from one model (start them from the same '
                    'parameter files)')
    return None


def check_start(plant: Mapping[str, Any], observer: Mapping[str, Any],
                controller: Mapping[str, Any], compensator: Mapping[str, Any],
                delay_periods: int | None = None, advice: bool = True) -> str | None:
    """Whether a run may start with these four nodes' validated parameters: ``None`` if its
    sampled loop is stable (the bench in contact, or rigid where the plant's gear is) or the
    plant allows an unstable start (``allow_unstable_start``); else the refusal, in one line.
    ``delay_periods``: the command delay measured (a wall-clock preflight), instead of the one the
    bridge's design gives (:func:`command_delay_periods`). ``advice``: end the refusal with how to
    run it on purpose (not where the run goes on regardless: a preflight's warning)."""
    delay = command_delay_periods(plant) if delay_periods is None else delay_periods
    loop = sampled_loop(observer, controller, compensator, delay)
    stability = sampled_stability(replace(loop, rigid=plant['rigid_gear']))
    if stability.stable or plant['allow_unstable_start']:
        return None
    return (f'the loop as configured is unstable (Kpf = {compensator["Kpf"]:.6g}, Kd = '
            f'{loop.gains.Kd:.6g} N*m*s^2/rad: spectral radius {stability.spectral_radius:.6g} '
            f'>= 1 at {stability.dominant_hz:.4g} Hz)'
            + ('; set plant.allow_unstable_start: true to run it on purpose' if advice else ''))


def loop_refusal(plant: Mapping[str, Any], blocks: Mapping[str, Mapping[str, Any]]) -> str | None:
    """Why the plant must not start a loop with these blocks (``blocks``: each block's validated
    parameters, by node name): :func:`loop_mismatch`, then :func:`check_start`; None if it may.
    The one start check, of a configuration offline and of the live blocks at ``~/start``."""
    return loop_mismatch(plant, blocks) or check_start(plant, blocks[OBSERVER], blocks[CONTROLLER],
                                                       blocks[COMPENSATOR])


def start_refusal(config: TestbenchConfig) -> str | None:
    """:func:`loop_refusal` of a whole configuration."""
    return loop_refusal(config.node(PLANT),
                        {n: config.node(n) for n in (OBSERVER, CONTROLLER, COMPENSATOR)})


def check_loop_change(node: str, p: Mapping[str, Any], loop: Mapping[str, Mapping[str, Any]],
                      command_delay_periods: int = 0) -> SampledStability:
    """A live change ``p`` of ``node`` must leave the loop stable, the other nodes at their current
    parameters ``loop`` (node name -> validated parameters): for the controller eq. (18) and the
    continuous Hurwitz test first (their reasons name the paper's equations), then for every node
    the sampled loop (:mod:`backlash_control.core.sampled`)."""
    current = {**loop, node: p}
    if node == CONTROLLER:
        model = PlantModel.from_params(p)
        check_stable(model, speed_controller_design(model, p).gains)
    return check_sampled_stable(sampled_loop(current[OBSERVER], current[CONTROLLER],
                                             current[COMPENSATOR], command_delay_periods))


def simulate_trace(config: TestbenchConfig, trace: LoopTrace) -> Trajectory:
    """The wall-clock run ``trace`` recorded, replayed offline in lockstep with the configuration's
    four nodes' parameters (:func:`~backlash_control.core.loop.run_trace`): the twin of the run
    that happened, each period's delay and each block's skipped samples as they were."""
    plant = config.node(PLANT)
    pid, _ = build_controller(config.node(CONTROLLER))
    return run_trace(build_plant(plant), build_observer(config.node(OBSERVER)), pid,
                     build_compensator(config.node(COMPENSATOR)),
                     ScenarioSignals.from_params(plant), trace, plant['model.torque_limit'])


def simulate(config: TestbenchConfig, progress=None) -> Trajectory:
    """Run one scenario offline with the configuration's four nodes' parameters."""
    plant = build_plant(config.node(PLANT))
    compensator = build_compensator(config.node(COMPENSATOR))
    pid, design = build_controller(config.node(CONTROLLER))
    traj = run_loop(plant, build_observer(config.node(OBSERVER)), pid, compensator,
                    ScenarioSignals.from_params(config.node(PLANT)), progress,
                    config.node(PLANT)['command_delay_periods'])
    traj.info = {'gains': {'Kp': design.gains.Kp, 'Ki': design.gains.Ki, 'Kd': design.gains.Kd,
                           'setpoint_weight': design.gains.setpoint_weight},
                 'Kpf': compensator.Kpf, 'rigid_gear': plant.rigid_gear}
    return traj
