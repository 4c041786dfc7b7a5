"""``excite``, ``identify`` and ``sweep``: identification experiments on the bench, the bench
identified from their bags, and one recorded run per value of a parameter."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, IdentificationError
from ..params import (
    COMPENSATOR,
    CONTROLLER,
    PLANT,
    TestbenchConfig,
    default_params_file,
    load_config,
    parse_setting,
)
from ..params.scenarios import CASE_NAMES, case_config, get_case
from ..params.wiring import start_refusal
from ..tools.recorded import load_recorded_run
from ..tools.workflows import design_report, progress, run_config
from .common import bag_split, jsonable, live_view, print_json, report_faults, settings
from .experiments import print_design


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
    from ..core.excitation import Excitation
    from ..core.identification import contact_loss
    from ..tools.bag import default_bag_dir
    config = load_config(args.params)
    overrides = settings(args.set)
    overrides.setdefault(PLANT, {}).update(_excitation_overrides(args, config))
    label = f'excite_{args.kind}'
    mode = 'composed' if args.composed else 'processes'
    bag_dir = None if args.no_record else Path(args.bag_dir or default_bag_dir(label))
    progress(f'identification experiment {args.kind} with the {args.scenario} controllers over '
              f'DDS ({mode})' + (f', recording to {bag_dir}' if bag_dir else ', not recorded'))
    cc = case_config(args.scenario, config).with_overrides(overrides)
    with live_view(args) as live:
        traj, entry = run_config(label, cc, mode, bag_dir, live=live, keep_logs=args.keep_logs,
                                 split=bag_split(args))
    p = cc.node(PLANT)
    exc = Excitation.from_params(p)
    summary = {'kind': args.kind, 'bag': entry.get('bag'), 'steps': traj.steps,
               'excitation': {k[len('scenario.'):]: v for k, v in p.items()
                              if k.startswith('scenario.')},
               'contact_loss_fraction': contact_loss(traj, exc) if args.kind != 'reversal'
               else None,
               'peak_torque': float(abs(traj['applied_torque_prev']).max()) if traj.steps else 0.0,
               'saturation_fraction': entry['metrics']['saturation_fraction']}
    status = report_faults([entry], text=not args.json)
    if args.json:
        print_json(summary)
        return status
    print(f'{args.kind}: {traj.steps} steps recorded' + (f' in {summary["bag"]}'
                                                          if summary['bag'] else ''))
    for k, v in summary['excitation'].items():
        print(f'  {k} = {v}')
    lost = summary['contact_loss_fraction']
    if lost:
        print(f'warning: the gear was out of contact {lost:.1%} of the excitation window; raise '
              '--preload or lower --torque-amplitude for a linear response')
    if summary['saturation_fraction'] > 0:
        print(f'warning: the torque saturated in {summary["saturation_fraction"]:.1%} of the '
              f'steps')
    return status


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
        print_design(design)


#: What Kpf* (eqs. 12-15) rests on; without them it is the prior's, not the bench's.
KPF_NEEDS = ('J_motor', 'J_gear', 'K_gear', 'c_gear', 'J_load', 'K_shaft')


def cmd_identify(args) -> int:
    from ..core.identification import Experiment, identify
    from ..params.identified import identified_params_text
    experiments, priors = [], []
    for bag in args.bags:
        run, cc, traj = load_recorded_run(bag)
        experiments.append(Experiment(traj, cc.node(PLANT), str(bag)))
        priors.append(cc.model)
    result = identify(experiments, priors[0])      # the first bag's model: argparse wants one
    template = Path(args.params) if args.params else default_params_file()
    try:
        template_text = template.read_text()
    except OSError as exc:
        raise ConfigError(f'{template}: cannot read the template parameter file: {exc}') from None
    shown = os.path.relpath(template) if not str(os.path.relpath(template)).startswith('..') \
        else str(template)
    text = identified_params_text(template_text, result, [str(b) for b in args.bags], shown)
    identified = load_config(f'{template} (identified)', text=text)
    design = design_report(identified)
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
        progress(f'wrote {path}')
    if args.plot:
        from ..tools.plots import plot_identification
        progress(f'wrote {plot_identification(result, args.plot)}')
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
    from ..tools.param_client import ParamClient
    from ..tools.session import tool_session
    # Kpf* first: each change must leave the sampled loop stable on its own, and the running
    # gains with Kpf* are, where the new gains with a running Kpf = 0 need not be.
    settings = ((COMPENSATOR, 'Kpf', design['Kpf_opt']),
                (CONTROLLER, 'Kp', design['Kp']), (CONTROLLER, 'Ki', design['Ki']),
                (CONTROLLER, 'Kd', design['Kd']), (CONTROLLER, 'gains_from_design', False))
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


def cmd_measure_e(args) -> int:
    from ..tools.workflows import measured_E
    results = []
    for bag in args.bags:
        _, cc, traj = load_recorded_run(bag)
        results.append(measured_E(traj, cc, str(bag)))
    if args.plot:
        from ..tools.plots import plot_measured_E
        progress(f'wrote {plot_measured_E(results, args.plot)}')
    if args.json:
        print_json({'runs': [{k: v for k, v in r.items() if k not in
                              ('frequency_hz', 'E', 'E_design', 'E_design_observer')}
                             | {'frequency_hz': r['frequency_hz'], 'E_db': 20 * np.log10(np.abs(
                                 r['E']))} for r in results]})
        return 0
    print(f'{"bag":<40} {"Kpf":>5} {"median |E| dB":>13} {"dev. median":>11} {"p95":>6} '
          f'{"max":>6}  (dB, against the design with the observer, from '
          f'{results[0]["compare_from_hz"]:.0f} Hz)')
    for r in results:
        d = r['deviation_db']
        print(f'{r["source"][-40:]:<40} {r["Kpf"]:>5g} {r["median_E_db"]:>13.2f} '
              f'{d["median"]:>11.2f} {d["p95"]:>6.2f} {d["max"]:>6.2f}')
        if r['contact_loss_fraction']:
            print(f'warning: {r["source"]}: the gear was out of contact '
                  f'{r["contact_loss_fraction"]:.1%} of the excitation window: a smaller '
                  '--torque-amplitude gives a linear response')
    return 0


def cmd_sweep(args) -> int:
    import datetime

    from tqdm import tqdm

    from ..core.sweep import measured_index, parse_values, sweep_table
    from ..tools.plots import plot_sweep
    config = load_config(args.params)
    values = parse_values(args.values)
    name = get_case(args.scenario).name
    if '.' not in args.param:
        raise ConfigError(f'--param {args.param!r}: expected NODE.NAME, for example '
                          'gear_torque_compensator.Kpf')
    pname = args.param.split('.', 1)[1]
    base = settings(args.set)
    configs = []
    for v in values:               # all built, hence checked, before the first run
        o = {n: dict(p) for n, p in base.items()}
        for n, p in parse_setting(f'{args.param}={v!r}').items():
            o.setdefault(n, {}).update(p)
        configs.append(case_config(name, config).with_overrides(o))
    refusals = [(v, start_refusal(cc)) for v, cc in zip(values, configs)]
    unstable = [(v, why) for v, why in refusals if why]
    if unstable:                   # refused before the first run, not in the middle of the sweep
        raise ConfigError(f'--values: the loop would start unstable at {pname} = '
                          f'{", ".join(f"{v:g}" for v, _ in unstable)}; at {unstable[0][0]:g}: '
                          f'{unstable[0][1]} (--set plant.allow_unstable_start=true)')
    mode = 'composed' if args.composed else 'processes'
    stamp = datetime.datetime.now().strftime('%Y%m%d-%H%M%S')
    folder = Path(args.bag_root) / f'{stamp}_sweep_{name}_{pname}'
    entries = []
    bar = tqdm(total=len(values), desc=f'sweep {args.param}', unit='run', file=sys.stderr,
               dynamic_ncols=True)
    with live_view(args) as live:
        try:
            for i, (v, cc) in enumerate(zip(values, configs)):
                bar.set_postfix_str(f'{pname}={v:g}')
                bag = None if args.no_record else folder / f'{i:02d}_{pname}_{v:g}'
                _, entry = run_config(f'{name}_{pname}_{v:g}', cc, mode, bag, quiet=True,
                                      live=live, keep_logs=args.keep_logs, split=bag_split(args))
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
        d = design_report(config)
        model, kpf = config.model, d['Kpf_opt']
        report['Kpf_opt_design'] = kpf
    if not args.no_record:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / 'sweep.json').write_text(json.dumps(jsonable(report), indent=2,
                                                      allow_nan=False))
    plot = args.plot or (None if args.no_record else folder / 'sweep.png')
    if plot:
        report['plot'] = str(plot_sweep(table, args.param, plot, model, kpf))
        progress(f'wrote {report["plot"]}')
    status = report_faults(entries, text=not args.json)
    if args.json:
        print_json(report)
        return status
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
    return status


def register(sub, parents) -> None:
    """The four commands' parsers."""
    p = sub.add_parser('excite', parents=[parents['params'], parents['json'], parents['nodes'],
                                             parents['set']],
                       help='run an identification experiment on the bench, recorded')
    p.add_argument('--kind', choices=('chirp', 'prbs', 'reversal'), default='chirp',
                   help='chirp: log torque sweep; prbs: binary torque sequence (both added to the '
                   'command, gear held in contact by --preload); reversal: speed triangle whose '
                   'torque crosses the backlash (default chirp)')
    p.add_argument('--scenario', default='fig16', choices=list(CASE_NAMES),
                   help='whose controller settings hold the speed bias (default fig16)')
    p.add_argument('--bias', type=float, metavar='SPEED',
                   help='speed bias, rad/s (default: the file\'s scenario.speed_reference)')
    p.add_argument('--preload', type=float, metavar='TORQUE', help='constant load torque, N m, '
                   'that keeps the gear in contact (default: 10 %% of the torque limit for '
                   'chirp/prbs, 0 for reversal)')
    p.add_argument('--torque-amplitude', type=float, metavar='TORQUE',
                   help='chirp/prbs amplitude, N m (default: 2 %% of the torque limit)')
    p.add_argument('--band', metavar='LOW:HIGH', help='chirp/prbs band in Hz (default '
                   '2:500, at most a tenth of the sampling rate)')
    p.add_argument('--window', type=float, default=4.0, metavar='S',
                   help='chirp/prbs: length of the excitation (default 4 s)')
    p.add_argument('--speed-amplitude', type=float, metavar='SPEED',
                   help='reversal: triangle amplitude, rad/s (default: half the bias)')
    p.add_argument('--reversal-period', type=float, default=1.0, metavar='S',
                   help='reversal: triangle period, two reversals each (default 1 s)')
    p.add_argument('--periods', type=int, default=2, metavar='N',
                   help='reversal: number of triangle periods (default 2)')
    p.add_argument('--settle', type=float, default=0.5, metavar='S',
                   help='time for the bias and preload to settle before the excitation '
                   '(default 0.5 s)')
    p.add_argument('--output', '--bag-dir', dest='bag_dir', metavar='DIR',
                   help='record into DIR (default: bags/<YYYYmmdd-HHMMSS>_excite_<kind>)')
    p.set_defaults(func=cmd_excite)

    p = sub.add_parser('identify', parents=[parents['json']],
                       help='identify the bench from recorded experiments')
    p.add_argument('bags', nargs='+', metavar='BAG', help='bags of excite runs (chirp or prbs '
                   'for the frequency response, reversal for the backlash)')
    p.add_argument('--params', metavar='FILE', help='template for --write-params (default: '
                   'config/testbench.yaml); its /** model is replaced by the identified one')
    p.add_argument('--write-params', metavar='FILE',
                   help='write the identified parameter file (the format of '
                   'config/testbench.yaml)')
    p.add_argument('--plot', metavar='FILE',
                   help='draw measured against fitted responses and the backlash plateaus')
    p.add_argument('--apply', action='store_true',
                   help='push the identified design (Kp, Ki, Kd, Kpf*) to the running speed '
                   'controller and compensator through their parameter services')
    p.add_argument('--timeout', type=float, default=10.0, metavar='S',
                   help='--apply: how long to wait for the nodes (default 10 s)')
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser('measure-e', parents=[parents['json']],
                       help='Fig. 7 on the bench: the compensated motor\'s E(jw) from recorded '
                       'chirp runs, over the designed E for the same Kpf')
    p.add_argument('bags', nargs='+', metavar='BAG', help='recorded chirp or PRBS runs '
                   '(lockstep), one per Kpf')
    p.add_argument('--plot', metavar='FILE', help='draw |E| measured over the design (PNG)')
    p.set_defaults(func=cmd_measure_e)

    p = sub.add_parser('sweep', parents=[parents['params'], parents['json'], parents['nodes'],
                                             parents['set']],
                       help='one recorded run per value of a parameter; the measured '
                       'trade-off over Z(Kpf)')
    p.add_argument('--param', required=True, metavar='NODE.NAME',
                   help='the parameter to sweep, e.g. gear_torque_compensator.Kpf')
    p.add_argument('--values', required=True, metavar='SPEC',
                   help='START:STOP:STEP (STOP included), e.g. 0:1:0.05, or A,B,C')
    p.add_argument('--scenario', default='fig16', choices=list(CASE_NAMES),
                   help='the experiment run for every value (default fig16)')
    p.add_argument('--output', '--bag-root', dest='bag_root', metavar='DIR', default='bags',
                   help='record into DIR/<YYYYmmdd-HHMMSS>_sweep_<scenario>_<name>/ (default: '
                   'bags)')
    p.add_argument('--plot', metavar='FILE',
                   help='draw the trade-off into FILE (default: sweep.png in the sweep folder)')
    p.set_defaults(func=cmd_sweep)
