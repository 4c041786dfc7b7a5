"""Wall-clock bridge timing (prints figures; asserts nothing).

    make bench

First the CiA 402 cycle alone: bridge and emulated drive in one process on python-can's virtual
bus, in lockstep, CPU per period with canopen's PDO path and with the struct codecs.

``sim_realtime`` with all four nodes as processes, 30 s at 1 kHz and at the paper's 10 kHz,
with and without a SCHED_FIFO plant loop, the plant on a core of its own, and ``cia402`` at 1 kHz with the emulated drive in the
bridge's process and in a process of its own: achieved rate, period and jitter (lateness against the
schedule) p50/p99/max, missed deadlines (ticks later than one period), periods without a fresh
command, and the time one period's work takes.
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


def run(rate_hz, rt_priority, seconds=30.0, backend=BACKENDS['sim_realtime'], extra=()):
    period = 1.0 / rate_hz
    bandwidth = min(8000.0, 0.6 * 3.14159 / period)
    sets = [a for b in (*backend, *extra) for a in ('--set', b)]
    out = subprocess.run(
        [str(EXE), 'run', '--scenario', 'fig17', '--no-record', '--json', *sets,
         '--set', f'*.control_period={period!r}',
         '--set', f'gear_torque_observer.bandwidth={bandwidth!r}',
         '--set', f'plant.scenario.duration={seconds!r}', '--set', 'plant.watchdog_periods=1000000',
         '--set', f'plant.rt_priority={rt_priority}'],
        capture_output=True, text=True, timeout=seconds * 4 + 120)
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


def main():
    for codec in ('canopen', 'struct'):
        cpu = min(cia402_cycle(codec) for _ in range(3))
        print(f'CiA 402 cycle in lockstep, bridge and drive in one process, PDOs by {codec}: '
              f'{cpu * 1e6:.0f} us CPU per period (best of 3)')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', '96')
    seconds = float(os.environ.get('BENCH_BRIDGE_SECONDS', '30'))
    cases = [('sim_realtime', rate, prio, ()) for rate in (1000, 10000) for prio in (0, 50)]
    cases += [('sim_realtime', 1000, 50, PINNED)]
    cases += [(name, 1000, 50, ()) for name in BACKENDS if name != 'sim_realtime']
    if len(os.sched_getaffinity(0)) < 2:
        cases = [c for c in cases if not c[3]]
    for name, rate, prio, extra in cases:
        r, err = run(rate, prio, seconds, BACKENDS[name], extra)
        label = f'{name} {rate / 1000:g} kHz, {seconds:g} s, ' + (
            f'SCHED_FIFO {prio}' if prio else 'ordinary scheduling') + (
            ', plant on CPU 1, the rest on CPU 0' if extra else '')
        if r is None:
            print(f'{label}: failed: {err}')
            continue
        t, b = r['bridge']['timing'], r['bridge']
        print(f'{label}: achieved {t["achieved_rate_hz"]:,.0f} Hz, period p50 '
              f'{t["period_p50_s"] * 1e6:.0f} us p99 {t["period_p99_s"] * 1e6:.0f} us, jitter '
              f'p99 {t["jitter_p99_s"] * 1e6:.0f} us max {t["jitter_max_s"] * 1e6:.0f} us, '
              f'missed deadlines {t["missed_deadlines"]} of {r["steps"]}, periods without a '
              f'fresh command {b["missing_commands"]}, work p50 {t["work_p50_s"] * 1e6:.0f} us')


if __name__ == '__main__':
    main()
