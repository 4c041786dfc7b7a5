"""``bench up|start|stop|reset|status|down``: the bench procedure of docs/bench.md without a ROS
install (:mod:`backlash_control.tools.bench`)."""
from __future__ import annotations

from ..tools import bench
from ..tools.workflows import progress
from .common import EXIT_TRIPPED, configured, print_json, settings

#: What each action does, as ``bench --help`` lists it.
ACTIONS = {
    'up': 'start the nodes (the layout that owns the period; --processes: four processes) and '
          'bring the bridge up: configure, activate',
    'start': 'start the run (/plant/start: the loop\'s periods, model and stability checked '
             'first)',
    'stop': 'quick stop: zero torque now, latched as the fault "stop requested" (/plant/stop)',
    'reset': 'clear a latched fault (/plant/reset_fault: the drive\'s fault reset, re-enabled)',
    'status': 'the bridge\'s lifecycle state, the run state and the last fault (exit 3 with a '
              'fault latched)',
    'down': 'stop every node bench up started (the bridge: a quick stop first)',
}


def cmd_bench(args) -> int:
    if args.action == 'up':
        config = configured(args)
        if args.set:
            config = config.with_overrides(settings(args.set))
        state = bench.up(config, composed=not args.processes, progress=progress)
        if args.json:
            print_json({'pids': state.pids, 'logs': state.logs, 'params_file': state.params_file})
        return 0
    if args.action == 'down':
        ended = bench.down(progress=progress)
        if args.json:
            print_json(ended)
        return 0
    if args.action == 'status':
        s = bench.status(args.timeout)
        print_json(s) if args.json else print(bench.status_text(s))
        return EXIT_TRIPPED if s['fault'] else 0
    message = bench.trigger(args.action, args.timeout)
    print_json({'message': message}) if args.json else print(message)
    return 0


def register(sub, parents) -> None:
    """The command's parser."""
    p = sub.add_parser('bench', parents=[parents['params'], parents['json'], parents['rate'],
                                         parents['set']],
                       help='the bench by hand: up, start, stop, reset, status, down')
    p.add_argument('action', choices=tuple(ACTIONS), metavar='ACTION',
                   help='; '.join(f'{a}: {what}' for a, what in ACTIONS.items()))
    p.add_argument('--processes', action='store_true',
                   help='up: the four nodes as four processes (default: one process whose loop '
                   'owns the period, testbench_container)')
    p.add_argument('--timeout', type=float, default=bench.ANSWER_TIMEOUT_S, metavar='S',
                   help='how long to wait for the bridge\'s answer (default '
                   f'{bench.ANSWER_TIMEOUT_S:g} s)')
    p.set_defaults(func=cmd_bench)
