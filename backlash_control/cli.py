"""``backlash-testbench``: design, simulate and reproduce the paper's experiments.

Every subcommand reads the parameter file (``--params``, default ``config/testbench.yaml``), prints a
readable summary, or one JSON object with ``--json``, and exits non-zero with a one-line reason on bad
input.
"""
from __future__ import annotations

import argparse
import json
import signal
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from . import __version__
from .claims import design_claims, experiment_claims
from .design import design_summary, speed_controller_design
from .errors import BacklashControlError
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
             retunes: Sequence = ()) -> tuple[Trajectory, dict]:
    """Run one case offline or over DDS (recorded into ``bag_dir`` if given).

    Returns the trajectory and its report entry. Both paths use the same core objects, so the
    metrics agree to rounding.
    """
    cc = case_config(name, config)
    t0 = time.perf_counter()
    extra: dict[str, Any] = {}
    if mode == 'offline':
        traj = simulate(cc)
        loop_wall = time.perf_counter() - t0
    else:
        from .launcher import run_recorded
        result = run_recorded(name, cc, composed=(mode == 'composed'), bag_dir=bag_dir,
                              compress=compress, retunes=retunes, progress=_progress)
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
    _progress(f'{name} ({mode}): {traj.steps} steps in {loop_wall:.2f} s '
              f'({traj.steps / loop_wall:,.0f} steps/s), {wall:.2f} s in all')
    timing = extra.get('bridge', {}).get('timing')
    if timing:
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
        metrics = {c.name: run_metrics(simulate(case_config(c.name, cfg)),
                                       case_config(c.name, cfg).node(PLANT)) for c in CASES}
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
    if args.set:                     # all at once: they are checked together
        overrides: dict[str, dict[str, Any]] = {}
        for text in args.set:
            for node, values in parse_setting(text).items():
                overrides.setdefault(node, {}).update(values)
        config = config.with_overrides(overrides)
    name = get_case(args.scenario).name
    mode = 'composed' if args.composed else 'processes'
    bag_dir = None if args.no_record else Path(args.bag_dir or default_bag_dir(name))
    _progress(f'running {name} over DDS ({mode}, '
              f'ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")})'
              + (f', recording to {bag_dir}' if bag_dir else ', not recorded'))
    _, entry = run_case(name, config, mode, bag_dir, args.compress, retunes)
    if args.json:
        print_json(entry)
    else:
        _print_metrics_table([entry])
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


def _terminate(signum, frame):
    raise SystemExit(128 + signum)   # unwinds like Ctrl-C: nodes stopped, bag finalized


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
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
