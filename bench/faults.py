"""``make faults``: the fault campaign, over real processes, with a table of what happened.

- the watchdog: kill -9 of the compensator in a wall-clock run (fig17, 1 kHz), N times; every run
  must trip within the watchdog time + one period (+ the lateness this machine allows);
- kill -9 of each node in turn in lockstep: the run fails naming it, the bag is readable;
- SIGINT and SIGTERM of the launcher: exit 130 / 143, the bag is readable;
- kill -9 of the launcher: its nodes are gone, the bag is repaired, the next run on the domain
  runs;
- a rogue publisher (bench/rogue.py: 5 N*m on motor_torque_command, the sample's stamp) joins a
  lockstep and a wall-clock run: none of its torque applied, every refused command in the bag, the
  run invalid (exit 4), the wall-clock bridge tripped;
- two runs at once: on one domain the second is refused; without a domain both run, apart.

Bounded: every run has a timeout and stops by itself; everything stays on this host (loopback,
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST). Exit 1 if any try failed.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from plant_node.safety import SafetySupervisor

EXE = str(Path(sys.executable).parent / 'backlash-testbench')
WALL = ['--set', 'plant.backend=sim_realtime', '--set', '*.control_period=0.001',
        '--set', 'gear_torque_observer.bandwidth=1800.0', '--set', 'plant.scenario.duration=5.0']
#: The bridge as a bench runs it: SCHED_FIFO (a starved process cannot keep any deadline; without
#: it 3 of 20 tries tripped late or not at all while this machine was busy). --no-rt leaves it out.
RT = ['--set', 'plant.rt_priority=50']
ROGUE = Path(__file__).with_name('rogue.py')
ROGUE_TORQUE = 5.0
LIMIT_MS = 10.0 + 1.0 + 5.0      # watchdog 10 periods + one period + 5 ms lateness
NODES = ('plant', 'gear_torque_observer', 'speed_controller', 'gear_torque_compensator')


def children(pid: int) -> list[int]:
    out = []
    for d in os.listdir('/proc'):
        if d.isdigit():
            try:
                with open(f'/proc/{d}/stat') as f:
                    if int(f.read().rsplit(')', 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except OSError:
                pass
    return out


def cmdline(pid: int) -> str:
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return f.read().replace(b'\0', b' ').decode(errors='replace')
    except OSError:
        return ''


def alive(pid: int) -> bool:
    return bool(cmdline(pid))


class Campaign:
    def __init__(self, root: Path, domain: int):
        self.root = root
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
                        ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', MPLBACKEND='Agg')
        self.rows: list[tuple[str, bool, str]] = []
        self.n = 0

    def start(self, *args, env=None):
        return subprocess.Popen([EXE, 'run', *args], env=env or self.env, cwd=self.root,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)

    def wait_line(self, proc, needle: str, timeout: float = 90.0) -> str:
        """Read the run's stderr until a line holds ``needle`` (or it ends, or time is up)."""
        import selectors
        sel = selectors.DefaultSelector()
        sel.register(proc.stderr, selectors.EVENT_READ)
        seen, deadline = '', time.monotonic() + timeout
        while needle not in seen:
            left = deadline - time.monotonic()
            if left <= 0 or not sel.select(left):
                break
            line = proc.stderr.readline()
            if not line:
                break
            seen += line
        sel.close()
        return seen

    def finish(self, proc, timeout: float = 90.0) -> tuple[int, str]:
        try:
            _, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            _, err = proc.communicate()
        return proc.returncode, err

    def bag_ok(self, bag: Path) -> bool:
        return subprocess.run([EXE, 'bag', 'info', str(bag)], env=self.env, cwd=self.root,
                              capture_output=True).returncode == 0

    def record(self, what: str, ok: bool, detail: str) -> None:
        self.rows.append((what, ok, detail))
        print(f'  {"ok  " if ok else "FAIL"} {what:<44} {detail}', flush=True)

    def bag(self) -> Path:
        self.n += 1
        return self.root / f'bag{self.n:03d}'

    def long_run(self, settle_s: float):
        """A recorded lockstep fig16 run of 30 s, up and matched, ``settle_s`` into it."""
        bag = self.bag()
        p = self.start('--scenario', 'fig16', '--set', 'plant.scenario.duration=30.0',
                       '--bag-dir', str(bag))
        self.wait_line(p, 'all nodes up and matched')
        time.sleep(settle_s)
        return p, bag

    # ------------------------------------------------------------------ the tries
    def watchdog(self, tries: int, realtime: bool = True) -> list[float]:
        times = []
        for i in range(tries):
            bag = self.bag()
            p = self.start('--scenario', 'fig17', *WALL, *(RT if realtime else []),
                           '--bag-dir', str(bag))
            seen = self.wait_line(p, 'all nodes up and matched')
            time.sleep(1.0 + 0.1 * (i % 10))
            victims = [c for c in children(p.pid) if 'gear_torque_compensator' in cmdline(c)]
            for v in victims:
                os.kill(v, signal.SIGKILL)
            rc, err = self.finish(p)
            err = seen + err
            ms = gap = None
            tripped = SafetySupervisor.watchdog_trip_times(err)
            if tripped is not None:
                ms, gap = tripped
                times.append(ms)
            if ms is None and 'at step 0 of' in err:
                # killed before it had sent a single command: the watchdog is armed by the first
                # one, and nothing but zero torque was ever applied; not a try of the watchdog
                self.record(f'watchdog, kill -9 compensator #{i + 1}', True,
                            'not armed: the compensator had sent no command yet (zero torque '
                            'throughout)')
                continue
            ok = ms is not None and ms <= LIMIT_MS and self.bag_ok(bag)
            self.record(f'watchdog, kill -9 compensator #{i + 1}', ok,
                        f'tripped after {ms:.3f} ms (its previous check {gap} ms before)'
                        if ms is not None else 'NO TRIP')
        return times

    def kill_each_node(self) -> None:
        for name in NODES:
            p, bag = self.long_run(2.0)
            exe = 'plant_node' if name == 'plant' else name
            for v in [c for c in children(p.pid) if exe in cmdline(c)]:
                os.kill(v, signal.SIGKILL)
            rc, err = self.finish(p)
            named = f'node {name} was killed by SIGKILL' in err
            self.record(f'kill -9 of {name} (lockstep)', rc != 0 and named and self.bag_ok(bag),
                        f'rc {rc}, named: {named}, bag readable: {self.bag_ok(bag)}')

    def signal_launcher(self) -> None:
        for sig, want in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
            p, bag = self.long_run(1.0)
            nodes = children(p.pid)
            p.send_signal(sig)
            rc, _ = self.finish(p)
            left = [c for c in nodes if alive(c)]
            self.record(f'{sig.name} to the launcher',
                        rc == want and not left and self.bag_ok(bag),
                        f'rc {rc} (want {want}), nodes left {len(left)}, bag readable: '
                        f'{self.bag_ok(bag)}')

    def kill_launcher(self) -> None:
        p, bag = self.long_run(2.0)
        nodes = children(p.pid)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        t0 = time.monotonic()
        while any(alive(c) for c in nodes) and time.monotonic() - t0 < 15:
            time.sleep(0.1)
        gone_s = time.monotonic() - t0
        left = [c for c in nodes if alive(c)]
        for c in left:
            os.kill(c, signal.SIGKILL)
        repaired = subprocess.run([EXE, 'bag', 'repair', str(bag)], env=self.env, cwd=self.root,
                                  capture_output=True, text=True)
        nxt = self.start('--scenario', 'fig16', '--no-record')
        rc, _ = self.finish(nxt, timeout=240)
        self.record('kill -9 of the launcher', not left and repaired.returncode == 0 and rc == 0,
                    f'nodes gone after {gone_s:.1f} s ({len(left)} left), repair rc '
                    f'{repaired.returncode} ({repaired.stderr.strip()[:60]}...), next run rc {rc}')

    def rogue(self) -> None:
        """A foreign node (bench/rogue.py, 5 N*m) joins a run once the loop is closed: none of
        its torque applied, every refused command in the bag, the run invalid (exit 4), and on
        the wall clock the bridge tripped."""
        import json

        import numpy as np

        from backlash_control.tools.bag import read_bag
        for label, args in (('lockstep', []), ('wall clock', WALL + ['--set',
                                                                    'plant.watchdog_periods=1000'])):
            bag = self.bag()
            p = self.start('--scenario', 'fig16', '--composed', '--bag-dir', str(bag), *args,
                           '--set', 'plant.scenario.duration=3.0')
            self.wait_line(p, 'the loop is closed')
            rogue = subprocess.Popen([sys.executable, str(ROGUE), str(ROGUE_TORQUE)],
                                     env=self.env, start_new_session=True,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            rc, err = self.finish(p, timeout=240)
            os.killpg(rogue.pid, signal.SIGKILL)
            rogue.wait()
            try:
                run = read_bag(bag)
                status = json.loads(run.topics['testbench_status'][-1].data)
                applied = np.array([m.effort[0] for m in run.topics['joint_states']])
                refused = len(run.topics.get('plant/refused_commands', []))
            except Exception as exc:  # noqa: BLE001 - a row of the table, not a crash
                self.record(f'rogue publisher ({label})', False, f'bag unreadable: {exc}')
                continue
            tripped = (status['fault'] or '').startswith('foreign ')
            ok = (rc == 4 and '/rogue' in err and not np.any(applied == ROGUE_TORQUE)
                  and 0 < status['foreign_commands'] <= refused
                  and (tripped if label == 'wall clock' else status['fault'] is None))
            self.record(f'rogue publisher ({label})', ok,
                        f'rc {rc}, refused {status["foreign_commands"]} (bag {refused}), '
                        f'rogue torque applied {int(np.sum(applied == ROGUE_TORQUE))} times, '
                        f'fault: {status["fault"]}')

    def concurrent(self) -> None:
        first = self.start('--scenario', 'fig16', '--composed', '--no-record',
                           '--set', 'plant.scenario.duration=3.0')     # long enough to overlap
        self.wait_line(first, 'ROS_DOMAIN_ID=')
        second = self.start('--scenario', 'fig16', '--composed', '--no-record')
        rc2, err2 = self.finish(second)
        rc1, _ = self.finish(first)
        refused = rc2 == 2 and 'is taken by another' in err2 and 'Traceback' not in err2
        self.record('two runs, one domain', rc1 == 0 and refused, f'first rc {rc1}, second rc '
                    f'{rc2}: {err2.strip().splitlines()[-1][:70]}')
        env = {k: v for k, v in self.env.items() if k != 'ROS_DOMAIN_ID'}
        runs = [self.start('--scenario', 'fig16', '--composed', '--no-record', env=env)
                for _ in range(2)]
        results = [self.finish(r) for r in runs]
        domains = [err.split('ROS_DOMAIN_ID=')[1].split()[0] if 'ROS_DOMAIN_ID=' in err else '?'
                   for _, err in results]
        ok = all(rc == 0 for rc, _ in results) and domains[0] != domains[1]
        self.record('two runs, no domain given', ok, f'rc {[rc for rc, _ in results]}, domains '
                    f'{domains}')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument('--tries', type=int, default=20, help='watchdog tries (default 20)')
    ap.add_argument('--domain', type=int, default=90, help='ROS domain of the campaign')
    ap.add_argument('--no-rt', action='store_true',
                    help='watchdog tries without SCHED_FIFO for the bridge')
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix='backlash_faults_'))
    c = Campaign(root, args.domain)
    print(f'fault campaign in {root} (ROS_DOMAIN_ID={args.domain})', flush=True)
    t0 = time.monotonic()
    times = c.watchdog(args.tries, realtime=not args.no_rt)
    c.kill_each_node()
    c.signal_launcher()
    c.kill_launcher()
    c.rogue()
    c.concurrent()
    failed = [r for r in c.rows if not r[1]]
    print()
    print(f'{"what":<46} {"tries":>5} {"passed":>6}')
    groups: dict[str, list[bool]] = {}
    for what, ok, _ in c.rows:
        groups.setdefault(what.split(' #')[0], []).append(ok)
    for what, oks in groups.items():
        print(f'{what:<46} {len(oks):>5} {sum(oks):>6}')
    if times:
        print(f'watchdog trip after the last command: min {min(times):.3f} ms, max '
              f'{max(times):.3f} ms, limit {LIMIT_MS:g} ms ({len(times)} of {args.tries} tripped)')
    print(f'{len(c.rows) - len(failed)} passed, {len(failed)} failed '
          f'({time.monotonic() - t0:.0f} s)')
    if not failed:
        shutil.rmtree(root, ignore_errors=True)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
