"""``backlash-testbench``: the command line, one module per family of commands.

- :mod:`.experiments` — ``design``, ``simulate``, ``reproduce``, ``run``;
- :mod:`.identification` — ``excite``, ``identify``, ``sweep``;
- :mod:`.recorded` — ``report``, ``replay``, ``whatif``, ``bag``;
- :mod:`.param` — ``param get|set|list``;
- :mod:`.robust` — ``robust`` (the Kpf of a population of benches).

Every subcommand reads the parameter file (``--params``, default ``config/testbench.yaml``), prints a
readable summary, or one JSON object with ``--json``, and exits with a status of
:data:`.common.EXIT_CODES` (a one-line reason for every non-zero one): 2 on bad input, 3 when the
bench tripped, 4 when another publisher's messages reached the run, 130 on an interrupt.
"""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

from .. import __version__, interrupts
from ..errors import BacklashControlError
from . import experiments, identification, param, recorded, robust
from .common import exit_codes_text, parents


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='backlash-testbench',
        description='Odai-Hori gear torque compensation on a two-inertia testbench with backlash.',
        epilog=exit_codes_text(), formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--version', action='version', version=f'%(prog)s {__version__}')
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    shared = parents()
    for family in (experiments, identification, param, recorded, robust):
        family.register(sub, shared)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
