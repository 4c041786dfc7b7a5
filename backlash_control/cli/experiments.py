"""``design``, ``simulate``, ``reproduce`` and ``run``: the paper's design and experiments."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from ..core.metrics import METRIC_KEYS
from ..params import TestbenchConfig
from ..params.scenarios import CASE_NAMES, get_case
from ..params.specs import COMPENSATOR, PLANT, is_lockstep
from ..tools.workflows import (
    MODES,
    case_with_overrides,
    design_report,
    progress,
    rate_table,
    reproduce,
    run_case,
    run_config,
    sensitivity,
    twin_report,
    write_figures,
)
from .common import (
    bag_split,
    configured,
    live_view,
    names,
    print_json,
    report_faults,
    settings,
)

#: What ``run`` times before a wall-clock run (s), unless ``--preflight`` says otherwise.
PREFLIGHT_S = 1.0


def print_design(d: dict) -> None:
    print('CDM PID on the two-inertia model (gamma = %s)'
          % ', '.join(f'{g:g}' for g in d['gamma']))
    print(f'  Kp = {d["Kp"]:.6g} N*m*s/rad   Ki = {d["Ki"]:.6g} N*m/rad   '
          f'Kd (CDM) = {d["Kd_cdm"]:.6g} N*m*s^2/rad')
    print(f'  tau = Kp/Ki = {d["tau"] * 1e3:.4g} ms   wr = {d["omega_r"]:.5g} rad/s   '
          f'wa = {d["omega_a"]:.5g} rad/s')
    print(f'  gamma recomputed from the gains: {", ".join(f"{g:.4g}" for g in d["gamma_check"])}')
    verdict = ('holds: the three-inertia loop is unstable' if d['eq17_unstable']
               else 'does not hold')
    print(f'Eq. (17) Kd < -Jm = {d["Kd_limit_eq18"]:.6g}: {verdict} '
          f'(Hurwitz with CDM Kd: {"stable" if d["three_inertia_stable_cdm"] else "unstable"})')
    if d['Kd_adjusted']:
        print(f'  Eq. (19) adjusted Kd = {d["Kd"]:.6g} N*m*s^2/rad (Kp, Ki, tau kept); '
              f'Hurwitz: {"stable" if d["three_inertia_stable_adjusted"] else "unstable"}')
    else:
        print(f'  Kd kept at {d["Kd"]:.6g}')
    lo, hi = d['Kpf_flat_band']
    print(f'Kpf* = {d["Kpf_opt"]:.4f} (ideal observer; Z = {d["Z_min"]:.5g}; '
          f'Z within {d["Kpf_flat_tolerance"] * 100:g} % of its minimum for Kpf in [{lo:.3f}, '
          f'{hi:.3f}])')
    if 'Kpf_opt_observer' in d:
        lo, hi = d['Kpf_flat_band_observer']
        print(f'Kpf* = {d["Kpf_opt_observer"]:.4f} with the observer bandwidth '
              f'{d["observer_bandwidth"]:g} rad/s (flat band [{lo:.3f}, {hi:.3f}])')
    print(f'Sampled loop at Tc = {d["control_period"]:g} s, command delay '
          f'{d["command_delay_periods"]} period(s) (observer, PID, compensator, bench in '
          f'contact):')
    for key, what in (('', f'Kpf* = {d["Kpf_opt"]:.4f}'), ('_without_compensation', 'Kpf = 0')):
        stable = 'stable' if d[f'sampled_loop_stable{key}'] else 'UNSTABLE'
        print(f'  {what}: {stable} (spectral radius {d[f"sampled_spectral_radius{key}"]:.6f}, '
              f'slowest or growing mode at {d[f"sampled_dominant_hz{key}"]:.4g} Hz)')
    if d['gain_margin_db'] is not None:
        def db(v):
            return 'none within 80 dB' if v is None or not math.isfinite(v) else f'{v:.2f} dB'
        print(f'  margins at the motor-torque input with Kpf*: gain {db(d["gain_margin_db"])} up, '
              f'{db(d["gain_reduction_margin_db"])} down; phase {d["phase_margin_deg"]:.1f} deg '
              f'at {d["gain_crossover_hz"]:.3g} Hz; modulus {d["modulus_margin"]:.3f}; '
              f'{d["delay_margin_periods"]} more period(s) of delay')
    lo, hi = d['Kpf_flat_band_sampled']
    print(f'  Kpf* of the sampled motor-gear part (Z with the discrete observer, '
          f'{d["observer_discretization"]}, and the delay): {d["Kpf_opt_sampled"]:.4f} '
          f'(flat band [{lo:.3f}, {hi:.3f}])')


def cmd_design(args) -> int:
    config = configured(args)
    if args.set:
        config = config.with_overrides(settings(args.set))
    d = design_report(config)
    if args.plot:
        from ..tools.plots import plot_design
        path = plot_design(config.model, d['Kpf_opt'], d['Kpf_flat_band'], args.plot)
        progress(f'wrote {path}')
    if args.rates:
        d['rates'] = rate_table(config)
    if args.json:
        print_json(d)
    else:
        print_design(d)
        if args.rates:
            print_rate_table(d['rates'])
    return 0


def print_rate_table(rows: Sequence[dict]) -> None:
    print('\nThe method at the rate a bench holds (Figs. 15 and 16 offline at each rate; the '
          'observer bandwidth min(g, 0.6 pi/Tc)):')
    print(f'{"rate":>8} {"delay":>5} {"g rad/s":>8} {"loop, Kpf*":>14} {"GM dB":>6} '
          f'{"PM deg":>6} {"Kpf* samp.":>10} {"vib fig15":>9} {"vib fig16":>9}  compensator')
    for r in rows:
        verdict = 'stable' if r['sampled_loop_stable'] else 'UNSTABLE'
        loop = f'{verdict} {r["sampled_spectral_radius"]:.4f}'
        gm = '-' if r['gain_margin_db'] is None else f'{r["gain_margin_db"]:.1f}'
        pm = '-' if r['phase_margin_deg'] is None else f'{r["phase_margin_deg"]:.0f}'
        print(f'{1e-3 / r["control_period"]:>6g} kHz {r["command_delay_periods"]:>5} '
              f'{r["observer_bandwidth"]:>8.0f} {loop:>14} {gm:>6} {pm:>6} '
              f'{r["Kpf_opt_sampled"]:>10.3f} {r["backlash_vib_speed_fig15"]:>9.3g} '
              f'{r["backlash_vib_speed_fig16"]:>9.3g}  '
              f'{"suppresses" if r["suppresses"] else "does NOT suppress"}')
    print('vib: backlash_vib_speed (rad/s); the compensator suppresses when Fig. 16 shows at most '
          'half of Fig. 15\'s')


def print_metrics_table(entries: Sequence[dict]) -> None:
    scenarios = [e['scenario'] for e in entries]
    print(f'{"metric":<22}' + ''.join(f'{n:>12}' for n in scenarios))
    for key in METRIC_KEYS:
        cells = []
        for e in entries:
            v = e['metrics'][key]
            cells.append(f'{"-":>12}' if v is None else f'{v:>12.4g}')
        print(f'{key:<22}' + ''.join(cells))
    print(f'{"Kpf":<22}' + ''.join(f'{e["Kpf"]:>12.4g}' for e in entries))
    # a retuned Kpf: the value in force at the end beside the one the run started with
    final = [next((c['new'] for c in reversed(e.get('parameter_changes') or [])
                   if (c['node'], c['name']) == (COMPENSATOR, 'Kpf')), None) for e in entries]
    if any(v is not None for v in final):
        print(f'{"Kpf after retuning":<22}' + ''.join(
            f'{"-":>12}' if v is None else f'{v:>12.4g}' for v in final))
    print(f'{"Kd":<22}' + ''.join(f'{e["gains"]["Kd"]:>12.4g}' for e in entries))
    sources = {e.get('gains_source') for e in entries}
    if sources == {'cdm'}:
        print('gains: Kp, Ki, Kd from the CDM design of the model (the paper\'s scenarios design '
              'their gains; --set speed_controller.gains_from_design=false runs the file\'s)')
    elif sources == {'manual'}:
        print('gains: the parameter file\'s Kp, Ki, Kd (gains_from_design: false)')


def _plot_runs(runs: dict, entries, config: TestbenchConfig, path) -> None:
    """The runs' step responses, each titled as its report entry (the Kpf that ran)."""
    from ..tools.plots import plot_responses
    titles = {e['scenario']: e['title'] for e in entries}
    progress(f'wrote {plot_responses(runs, titles, path, config.plant_model.torque_limit)}')


def cmd_simulate(args) -> int:
    config = configured(args)
    runs, entries = {}, []
    for name in names(args.scenario):
        runs[name], entry = run_case(name, config, overrides=settings(args.set))
        entries.append(entry)
    if args.plot:
        _plot_runs(runs, entries, config, args.plot)
    if args.json:
        print_json({'scenarios': {e['scenario']: e for e in entries}})
    else:
        print_metrics_table(entries)
    return 0


def cmd_reproduce(args) -> int:
    config = configured(args)
    report, runs = reproduce(config, args.mode, None if args.no_record else Path(args.bag_root))
    if args.sensitivity:
        report['sensitivity'] = sensitivity(config)
    if args.plot:
        _plot_runs(runs, report['scenarios'].values(), config, args.plot)
    if args.figures:
        write_figures(config, report, runs, args.figures)
    status = report_faults(report['scenarios'].values(), text=not args.json)
    if args.json:
        print_json(report)
        return status
    print_design(report['design'])
    print()
    print_metrics_table(list(report['scenarios'].values()))
    print()
    for c in report['claims']:
        mark = 'REPRODUCED    ' if c['reproduced'] else 'NOT REPRODUCED'
        nums = ', '.join(f'{k}={v}' for k, v in c['numbers'].items() if k != 'polynomial')
        print(f'[{mark}] {c["source"]}: {c["statement"]}\n      check: {c["criterion"]}; {nums}')
    print(f'\n{report["reproduced"]} of {report["claims_total"]} claims reproduced')
    for row in report.get('sensitivity', []):
        if 'error' in row:
            print(f'  {row["variation"]:<34} not run: {row["error"]}')
        else:
            print(f'  {row["variation"]:<34} Kpf* {row["Kpf_opt"]:.3f}  {row["reproduced"]:>2} of '
                  f'{row["total"]} reproduced; not: {", ".join(row["not_reproduced"]) or "-"}')
    return status


def cmd_run(args) -> int:
    from ..tools.bag import default_bag_dir
    from ..tools.retune import Retune
    retunes = [Retune.parse(text) for text in args.retune]
    config = configured(args)
    name = get_case(args.scenario).name
    mode = 'composed' if args.composed else 'processes'
    cc = case_with_overrides(name, config, settings(args.set))
    if not is_lockstep(cc.node(PLANT)):
        cc = cc.with_overrides({PLANT: {'preflight_s': args.preflight,
                                        'preflight_strict': args.strict}})
    bag_dir = None if args.no_record else Path(args.bag_dir or default_bag_dir(name))
    progress(f'running {name} over DDS ({mode})'
             + (f', recording to {bag_dir}' if bag_dir else ', not recorded'))
    with live_view(args) as live:
        traj, entry = run_config(name, cc, mode, bag_dir, args.compress, retunes, live=live,
                                 keep_logs=args.keep_logs, split=bag_split(args))
    if args.twin:
        entry['twin'] = twin_report(cc, entry['metrics'], trace=traj.info.get('trace'))
        fault = entry.get('bridge') or {}
        if fault.get('fault'):
            # a stopped bench's metrics say nothing of the loop: no verdict, and never "within"
            entry['twin'].update(within=False, tripped_at_step=fault.get('fault_step'),
                                 steps=entry['steps'])
    status = report_faults([entry], text=not args.json)
    if args.json:
        print_json(entry)
    else:
        print_metrics_table([entry])
        if args.twin:
            print_twin(entry['twin'])
    return status


def print_twin(twin: dict) -> None:
    """The run against its lockstep twin, one line per compared metric; a run whose bench
    tripped, one line that says why it is not compared."""
    if 'tripped_at_step' in twin:
        print(f'\nagainst the lockstep twin: the bench tripped at step {twin["tripped_at_step"]} '
              f'of {twin["steps"]} and was stopped from there on, so the run is not compared '
              'with its twin (no verdict)')
        return
    delay = twin['command_delay_periods']
    print('\nagainst the lockstep twin (simulated, ' + (
        f'the run\'s recorded command ages, p50 {delay["p50"]} max {delay["max"]} periods, and '
        'skipped samples' if isinstance(delay, dict) else f'command_delay_periods {delay}') + '):')
    print(f'{"metric":<22}{"run":>12}{"twin":>12}{"difference":>14}{"tolerance":>12}')
    for r in twin['comparison']:
        rel = r['kind'] == 'relative'
        if r['within'] is None:
            print(f'{r["metric"]:<22}{"not measured":>24}')
            continue
        diff = f'{r["difference"] * 100:+.1f} %' if rel else f'{r["difference"]:+.3g}'
        tol = f'{r["tolerance"] * 100:g} %' if rel else f'{r["tolerance"]:g}'
        print(f'{r["metric"]:<22}{r["run"]:>12.4g}{r["reference"]:>12.4g}{diff:>14}{tol:>12}'
              f'  {"within" if r["within"] else "OUTSIDE"}')
    print('the run is ' + ('within' if twin['within'] else 'NOT within') + ' its twin\'s '
          'tolerances')


def register(sub, parents) -> None:
    """The four commands' parsers."""
    common = [parents['params'], parents['json']]
    p = sub.add_parser('design', parents=common + [parents['rate'], parents['set']],
                       help='CDM gains, eq. (17)-(19), Z(Kpf), Kpf* and the sampled loop')
    p.add_argument('--plot', metavar='FILE', help='draw Figs. 7-10 into FILE (PNG)')
    p.add_argument('--rates', action='store_true',
                   help='also the table over rates (10, 5, 2, 1, 0.5 kHz, lockstep and with a '
                   'drive\'s delay): down to which rate the compensator suppresses backlash '
                   'vibration')
    p.set_defaults(func=cmd_design)

    p = sub.add_parser('simulate', parents=common + [parents['rate'], parents['set']],
                       help='run experiments offline and print their metrics')
    p.add_argument('--scenario', default='all', choices=list(CASE_NAMES) + ['all'],
                   help='fig13 .. fig17, or all (default)')
    p.add_argument('--plot', metavar='FILE', help='draw the step responses into FILE (PNG)')
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser('reproduce', parents=common + [parents['rate']],
                       help='design + the five experiments + the paper\'s claims')
    p.add_argument('--plot', metavar='FILE', help='draw the five step responses into FILE (PNG)')
    p.add_argument('--figures', metavar='DIR',
                   help='write the README figures (design, Fig. 9, Figs. 13-17) into DIR')
    p.add_argument('--mode', choices=MODES, default='offline',
                   help='offline (default), or over DDS with the nodes as processes or composed')
    p.add_argument('--output', '--bag-root', dest='bag_root', metavar='DIR', default='bags',
                   help='over DDS, record each experiment into DIR/<YYYYmmdd-HHMMSS>_<scenario> '
                   '(default: bags)')
    p.add_argument('--no-record', action='store_true', help='over DDS, do not record bags')
    p.add_argument('--sensitivity', action='store_true',
                   help='also check the claims offline under other observer settings, control '
                   'periods and mesh damping')
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser('run', parents=common + [parents['rate'], parents['nodes'], parents['set']],
                       help='run one experiment with the four ROS 2 nodes over DDS')
    p.add_argument('--scenario', required=True, choices=list(CASE_NAMES),
                   help='the experiment: fig13 (no backlash), fig14 (backlash, same PID), fig15 '
                   '(Kd adjusted), fig16 (compensator at Kpf*), fig17 (compensator at Kpf 0.5)')
    p.add_argument('--output', '--bag-dir', dest='bag_dir', metavar='DIR',
                   help='record into DIR (default: bags/<YYYYmmdd-HHMMSS>_<scenario>)')
    p.add_argument('--twin', action='store_true',
                   help='also simulate the run\'s lockstep twin and compare backlash_vib_speed, '
                   'shaft_vib and overshoot with it: on a wall-clock bridge the run that happened '
                   '(each period\'s recorded command age, each block\'s skipped samples)')
    p.add_argument('--preflight', type=float, default=PREFLIGHT_S, metavar='SECONDS',
                   help='on a wall-clock backend, first time the chain this long at zero torque '
                   'on the run\'s schedule and say what command age it gives and what rate this '
                   f'machine holds (default {PREFLIGHT_S:g} s; 0: none)')
    p.add_argument('--strict', action='store_true',
                   help='refuse to run when the preflight gave the previous sample\'s command '
                   'in fewer than 99 %% of its periods, or its measured delay makes the loop '
                   'unstable')
    p.add_argument('--compress', action='store_true', help='zstd-compress the bag\'s chunks')
    p.add_argument('--retune', action='append', default=[], metavar='TIME:NODE.NAME=VALUE',
                   help='change a parameter through its node\'s parameter service at that '
                   'simulation time (s), e.g. 0.2:gear_torque_compensator.Kpf=0.5; repeatable')
    p.set_defaults(func=cmd_run)
