"""Wall-clock bridge timing (prints figures; asserts nothing).

    make bench

First the CiA 402 cycle alone: bridge and emulated drive in one process on python-can's virtual
bus, in lockstep, CPU per period with canopen's PDO path and with the struct codecs.

Then {processes, composed} x {``sim_realtime``, ``cia402`` with the emulated drive as a process of
its own} x {1, 2, 5 kHz}, 30 s each (``BENCH_BRIDGE_SECONDS``): achieved rate, jitter (lateness
against the schedule) p99/max, missed deadlines (ticks later than one period), the fraction of
periods with a fresh command, the command age (periods from a sample to the torque applied for it:
1 on a drive and in the twin) and the time one period's work takes. Last, five runs of fig17 over
wall-clock ``cia402`` at 1 kHz, each against its lockstep twin (``run --twin``).
"""
import json
import os
import subprocess
import sys
from pathlib import Path

EXE = Path(sys.executable).parent / 'backlash-testbench'


#: The bridge's backends on the wall clock: the simulated bench, and CiA 402 with the emulated
#: drive in the bridge's process (virtual bus) or as a process of its own (UDP loopback).
BACKENDS = {
    'sim_realtime': ('plant.backend=sim_realtime',),
    'cia402, drive in-process': ('plant.backend=cia402', 'plant.can.interface=virtual'),
    'cia402, drive process': ('plant.backend=cia402', 'plant.can.interface=backlash_udp',
                              'plant.can.channel=0'),
}


#: The plant on a core of its own, the other nodes on the other one (``cpu_affinity``).
PINNED = ('*.cpu_affinity=[0]', 'plant.cpu_affinity=[1]')


def run(rate_hz, rt_priority, seconds=30.0, backend=BACKENDS['sim_realtime'], extra=(),
        composed=False, args=()):
    """fig17 on the wall clock (``seconds`` None: the scenario's own duration); the run's JSON,
    or None and the error's last line."""
    period = 1.0 / rate_hz
    bandwidth = min(8000.0, 0.6 * 3.14159 / period)
    sets = [*backend, *extra, f'*.control_period={period!r}',
            f'gear_torque_observer.bandwidth={bandwidth!r}', 'plant.watchdog_periods=1000000',
            f'plant.rt_priority={rt_priority}',
            # timing, not physics: above 1 kHz fig17's sampled loop with a drive's delay is
            # unstable, which the start check refuses unless told
            'plant.allow_unstable_start=true']
    if seconds is not None:
        sets.append(f'plant.scenario.duration={seconds!r}')
    out = subprocess.run(
        [str(EXE), 'run', '--scenario', 'fig17', '--no-record', '--json', *args,
         *(['--composed'] if composed else []), *[a for kv in sets for a in ('--set', kv)]],
        capture_output=True, text=True, timeout=(seconds or 10.0) * 4 + 120)
    if out.returncode != 0:
        return None, out.stderr.strip().splitlines()[-1]
    return json.loads(out.stdout), None


def cia402_cycle(codec, periods=3000):
    """CPU seconds per period of write + read (bridge and drive, every thread of the process)."""
    import time

    from backlash_control.core.model import PlantModel
    from backlash_control.params import PLANT, load_config
    from plant_node.cia402 import Cia402Backend
    model = PlantModel.from_params(load_config().node(PLANT))
    drive = Cia402Backend(model, 1e-3, lockstep=True, channel=f'bench_{codec}', pdo_codec=codec)
    try:
        drive.enable()
        for _ in range(200):
            drive.write(0.1, 0.0)
            drive.read()
        t0 = time.process_time()
        for _ in range(periods):
            drive.write(0.1, 0.0)
            drive.read()
        return (time.process_time() - t0) / periods
    finally:
        drive.close()


def twin_runs(tries=5):
    """Issue 24, point 4: fig17 over wall-clock CiA 402 at 1 kHz in the layout that owns the
    period (the drive as a process; the loop thread under SCHED_FIFO on the last CPU alone),
    each run against its lockstep twin (``run --twin``: the recorded ages, the drive's
    resolution)."""
    within = 0
    for i in range(tries):
        r, err = run(1000, 50, None, BACKENDS['cia402, drive process'],
                     (f'plant.loop_cpu={max(os.sched_getaffinity(0))}',), composed=True,
                     args=('--twin',))
        if r is None:
            print(f'twin run {i + 1}: failed: {err}')
            continue
        twin, b = r['twin'], r['bridge']
        within += twin['within']
        cells = ', '.join(
            f'{c["metric"]} {c["run"]:.3g} vs {c["reference"]:.3g} ('
            + (f'{c["difference"] * 100:+.0f} %' if c['kind'] == 'relative'
               else f'{c["difference"]:+.1f}') + ')' for c in twin['comparison'])
        t = b['timing']
        print(f'twin run {i + 1}: {cells}; {b["missing_commands"]} of '
              f'{t.get("periods", r["steps"])} periods without a fresh command, command age p50 '
              f'{t.get("command_age_p50_periods")} '
              f'periods (the twin replays each period\'s recorded age); '
              f'{"within" if twin["within"] else "OUTSIDE"}')
    print(f'fig17 over wall-clock cia402 at 1 kHz: {within} of {tries} runs within the twin\'s '
          'tolerances (backlash_vib_speed and shaft_vib 10 %, overshoot 3 points)')


def main():
    for codec in ('canopen', 'struct'):
        cpu = min(cia402_cycle(codec) for _ in range(3))
        print(f'CiA 402 cycle in lockstep, bridge and drive in one process, PDOs by {codec}: '
              f'{cpu * 1e6:.0f} us CPU per period (best of 3)')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', '96')
    seconds = float(os.environ.get('BENCH_BRIDGE_SECONDS', '30'))
    pinned = PINNED if len(os.sched_getaffinity(0)) >= 2 else ()
    # The matrix, each in the configuration measured best for it: processes with the
    # bridge under SCHED_FIFO 50 on a core of its own; composed at ordinary scheduling (FIFO on
    # the loop thread starved the executor sharing its process). One ordinary processes run for
    # reference.
    cases = [('processes', 'sim_realtime', 1000, 0, ())]
    cases += [(mode, name, rate, 50 if mode == 'processes' else 0,
               pinned if mode == 'processes' else ())
              for mode in ('processes', 'composed')
              for name in ('sim_realtime', 'cia402, drive process')
              for rate in (1000, 2000, 5000)]
    for mode, name, rate, prio, extra in cases:
        r, err = run(rate, prio, seconds, BACKENDS[name], extra, composed=mode == 'composed')
        label = f'{mode}, {name}, {rate / 1000:g} kHz, {seconds:g} s, ' + (
            f'SCHED_FIFO {prio}' if prio else 'ordinary scheduling') + (
            ', plant on CPU 1, the rest on CPU 0' if extra else '')
        if r is None:
            print(f'{label}: failed: {err}')
            continue
        t, b = r['bridge']['timing'], r['bridge']
        fresh = 1.0 - b['missing_commands'] / max(1, t.get('periods', r['steps']))
        print(f'{label}: achieved {t["achieved_rate_hz"]:,.0f} Hz, jitter p99 '
              f'{t["jitter_p99_s"] * 1e6:.0f} us max {t["jitter_max_s"] * 1e6:.0f} us, '
              f'missed deadlines {t["missed_deadlines"]} of {t.get("periods")}, fresh commands '
              f'{fresh * 100:.1f} %, command age p50 {t.get("command_age_p50_periods")} p99 '
              f'{t.get("command_age_p99_periods")} periods, at 1 in '
              f'{t.get("command_age_one_fraction", 0) * 100:.1f} %, work p50 '
              f'{t["work_p50_s"] * 1e6:.0f} us')
    twin_runs()

if __name__ == '__main__':
    main()
