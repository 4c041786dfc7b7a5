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
- two runs at once: on one domain the second is refused; without a domain both run, apart;
- the loop hears only its own: one wall-stamped joint_states and one speed_reference into a
  lockstep fig16 run (not one command differs from the undisturbed run; no stall), the same
  joint_states into a wall-clock run (the bridge trips), a rogue that copies the run's seal (none
  of its torque applied, its commands in the bag), a rogue joining during a 10 kHz preflight (the
  verdict is the foreign publisher, exit 4, not a stall);
- lifecycle abuse of a bridge started by hand (bench/lifecycle_abuse.py): every refused
  transition leaves it up and answering, shutdown from active is a quick stop;
- a parameter flood (bench/flood.py) during a wall-clock run in the layout that owns the period
  (1 kHz, the levers), A/B/A: the loop's age-1 fraction with the flood against without it.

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
FLOOD = Path(__file__).with_name('flood.py')
ABUSE = Path(__file__).with_name('lifecycle_abuse.py')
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
            # from the run's first command on (after the preflight), at ten points of a second
            seen = self.wait_line(p, 'the loop is closed')
            time.sleep(0.1 * (i % 10))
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

    def rogue_process(self, *args) -> subprocess.Popen:
        """bench/rogue.py with ``args``, started before a run and listening when this returns."""
        rogue = subprocess.Popen([sys.executable, str(ROGUE), str(ROGUE_TORQUE), *args],
                                 env=self.env, start_new_session=True, stdout=subprocess.PIPE,
                                 stderr=subprocess.DEVNULL, text=True)
        rogue.stdout.readline()                     # "rogue: listening"
        return rogue

    def strays(self) -> None:
        """One stray sample on each loop input (the issue's first two rows), the rogue that
        copies the run's seal, and a rogue joining a 10 kHz wall-clock run's preflight."""
        import json

        import numpy as np

        from backlash_control.params import load_config
        from backlash_control.params.scenarios import case_config
        from backlash_control.params.wiring import simulate
        from backlash_control.tools.bag import read_bag
        from backlash_control.tools.recorded import trajectory_from_topics
        config = case_config('fig16', load_config(Path(__file__).parents[1] / 'config' /
                                                  'testbench.yaml'))
        reference = simulate(config)['motor_torque_command']
        cases = (('stray joint_states + speed_reference (lockstep)', [],
                  (('--stray', 'joint_states'), ('--stray', 'speed_reference'))),
                 ('rogue copying the seal (lockstep)', [], (('--copy-seal',),)),
                 ('stray joint_states (wall clock)',
                  WALL + ['--set', 'plant.watchdog_periods=1000'], (('--stray', 'joint_states'),)))
        for label, args, modes in cases:
            bag = self.bag()
            join = '1.5' if args else '0.01'         # wall clock: 0.5 s after the preflight
            rogues = [self.rogue_process('--join-after', join, *m) for m in modes]
            p = self.start('--scenario', 'fig16', '--composed', '--bag-dir', str(bag), *args)
            rc, err = self.finish(p, timeout=240)
            for r in rogues:
                os.killpg(r.pid, signal.SIGKILL)
                r.wait()
            try:
                run = read_bag(bag)
                status = json.loads(run.topics['testbench_status'][-1].data)
                refused = {t: len(m) for t, m in run.topics.items() if 'refused' in t and m}
                commands = trajectory_from_topics(run.topics, config.control_period)[
                    'motor_torque_command']
            except Exception as exc:  # noqa: BLE001 - a row of the table, not a crash
                self.record(label, False, f'bag unreadable: {exc}')
                continue
            if args:    # wall clock: the bridge trips on the stranger (the inputs keep only the
                # newest sample: a stray the next sample overwrote was never taken, nor counted)
                ok = rc == 4 and (status['fault'] or '').startswith('foreign ')
                detail = f'rc {rc}, fault: {status["fault"]}, refused {refused}'
            else:
                differ = int(np.sum(~np.isclose(commands, reference, rtol=1e-9, atol=1e-12)))
                ok = (rc == 4 and len(commands) == len(reference) and differ == 0
                      and 'stalled' not in err and bool(refused) and status['fault'] is None)
                detail = (f'rc {rc}, {differ} of {len(reference)} commands differ, refused '
                          f'{refused}')
            self.record(label, ok, detail)
        p = self.start('--scenario', 'fig16', '--composed', '--no-record',
                       '--set', 'plant.backend=sim_realtime',
                       '--set', 'gear_torque_observer.bandwidth=8000.0', '--preflight', '2')
        self.wait_line(p, 'all nodes up and matched')
        rogue = subprocess.Popen([sys.executable, str(ROGUE), str(ROGUE_TORQUE)], env=self.env,
                                 start_new_session=True, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL)
        rc, err = self.finish(p, timeout=120)
        os.killpg(rogue.pid, signal.SIGKILL)
        rogue.wait()
        last = err.strip().splitlines()[-1] if err.strip() else ''
        self.record('rogue in a 10 kHz preflight', rc == 4 and 'stalled' not in err
                    and '/rogue' in err, f'rc {rc}: {last[-160:]}')

    def lifecycle_abuse(self) -> None:
        """bench/lifecycle_abuse.py against a bridge started by hand: refused transitions, a
        shutdown from active in a run, a command after it; the bridge up and answering."""
        import json

        from backlash_control.params import PLANT, load_config
        from backlash_control.params.files import write_params_file
        params = write_params_file(load_config(Path(__file__).parents[1] / 'config' /
                                               'testbench.yaml').with_overrides(
            {PLANT: {'initial_state': 'unconfigured', 'scenario.duration': 60.0,
                     'control_period': 0.001}}), self.root / 'abuse.yaml')
        plant = subprocess.Popen([str(Path(EXE).with_name('plant_node')), '--ros-args',
                                  '--params-file', str(params)], env=self.env,
                                 start_new_session=True, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True)
        self.wait_line(plant, 'waiting for /plant/change_state', timeout=60)
        res = subprocess.run([sys.executable, str(ABUSE)], env=self.env, capture_output=True,
                             text=True, timeout=180)
        up = plant.poll() is None
        os.killpg(plant.pid, signal.SIGINT)
        self.finish(plant, timeout=30)
        try:
            out = json.loads(res.stdout.splitlines()[-1])
        except (IndexError, ValueError):
            self.record('lifecycle abuse', False, f'rc {res.returncode}: '
                        f'{res.stderr.strip()[-90:]}')
            return
        ok = (up and out['activate_first'] is False and out['configure_again'] is False
              and out['shutdown'] and out['after_shutdown'] == 'finalized'
              and out['samples'] == [0, 1_000_000]
              and out['status']['fault'] == 'deactivated (lifecycle): quick stop')
        self.record('lifecycle abuse', ok, f'activate first {out["activate_first"]}, configure '
                    f'twice {out["configure_again"]}, after shutdown {out["after_shutdown"]}, '
                    f'bridge up {up}')

    def flood(self, runs: int = 3) -> None:
        """A/B/A...: the owning layout at 1 kHz with the levers, without and with a parameter
        flood on the compensator (bench/flood.py), ``runs`` of each interleaved; the age-1
        fractions' medians within 0.02, or within the spread of the runs without it (this
        machine's noise)."""
        import json
        import statistics
        args = ['--scenario', 'fig17', '--composed', '--no-record', '--json', *WALL, *RT,
                '--set', 'plant.loop_cpu=1', '--set', 'gear_torque_compensator.Kpf=0.6']
        fractions: dict[str, list[float]] = {'quiet': [], 'flood': []}
        rounds = []
        for i in range(2 * runs + 1):
            mode = 'quiet' if i % 2 == 0 else 'flood'
            p = self.start(*args)
            flood = None
            if mode == 'flood':
                self.wait_line(p, 'preflight:')
                flood = subprocess.Popen([sys.executable, str(FLOOD), '--seconds', '3.0',
                                          '--values', '0.6', '0.61'], env=self.env,
                                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                         text=True, start_new_session=True)
            out, _ = p.communicate(timeout=240)
            if flood is not None:
                rounds.append(flood.communicate(timeout=60)[0].strip().splitlines()[-1:])
            try:
                fractions[mode].append(json.loads(out)['bridge']['timing'][
                    'command_age_one_fraction'])
            except (ValueError, KeyError, TypeError):
                self.record('parameter flood (owning, 1 kHz)', False, f'a {mode} run failed')
                return
        quiet, flooded = (statistics.median(fractions[m]) for m in ('quiet', 'flood'))
        noise = max(fractions['quiet']) - min(fractions['quiet'])
        ok = abs(quiet - flooded) <= max(0.02, noise)
        self.record('parameter flood (owning, 1 kHz)', ok,
                    f'age 1: without {", ".join(f"{f:.3f}" for f in fractions["quiet"])}, with '
                    f'{", ".join(f"{f:.3f}" for f in fractions["flood"])} (medians {quiet:.3f} '
                    f'/ {flooded:.3f}); {"; ".join(r[0] for r in rounds if r)}')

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
    c.strays()
    c.lifecycle_abuse()
    c.flood()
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
