"""``backlash-testbench``: design, simulate and reproduce the paper's experiments.

Every subcommand reads the parameter file (``--params``, default ``config/testbench.yaml``), prints a
readable summary, or one JSON object with ``--json``, and exits non-zero with a one-line reason on bad
input.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from . import __version__, interrupts
from .claims import design_claims, experiment_claims
from .design import design_summary, speed_controller_design
from .errors import BacklashControlError, ConfigError
from .metrics import METRIC_KEYS, run_metrics
from .params import (COMPENSATOR, CONTROLLER, OBSERVER, PLANT, TestbenchConfig, load_config,
                     parse_setting)
from .scenarios import CASE_NAMES, CASES, case_config, get_case
from .testbench import Trajectory, simulate, trajectory_from_topics


def jsonable(value: Any) -> Any:
    """Plain JSON values: non-finite floats become null, tuples lists, numpy scalars Python."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, 'tolist'):
        return jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def print_json(obj: Any) -> None:
    print(json.dumps(jsonable(obj), indent=2, allow_nan=False))


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _warnings_only(msg: str) -> None:
    """Progress of a run inside a longer job (a sweep): only what went wrong."""
    if msg.startswith(('warning', 'the bag holds', 'error')):
        _progress(msg)


# --------------------------------------------------------------------------- design
def _design(config: TestbenchConfig) -> dict:
    obs = config.node(OBSERVER)['bandwidth']
    return design_summary(config.model, config.node(CONTROLLER), observer_bandwidth=obs)


def _print_design(d: dict) -> None:
    print('CDM PID on the two-inertia model (gamma = %s)' % ', '.join(f'{g:g}' for g in d['gamma']))
    print(f'  Kp = {d["Kp"]:.6g} N*m*s/rad   Ki = {d["Ki"]:.6g} N*m/rad   '
          f'Kd (CDM) = {d["Kd_cdm"]:.6g} N*m*s^2/rad')
    print(f'  tau = Kp/Ki = {d["tau"] * 1e3:.4g} ms   wr = {d["omega_r"]:.5g} rad/s   '
          f'wa = {d["omega_a"]:.5g} rad/s')
    print(f'  gamma recomputed from the gains: {", ".join(f"{g:.4g}" for g in d["gamma_check"])}')
    verdict = 'holds: the three-inertia loop is unstable' if d['eq17_unstable'] else 'does not hold'
    print(f'Eq. (17) Kd < -Jm = {d["Kd_limit_eq18"]:.6g}: {verdict} '
          f'(Hurwitz with CDM Kd: {"stable" if d["three_inertia_stable_cdm"] else "unstable"})')
    if d['Kd_adjusted']:
        print(f'  Eq. (19) adjusted Kd = {d["Kd"]:.6g} N*m*s^2/rad (Kp, Ki, tau kept); '
              f'Hurwitz: {"stable" if d["three_inertia_stable_adjusted"] else "unstable"}')
    else:
        print(f'  Kd kept at {d["Kd"]:.6g}')
    lo, hi = d['Kpf_flat_band']
    print(f'Kpf* = {d["Kpf_opt"]:.4f} (ideal observer; Z = {d["Z_min"]:.5g}; '
          f'Z within {d["Kpf_flat_tolerance"] * 100:g} % of its minimum for Kpf in [{lo:.3f}, {hi:.3f}])')
    if 'Kpf_opt_observer' in d:
        lo, hi = d['Kpf_flat_band_observer']
        print(f'Kpf* = {d["Kpf_opt_observer"]:.4f} with the observer bandwidth '
              f'{d["observer_bandwidth"]:g} rad/s (flat band [{lo:.3f}, {hi:.3f}])')


def cmd_design(args) -> int:
    config = load_config(args.params)
    d = _design(config)
    if args.plot:
        from .plots import plot_design
        _progress(f'wrote {plot_design(config.model, d["Kpf_opt"], d["Kpf_flat_band"], args.plot)}')
    if args.json:
        print_json(d)
    else:
        _print_design(d)
    return 0


# --------------------------------------------------------------------------- simulate
MODES = ('offline', 'processes', 'composed')


def run_case(name: str, config: TestbenchConfig, mode: str = 'offline',
             bag_dir: Path | None = None, compress: bool = False,
             retunes: Sequence = (), overrides: dict | None = None) -> tuple[Trajectory, dict]:
    """Run one case offline or over DDS (recorded into ``bag_dir`` if given).

    ``overrides`` (``{node: {name: value}}``) apply after the case's own settings. Returns the
    trajectory and its report entry (see :func:`run_config`).
    """
    cc = case_config(name, config)
    if overrides:
        cc = cc.with_overrides(overrides)
    return run_config(name, cc, mode, bag_dir, compress, retunes)


def run_config(name: str, cc: TestbenchConfig, mode: str = 'offline',
               bag_dir: Path | None = None, compress: bool = False,
               retunes: Sequence = (), quiet: bool = False) -> tuple[Trajectory, dict]:
    """Run one complete configuration ``cc`` offline or over DDS; ``name`` names it in the bag
    and the report. Both paths use the same core objects, so the metrics agree to rounding.

    ``quiet``: report only what went wrong (a run inside a longer job).
    """
    t0 = time.perf_counter()
    extra: dict[str, Any] = {}
    if mode == 'offline':
        traj = simulate(cc)
        loop_wall = time.perf_counter() - t0
    else:
        from .launcher import run_recorded
        result = run_recorded(name, cc, composed=(mode == 'composed'), bag_dir=bag_dir,
                              compress=compress, retunes=retunes,
                              progress=_warnings_only if quiet else _progress)
        traj = trajectory_from_topics(result.topics, cc.control_period,
                                      lockstep=cc.node(PLANT)['backend'] == 'sim')
        loop_wall = result.loop_wall_s
        extra = {'executables': result.executables, 'exit_codes': result.exit_codes,
                 'bridge': result.bridge, 'retunes': result.retunes,
                 'parameter_changes': [{k: r[k] for k in ('time', 'node', 'name', 'old', 'new')}
                                       for r in result.retunes if r['successful']]}
        if result.bag:
            extra.update(bag=result.bag, recording=result.recording)
    wall = time.perf_counter() - t0
    metrics = run_metrics(traj, cc.node(PLANT))
    if not quiet:
        _progress(f'{name} ({mode}): {traj.steps} steps in {loop_wall:.2f} s '
                  f'({traj.steps / loop_wall:,.0f} steps/s), {wall:.2f} s in all')
    timing = extra.get('bridge', {}).get('timing')
    if timing and not quiet:
        _progress(f'  wall clock: {timing["achieved_rate_hz"]:.1f} Hz achieved (target '
                  f'{1 / timing["period_target_s"]:g} Hz), period p50 '
                  f'{timing["period_p50_s"] * 1e6:.0f} us, jitter p99 '
                  f'{timing["jitter_p99_s"] * 1e6:.0f} us, max {timing["jitter_max_s"] * 1e6:.0f} '
                  f'us, missed deadlines {timing["missed_deadlines"]}')
    return traj, {**case_entry(name, cc, mode, traj.steps, metrics),
                  'wall_s': wall, 'loop_wall_s': loop_wall,
                  'steps_per_s': traj.steps / loop_wall, **extra}


def case_entry(name: str, cc: TestbenchConfig, mode: str, steps: int, metrics: dict) -> dict:
    """The report entry of one run (``run --json``, ``report --json``, ``simulate --json``)."""
    gains = speed_controller_design(cc.model, cc.node(CONTROLLER)).gains
    return {'scenario': name, 'title': get_case(name).title if name in CASE_NAMES else name,
            'mode': mode, 'steps': steps, 'Kpf': cc.node(COMPENSATOR)['Kpf'],
            'gains': {'Kp': gains.Kp, 'Ki': gains.Ki, 'Kd': gains.Kd,
                      'setpoint_weight': gains.setpoint_weight},
            'metrics': metrics}


def _names(scenario: str) -> list[str]:
    return list(CASE_NAMES) if scenario == 'all' else [get_case(scenario).name]


def _print_metrics_table(entries: Sequence[dict]) -> None:
    names = [e['scenario'] for e in entries]
    print(f'{"metric":<22}' + ''.join(f'{n:>12}' for n in names))
    for key in METRIC_KEYS:
        cells = []
        for e in entries:
            v = e['metrics'][key]
            cells.append(f'{"-":>12}' if v is None else f'{v:>12.4g}')
        print(f'{key:<22}' + ''.join(cells))
    print(f'{"Kpf":<22}' + ''.join(f'{e["Kpf"]:>12.4g}' for e in entries))
    print(f'{"Kd":<22}' + ''.join(f'{e["gains"]["Kd"]:>12.4g}' for e in entries))


def _plot_runs(runs: dict, config: TestbenchConfig, path) -> None:
    from .plots import plot_responses
    titles = {n: get_case(n).title for n in runs}
    _progress(f'wrote {plot_responses(runs, titles, path, config.plant_model.torque_limit)}')


def cmd_simulate(args) -> int:
    config = load_config(args.params)
    runs, entries = {}, []
    for name in _names(args.scenario):
        runs[name], entry = run_case(name, config)
        entries.append(entry)
    if args.plot:
        _plot_runs(runs, config, args.plot)
    if args.json:
        print_json({'scenarios': {e['scenario']: e for e in entries}})
    else:
        _print_metrics_table(entries)
    return 0


# --------------------------------------------------------------------------- reproduce
def reproduce(config: TestbenchConfig, mode: str = 'offline',
              bag_root: Path | None = None) -> tuple[dict, dict]:
    """Design plus the five experiments plus the claims; returns (report, trajectories).

    Over DDS each experiment is recorded into a bag under ``bag_root`` (None: not recorded).
    """
    from .bag import default_bag_dir
    d = _design(config)
    runs, entries = {}, {}
    for case in CASES:
        bag = None if bag_root is None or mode == 'offline' else default_bag_dir(case.name,
                                                                                  bag_root)
        runs[case.name], entries[case.name] = run_case(case.name, config, mode, bag)
    metrics = {n: e['metrics'] for n, e in entries.items()}
    claims = design_claims(d) + experiment_claims(metrics)
    report = {'design': d, 'scenarios': entries, 'claims': [c.as_dict() for c in claims],
              'reproduced': sum(c.reproduced for c in claims), 'claims_total': len(claims)}
    return report, runs


def _everywhere(name: str, value) -> dict[str, dict[str, Any]]:
    return {n: {name: value} for n in (PLANT, OBSERVER, CONTROLLER, COMPENSATOR)}


#: What the sensitivity sweep varies: (label, overrides for a configuration).
SENSITIVITY = (
    ('as configured', lambda c: {}),
    ('observer momentum form', lambda c: {OBSERVER: {'discretization': 'momentum'}}),
    ('observer g / 2', lambda c: {OBSERVER: {'bandwidth': c.node(OBSERVER)['bandwidth'] / 2}}),
    ('observer g x 2', lambda c: {OBSERVER: {'bandwidth': c.node(OBSERVER)['bandwidth'] * 2}}),
    ('Tc x 2', lambda c: _everywhere('control_period', c.control_period * 2)),
    ('Tc / 2', lambda c: _everywhere('control_period', c.control_period / 2)),
    ('mesh damping cg / 2', lambda c: _everywhere('model.c_gear', c.model.c_gear / 2)),
)


def sensitivity(config: TestbenchConfig) -> list[dict]:
    """The paper's claims under variations of sampling, observer and mesh (offline)."""
    rows = []
    for label, overrides in SENSITIVITY:
        try:
            cfg = config.with_overrides(overrides(config))
        except BacklashControlError as exc:
            rows.append({'variation': label, 'error': str(exc)})
            continue
        d = _design(cfg)
        metrics = {c.name: run_config(c.name, case_config(c.name, cfg), quiet=True)[1]['metrics']
                   for c in CASES}
        claims = design_claims(d) + experiment_claims(metrics)
        rows.append({'variation': label, 'Kpf_opt': d['Kpf_opt'],
                     'reproduced': sum(c.reproduced for c in claims), 'total': len(claims),
                     'not_reproduced': [c.id for c in claims if not c.reproduced]})
        _progress(f'sensitivity: {label}: {rows[-1]["reproduced"]} of {len(claims)} claims')
    return rows


def write_figures(config: TestbenchConfig, report: dict, runs: dict, folder) -> None:
    """The README's images: Figs. 7-10, Fig. 9 alone, and one image per experiment."""
    from .plots import plot_design, plot_responses, plot_tradeoff_only
    folder = Path(folder)
    d = report['design']
    written = [plot_design(config.model, d['Kpf_opt'], d['Kpf_flat_band'], folder / 'design.png'),
               plot_tradeoff_only(config.model, d['Kpf_opt'], d['Kpf_flat_band'],
                                  folder / 'fig09.png')]
    for name, traj in runs.items():
        written.append(plot_responses({name: traj}, {name: get_case(name).title},
                                      folder / f'{name}.png', config.plant_model.torque_limit))
    for p in written:
        _progress(f'wrote {p}')


def cmd_reproduce(args) -> int:
    config = load_config(args.params)
    report, runs = reproduce(config, args.mode, None if args.no_record else Path(args.bag_root))
    if args.sensitivity:
        report['sensitivity'] = sensitivity(config)
    if args.plot:
        _plot_runs(runs, config, args.plot)
    if args.figures:
        write_figures(config, report, runs, args.figures)
    if args.json:
        print_json(report)
        return 0
    _print_design(report['design'])
    print()
    _print_metrics_table(list(report['scenarios'].values()))
    print()
    for c in report['claims']:
        mark = 'REPRODUCED    ' if c['reproduced'] else 'NOT REPRODUCED'
        nums = ', '.join(f'{k}={v}' for k, v in c['numbers'].items() if k != 'polynomial')
        print(f'[{mark}] {c["source"]}: {c["statement"]}\n      check: {c["criterion"]}; {nums}')
    print(f'\n{report["reproduced"]} of {report["claims_total"]} claims reproduced')
    for row in report.get('sensitivity', []):
        if 'error' in row:
            print(f'  {row["variation"]:<30} not run: {row["error"]}')
        else:
            print(f'  {row["variation"]:<30} Kpf* {row["Kpf_opt"]:.3f}  {row["reproduced"]:>2} of '
                  f'{row["total"]} reproduced; not: {", ".join(row["not_reproduced"]) or "-"}')
    return 0


# --------------------------------------------------------------------------- run (ROS 2 nodes)
def cmd_run(args) -> int:
    from .bag import default_bag_dir
    from .launcher import Retune
    retunes = [Retune.parse(text) for text in args.retune]
    config = load_config(args.params)
    name = get_case(args.scenario).name
    mode = 'composed' if args.composed else 'processes'
    bag_dir = None if args.no_record else Path(args.bag_dir or default_bag_dir(name))
    _progress(f'running {name} over DDS ({mode}, '
              f'ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")})'
              + (f', recording to {bag_dir}' if bag_dir else ', not recorded'))
    _, entry = run_case(name, config, mode, bag_dir, args.compress, retunes,
                        overrides=_settings(args.set))
    if args.json:
        print_json(entry)
    else:
        _print_metrics_table([entry])
    return 0


def _settings(texts: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``--set NODE.NAME=VALUE`` options as overrides, applied (and checked) all at once, after
    the scenario's own settings."""
    overrides: dict[str, dict[str, Any]] = {}
    for text in texts:
        for node, values in parse_setting(text).items():
            overrides.setdefault(node, {}).update(values)
    return overrides


# --------------------------------------------------------------------------- excite / identify / sweep
def _excitation_overrides(args, config: TestbenchConfig) -> dict[str, Any]:
    """The plant's ``scenario.*`` for an identification experiment from the excite options."""
    plant = config.node(PLANT)
    Tc = config.control_period
    limit = config.plant_model.torque_limit
    kind = args.kind
    sweep = kind in ('chirp', 'prbs')
    settle = args.settle
    if sweep:
        window = args.window
        band = args.band or f'2:{min(500.0, 0.1 / Tc):g}'
        try:
            low, high = (float(v) for v in band.split(':'))
        except ValueError:
            raise ConfigError(f'--band {band!r}: expected LOW:HIGH in Hz, for example 2:500') \
                from None
    else:
        window = args.periods * args.reversal_period
    preload = args.preload if args.preload is not None else (0.1 * limit if sweep else 0.0)
    bias = args.bias if args.bias is not None else plant['scenario.speed_reference']
    out = {'scenario.speed_reference': float(bias), 'scenario.reference_time': 0.0,
           'scenario.disturbance_torque': float(preload), 'scenario.disturbance_time': 0.0,
           'scenario.duration': float(settle + window),
           'scenario.excitation.kind': kind, 'scenario.excitation.start': float(settle)}
    if sweep:
        amplitude = args.torque_amplitude if args.torque_amplitude is not None else 0.02 * limit
        out.update({'scenario.excitation.torque_amplitude': float(amplitude),
                    'scenario.excitation.frequency_low': low,
                    'scenario.excitation.frequency_high': high})
    else:
        amplitude = args.speed_amplitude if args.speed_amplitude is not None else 0.5 * abs(bias)
        out.update({'scenario.excitation.speed_amplitude': float(amplitude),
                    'scenario.excitation.reversal_period': float(args.reversal_period)})
    return out


def cmd_excite(args) -> int:
    from .bag import default_bag_dir
    from .excitation import Excitation
    from .identification import contact_loss
    config = load_config(args.params)
    overrides = _settings(args.set)
    overrides.setdefault(PLANT, {}).update(_excitation_overrides(args, config))
    label = f'excite_{args.kind}'
    mode = 'composed' if args.composed else 'processes'
    bag_dir = None if args.no_record else Path(args.bag_dir or default_bag_dir(label))
    _progress(f'identification experiment {args.kind} with the {args.scenario} controllers over '
              f'DDS ({mode})' + (f', recording to {bag_dir}' if bag_dir else ', not recorded'))
    cc = case_config(args.scenario, config).with_overrides(overrides)
    traj, entry = run_config(label, cc, mode, bag_dir)
    p = cc.node(PLANT)
    exc = Excitation.from_params(p)
    summary = {'kind': args.kind, 'bag': entry.get('bag'), 'steps': traj.steps,
               'excitation': {k[len('scenario.'):]: v for k, v in p.items()
                              if k.startswith('scenario.')},
               'contact_loss_fraction': contact_loss(traj, exc) if args.kind != 'reversal'
               else None,
               'peak_torque': float(abs(traj['applied_torque_prev']).max()) if traj.steps else 0.0,
               'saturation_fraction': entry['metrics']['saturation_fraction']}
    if args.json:
        print_json(summary)
        return 0
    print(f'{args.kind}: {traj.steps} steps recorded' + (f' in {summary["bag"]}'
                                                          if summary['bag'] else ''))
    for k, v in summary['excitation'].items():
        print(f'  {k} = {v}')
    lost = summary['contact_loss_fraction']
    if lost:
        print(f'warning: the gear was out of contact {lost:.1%} of the excitation window; raise '
              '--preload or lower --torque-amplitude for a linear response')
    if summary['saturation_fraction'] > 0:
        print(f'warning: the torque saturated in {summary["saturation_fraction"]:.1%} of the steps')
    return 0


def _print_identification(result, design: dict | None) -> None:
    print(f'{"quantity":<10} {"estimate":>14} {"std":>10} {"rel.":>7}  {"prior":>12}  unit')
    for n, e in result.estimates.items():
        prior = getattr(result.prior, n) if n != 'J_1' else result.prior.J_1
        if e.determined:
            rel = f'{e.std / e.value:7.2%}' if e.value else '      -'
            note = f'  ({e.reason})' if e.reason else ''
            print(f'{n:<10} {e.value:>14.6g} {e.std:>10.2g} {rel}  {prior:>12.6g}  {e.unit}{note}')
        else:
            print(f'{n:<10} {"not determined":>14} {"":>10} {"":>7}  {prior:>12.6g}  {e.unit}'
                  f'\n           {e.reason}')
    for note in result.notes:
        print(f'note: {note}')
    if design:
        print()
        print('design on the identified model:')
        _print_design(design)


#: What Kpf* (eqs. 12-15) rests on; without them it is the prior's, not the bench's.
KPF_NEEDS = ('J_motor', 'J_gear', 'K_gear', 'c_gear', 'J_load', 'K_shaft')


def cmd_identify(args) -> int:
    from .errors import IdentificationError
    from .identification import Experiment, identified_params_text, identify
    from .params import default_params_file
    experiments, prior = [], None
    for bag in args.bags:
        run, cc, traj = load_recorded_run(bag)
        experiments.append(Experiment(traj, cc.node(PLANT), str(bag)))
        prior = prior or cc.model
    result = identify(experiments, prior)
    template = Path(args.params) if args.params else default_params_file()
    try:
        template_text = template.read_text()
    except OSError as exc:
        raise ConfigError(f'{template}: cannot read the template parameter file: {exc}') from None
    shown = os.path.relpath(template) if not str(os.path.relpath(template)).startswith('..') \
        else str(template)
    text = identified_params_text(template_text, result, [str(b) for b in args.bags], shown)
    identified = load_config(f'{template} (identified)', text=text)
    design = _design(identified)
    missing = [n for n in KPF_NEEDS if not result.estimates[n].determined]
    out = {**result.as_dict(), 'design': {k: design[k] for k in (
        'Kp', 'Ki', 'Kd', 'Kd_cdm', 'tau', 'eq17_unstable', 'Kd_adjusted',
        'three_inertia_stable_adjusted', 'Kpf_opt', 'Kpf_flat_band')},
           'Kpf_opt_from_prior_values': missing}
    if args.write_params:
        path = Path(args.write_params)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + '.tmp')
        tmp.write_text(text)
        tmp.replace(path)
        out['params_file'] = str(path)
        _progress(f'wrote {path}')
    if args.plot:
        from .plots import plot_identification
        _progress(f'wrote {plot_identification(result, args.plot)}')
    if args.json:
        print_json(out)
    else:
        _print_identification(result, design)
        if missing:
            print(f'warning: Kpf* rests on prior values of {", ".join(missing)}')
    if args.apply:
        if missing:
            raise IdentificationError('--apply: not applying a design that rests on prior values '
                                      f'of {", ".join(missing)}; record a run that determines '
                                      'them')
        return _apply_design(design, args.timeout)
    return 0


def _apply_design(design: dict, timeout: float) -> int:
    """Push the identified design to the running speed controller and compensator."""
    from .param_tool import ParamClient
    from .ros_common import tool_session
    settings = ((CONTROLLER, 'Kp', design['Kp']), (CONTROLLER, 'Ki', design['Ki']),
                (CONTROLLER, 'Kd', design['Kd']), (CONTROLLER, 'gains_from_design', False),
                (COMPENSATOR, 'Kpf', design['Kpf_opt']))
    failed = 0
    with tool_session('testbench_identify') as (node, executor):
        clients = {}
        for remote in (CONTROLLER, COMPENSATOR):
            clients[remote] = ParamClient(node, executor, remote)
            clients[remote].wait_for_services(timeout)
        # Kp, Ki, Kd are manual gains: set them first, then switch the controller to them.
        for remote, name, value in settings:
            text = repr(value) if not isinstance(value, bool) else str(value).lower()
            r = clients[remote].set(name, text)
            if r.successful:
                print(f'set /{remote} {name}: {r.old} -> {r.new}')
            else:
                failed += 1
                print(f'rejected: /{remote} {name} = {text}: {r.reason}')
    return 1 if failed else 0


def cmd_sweep(args) -> int:
    import datetime
    from tqdm import tqdm
    from .plots import plot_sweep
    from .sweep import measured_index, parse_values, sweep_table
    config = load_config(args.params)
    values = parse_values(args.values)
    name = get_case(args.scenario).name
    if '.' not in args.param:
        raise ConfigError(f'--param {args.param!r}: expected NODE.NAME, for example '
                          'gear_torque_compensator.Kpf')
    pname = args.param.split('.', 1)[1]
    base = _settings(args.set)
    configs = []
    for v in values:               # all built, hence checked, before the first run
        o = {n: dict(p) for n, p in base.items()}
        for n, p in parse_setting(f'{args.param}={v!r}').items():
            o.setdefault(n, {}).update(p)
        configs.append(case_config(name, config).with_overrides(o))
    mode = 'composed' if args.composed else 'processes'
    stamp = datetime.datetime.now().strftime('%Y%m%d-%H%M%S')
    folder = Path(args.bag_root) / f'{stamp}_sweep_{name}_{pname}'
    entries = []
    bar = tqdm(total=len(values), desc=f'sweep {args.param}', unit='run', file=sys.stderr,
               dynamic_ncols=True)
    try:
        for i, (v, cc) in enumerate(zip(values, configs)):
            bar.set_postfix_str(f'{pname}={v:g}')
            bag = None if args.no_record else folder / f'{i:02d}_{pname}_{v:g}'
            _, entry = run_config(f'{name}_{pname}_{v:g}', cc, mode, bag, quiet=True)
            entry['value'] = v
            entries.append(entry)
            bar.update(1)
    finally:
        bar.close()
    table = sweep_table(values, entries)
    table['measured_index'] = measured_index(table)
    report = {'scenario': name, 'parameter': args.param, 'mode': mode, **table,
              'bags': [e.get('bag') for e in entries]}
    finite = [(v, z) for v, z in zip(values, table['measured_index']) if z is not None]
    report['measured_best'] = min(finite, key=lambda p: p[1])[0] if finite else None
    model, kpf = None, None
    if args.param == f'{COMPENSATOR}.Kpf':
        d = _design(config)
        model, kpf = config.model, d['Kpf_opt']
        report['Kpf_opt_design'] = kpf
    if not args.no_record:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / 'sweep.json').write_text(json.dumps(jsonable(report), indent=2,
                                                      allow_nan=False))
    plot = args.plot or (None if args.no_record else folder / 'sweep.png')
    if plot:
        report['plot'] = str(plot_sweep(table, args.param, plot, model, kpf))
        _progress(f'wrote {report["plot"]}')
    if args.json:
        print_json(report)
        return 0
    keys = ('backlash_vib_speed', 'backlash_vib_torque', 'shaft_vib', 'measured_index')
    print(f'{args.param:>28}' + ''.join(f'{k:>20}' for k in keys))
    for i, v in enumerate(values):
        print(f'{v:>28g}' + ''.join(f'{"-":>20}' if table[k][i] is None else
                                    f'{table[k][i]:>20.4g}' for k in keys))
    if report['measured_best'] is not None:
        print(f'smallest measured index at {pname} = {report["measured_best"]:g}')
    if kpf is not None:
        print(f'design Kpf* = {kpf:.4f}')
    if not args.no_record:
        print(f'recorded in {folder}')
    return 0


# --------------------------------------------------------------------------- report / replay
def load_recorded_run(bag: str, params: str | None = None):
    """A bag read back: (RecordedRun, the run's configuration, its trajectory).

    The configuration is the one recorded in the bag; ``params`` serves for bags without it.
    """
    from .bag import REQUIRED_TOPICS, BagError, check_run_topics, read_bag
    run = read_bag(bag, topics=list(REQUIRED_TOPICS) + ['parameter_events'])
    check_run_topics(run)
    if run.params_yaml:
        cc = load_config(f'{bag} (recorded parameters)', text=run.params_yaml)
    elif params:
        cc = load_config(params)
    else:
        raise BagError(f'{bag}: no backlash_control configuration recorded in the bag; '
                       'give the parameter file of the run with --params FILE')
    try:
        traj = trajectory_from_topics(run.topics, cc.control_period,
                                      lockstep=cc.node(PLANT)['backend'] == 'sim')
    except (ValueError, AttributeError, TypeError) as exc:
        raise BagError(f'{bag}: the loop messages do not make a run: {exc}') from None
    return run, cc, traj


def cmd_report(args) -> int:
    run, cc, traj = load_recorded_run(args.bag, args.params)
    if traj.steps == 0:
        from .bag import BagError
        raise BagError(f'{args.bag}: the bag holds no complete step')
    metrics = run_metrics(traj, cc.node(PLANT))
    info = run.run_info
    from .bag import parameter_changes
    entry = {**case_entry(info.get('scenario', 'unknown'), cc, info.get('mode', 'bag'),
                          traj.steps, metrics), 'bag': str(run.path)}
    entry['parameter_changes'] = parameter_changes(
        run.topics.get('parameter_events', []), run.log_times.get('parameter_events', []),
        cc.nodes)
    expected = max(1, round(cc.node(PLANT)['scenario.duration'] / cc.control_period))
    entry['complete'] = traj.steps == expected
    if not entry['complete']:
        _progress(f'{args.bag}: incomplete run, {traj.steps} of {expected} steps recorded')
    if args.plot:
        from .plots import plot_responses
        path = plot_responses({entry['scenario']: traj}, {entry['scenario']: entry['title']},
                              args.plot, cc.plant_model.torque_limit,
                              marks={entry['scenario']: entry['parameter_changes']})
        _progress(f'wrote {path}')
    if args.json:
        print_json(entry)
    else:
        print(f'{run.path}: {entry["scenario"]} ({entry["title"]}), {traj.steps} steps')
        _print_metrics_table([entry])
        for c in entry['parameter_changes']:
            print(f't = {c["time"]:.4f} s: {c["node"]}.{c["name"]}: {c["old"]} -> {c["new"]}')
    return 0


def _cmd_param(args) -> int:
    from .param_tool import cmd_param
    return cmd_param(args)


def cmd_replay(args) -> int:
    from .replay import replay
    return replay(args.bag, rate=args.rate, loop=args.loop, topics=args.topics,
                  start_offset=args.start_offset, clock=args.clock, wait=args.wait,
                  progress=_progress)


# --------------------------------------------------------------------------- entry point
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='backlash-testbench',
        description='Odai-Hori gear torque compensation on a two-inertia testbench with backlash.')
    parser.add_argument('--version', action='version', version=f'%(prog)s {__version__}')
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')

    def common(p):
        p.add_argument('--params', metavar='FILE', help='ROS 2 parameter file '
                       '(default: config/testbench.yaml)')
        p.add_argument('--json', action='store_true', help='print one JSON object')

    p = sub.add_parser('design', help='CDM gains, eq. (17)-(19), Z(Kpf) and Kpf*')
    common(p)
    p.add_argument('--plot', metavar='FILE', help='draw Figs. 7-10 into FILE (PNG)')
    p.set_defaults(func=cmd_design)

    p = sub.add_parser('simulate', help='run experiments offline and print their metrics')
    common(p)
    p.add_argument('--scenario', default='all', choices=list(CASE_NAMES) + ['all'],
                   help='fig13 .. fig17, or all (default)')
    p.add_argument('--plot', metavar='FILE', help='draw the step responses into FILE (PNG)')
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser('reproduce', help='design + the five experiments + the paper\'s claims')
    common(p)
    p.add_argument('--plot', metavar='FILE', help='draw the five step responses into FILE (PNG)')
    p.add_argument('--figures', metavar='DIR',
                   help='write the README figures (design, Fig. 9, Figs. 13-17) into DIR')
    p.add_argument('--mode', choices=MODES, default='offline',
                   help='offline (default), or over DDS with the nodes as processes or composed')
    p.add_argument('--bag-root', metavar='DIR', default='bags',
                   help='over DDS, record each experiment into DIR/<YYYYmmdd-HHMMSS>_<scenario> '
                   '(default: bags)')
    p.add_argument('--no-record', action='store_true', help='over DDS, do not record bags')
    p.add_argument('--sensitivity', action='store_true',
                   help='also check the claims offline under other observer settings, control '
                   'periods and mesh damping')
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser('run', help='run one experiment with the four ROS 2 nodes over DDS')
    common(p)
    p.add_argument('--scenario', required=True, choices=list(CASE_NAMES))
    p.add_argument('--composed', action='store_true',
                   help='the four nodes in this process and one executor (default: processes)')
    p.add_argument('--bag-dir', metavar='DIR',
                   help='record into DIR (default: bags/<YYYYmmdd-HHMMSS>_<scenario>)')
    p.add_argument('--no-record', action='store_true', help='do not record a bag')
    p.add_argument('--compress', action='store_true', help='zstd-compress the bag\'s chunks')
    p.add_argument('--set', action='append', default=[], metavar='NODE.NAME=VALUE',
                   help='override a parameter of the file for this run (*.NAME: every node), '
                   'e.g. plant.backend=sim_realtime; repeatable')
    p.add_argument('--retune', action='append', default=[], metavar='TIME:NODE.NAME=VALUE',
                   help='change a parameter through its node\'s parameter service at that '
                   'simulation time (s), e.g. 0.2:gear_torque_compensator.Kpf=0.5; repeatable')
    p.set_defaults(func=cmd_run)

    p = sub.add_parser('excite', help='run an identification experiment on the bench, recorded')
    p.add_argument('--params', metavar='FILE', help='ROS 2 parameter file '
                   '(default: config/testbench.yaml)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--kind', choices=('chirp', 'prbs', 'reversal'), default='chirp',
                   help='chirp: log torque sweep; prbs: binary torque sequence (both added to the '
                   'command, gear held in contact by --preload); reversal: speed triangle whose '
                   'torque crosses the backlash (default chirp)')
    p.add_argument('--scenario', default='fig16', choices=list(CASE_NAMES),
                   help='whose controller settings hold the speed bias (default fig16)')
    p.add_argument('--bias', type=float, metavar='RAD/S',
                   help='speed bias (default: the file\'s scenario.speed_reference)')
    p.add_argument('--preload', type=float, metavar='N*M', help='constant load torque that '
                   'keeps the gear in contact (default: 10 %% of the torque limit for chirp/prbs, '
                   '0 for reversal)')
    p.add_argument('--torque-amplitude', type=float, metavar='N*M',
                   help='chirp/prbs amplitude (default: 2 %% of the torque limit)')
    p.add_argument('--band', metavar='LOW:HIGH', help='chirp/prbs band in Hz (default '
                   '2:500, at most a tenth of the sampling rate)')
    p.add_argument('--window', type=float, default=4.0, metavar='S',
                   help='chirp/prbs: length of the excitation (default 4 s)')
    p.add_argument('--speed-amplitude', type=float, metavar='RAD/S',
                   help='reversal: triangle amplitude (default: half the bias)')
    p.add_argument('--reversal-period', type=float, default=1.0, metavar='S',
                   help='reversal: triangle period, two reversals each (default 1 s)')
    p.add_argument('--periods', type=int, default=2, metavar='N',
                   help='reversal: number of triangle periods (default 2)')
    p.add_argument('--settle', type=float, default=0.5, metavar='S',
                   help='time for the bias and preload to settle before the excitation '
                   '(default 0.5 s)')
    p.add_argument('--composed', action='store_true',
                   help='the four nodes in this process and one executor (default: processes)')
    p.add_argument('--bag-dir', metavar='DIR',
                   help='record into DIR (default: bags/<YYYYmmdd-HHMMSS>_excite_<kind>)')
    p.add_argument('--no-record', action='store_true', help='do not record a bag')
    p.add_argument('--set', action='append', default=[], metavar='NODE.NAME=VALUE',
                   help='override a parameter for this run (after the scenario), repeatable')
    p.set_defaults(func=cmd_excite)

    p = sub.add_parser('identify', help='identify the bench from recorded experiments')
    p.add_argument('bags', nargs='+', metavar='BAG', help='bags of excite runs (chirp or prbs '
                   'for the frequency response, reversal for the backlash)')
    p.add_argument('--params', metavar='FILE', help='template for --write-params (default: '
                   'config/testbench.yaml); its /** model is replaced by the identified one')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--write-params', metavar='FILE',
                   help='write the identified parameter file (the format of config/testbench.yaml)')
    p.add_argument('--plot', metavar='FILE',
                   help='draw measured against fitted responses and the backlash plateaus')
    p.add_argument('--apply', action='store_true',
                   help='push the identified design (Kp, Ki, Kd, Kpf*) to the running speed '
                   'controller and compensator through their parameter services')
    p.add_argument('--timeout', type=float, default=10.0, metavar='S',
                   help='--apply: how long to wait for the nodes (default 10 s)')
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser('sweep', help='one recorded run per value of a parameter; the measured '
                       'trade-off over Z(Kpf)')
    p.add_argument('--params', metavar='FILE', help='ROS 2 parameter file '
                   '(default: config/testbench.yaml)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--param', required=True, metavar='NODE.NAME',
                   help='the parameter to sweep, e.g. gear_torque_compensator.Kpf')
    p.add_argument('--values', required=True, metavar='SPEC',
                   help='START:STOP:STEP (STOP included), e.g. 0:1:0.05, or A,B,C')
    p.add_argument('--scenario', default='fig16', choices=list(CASE_NAMES),
                   help='the experiment run for every value (default fig16)')
    p.add_argument('--composed', action='store_true',
                   help='the four nodes in this process and one executor (default: processes)')
    p.add_argument('--bag-root', metavar='DIR', default='bags',
                   help='record into DIR/<YYYYmmdd-HHMMSS>_sweep_<scenario>_<name>/ (default: bags)')
    p.add_argument('--no-record', action='store_true', help='do not record bags')
    p.add_argument('--plot', metavar='FILE',
                   help='draw the trade-off into FILE (default: sweep.png in the sweep folder)')
    p.add_argument('--set', action='append', default=[], metavar='NODE.NAME=VALUE',
                   help='override another parameter for every run, repeatable')
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser('param', help='get, set or list parameters of a running node')
    p.add_argument('action', choices=('get', 'set', 'list'))
    p.add_argument('node', metavar='NODE', help='node name, e.g. gear_torque_compensator')
    p.add_argument('name', metavar='NAME', nargs='?', help='parameter name')
    p.add_argument('value', metavar='VALUE', nargs='?', help='new value (set), parsed by the '
                   'parameter\'s declared type')
    p.add_argument('--timeout', type=float, default=10.0, metavar='S',
                   help='how long to wait for the node\'s parameter services (default 10 s)')
    p.set_defaults(func=_cmd_param)

    p = sub.add_parser('report', help='metrics and plots of a recorded run, from its bag')
    p.add_argument('bag', metavar='BAG', help='the bag folder')
    p.add_argument('--params', metavar='FILE',
                   help='parameter file, for bags that do not carry their configuration')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--plot', metavar='FILE', help='draw the response into FILE (PNG)')
    p.set_defaults(func=cmd_report)

    p = sub.add_parser('replay', help='republish a recorded run with its recorded timing')
    p.add_argument('bag', metavar='BAG', help='the bag folder')
    p.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1)')
    p.add_argument('--loop', action='store_true', help='start again at the end, until Ctrl-C')
    p.add_argument('--topics', nargs='+', metavar='T', help='only these topics')
    p.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                   help='skip the first S seconds of the bag')
    p.add_argument('--clock', action='store_true',
                   help='publish /clock from the recorded times (the recorded /clock is skipped)')
    p.add_argument('--wait', type=float, default=0.0, metavar='S',
                   help='wait up to S seconds for a subscriber on every replayed topic')
    p.set_defaults(func=cmd_replay)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    interrupts.install()         # Ctrl-C and SIGTERM unwind: nodes stopped, bag finalized
    try:
        return args.func(args)
    except BacklashControlError as exc:
        print(f'backlash-testbench {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'backlash-testbench {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
