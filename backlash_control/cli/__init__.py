"""``backlash-testbench``: the command line, one module per family of commands.

- :mod:`.experiments` — ``design``, ``simulate``, ``reproduce``, ``run``;
- :mod:`.identification` — ``excite``, ``identify``, ``sweep``;
- :mod:`.recorded` — ``report``, ``replay``, ``whatif``, ``bag``;
- :mod:`.param` — ``param get|set|list``;
- :mod:`.robust` — ``robust`` (the Kpf of a population of benches);
- :mod:`.bench` — ``bench up|start|stop|reset|status|down`` (the bench by hand).

Every subcommand reads the parameter file (``--params``, default ``config/testbench.yaml``), prints
a readable summary, or one JSON object with ``--json``, and exits with a status of
:data:`.common.EXIT_CODES` (a one-line reason for every non-zero one): 2 on bad input, 3 when the
bench tripped, 4 when another publisher's messages reached the run, 130 on an interrupt.
"""
from __future__ import annotations

import argparse
import logging
import sys
import warnings
from typing import Sequence

from .. import __version__, interrupts
from ..errors import BacklashControlError, RenamedParameterWarning
from . import bench, experiments, identification, param, recorded, robust
from .common import exit_codes_text, parents


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='backlash-testbench',
        description='Odai-Hori gear torque compensation on a two-inertia testbench with backlash.',
        epilog=exit_codes_text(), formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--version', action='version', version=f'%(prog)s {__version__}')
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    shared = parents()
    for family in (experiments, identification, param, recorded, robust, bench):
        family.register(sub, shared)
    # every command's --help: what it does, an example, and what its exit status means
    helps = {a.dest: a.help for a in sub._choices_actions}
    for name, command in sub.choices.items():
        said = helps[name] or name
        command.description = said[0].upper() + said[1:] + '.'
        command.epilog = ('example:\n' + ''.join(f'  {line}\n' for line in EXAMPLES[name])
                          + '\n' + exit_codes_text())
        command.formatter_class = argparse.RawDescriptionHelpFormatter
    return parser


#: One example per command, as its --help shows it.
EXAMPLES = {
    'design': ['backlash-testbench design --control-period 1e-3 --command-delay 1'],
    'simulate': ['backlash-testbench simulate --scenario fig16 --plot fig16.png'],
    'reproduce': ['backlash-testbench reproduce --mode processes --figures out/figures'],
    'run': ['backlash-testbench run --scenario fig16 --retune '
            '0.2:gear_torque_compensator.Kpf=0.5'],
    'excite': ['backlash-testbench excite --kind chirp --output bags/chirp'],
    'identify': ['backlash-testbench identify bags/chirp bags/reversal '
                 '--write-params config/identified.yaml'],
    'measure-e': ['backlash-testbench measure-e bags/fig7_kpf0 bags/fig7_kpf1 --plot fig7.png'],
    'sweep': ['backlash-testbench sweep --param gear_torque_compensator.Kpf --values 0.3:1:0.05'],
    'param': ['backlash-testbench param set gear_torque_compensator Kpf 0.6'],
    'report': ['backlash-testbench report bags/reference/fig16 --plot fig16.png'],
    'replay': ['backlash-testbench replay bags/reference/fig16 --topics joint_states --rate 10'],
    'whatif': ['backlash-testbench whatif bags/reference/fig16 --node gear_torque_observer '
               '--set gear_torque_observer.bandwidth=2000.0'],
    'bag': ['backlash-testbench bag info bags/reference/fig16'],
    'robust': ['backlash-testbench robust --spread config/spread.yaml --samples 200'],
    'bench': ['backlash-testbench bench up --params config/bench.yaml',
              'backlash-testbench bench start', 'backlash-testbench bench status',
              'backlash-testbench bench stop', 'backlash-testbench bench reset',
              'backlash-testbench bench down'],
}


class _LineHandler(logging.StreamHandler):
    """The command line's handler of the tools' log: installed once however often asked."""


def show_progress() -> None:
    """The tools' progress and warnings (logger ``backlash_control``) on standard error, one
    line each, as the command line has always shown them."""
    log = logging.getLogger('backlash_control')
    if not any(isinstance(h, _LineHandler) for h in log.handlers):
        handler = _LineHandler(sys.stderr)
        handler.setFormatter(logging.Formatter('%(message)s'))
        log.addHandler(handler)
    log.setLevel(logging.INFO)
    log.propagate = False


def one_line_warnings(command: str) -> None:
    """The package's own warnings (an old bag's renamed parameter) as one line each, once, named
    by the command, not as Python's file:line and source line; every other warning as Python
    shows it."""
    said: set[str] = set()
    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if not issubclass(category, RenamedParameterWarning):
            default(message, category, filename, lineno, file, line)
            return
        if str(message) not in said:
            said.add(str(message))
            print(f'backlash-testbench {command}: warning: {message}', file=sys.stderr)
    warnings.showwarning = show


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    show_progress()
    one_line_warnings(args.command)
    interrupts.install()         # Ctrl-C and SIGTERM unwind: nodes stopped, bag finalized
    try:
        return args.func(args)
    except BacklashControlError as exc:
        print(f'backlash-testbench {args.command}: error: {exc}', file=sys.stderr)
        return getattr(exc, 'exit_code', 2)
    except KeyboardInterrupt:
        print(f'backlash-testbench {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
