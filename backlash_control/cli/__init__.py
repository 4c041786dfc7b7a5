"""``backlash-testbench``: the command line, one module per family of commands.

- :mod:`.experiments` — ``design``, ``simulate``, ``reproduce``, ``run``;
- :mod:`.identification` — ``excite``, ``identify``, ``sweep``;
- :mod:`.recorded` — ``report``, ``replay``, ``whatif``, ``bag``;
- :mod:`.param` — ``param get|set|list``;
- :mod:`.robust` — ``robust`` (the Kpf of a population of benches).

Every subcommand reads the parameter file (``--params``, default ``config/testbench.yaml``), prints a
readable summary, or one JSON object with ``--json``, and exits non-zero with a one-line reason on bad
input (2), on an interrupt (130).
"""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

from .. import __version__, interrupts
from ..errors import BacklashControlError
from . import experiments, identification, param, recorded, robust
from .common import parents


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='backlash-testbench',
        description='Odai-Hori gear torque compensation on a two-inertia testbench with backlash.')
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
        return 2
    except KeyboardInterrupt:
        print(f'backlash-testbench {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
