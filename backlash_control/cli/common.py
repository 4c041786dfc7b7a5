"""What every command shares: JSON output, the shared options (argparse parents), ``--set``."""
from __future__ import annotations

import argparse
import json
import math
import sys
from contextlib import contextmanager
from typing import Any, Sequence

from ..params import TestbenchConfig, load_config, parse_setting
from ..params.scenarios import CASE_NAMES, at_rate, get_case
from ..tools.live_view import DEFAULT_HOST, DEFAULT_PORT
from ..tools.processes import InvalidRunError, TrippedRunError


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


def settings(texts: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``--set NODE.NAME=VALUE`` options as overrides, applied (and checked) all at once, after
    the scenario's own settings."""
    overrides: dict[str, dict[str, Any]] = {}
    for text in texts:
        for node, values in parse_setting(text).items():
            overrides.setdefault(node, {}).update(values)
    return overrides


def configured(args) -> TestbenchConfig:
    """The parameter file at the command's ``--control-period``/``--command-delay`` (for the
    commands that have them)."""
    config = load_config(args.params)
    if hasattr(args, 'control_period'):
        config = at_rate(config, args.control_period, args.command_delay)
    return config


@contextmanager
def live_view(args):
    """The live view ``--foxglove`` asks for (None without it), closed when the command ends."""
    if getattr(args, 'foxglove', None) is None:
        yield None
        return
    from ..tools.live_view import LiveView
    from ..tools.workflows import progress
    with LiveView(args.foxglove, args.foxglove_host) as view:
        progress(f'live view: {view.url} (Foxglove app: Open connection, Foxglove WebSocket; '
                 'layout docs/foxglove_layout.json)')
        yield view


EXIT_TRIPPED = TrippedRunError.exit_code
#: What the command line's exit status means (every subcommand; ``--help`` lists them).
EXIT_CODES = (
    (0, 'done'),
    (1, 'a check failed: a replay lost messages, a node rejected a parameter, the bridge '
     'refused a bench command'),
    (2, 'bad input (a parameter, a file, a bag) or a run that failed; one line says which'),
    (EXIT_TRIPPED, 'the bench tripped: the bridge latched a fault during the run (zero torque '
     'from then on), whether the run went on to its end or stopped there'),
    (InvalidRunError.exit_code, 'the run is not valid: another publisher\'s messages reached its '
     'topics'),
    (130, 'interrupted (Ctrl-C, SIGTERM); what was recorded is kept'),
)


def exit_codes_text() -> str:
    """The epilog of ``--help``: :data:`EXIT_CODES`, one per line."""
    return 'exit status:\n' + '\n'.join(f'  {code:<4} {what}' for code, what in EXIT_CODES)


def bridge_faults(entries) -> list[str]:
    """One sentence per run whose bridge tripped (``entries``: run reports with ``bridge``)."""
    out = []
    for e in entries:
        bridge = e.get('bridge') or {}
        if bridge.get('fault'):
            step = bridge.get('fault_step')
            at = f' at step {step}' if step is not None else ''
            out.append(f'FAULT in {e["scenario"]}: the bridge tripped{at}: {bridge["fault"]}. '
                       'Zero torque from then on: the metrics describe a stopped bench')
    return out


def report_faults(entries, text: bool) -> int:
    """Say every trip of ``entries`` (on stdout ahead of a text summary, and on stderr); the
    exit status: :data:`EXIT_TRIPPED` if a bridge tripped, else 0."""
    faults = bridge_faults(entries)
    for line in faults:
        if text:
            print(line)
        print(f'backlash-testbench: {line}', file=sys.stderr)
    return EXIT_TRIPPED if faults else 0


def names(scenario: str) -> list[str]:
    """The scenarios ``--scenario`` names (``all``: every one)."""
    return list(CASE_NAMES) if scenario == 'all' else [get_case(scenario).name]


def parents() -> dict[str, argparse.ArgumentParser]:
    """The option groups several commands share, written once.

    ``params``: the parameter file; ``json``: one JSON object; ``nodes``: how the nodes run
    (``--composed``, ``--no-record``); ``set``: what a run may override (``--set``); ``rate``:
    the control period and command delay (``--control-period``, ``--command-delay``).
    """
    params = argparse.ArgumentParser(add_help=False)
    params.add_argument('--params', metavar='FILE', help='ROS 2 parameter file (default: '
                        'config/testbench.yaml of the source tree, else the installed package\'s '
                        'share/backlash_control/config/testbench.yaml)')
    json_ = argparse.ArgumentParser(add_help=False)
    json_.add_argument('--json', action='store_true', help='print one JSON object')
    nodes = argparse.ArgumentParser(add_help=False)
    nodes.add_argument('--composed', action='store_true',
                       help='the four nodes in this process and one executor (default: processes)')
    nodes.add_argument('--no-record', action='store_true', help='do not record bags')
    nodes.add_argument('--keep-logs', action='store_true',
                       help='keep the nodes\' logs of a run that is not recorded (a recorded run '
                       'keeps them in its bag, a failed one always; default: removed)')
    nodes.add_argument('--max-bag-size', type=int, default=0, metavar='BYTES',
                       help='go on in a new file of the bag once the open one holds this many '
                       'bytes, as rosbag2 records (default 0: one file)')
    nodes.add_argument('--max-bag-duration', type=float, default=0.0, metavar='S',
                       help='go on in a new file of the bag once the open one spans this many '
                       'seconds of log time (default 0: no limit)')
    nodes.add_argument('--foxglove', nargs='?', type=int, const=DEFAULT_PORT, metavar='PORT',
                       help='serve the run\'s topics live to the Foxglove app (WebSocket, '
                       f'default port {DEFAULT_PORT}; 0: any free port)')
    nodes.add_argument('--foxglove-host', default=DEFAULT_HOST, metavar='HOST',
                       help=f'interface the live view listens on (default {DEFAULT_HOST}, this '
                       'host only; 0.0.0.0 opens it to the network)')
    set_ = argparse.ArgumentParser(add_help=False)
    set_.add_argument('--set', action='append', default=[], metavar='NODE.NAME=VALUE',
                      help='override a parameter of the file, after the scenario\'s own '
                      'settings (*.NAME: every node), e.g. plant.command_delay_periods=1; '
                      'repeatable')
    rate = argparse.ArgumentParser(add_help=False)
    rate.add_argument('--control-period', type=float, metavar='T',
                      help='control period Tc (s) for every node; the observer bandwidth becomes '
                      'min(the file\'s, 0.6 pi/Tc)')
    rate.add_argument('--command-delay', type=int, metavar='N',
                      help='periods from a sample to the period its command is applied in '
                      '(plant.command_delay_periods; 1: as a drive)')
    return {'params': params, 'json': json_, 'nodes': nodes, 'set': set_, 'rate': rate}


def bag_split(args):
    """The split of the bags a command records (``--max-bag-size``, ``--max-bag-duration``)."""
    from ..tools.bag import BagSplit
    return BagSplit(getattr(args, 'max_bag_size', 0), getattr(args, 'max_bag_duration', 0.0))
