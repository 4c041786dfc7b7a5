"""Wall-clock bridge timing, and the lockstep twin against the bench (prints figures; asserts
nothing).

    make bench                    # BENCH_BRIDGE_SECONDS=30 by default

1. The lever: fig17 at 1 kHz, four nodes as processes, ``sim_realtime``, without and with
   ``--realtime`` (every thread of every node process SCHED_FIFO 50) and with the spinning period
   wait (``plant.spin_wait``).
2. The matrix: {processes, composed} x {sim_realtime, cia402 with the emulated drive as its own
   process} x {1, 2, 5 kHz}, each with ``--realtime`` and the spinning wait: achieved rate, jitter
   (lateness against the schedule) p99/max, missed deadlines (ticks later than one period), the
   fraction of periods with a fresh command, and the time one period's work takes.
3. The twin: fig17 over wall-clock cia402 at 1 kHz, processes, ``--realtime``, five runs in a row,
   each against the lockstep simulation with one period of command delay at the same rate
   (``simulate``, which a lockstep run equals to 1e-9), with the tolerance it is held to.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

EXE = Path(sys.executable).parent / 'backlash-testbench'

#: The bridge's backends on the wall clock: the simulated bench, and CiA 402 with the emulated
#: drive as a process of its own (UDP loopback), as a drive on a bus is.
BACKENDS = {
    'sim_realtime': ('plant.backend=sim_realtime',),
    'cia402': ('plant.backend=cia402', 'plant.can.interface=backlash_udp', 'plant.can.channel=0'),
}
#: The spinning wait the realtime rows use (s before each deadline).
SPIN_WAIT = 2e-4
#: What the twin must meet (issue 13, item 4): relative for the vibrations, points for overshoot.
TWIN_TOLERANCE = {'backlash_vib_speed': 0.10, 'shaft_vib': 0.10, 'overshoot_pct': 3.0}


def bandwidth(period):
    return min(8000.0, 0.6 * 3.14159 / period)


def wall_settings(rate_hz, backend):
    period = 1.0 / rate_hz
    return [*backend, f'*.control_period={period!r}',
            f'gear_torque_observer.bandwidth={bandwidth(period)!r}']


def run(rate_hz, backend, seconds, realtime=True, composed=False, spin=SPIN_WAIT,
        watch=True):
    sets = wall_settings(rate_hz, backend) + [f'plant.spin_wait={spin!r}']
    if seconds is not None:
        sets.append(f'plant.scenario.duration={seconds!r}')
    if not watch:
        sets.append('plant.watchdog_periods=1000000')
    args = [str(EXE), 'run', '--scenario', 'fig17', '--no-record', '--json',
            *(['--realtime'] if realtime else []), *(['--composed'] if composed else [])]
    for s in sets:
        args += ['--set', s]
    out = subprocess.run(args, capture_output=True, text=True,
                         timeout=(seconds or 3.0) * 4 + 120)
    if out.returncode != 0:
        return None, (out.stderr.strip().splitlines() or ['(no output)'])[-1]
    return json.loads(out.stdout), None


def timing_line(label, r, err):
    if r is None:
        return f'{label}: failed: {err}'
    t, b = r['bridge']['timing'], r['bridge']
    fresh = 1.0 - b['missing_commands'] / max(1, r['steps'])
    return (f'{label}: achieved {t["achieved_rate_hz"]:,.0f} Hz, jitter p99 '
            f'{t["jitter_p99_s"] * 1e6:.0f} us max {t["jitter_max_s"] * 1e6:.0f} us, missed '
            f'deadlines {t["missed_deadlines"]} of {r["steps"]}, fresh commands '
            f'{fresh * 100:.2f} %, work p50 {t["work_p50_s"] * 1e6:.0f} us')


def twin_metrics(rate_hz):
    """fig17 in the lockstep simulation at ``rate_hz`` with one period of command delay."""
    from backlash_control.core.metrics import run_metrics
    from backlash_control.params import PLANT, load_config
    from backlash_control.params.scenarios import at_rate, case_config
    from backlash_control.params.wiring import simulate
    config = at_rate(load_config(None), 1.0 / rate_hz, 1)
    config = config.with_overrides(
        {'gear_torque_observer': {'bandwidth': bandwidth(1.0 / rate_hz)}})
    cc = case_config('fig17', config)
    return run_metrics(simulate(cc), cc.node(PLANT))


def within(key, bench, twin):
    if bench is None or twin is None:
        return False
    if key == 'overshoot_pct':
        return abs(bench - twin) <= TWIN_TOLERANCE[key]
    return abs(bench - twin) <= TWIN_TOLERANCE[key] * abs(twin)


def main():
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    seconds = float(os.environ.get('BENCH_BRIDGE_SECONDS', '30'))
    print(f'## 1. the levers: fig17, processes, sim_realtime, 1 kHz, {seconds:g} s', flush=True)
    for label, kw in (('ordinary scheduling', dict(realtime=False, spin=0.0)),
                      ('--realtime', dict(realtime=True, spin=0.0)),
                      (f'--realtime, spin_wait {SPIN_WAIT * 1e6:.0f} us', dict(realtime=True))):
        r, err = run(1000, BACKENDS['sim_realtime'], seconds, watch=False, **kw)
        print(timing_line(f'  {label}', r, err), flush=True)
    print(f'## 2. --realtime, spin_wait {SPIN_WAIT * 1e6:.0f} us, {seconds:g} s each', flush=True)
    for composed in (False, True):
        for name, backend in BACKENDS.items():
            for rate in (1000, 2000, 5000):
                r, err = run(rate, backend, seconds, composed=composed, watch=False)
                label = (f'  {"composed " if composed else "processes"} {name:<12} '
                         f'{rate / 1000:g} kHz')
                print(timing_line(label, r, err), flush=True)
    print('## 3. the twin: fig17 over wall-clock cia402, 1 kHz, processes, --realtime, against '
          'the lockstep simulation with one period of delay', flush=True)
    twin = twin_metrics(1000)
    print('  tolerance: ' + ', '.join(
        f'{k} {"±%g points" % v if k == "overshoot_pct" else "±%g %%" % (v * 100)}'
        for k, v in TWIN_TOLERANCE.items()))
    print('  twin:  ' + ', '.join(f'{k} {twin[k]:.4g}' for k in TWIN_TOLERANCE))
    for k in range(5):
        r, err = run(1000, BACKENDS['cia402'], None)
        if r is None:
            print(f'  run {k + 1}: failed: {err}')
            continue
        m = r['metrics']
        verdict = all(within(key, m[key], twin[key]) for key in TWIN_TOLERANCE)
        print(f'  run {k + 1}: ' + ', '.join(
            f'{key} {m[key]:.4g} ({"ok" if within(key, m[key], twin[key]) else "OUT"})'
            for key in TWIN_TOLERANCE) + f' -> {"within" if verdict else "NOT within"}; '
            f'fresh commands {(1 - r["bridge"]["missing_commands"] / r["steps"]) * 100:.2f} %',
            flush=True)


if __name__ == '__main__':
    main()
