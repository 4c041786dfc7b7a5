"""The workflows the commands run: the design report, one experiment (offline or over DDS,
recorded), the paper reproduced, its sensitivity, and the README figures.

Both paths of :func:`run_config` use the same core objects, so offline and distributed metrics of
one scenario agree to rounding. Progress goes to standard error, one line per event.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..core.claims import bench_tradeoff_claim, design_claims, experiment_claims
from ..core.design import design_summary, optimal_Kpf, speed_controller_design
from ..core.loop import LoopTrace, Trajectory
from ..core.metrics import compare_metrics, run_metrics
from ..core.observer import DISCRETIZATIONS
from ..core.sampled import margins, sampled_stability, sampled_tradeoff
from ..core.sweep import measured_index, parse_values, sweep_table
from ..core.timebase import run_steps
from ..errors import BacklashControlError
from ..params import COMPENSATOR, CONTROLLER, OBSERVER, PLANT, TestbenchConfig
from ..params.scenarios import CASE_NAMES, CASES, at_rate, case_config, get_case
from ..params.specs import is_lockstep
from ..params.wiring import (
    command_delay_periods,
    sampled_loop,
    simulate,
    simulate_trace,
    twin_config,
)
from .recorded import as_on_the_wall_clock, loop_trace, trajectory_from_columns

#: How a scenario runs: offline (the core loop alone) or the nodes over DDS.
MODES = ('offline', 'processes', 'composed')

#: How close a run must come to its lockstep twin's prediction (the aim for fig17 on a 1 kHz
#: drive): relative to the twin's value, or absolute in the metric's unit (overshoot points).
TWIN_TOLERANCES = {'backlash_vib_speed': ('relative', 0.10), 'shaft_vib': ('relative', 0.10),
                   'overshoot_pct': ('absolute', 3.0)}


#: Where the tools say how long work is going: the command line shows it on standard error
#: (:func:`backlash_control.cli.main`), a program that imports the tools decides for itself.
log = logging.getLogger('backlash_control')


def progress(msg: str) -> None:
    """One line of progress (a log record of :data:`log`)."""
    log.info(msg)


def warnings_only(msg: str) -> None:
    """Progress of a run inside a longer job (a sweep): only what went wrong."""
    if msg.startswith(('warning', 'the bag holds', 'error')):
        log.warning(msg)


def design_report(config: TestbenchConfig) -> dict:
    """The design (CDM gains, eqs. 17-19, Kpf* by Z) and the sampled loop at the file's control
    period, observer and command delay (the plant's: ``command_delay_periods`` in lockstep, one
    period on a wall-clock bridge): stable or not with Kpf* and without compensation (Kpf = 0),
    and with Kpf* its margins at the motor-torque input."""
    obs = config.node(OBSERVER)['bandwidth']
    d = design_summary(config.model, config.node(CONTROLLER), observer_bandwidth=obs).as_dict()
    delay = command_delay_periods(config.node(PLANT))
    d['control_period'] = config.control_period
    d['command_delay_periods'] = delay
    for key, Kpf in (('', d['Kpf_opt']), ('_without_compensation', 0.0)):
        loop = sampled_loop(config.node(OBSERVER), config.node(CONTROLLER),
                            {**config.node(COMPENSATOR), 'Kpf': Kpf}, delay)
        s = sampled_stability(loop)
        d[f'sampled_loop_stable{key}'] = s.stable
        d[f'sampled_spectral_radius{key}'] = s.spectral_radius
        d[f'sampled_dominant_hz{key}'] = s.dominant_hz
        if not key:
            m = margins(loop) if s.stable else None
            for name in ('gain_margin_db', 'gain_reduction_margin_db', 'phase_margin_deg',
                         'gain_crossover_hz', 'modulus_margin', 'delay_margin_periods'):
                d[name] = None if m is None else getattr(m, name)
    o = config.node(OBSERVER)
    choice = optimal_Kpf(config.model, grid=51, index=lambda ks: sampled_tradeoff(
        config.model, ks, config.control_period, o['bandwidth'], o['discretization'], delay))
    d['observer_discretization'] = o['discretization']
    d['Kpf_opt_sampled'] = choice.Kpf
    d['Kpf_flat_band_sampled'] = choice.band
    return d


def run_case(name: str, config: TestbenchConfig, mode: str = 'offline',
             bag_dir: Path | None = None, compress: bool = False,
             retunes: Sequence = (), overrides: dict | None = None,
             live=None) -> tuple[Trajectory, dict]:
    """Run one case offline or over DDS (recorded into ``bag_dir`` if given, relayed to the
    live view ``live`` if given).

    ``overrides`` (``{node: {name: value}}``) apply after the case's own settings. Returns the
    trajectory and its report entry (see :func:`run_config`).
    """
    return run_config(name, case_with_overrides(name, config, overrides), mode, bag_dir,
                      compress, retunes, live=live)


def case_with_overrides(name: str, config: TestbenchConfig,
                        overrides: dict | None = None) -> TestbenchConfig:
    """Case ``name`` of ``config``, then ``overrides`` (``{node: {name: value}}``)."""
    cc = case_config(name, config)
    return cc.with_overrides(overrides) if overrides else cc


def twin_report(cc: TestbenchConfig, metrics: dict,
                tolerances: dict = TWIN_TOLERANCES, trace: LoopTrace | None = None) -> dict:
    """What the lockstep twin of ``cc``'s run predicts, simulated offline, and how the run's
    ``metrics`` compare, one row per tolerance; ``within`` is False when any compared metric is
    outside its tolerance. The twin of a wall-clock run whose ``trace`` was recorded is the run
    that happened (:func:`simulate_trace`: each period's command age, each block's skipped
    samples); otherwise :func:`twin_config`'s constant delay."""
    twin = twin_config(cc)
    if trace is not None:
        traj = as_on_the_wall_clock(simulate_trace(twin, trace))
        ages = np.sort(trace.ages[trace.ages >= 0])      # the bridge's quantiles: k-th sorted
        delay: Any = {'recorded': True, 'p50': int(ages[len(ages) // 2]) if len(ages) else None,
                      'max': int(ages[-1]) if len(ages) else None}
    else:
        traj = simulate(twin)
        delay = twin.node(PLANT)['command_delay_periods']
    predicted = run_metrics(traj, twin.node(PLANT))
    rows = compare_metrics(metrics, predicted, tolerances)
    return {'command_delay_periods': delay, 'metrics': predicted, 'comparison': rows,
            'within': all(r['within'] is not False for r in rows)}


#: A run this long says how many steps it takes before it starts (offline: about 3,000 a second).
LONG_RUN_STEPS = 100_000


def run_config(name: str, cc: TestbenchConfig, mode: str = 'offline',
               bag_dir: Path | None = None, compress: bool = False,
               retunes: Sequence = (), quiet: bool = False,
               live=None, keep_logs: bool = False, split=None) -> tuple[Trajectory, dict]:
    """Run one complete configuration ``cc`` offline or over DDS; ``name`` names it in the bag
    and the report. Both paths use the same core objects, so the metrics agree to rounding.

    ``quiet``: report only what went wrong (a run inside a longer job); ``keep_logs``: keep the
    nodes' logs of an unrecorded run (a recorded one keeps them in its bag); ``split``: the
    bag's :class:`~.bag.BagSplit`.
    """
    t0 = time.perf_counter()
    extra: dict[str, Any] = {}
    steps = run_steps(cc.node(PLANT))
    if steps >= LONG_RUN_STEPS and not quiet:
        progress(f'{name} ({mode}): {steps:,} steps of {cc.control_period:g} s')
    if mode == 'offline':
        traj = simulate(cc)
        loop_wall = time.perf_counter() - t0
    else:
        from .launcher import run_recorded
        result = run_recorded(name, cc, composed=(mode == 'composed'), bag_dir=bag_dir,
                              compress=compress, retunes=retunes,
                              progress=warnings_only if quiet else progress, live=live,
                              keep_logs=keep_logs, split=split)
        traj = trajectory_from_columns(result.loop, cc.control_period,
                                       lockstep=is_lockstep(cc.node(PLANT)))
        loop_wall = result.loop_wall_s
        extra = {'executables': result.executables, 'exit_codes': result.exit_codes,
                 'bridge': result.bridge, 'retunes': result.retunes,
                 'parameter_changes': [{k: r[k] for k in ('time', 'node', 'name', 'old', 'new')}
                                       for r in result.retunes if r['successful']]}
        if result.bag:
            extra.update(bag=result.bag, recording=result.recording)
        timing = (result.bridge or {}).get('timing') or {}
        if 'command_age_runs' in timing:      # what the wall-clock run did, for its twin
            traj.info['trace'] = loop_trace(result.loop, timing, cc.control_period)
    wall = time.perf_counter() - t0
    metrics = run_metrics(traj, cc.node(PLANT))
    if not quiet:
        progress(f'{name} ({mode}): {traj.steps} steps in {loop_wall:.2f} s '
                  f'({traj.steps / loop_wall:,.0f} steps/s), {wall:.2f} s in all')
    timing = extra.get('bridge', {}).get('timing')
    # the period figures need two periods at least: a one-period run has only the levers
    timed = bool(timing) and 'achieved_rate_hz' in timing
    if timed and not quiet:
        progress(f'  wall clock: {timing["achieved_rate_hz"]:.1f} Hz achieved (target '
                  f'{1 / timing["period_target_s"]:g} Hz), period p50 '
                  f'{timing["period_p50_s"] * 1e6:.0f} us, jitter p99 '
                  f'{timing["jitter_p99_s"] * 1e6:.0f} us, max {timing["jitter_max_s"] * 1e6:.0f} '
                  f'us, missed deadlines {timing["missed_deadlines"]}')
    if timing and not quiet:
        if 'command_age_p50_periods' in timing:
            progress(f'  command age (periods from a sample to the torque applied for it; a drive '
                     f'and the twin: 1): p50 {timing["command_age_p50_periods"]}, p99 '
                     f'{timing["command_age_p99_periods"]}, max '
                     f'{timing["command_age_max_periods"]}; at 1 in '
                     f'{timing["command_age_one_fraction"] * 100:.1f} % of the periods')
        if 'levers' in timing:
            progress(f'  loop: {levers_text(timing["levers"])}')
    if timed:
        verdict = rate_not_held(timing)
        extra['rate_held'] = not verdict
        if verdict:
            progress(f'warning: {verdict}')
    return traj, {**case_entry(name, cc, mode, traj.steps, metrics),
                  'wall_s': wall, 'loop_wall_s': loop_wall,
                  'steps_per_s': traj.steps / loop_wall, **extra}


def levers_text(levers: dict) -> str:
    """What the bridge's loop ran with (its layout, SCHED_FIFO, its CPU), and what was refused."""
    fifo, cpu = levers.get('sched_fifo_priority', 0), levers.get('loop_cpu', -1)
    refused = levers.get('refused') or {}
    said = [levers.get('layout', '?'),
            f'SCHED_FIFO {fifo}' if fifo and 'sched_fifo' not in refused else
            'ordinary scheduling',
            f'CPU {cpu} alone' if cpu >= 0 and 'loop_cpu' not in refused else 'any CPU']
    return ', '.join(said) + ''.join(f'; {k} refused: {v}' for k, v in refused.items())


#: A wall-clock loop holds its rate when it achieves this share of the target rate and applies
#: the previous sample's command (age 1, what a drive and the twin do) in this share of periods.
RATE_HELD_FRACTION = 0.99


def rate_not_held(timing: dict) -> str:
    """'' when the wall-clock run held its rate (:data:`RATE_HELD_FRACTION`), else what it
    missed, in one sentence."""
    target = 1.0 / timing['period_target_s']
    achieved = timing['achieved_rate_hz']
    age_one = timing.get('command_age_one_fraction')
    missed = []
    if achieved < RATE_HELD_FRACTION * target:
        missed.append(f'achieved {achieved:,.0f} Hz')
    if age_one is not None and age_one < RATE_HELD_FRACTION:
        missed.append(f'age 1 in {age_one * 100:.1f} % of the periods (p50 '
                      f'{timing["command_age_p50_periods"]}, max '
                      f'{timing["command_age_max_periods"]})')
    if not missed:
        return ''
    return (f'the loop did not hold {target:,.0f} Hz: {"; ".join(missed)}. This experiment ran '
            f'with a longer delay than a drive\'s one period; {levers_advice(timing)}')


def levers_advice(timing: dict) -> str:
    """What may hold the rate, naming only the levers not already in force (a lever the system
    refused counts as not in force, and says so)."""
    levers = timing.get('levers') or {}
    refused = levers.get('refused') or {}
    advice = []
    if levers.get('layout') != 'owns the executor':
        advice.append('the layout that owns the period (--composed)')
    if levers.get('loop_cpu', -1) < 0 or 'loop_cpu' in refused:
        advice.append('its loop on a CPU of its own (plant.loop_cpu)')
    if not levers.get('sched_fifo_priority', 0) or 'sched_fifo' in refused:
        advice.append('SCHED_FIFO (plant.rt_priority)')
    period = timing['period_target_s']
    lower = f'a lower rate (--control-period {2 * period:g}: {0.5e-3 / period:g} kHz)'
    if not advice:
        return f'every lever was in force (the owning layout, its CPU, SCHED_FIFO): {lower} ' \
            'may hold it'
    ways = [lower, *advice]
    return ', '.join(ways[:-1]) + ' or ' + ways[-1] + ' may hold it'


def case_entry(name: str, cc: TestbenchConfig, mode: str, steps: int, metrics: dict) -> dict:
    """The report entry of one run (``run --json``, ``report --json``, ``simulate --json``)."""
    design = speed_controller_design(cc.model, cc.node(CONTROLLER))
    gains = design.gains
    Kpf = cc.node(COMPENSATOR)['Kpf']
    return {'scenario': name, 'title': get_case(name).title_at(Kpf) if name in CASE_NAMES
            else name,
            'mode': mode, 'steps': steps, 'Kpf': Kpf,
            'gains': {'Kp': gains.Kp, 'Ki': gains.Ki, 'Kd': gains.Kd,
                      'setpoint_weight': gains.setpoint_weight},
            'gains_source': design.source, 'Kd_adjusted': design.Kd_adjusted,
            'metrics': metrics}


def reproduce(config: TestbenchConfig, mode: str = 'offline',
              bag_root: Path | None = None) -> tuple[dict, dict]:
    """Design plus the five experiments plus the claims; returns (report, trajectories).

    Over DDS each experiment is recorded into a bag under ``bag_root`` (None: not recorded).
    """
    from .bag import default_bag_dir
    d = design_report(config)
    runs, entries = {}, {}
    for case in CASES:
        bag = None if bag_root is None or mode == 'offline' else default_bag_dir(case.name,
                                                                                  bag_root)
        runs[case.name], entries[case.name] = run_case(case.name, config, mode, bag)
    metrics = {n: e['metrics'] for n, e in entries.items()}
    sweep = bench_tradeoff(config)
    claims = design_claims(d) + experiment_claims(metrics) + [bench_tradeoff_claim(sweep, d)]
    report = {'design': d, 'scenarios': entries, 'bench_tradeoff': sweep,
              'claims': [c.as_dict() for c in claims],
              'reproduced': sum(c.reproduced for c in claims), 'claims_total': len(claims)}
    return report, runs


#: The Kpf grid of the measured Fig. 9 (0 .. 1).
BENCH_TRADEOFF_STEP = 0.05


def bench_tradeoff(config: TestbenchConfig, step: float = BENCH_TRADEOFF_STEP) -> dict:
    """A Kpf sweep of Fig. 16 (offline: the lockstep bench to rounding), its metrics and the
    measured index, for the measured Fig. 9.

    The runs are one batch (:func:`~backlash_control.params.population.run_population`: each
    Kpf a column of the compiled loop, equal to the run made alone to rounding); a run that
    diverges has no metrics (None in the table)."""
    from ..params.population import run_population  # numba: only where a batch runs
    values = parse_values(f'0:1:{step!r}')
    cc = case_config('fig16', config)
    rows = run_population(cc, [cc.node(PLANT)], values)[0]
    table = sweep_table(values, [{'metrics': row or {}} for row in rows])
    table['measured_index'] = measured_index(table)
    return table


#: Fig. 7 measured is compared with the design from this multiple of the two-inertia resonance up:
#: below it the bench's shaft, which the designed E leaves out (Ts = 0), shapes the response.
E_COMPARE_FROM_OMEGA_R = 2.0


def measured_E(traj: Trajectory, cc: TestbenchConfig, source: str = '') -> dict:
    """Fig. 7 on the bench from one recorded chirp run: E measured and designed (ideal observer,
    and with the run's observer bandwidth), and how far apart they are above
    :data:`E_COMPARE_FROM_OMEGA_R` x wr (dB, per bin: median, 95th percentile, max)."""
    from ..core.compensator import ideal_gear_torque_ratio
    from ..core.design import E_response, EF_response_observer
    from ..core.excitation import Excitation
    from ..core.identification import compensated_E, contact_loss
    m = cc.model
    Kpf = cc.node(COMPENSATOR)['Kpf']
    exc = Excitation.from_params(cc.node(PLANT))
    f, E = compensated_E(traj, exc, Kpf, ideal_gear_torque_ratio(m.J_motor, m.J_gear), m.J_1,
                         source)
    w = 2 * np.pi * f
    ideal = E_response(m, Kpf, w)
    observer = EF_response_observer(m, Kpf, w, cc.node(OBSERVER)['bandwidth'])[0]
    lo = E_COMPARE_FROM_OMEGA_R * m.omega_r / (2 * np.pi)
    dev = np.abs(20 * np.log10(np.abs(E[f >= lo]) / np.abs(observer[f >= lo])))
    return {'source': source, 'Kpf': Kpf, 'frequency_hz': f, 'E': E, 'E_design': ideal,
            'E_design_observer': observer, 'compare_from_hz': lo,
            'contact_loss_fraction': contact_loss(traj, exc),
            'deviation_db': {'median': float(np.median(dev)), 'p95': float(np.percentile(dev, 95)),
                             'max': float(np.max(dev))} if dev.size else None,
            'median_E_db': float(np.median(20 * np.log10(np.abs(E[f >= lo])))) if dev.size
            else None}


def _everywhere(name: str, value) -> dict[str, dict[str, Any]]:
    return {n: {name: value} for n in (PLANT, OBSERVER, CONTROLLER, COMPENSATOR)}


#: A typical industrial bench: 17-bit encoders on motor and load (speed from count differences),
#: a current loop of 0.5 kHz bandwidth, Coulomb friction of 2 % of the torque limit on each side.
INDUSTRIAL_ENCODERS = {'sensor.encoder_counts_motor': 2 ** 17,
                       'sensor.encoder_counts_load': 2 ** 17}
INDUSTRIAL_CURRENT_LOOP = {'current_loop_bandwidth': 2 * np.pi * 500.0}
INDUSTRIAL_FRICTION = 0.02


def industrial_friction(config: TestbenchConfig) -> dict[str, float]:
    limit = config.plant_model.torque_limit
    return {'friction.coulomb_motor': INDUSTRIAL_FRICTION * limit,
            'friction.coulomb_load': INDUSTRIAL_FRICTION * limit}


#: What the sensitivity sweep varies: (label, overrides for a configuration).
SENSITIVITY: tuple[tuple[str, Callable[[TestbenchConfig], dict]], ...] = (
    ('as configured', lambda c: {}),
    ('observer: the other form', lambda c: {OBSERVER: {'discretization': next(
        f for f in DISCRETIZATIONS if f != c.node(OBSERVER)['discretization'])}}),
    ('observer g / 2', lambda c: {OBSERVER: {'bandwidth': c.node(OBSERVER)['bandwidth'] / 2}}),
    ('observer g x 2', lambda c: {OBSERVER: {'bandwidth': c.node(OBSERVER)['bandwidth'] * 2}}),
    ('Tc x 2', lambda c: _everywhere('control_period', c.control_period * 2)),
    ('Tc / 2', lambda c: _everywhere('control_period', c.control_period / 2)),
    ('mesh damping cg / 2', lambda c: _everywhere('model.c_gear', c.model.c_gear / 2)),
    # A real bench (core/imperfections.py): each imperfection alone, then all of them together.
    ('encoders 2^17 counts/rev', lambda c: {PLANT: INDUSTRIAL_ENCODERS}),
    ('current loop 0.5 kHz', lambda c: {PLANT: INDUSTRIAL_CURRENT_LOOP}),
    ('Coulomb friction 2 % of the limit', lambda c: {PLANT: industrial_friction(c)}),
    ('industrial bench (all three)', lambda c: {PLANT: {
        **INDUSTRIAL_ENCODERS, **INDUSTRIAL_CURRENT_LOOP, **industrial_friction(c)}}),
)


def sensitivity(config: TestbenchConfig) -> list[dict]:
    """The paper's claims under variations of sampling, observer and mesh (offline)."""
    rows: list[dict[str, Any]] = []
    designs: dict[str, dict] = {}     # a variation of the bench alone keeps the design
    for label, overrides in SENSITIVITY:
        try:
            cfg = config.with_overrides(overrides(config))
        except BacklashControlError as exc:
            rows.append({'variation': label, 'error': str(exc)})
            continue
        # what design_report reads: the three controller nodes and the plant's command delay
        key = repr([sorted(cfg.node(n).items()) for n in (OBSERVER, CONTROLLER, COMPENSATOR)]
                   + [command_delay_periods(cfg.node(PLANT))])
        if key not in designs:
            designs[key] = design_report(cfg)
        d = designs[key]
        metrics = {c.name: run_config(c.name, case_config(c.name, cfg), quiet=True)[1]['metrics']
                   for c in CASES}
        claims = (design_claims(d) + experiment_claims(metrics)
                  + [bench_tradeoff_claim(bench_tradeoff(cfg), d)])
        rows.append({'variation': label, 'Kpf_opt': d['Kpf_opt'],
                     'reproduced': sum(c.reproduced for c in claims), 'total': len(claims),
                     'not_reproduced': [c.id for c in claims if not c.reproduced]})
        progress(f'sensitivity: {label}: {rows[-1]["reproduced"]} of {len(claims)} claims')
    return rows


#: The rates ``design --rates`` compares (s): 10, 5, 2, 1 and 0.5 kHz.
RATE_TABLE_PERIODS = (1e-4, 2e-4, 5e-4, 1e-3, 2e-3)
#: The compensator still suppresses backlash vibration at a rate when Fig. 16 (Kpf*) shows at
#: most this fraction of Fig. 15's (Kpf = 0) backlash_vib_speed at that rate.
SUPPRESSION_RATIO = 0.5


def rate_table(config: TestbenchConfig, periods=RATE_TABLE_PERIODS, delays=(0, 1)) -> list[dict]:
    """At each control period and command delay: the sampled loop with Kpf* (stable, margins),
    Kpf* of the sampled motor-gear part, and Figs. 15 and 16 simulated there (offline), with the
    verdict whether the compensator still suppresses backlash vibration."""
    rows = []
    for period in periods:
        for delay in delays:
            cfg = at_rate(config, period, delay)
            d = design_report(cfg)
            vib = {name: run_config(name, case_config(name, cfg), quiet=True)[1]['metrics']
                   for name in ('fig15', 'fig16')}
            b15, b16 = (vib[n]['backlash_vib_speed'] for n in ('fig15', 'fig16'))
            rows.append({
                'control_period': period, 'command_delay_periods': delay,
                'observer_bandwidth': cfg.node(OBSERVER)['bandwidth'],
                'sampled_loop_stable': d['sampled_loop_stable'],
                'sampled_spectral_radius': d['sampled_spectral_radius'],
                'gain_margin_db': d['gain_margin_db'], 'phase_margin_deg': d['phase_margin_deg'],
                'Kpf_opt_sampled': d['Kpf_opt_sampled'],
                'backlash_vib_speed_fig15': b15, 'backlash_vib_speed_fig16': b16,
                'overshoot_pct_fig16': vib['fig16']['overshoot_pct'],
                'suppresses': bool(b16 <= SUPPRESSION_RATIO * b15)})
            progress(f'rates: Tc = {period:g} s, delay {delay}: '
                     f'{"suppresses" if rows[-1]["suppresses"] else "does NOT suppress"}')
    return rows


def write_figures(config: TestbenchConfig, report: dict, runs: dict, folder) -> None:
    """The README's images: Figs. 7-10, Fig. 9 alone, and one image per experiment."""
    from .plots import plot_design, plot_responses, plot_sweep, plot_tradeoff_only
    folder = Path(folder)
    d = report['design']
    written = [plot_design(config.model, d['Kpf_opt'], d['Kpf_flat_band'], folder / 'design.png'),
               plot_tradeoff_only(config.model, d['Kpf_opt'], d['Kpf_flat_band'],
                                  folder / 'fig09.png'),
               # the measured Fig. 9 (the claim checks it): the Kpf sweep of Fig. 16 over Z
               plot_sweep(report['bench_tradeoff'], COMPENSATOR + '.Kpf',
                          folder / 'fig09_measured.png', config.model, d['Kpf_opt'])]
    for name, traj in runs.items():
        written.append(plot_responses({name: traj}, {name: report['scenarios'][name]['title']},
                                      folder / f'{name}.png', config.plant_model.torque_limit))
    for p in written:
        progress(f'wrote {p}')
