"""A long run on the wall clock, measured minute by minute (prints figures; exit 1 if a bound
failed).

    make soak                  # 10 minutes
    make soak SOAK_S=3600      # an hour

fig17 at the bench profile (config/bench.yaml: 1 kHz, SCHED_FIFO, the loop on a CPU of its own)
in the layout that owns the period (``run --composed``), recorded, with a Foxglove client
connected to the live view the whole time (``--no-live`` leaves it out). Each minute: the
resident memory of every process of the run (the launcher with its recorder and live view, the
loop's container), their total, that minute's achieved rate and age-1 fraction (from the
bridge's ``/diagnostics`` counts), the bag's size on disk and the messages the live client got.
At the end: the recording check (published = received = written, per topic), and whether a
figure drifted:

- memory: every process together grows by at most ``--max-growth`` MiB a minute after the first
  minute (least squares), and stays under ``--max-total`` MiB;
- age 1: the last quarter of the minutes is not lower than the first quarter by more than
  ``--max-age-drop`` (points of a per cent) and by more than two standard errors of that
  difference (single minutes move by several points on a shared machine: a drop within its own
  noise is no drift);
- the bench did not trip (a trip is said, with its step and reason; the run goes on at zero
  torque and the rest is still measured);
- the bag: every topic's counts agree (the run itself refuses a bag that does not).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from backlash_control.tools.session import DomainClaim, tool_session
from backlash_control.tools.soak import MemorySampler, quarter_drift, slope_mb_per_min

ROOT = Path(__file__).resolve().parents[1]
EXE = Path(sys.executable).parent / 'backlash-testbench'
SUBPROTOCOL = 'foxglove.sdk.v1'


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--seconds', type=float, default=float(os.environ.get('SOAK_S', 600)),
                   help='how long the run lasts (s; SOAK_S, default 600)')
    p.add_argument('--every', type=float, default=60.0, help='a row every so many s (60)')
    p.add_argument('--output', type=Path, default=ROOT / 'out' / 'soak',
                   help='where the bag and the run\'s log go (out/soak)')
    p.add_argument('--params', default=str(ROOT / 'config' / 'bench.yaml'))
    p.add_argument('--no-live', action='store_true', help='no Foxglove client')
    p.add_argument('--max-bag-size', type=int, default=0, metavar='BYTES',
                   help='split the bag at this size, as run does (default 0: one file)')
    p.add_argument('--max-growth', type=float, default=1.0, help='MiB a minute (1)')
    p.add_argument('--max-total', type=float, default=400.0, help='MiB (400)')
    p.add_argument('--max-age-drop', type=float, default=1.0, help='points of %% (1)')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='passed to run')
    return p.parse_args(argv)


class BridgeCounts:
    """The newest ``plant: safety`` counts heard on /diagnostics (``periods``, ``loop_s``,
    ``age_known_periods``, ``age_one_periods``), on a ROS node of this process."""

    def __init__(self):
        self.latest: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='diagnostics', daemon=True)

    def start(self):
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _run(self):

        from backlash_control.ros.block_node import subscription
        from backlash_control.ros.interfaces import DIAGNOSTICS
        keys = ('periods', 'loop_s', 'age_known_periods', 'age_one_periods')

        def heard(msg):
            for s in msg.status:
                if s.name == 'plant: safety':
                    values = {v.key: v.value for v in s.values}
                    if all(k in values for k in keys):
                        self.latest = {k: float(values[k]) for k in keys}

        with tool_session('soak_listener') as (node, executor):
            subscription(node, DIAGNOSTICS, heard)
            while not self._stop.is_set():
                executor.spin_once(timeout_sec=0.2)


class LiveClient:
    """A Foxglove client on the run's live view, subscribed to every channel, counting what it
    gets (as the app would take it, the whole run)."""

    def __init__(self):
        self.messages = 0
        self.url: str | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True,
                                        name='live_client')

    def connect(self, url: str):
        self.url = url
        self._thread.start()
        return self

    async def _run(self):
        import websockets
        try:
            async with websockets.connect(self.url, subprotocols=[SUBPROTOCOL],
                                          max_size=None) as ws:
                subscribed = 0
                async for frame in ws:
                    if isinstance(frame, str):
                        msg = json.loads(frame)
                        if msg.get('op') == 'advertise':
                            subs = [{'id': subscribed + i + 1, 'channelId': c['id']}
                                    for i, c in enumerate(msg['channels'])]
                            subscribed += len(subs)
                            await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
                    else:
                        self.messages += 1
        except (OSError, websockets.ConnectionClosed):
            return                        # the run ended


def bag_bytes(folder: Path) -> int:
    """Every file of the bag (a split bag's open one is in a staging folder of its own)."""
    return sum(f.stat().st_size for f in folder.rglob('*.mcap')) if folder.exists() else 0


def main(argv=None) -> int:
    args = parse_args(argv)
    out = args.output
    out.mkdir(parents=True, exist_ok=True)
    bag = out / 'bag'
    if bag.exists():
        import shutil
        shutil.rmtree(bag)
    claim = DomainClaim({})               # a free domain; the run claims it again for itself
    domain = claim.domain
    claim.release()
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    cmd = [str(EXE), 'run', '--scenario', 'fig17', '--params', args.params, '--composed',
           '--json', '--bag-dir', str(bag), '--set', f'plant.scenario.duration={args.seconds!r}',
           *[a for kv in args.set for a in ('--set', kv)],
           *(['--max-bag-size', str(args.max_bag_size)] if args.max_bag_size else []),
           *([] if args.no_live else ['--foxglove', '0'])]
    print(f'soak: {args.seconds:g} s of fig17 at {args.params} (owning layout, recorded'
          f'{"" if args.no_live else ", a live client"}), ROS_DOMAIN_ID={domain}', flush=True)
    log = (out / 'run.log').open('w')
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sampler = MemorySampler(run.pid, every_s=2.0).start()
    counts = BridgeCounts().start()
    live = LiveClient()

    def read_stderr():
        for line in run.stderr:
            log.write(line)
            log.flush()
            if 'live view: ws://' in line and not args.no_live and live.url is None:
                live.connect(line.split('live view: ')[1].split()[0])
    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    stdout: list[str] = []
    threading.Thread(target=lambda: stdout.extend(run.stdout), daemon=True).start()

    rows, last = [], None
    t0 = time.monotonic()
    header = False
    while run.poll() is None:
        time.sleep(min(1.0, max(0.0, t0 + args.every * (len(rows) + 1) - time.monotonic())))
        if time.monotonic() < t0 + args.every * (len(rows) + 1) or not sampler.samples:
            continue
        mem = sampler.samples[-1]
        c = dict(counts.latest)
        row = {'t_s': mem.t_s, 'memory': mem.by_process, 'total_mb': mem.total_mb,
               'bag_mb': bag_bytes(bag) / 2**20, 'live_messages': live.messages}
        if c and last:
            span = c['loop_s'] - last['loop_s']
            known = c['age_known_periods'] - last['age_known_periods']
            row['rate_hz'] = (c['periods'] - last['periods']) / span if span > 0 else None
            row['age_one'] = ((c['age_one_periods'] - last['age_one_periods']) / known
                              if known > 0 else None)
        elif c:
            row['rate_hz'] = c['periods'] / c['loop_s'] if c['loop_s'] > 0 else None
            row['age_one'] = (c['age_one_periods'] / c['age_known_periods']
                              if c['age_known_periods'] else None)
        last = c or last
        rows.append(row)
        if not header:
            print(f'{"t s":>6} {"total MiB":>10}  {"processes (MiB)":<44} {"rate Hz":>8} '
                  f'{"age 1":>7} {"bag MiB":>8} {"live msgs":>10}', flush=True)
            header = True
        procs = ', '.join(f'{n} {v:.0f}' for n, v in mem.by_process.items() if v >= 1.0)
        rate = f'{row["rate_hz"]:8.1f}' if row.get('rate_hz') else f'{"-":>8}'
        age = f'{row["age_one"] * 100:6.2f}%' if row.get('age_one') is not None else f'{"-":>7}'
        print(f'{row["t_s"]:>6.0f} {row["total_mb"]:>10.1f}  {procs:<44} {rate} {age} '
              f'{row["bag_mb"]:>8.1f} {row["live_messages"]:>10}', flush=True)
    sampler.stop()
    counts.stop()
    reader.join(timeout=5.0)
    log.close()
    time.sleep(0.5)
    failures = []
    text = ''.join(stdout)
    entry = json.loads(text) if text.strip().startswith('{') else {}   # a tripped run's too
    fault = (entry.get('bridge') or {}).get('fault')
    if fault:
        # a machine event on the bench (a noisy neighbour starving the chain past the
        # watchdog); the run goes on at zero torque, its memory and counts still measured
        print(f'\nthe bench tripped at step {entry["bridge"].get("fault_step")}: {fault}')
        failures.append(f'the bench tripped: {fault}')
    elif run.returncode != 0:
        failures.append(f'the run failed (exit {run.returncode}); its log: {out / "run.log"}')
        print(''.join((out / 'run.log').read_text().splitlines(True)[-5:]), end='')
    recording = entry.get('recording') or {}
    bad = [t for t, c in recording.items()
           if c['written'] != c['received'] or c['published'] not in (None, c['written'])]
    if recording:
        js = recording.get('joint_states', {})
        print(f'\nbag: {bag_bytes(bag) / 2**20:.1f} MiB, joint_states published '
              f'{js.get("published")}, written {js.get("written")}; every topic\'s counts '
              + ('agree' if not bad else f'DISAGREE on {", ".join(bad)}'))
    if bad:
        failures.append(f'the bag\'s counts disagree on {", ".join(bad)}')
    samples = sampler.samples
    # while the run ran, every process of it up: not the launcher's read-back at the end (the
    # run's columns and metrics, which grow with the run's length), nor the nodes' exit
    width = max((len(s.by_process) for s in samples), default=0)
    running = [s for s in samples if len(s.by_process) == width]
    since, until = min(60.0, args.seconds / 2), running[-1].t_s if running else float('inf')
    peak = max(s.total_mb for s in running) if running else float('nan')
    at_end = max((s.total_mb for s in samples if s.t_s > until), default=float('nan'))
    growth = slope_mb_per_min(samples, since, until)
    print(f'memory: peak {peak:.1f} MiB for all processes together while the run ran, growth '
          f'after the first minute {growth:+.2f} MiB a minute (bound {args.max_growth:g}, total '
          f'under {args.max_total:g}); {at_end:.1f} MiB while the launcher read the run back')
    names = max((s.by_process for s in running), key=len, default={})
    for name in names:
        print(f'  {name:<28} {slope_mb_per_min(samples, since, until, name):+.2f} MiB a minute')
    if growth > args.max_growth:
        failures.append(f'memory grows by {growth:.2f} MiB a minute')
    if peak > args.max_total:
        failures.append(f'memory peaked at {peak:.1f} MiB')
    # the minutes of the run (every process up), not the launcher's read-back after it
    ages = [r['age_one'] * 100 for r in rows
            if r.get('age_one') is not None and len(r['memory']) == width]
    if len(ages) >= 2:
        # a drift, not one noisy minute: the first quarter of the minutes against the last
        d = quarter_drift(ages)
        print(f'age 1: {d.first:.2f} % over the first {d.minutes} row(s), {d.last:.2f} % over '
              f'the last {d.minutes} ({d.drop:+.2f} points lower, standard error '
              f'{d.standard_error:.2f}; a drift: more than {args.max_age_drop:g} and than two '
              f'standard errors); per row {min(ages):.2f}-{max(ages):.2f} %')
        if d.drifted(args.max_age_drop):
            failures.append(f'the age-1 fraction fell by {d.drop:.2f} points')
    if not args.no_live:
        print(f'live view: the client got {live.messages} messages')
    (out / 'soak.json').write_text(json.dumps({'rows': rows, 'peak_mb': peak,
                                               'read_back_mb': at_end,
                                               'growth_mb_per_min': growth,
                                               'failures': failures}, indent=1))
    for f in failures:
        print(f'FAILED: {f}')
    print('soak: ' + ('every figure within its bound' if not failures else 'failed'))
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
