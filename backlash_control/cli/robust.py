"""``robust``: the Kpf that holds over a population of benches (a spread of plant parameters)."""
from __future__ import annotations

import datetime
import sys
from pathlib import Path

from ..core.robust import DEFAULT_CHUNK
from ..core.sweep import parse_values
from ..errors import ConfigError
from ..params.scenarios import CASE_NAMES
from ..tools.workflows import progress
from .common import configured, print_json, settings


def cmd_robust(args) -> int:
    from tqdm import tqdm

    from ..params.spread import draw_benches, read_spread
    from ..tools import robust  # numba and Dask: only for this command
    if args.resume and (args.spread or args.output):
        raise ConfigError('robust: --resume DIR continues a study with its own settings; '
                          '--spread and --output start a new one (not both)')
    benches = None
    if args.resume:
        folder = Path(args.resume)
        study = robust.load(folder)
    else:
        if not args.spread:
            raise ConfigError('robust: --spread FILE is needed (or --resume DIR)')
        from ..params.scenarios import case_config
        # the scenario's settings first, --set after them (as every command applies them)
        config = case_config(args.scenario, configured(args)).with_overrides(settings(args.set))
        spreads = read_spread(args.spread)
        study = robust.Study.make(config, args.scenario, parse_values(args.values), spreads,
                                  args.samples, args.seed, args.chunk_size,
                                  parse_values(args.margins) if args.margins else None)
        # every bench drawn and validated before a folder is made or anything runs
        benches = draw_benches(study.config(), spreads, study.samples, study.seed)
        stamp = datetime.datetime.now().strftime('%Y%m%d-%H%M%S')
        folder = Path(args.output or Path('bags') / f'{stamp}_robust_{study.scenario}')
        robust.start(study, folder)
        progress(f'robust: {study.samples} benches x {len(study.values)} Kpf, '
                 f'chunks of {study.chunk_size}, into {folder}')
    bar = tqdm(total=study.samples, desc='robust', unit='bench', file=sys.stderr,
               dynamic_ncols=True)

    def advance(done: int, total: int) -> None:
        bar.n = done
        bar.refresh()

    try:
        report = robust.run(study, folder, args.workers, args.scheduler, advance, progress,
                            benches)
    except KeyboardInterrupt:
        bar.close()
        kept = len(list((folder / robust.CHUNK_FOLDER).glob('*.json')))
        progress(f'robust: interrupted; {kept} finished chunks kept in {folder}: continue with '
                 f'--resume {folder}')
        raise
    bar.close()
    if args.json:
        print_json(report)
        return 0
    q = report['quantiles']
    margins = report.get('Kd_margin')
    head = (('Kd margin',) if margins else ()) + (
        'Kpf', 'backlash p95', 'shaft p95', 'overshoot p95', 'index med', 'index p95', 'unstable',
        'saturated')
    print(''.join(f'{h:>14}' for h in head))

    def cell(v, fmt='.4g'):
        return f'{"inf":>14}' if v is None else f'{v:>14{fmt}}'

    for j, v in enumerate(report['values']):
        print((f'{margins[j]:>14g}' if margins else '') + f'{v:>14g}'
              + cell(q['backlash_vib_speed']['p95'][j])
              + cell(q['shaft_vib']['p95'][j]) + cell(q['overshoot_pct']['p95'][j])
              + cell(q['measured_index']['median'][j]) + cell(q['measured_index']['p95'][j])
              + f'{report["unstable_fraction"][j]:>14.1%}'
              + f'{report["saturated_fraction"][j]:>14.1%}')
    if margins:
        print(f'robust Kd margin = {report["robust_Kd_margin"]} (eq. 19)')
    print(f'robust Kpf = {report["robust_Kpf"]} (best p95 of the measured index over '
          f'{len(report["samples"])} benches); nominal Kpf* = {report["nominal_Kpf"]:.4f} (Z); '
          f'the nominal bench alone measures best at {report["nominal_measured_Kpf"]}')
    if report['failed']:
        print(f'{len(report["failed"])} runs diverged (listed in robust.json, "failed")')
    print(f'wrote {folder / robust.RESULT_FILE}, {report["plot"]}'
          + (f', {report["params_file"]}' if 'params_file' in report else ''))
    return 0


def register(sub, parents) -> None:
    p = sub.add_parser('robust', parents=[parents['params'], parents['json'], parents['set'],
                                             parents['rate']],
                       help='the Kpf that holds over a population of benches (Latin hypercube '
                       'over a spread of plant parameters), on Dask')
    p.add_argument('--spread', metavar='FILE', help='YAML: plant parameter -> {uniform: [lo, '
                   'hi]} | {normal: [mean, std]} | {list: [...]}, optionally relative: true '
                   '(fractions of the nominal value); see config/spread.yaml')
    p.add_argument('--samples', type=int, default=100, metavar='N',
                   help='number of benches (default 100)')
    p.add_argument('--values', default='0:1:0.05', metavar='SPEC',
                   help='the Kpf grid, START:STOP:STEP or A,B,C (default 0:1:0.05)')
    p.add_argument('--margins', metavar='SPEC', help='also try these Kd margins m of eq. (19), '
                   'Kd = -(1 - m) Jmn, with every Kpf (START:STOP:STEP or A,B,C; default: the '
                   'file\'s); the robust choice is then a pair')
    p.add_argument('--scenario', default='fig16', choices=list(CASE_NAMES),
                   help='the experiment every bench runs (default fig16; its Kpf is the grid\'s)')
    p.add_argument('--seed', type=int, default=0, help='seed of the sample and of every '
                   'bench\'s noise (default 0)')
    p.add_argument('--workers', type=int, default=2, metavar='N',
                   help='local Dask workers, one process each (default 2; 0: in this process)')
    p.add_argument('--scheduler', metavar='tcp://HOST:PORT',
                   help='run on this existing Dask cluster instead of a local one')
    p.add_argument('--chunk-size', type=int, default=DEFAULT_CHUNK, metavar='B',
                   help=f'benches per task (default {DEFAULT_CHUNK})')
    p.add_argument('--output', metavar='DIR', help='study folder (default: '
                   'bags/<YYYYmmdd-HHMMSS>_robust_<scenario>)')
    p.add_argument('--resume', metavar='DIR', help='continue the study in DIR (its settings; '
                   'the finished chunks are kept)')
    p.set_defaults(func=cmd_robust)
