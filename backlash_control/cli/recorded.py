"""``report``, ``replay``, ``whatif`` and ``bag``: a recorded run's metrics and plots, its
messages republished, one block re-run on its recorded inputs, and the bag itself (``bag info``,
``bag repair``)."""
from __future__ import annotations

from typing import Any

from ..core.metrics import BACKLASH_BAND_EDGE, run_metrics
from ..core.timebase import run_steps
from ..errors import BacklashControlError
from ..params import PLANT
from ..tools.recorded import load_recorded_run
from ..tools.replay import LOCKSTEP_NODES
from ..tools.workflows import case_entry, progress
from .common import print_json, settings
from .experiments import print_metrics_table


def cmd_report(args) -> int:
    from ..tools.bag import read_bag
    if 'whatif' in read_bag(args.bag, topics=[]).run_info:     # what `whatif` wrote
        from ..tools.whatif import whatif_report
        result = whatif_report(args.bag)
        print_json(result.as_dict()) if args.json else print_whatif(result)
        return 0
    run, cc, traj = load_recorded_run(args.bag, args.params)
    if traj.steps == 0:
        from ..tools.bag import BagError
        raise BagError(f'{args.bag}: the bag holds no complete step')
    metrics = run_metrics(traj, cc.node(PLANT))
    info = run.run_info
    from ..tools.parameter_events import parameter_changes
    entry = {**case_entry(info.get('scenario', 'unknown'), cc, info.get('mode', 'bag'),
                          traj.steps, metrics), 'bag': str(run.path)}
    entry['parameter_changes'] = parameter_changes(
        run.topics.get('parameter_events', []), run.log_times.get('parameter_events', []),
        cc.nodes)
    expected = run_steps(cc.node(PLANT))
    entry['complete'] = traj.steps == expected
    if not entry['complete']:
        progress(f'{args.bag}: incomplete run, {traj.steps} of {expected} steps recorded')
    if args.plot:
        from ..tools.plots import plot_responses
        path = plot_responses({entry['scenario']: traj}, {entry['scenario']: entry['title']},
                              args.plot, cc.plant_model.torque_limit,
                              marks={entry['scenario']: entry['parameter_changes']})
        progress(f'wrote {path}')
    if args.json:
        print_json(entry)
    else:
        print(f'{run.path}: {entry["scenario"]} ({entry["title"]}), {traj.steps} steps')
        print_metrics_table([entry])
        for c in entry['parameter_changes']:
            print(f't = {c["time"]:.4f} s: {c["node"]}.{c["name"]}: {c["old"]} -> {c["new"]}')
    return 0


#: Exit status of a replay that lost messages (:data:`.common.EXIT_CODES`: a check failed).
EXIT_LOST = 1


def cmd_replay(args) -> int:
    from ..tools.replay import replay, replay_lockstep
    if args.lockstep:
        given = [o for o, v in (('--topics', args.topics), ('--loop', args.loop),
                                ('--clock', args.clock), ('--start-offset', args.start_offset),
                                ('--rate', args.rate != 1.0)) if v]
        if given:
            raise BacklashControlError(f'--lockstep sends {args.lockstep}\'s own inputs, one '
                                       f'sample per answer: {", ".join(given)} does not apply')
        if args.output is not None:
            from ..tools.whatif import check_new_bag
            check_new_bag(args.output)
        run = replay_lockstep(args.bag, args.lockstep, wait=args.wait or 30.0,
                              answer_timeout=args.ack_timeout, progress=progress,
                              token=args.command_token)
        if args.output is not None:
            from ..tools.whatif import record_replay
            record_replay(args.output, args.bag, args.lockstep, run)
            progress(f'recorded the replay and {args.lockstep}\'s answers in {args.output} '
                     f'(`backlash-testbench report {args.output}`)')
        if args.json:
            print_json(run.as_dict())
        outputs = ', '.join(f'{k} {len(a)}' for k, a in run.answers.items())
        progress(f'lockstep: {len(run.samples)} samples of {args.bag} into {args.lockstep} in '
                 f'{run.wall_s:.2f} s, every one answered ({outputs})'
                 + (f'; {run.incomplete} recorded samples lacked an input and were not sent'
                    if run.incomplete else ''))
        return 0
    if args.output is not None:
        raise BacklashControlError('--output records a lockstep replay (--lockstep NODE: the '
                                   'inputs sent and the node\'s answers); a timed replay '
                                   'publishes into nodes that record nothing of their own')
    result = replay(args.bag, rate=args.rate, loop=args.loop, topics=args.topics,
                    start_offset=args.start_offset, clock=args.clock, wait=args.wait,
                    ack_timeout=args.ack_timeout, progress=progress, token=args.command_token)
    if args.json:
        print_json(result.as_dict())
    return print_replay(result, args.bag, args.allow_loss)


def print_replay(result, bag, allow_loss: bool) -> int:
    """What each topic's subscribers got, on standard error; the exit status (0, EXIT_LOST on a
    loss unless ``allow_loss``, 130 when interrupted)."""
    for account in result.topics.values():
        progress(account.summary())
    if result.achieved_rate < 0.9 * result.rate and not result.interrupted:
        progress(f'asked for {result.rate:g}x, ran at {result.achieved_rate:.3g}x: the '
                 'subscribers held the replay back (nothing is dropped to keep a rate)')
    sent = sum(a.published for a in result.topics.values())
    progress(f'replayed {sent} messages on {len(result.topics)} topics from {bag}')
    for line in result.losses:
        progress(f'LOST: {line}')
    if result.interrupted:
        progress('replay interrupted')
        return 130
    if result.losses and not allow_loss:
        progress('messages were lost (see above); --allow-loss accepts that')
        return EXIT_LOST
    return 0


def cmd_whatif(args) -> int:
    from ..tools.whatif import whatif
    result = whatif(args.bag, args.node, settings(args.set), params=args.params,
                    output=args.output, plot=args.plot, progress=progress)
    if args.json:
        print_json(result.as_dict())
    else:
        print_whatif(result)
    return 0


def cmd_bag(args) -> int:
    from ..tools.bag import read_bag
    from ..tools.bag_repair import repair_bag
    if args.action == 'repair':
        counts = repair_bag(args.bag)
        progress(f'repaired {args.bag}: ' + ', '.join(f'{t} {n}' for t, n in counts.items()))
        if args.json:
            print_json({'bag': str(args.bag), 'messages': counts})
        return 0
    run = read_bag(args.bag, topics=[])     # the counts are the metadata's: no message read
    info: dict[str, Any] = {'bag': str(run.path), 'duration_s': run.duration_ns * 1e-9,
            'messages': {t: run.message_counts.get(t, 0) for t in run.types},
            'types': run.types, 'files': run.files,
            'run': run.run_info, 'valid': run.invalid is None, 'invalid': run.invalid}
    if args.json:
        print_json(info)
        return 0
    print(f'{run.path}: {info["duration_s"]:.4f} s, {sum(info["messages"].values())} messages'
          + (f' in {len(run.files)} files ({", ".join(run.files)})' if len(run.files) > 1
             else '')
          + ('' if run.invalid is None else f'; NOT A VALID RUN: {run.invalid}'))
    for t, n in info['messages'].items():
        print(f'  /{t:<24} {n:>8}  {run.types[t]}')
    return 0


def register(sub, parents) -> None:
    """The commands' parsers."""
    p = sub.add_parser('report', parents=[parents['json']],
                       help='metrics and plots of a recorded run, from its bag')
    p.add_argument('bag', metavar='BAG', help='the bag folder')
    p.add_argument('--params', metavar='FILE',
                   help='parameter file, for bags that do not carry their configuration')
    p.add_argument('--plot', metavar='FILE', help='draw the response into FILE (PNG)')
    p.set_defaults(func=cmd_report)

    p = sub.add_parser('replay', parents=[parents['json']],
                       help='republish a recorded run with its recorded timing')
    p.add_argument('bag', metavar='BAG', help='the bag folder')
    p.add_argument('--rate', type=float, default=1.0, metavar='FACTOR',
                   help='speed factor (default 1)')
    p.add_argument('--loop', action='store_true', help='start again at the end, until Ctrl-C')
    p.add_argument('--topics', nargs='+', metavar='T', help='only these topics')
    p.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                   help='skip the first S seconds of the bag')
    p.add_argument('--clock', action='store_true',
                   help='publish /clock from the recorded times (the recorded /clock is skipped)')
    p.add_argument('--wait', type=float, default=0.0, metavar='S',
                   help='wait up to S seconds for a subscriber on every replayed topic '
                   '(--lockstep: for the node, default 30)')
    p.add_argument('--ack-timeout', type=float, default=10.0, metavar='S',
                   help='how long subscribers may take to acknowledge (with --lockstep: the '
                   'node to answer a sample) before that counts as lost (default 10)')
    p.add_argument('--allow-loss', action='store_true',
                   help='exit 0 even when a subscriber missed messages (they are still listed)')
    p.add_argument('--lockstep', metavar='NODE', choices=LOCKSTEP_NODES,
                   help='send NODE\'s recorded inputs one sample at a time, each when NODE has '
                   'answered the previous one: deterministic at any speed '
                   f'({", ".join(LOCKSTEP_NODES)})')
    p.add_argument('--output', metavar='DIR',
                   help='with --lockstep: record the inputs sent and NODE\'s answers into a new '
                   'bag DIR, which `report` compares with the recorded run')
    p.add_argument('--command-token', default='', metavar='TOKEN',
                   help='the run token of the nodes that take the replay: its loop samples go '
                   'out sealed for them (default \'\', as nodes started by hand have)')
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser('whatif', parents=[parents['json'], parents['set']],
                       help='one block with changed parameters on a recorded run\'s inputs '
                       '(open loop), against the recorded outputs')
    p.add_argument('bag', metavar='BAG', help='the bag folder')
    p.add_argument('--node', required=True, choices=LOCKSTEP_NODES, help='the block to re-run')
    p.add_argument('--params', metavar='FILE',
                   help='start from this parameter file instead of the one the bag carries')
    p.add_argument('--output', metavar='DIR',
                   help='record the new bag into DIR (default bags/<time>_whatif_<node>)')
    p.add_argument('--plot', metavar='FILE', help='recorded against what-if, into FILE (PNG)')
    p.set_defaults(func=cmd_whatif)

    p = sub.add_parser('bag', parents=[parents['json']],
                       help='a bag: info (topics, counts, validity) or repair (rebuild a bag '
                       'whose '
                       'recorder died from what its file holds)')
    p.add_argument('action', choices=('info', 'repair'),
                   help='info: topics, counts, validity; repair: rebuild a bag whose recorder '
                   'died from what its MCAP file holds')
    p.add_argument('bag', metavar='BAG', help='the bag folder')
    p.set_defaults(func=cmd_bag)


def print_whatif(result) -> None:
    """A what-if's report (:class:`~backlash_control.tools.whatif.WhatIfResult`) as text."""
    echo = print
    echo(f'{result.bag}: {result.node}, {result.samples} samples, '
         + (', '.join(f'{k} {v["recorded"]} -> {v["whatif"]}' for k, v in result.changes.items())
            or 'no change'))
    for cmp in result.outputs.values():
        if cmp.identical:
            echo(f'  {cmp.topic}: identical to the recorded run ({cmp.samples} samples, '
                 'bit for bit)')
            continue
        echo(f'  {cmp.topic}: RMS difference {cmp.rms_difference:.6g}, peak '
             f'{cmp.peak_difference:.6g}'
             f' over {cmp.samples} samples; above {BACKLASH_BAND_EDGE:g} rad/s: recorded '
             f'{cmp.hf_rms_recorded:.6g}, what-if {cmp.hf_rms_whatif:.6g} RMS'
             + (f'; {cmp.not_recorded} answered samples have no recorded output'
                if cmp.not_recorded else ''))
    if result.incomplete_samples:
        echo(f'  {result.incomplete_samples} recorded samples lacked an input and were not sent')
    echo(f'  outputs recorded in {result.output_bag}'
         + (f'; plot {result.plot}' if result.plot else ''))
    echo(f'  {result.note}')
