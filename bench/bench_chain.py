"""The loop against the physical limit (``make bench``; prints figures, asserts nothing).

First the lockstep step of both layouts against the bare lockstep chain. Then, for each layout,
rate and set of levers on the wall clock: the bare chain (``bare_chain.py``: the same topology
with pass-through callbacks), the product (``run --scenario fig17`` on ``sim_realtime``,
recorded), the bare chain again (A/B/A: the machine's hour moves figures by tens of percent, so the
product is judged against the mean of the two bare runs beside it). The layouts: four processes,
and composed — on the wall clock the product's ``testbench_container``, whose bridge loop runs the
executor itself, against the bare chain whose loop does the same (``owning``). The levers: the loop
thread at SCHED_FIFO 50 on the last CPU alone (``plant.rt_priority``, ``plant.loop_cpu``; the bare
chain's loop the same). Age = periods from a sample to the command applied for it (1 is what a
drive gives). Prints the age-1 fractions, their ratio and both age maxima.

    BENCH_CHAIN_SECONDS=10 python bench/bench_chain.py
"""
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
EXE = Path(sys.executable).parent / 'backlash-testbench'
#: (layout, rate, levers): four processes and the owning layout at 500 Hz and 1 kHz (the issue's
#: must-show: processes 500 Hz, owning 1 kHz), without and with the levers, and 2 kHz with them.
CASES = (('processes', 500, False), ('processes', 500, True), ('composed', 500, False),
         ('composed', 500, True), ('composed', 1000, False), ('composed', 1000, True),
         ('processes', 1000, True), ('processes', 2000, True), ('composed', 2000, True))
#: The levers: SCHED_FIFO priority of the loop thread, and the CPU it runs on alone (the last).
LEVERS = (50, max(os.sched_getaffinity(0)))


def bare(layout: str, rate: float, seconds: float, levers: bool = False) -> dict | None:
    """One bare-chain run; its age figures (``rate`` 0: lockstep, ``seconds`` steps; its
    steps per second). Composed on the wall clock, the loop owns the executor."""
    cmd = [sys.executable, str(HERE / 'bare_chain.py')]
    env = {**os.environ, **({'BARE_LEVERS': ','.join(map(str, LEVERS))} if levers else {})}
    role = 'plant' if layout == 'processes' else 'owning' if rate else 'composed'
    others = []
    if layout == 'processes':
        others = [subprocess.Popen(cmd + [r, str(rate), str(seconds)], start_new_session=True)
                  for r in ('observer', 'controller', 'compensator')]
    try:
        out = subprocess.run(cmd + [role, str(rate), str(seconds)], env=env,
                             capture_output=True, text=True, timeout=seconds * 3 + 90)
    finally:
        for p in others:
            os.killpg(p.pid, signal.SIGINT)
            p.wait(10)
    lines = out.stdout.strip().splitlines()
    return json.loads(lines[-1]) if out.returncode == 0 and lines else None


def product(layout: str, rate: float, seconds: float, bags: Path,
            levers: bool = False) -> tuple[dict | None, str]:
    """One recorded fig17 run of the product on the wall clock; its age figures, or the error."""
    period = 1.0 / rate
    sets = ['plant.backend=sim_realtime', f'*.control_period={period!r}',
            *([f'plant.rt_priority={LEVERS[0]}', f'plant.loop_cpu={LEVERS[1]}'] if levers else []),
            f'gear_torque_observer.bandwidth={min(8000.0, 0.6 * 3.14159 / period)!r}',
            'plant.watchdog_periods=1000000', f'plant.scenario.duration={seconds!r}',
            # the chain's timing is measured, not the physics: at 2 kHz with the bridge's one
            # period of delay fig17's loop is unstable when sampled, and the start check says so
            'plant.allow_unstable_start=true']
    out = subprocess.run(
        [str(EXE), 'run', '--scenario', 'fig17', '--json', '--bag-dir',
         str(bags / f'{layout}_{rate:g}_{len(list(bags.iterdir()))}'),
         *(['--composed'] if layout == 'composed' else []),
         *[a for kv in sets for a in ('--set', kv)]],
        capture_output=True, text=True, timeout=seconds * 4 + 120)
    if out.returncode != 0:
        return None, (out.stderr.strip().splitlines() or ['?'])[-1]
    t = json.loads(out.stdout)['bridge']['timing']
    return {'age_one_fraction': t.get('command_age_one_fraction', 0.0),
            'age_p50': t.get('command_age_p50_periods'),
            'age_p99': t.get('command_age_p99_periods'),
            'age_max': t.get('command_age_max_periods'),
            'achieved_rate_hz': t.get('achieved_rate_hz'), 'levers': t.get('levers')}, ''


def lockstep_product(layout: str) -> float | None:
    """Steps per second of fig16 (3,000 steps, unrecorded) in lockstep."""
    out = subprocess.run([str(EXE), 'run', '--scenario', 'fig16', '--no-record', '--json',
                          *(['--composed'] if layout == 'composed' else [])],
                         capture_output=True, text=True, timeout=600)
    return json.loads(out.stdout)['steps_per_s'] if out.returncode == 0 else None


def lockstep(layout: str) -> None:
    """The lockstep step, A/B/A: the bare chain, the product, the bare chain."""
    a1, b, a2 = bare(layout, 0, 3000), lockstep_product(layout), bare(layout, 0, 3000)
    runs = [a['steps_per_s'] for a in (a1, a2) if a]
    if not runs or b is None:
        print(f'lockstep, {layout}: failed')
        return
    limit = sum(runs) / len(runs)
    print(f'lockstep, {layout}, 3,000 steps: {b:,.0f} steps/s (product, fig16) against '
          f'{limit:,.0f} (bare chain, A/B/A: {" / ".join(f"{r:,.0f}" for r in runs)}), ratio '
          f'{b / limit:.2f}', flush=True)


def main() -> None:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', '97')
    seconds = float(os.environ.get('BENCH_CHAIN_SECONDS', '10'))
    for layout in ('processes', 'composed'):
        lockstep(layout)
    with tempfile.TemporaryDirectory() as tmp:
        for layout, rate, levers in CASES:
            a1 = bare(layout, rate, seconds, levers)
            b, err = product(layout, rate, seconds, Path(tmp), levers)
            a2 = bare(layout, rate, seconds, levers)
            label = (f'{layout}, {rate:g} Hz, {seconds:g} s, '
                     + (f'loop SCHED_FIFO {LEVERS[0]} on CPU '
                        f'{LEVERS[1]}' if levers else 'no levers'))
            runs = [a for a in (a1, a2) if a]
            if not runs or b is None:
                print(f'{label}: failed ({"bare chain" if not runs else err})')
                continue
            limit = sum(a['age_one_fraction'] for a in runs) / len(runs)
            print(f'{label}: age 1 in {b["age_one_fraction"] * 100:.1f} % (product, recorded) '
                  f'against {limit * 100:.1f} % (bare chain, A/B/A: '
                  + ' / '.join(f'{a["age_one_fraction"] * 100:.1f}' for a in runs)
                  + f'), ratio {b["age_one_fraction"] / limit if limit else float("nan"):.2f}; '
                  f'age p50/p99/max {b["age_p50"]}/{b["age_p99"]}/{b["age_max"]} against '
                  + ' / '.join(f'{a["age_p50"]}/{a["age_p99"]}/{a["age_max"]}' for a in runs)
                  + f'; product achieved {b["achieved_rate_hz"]:,.0f} Hz'
                  + ''.join(f'; refused {k}: {v}' for k, v in
                            ((b.get('levers') or {}).get('refused') or {}).items()), flush=True)


if __name__ == '__main__':
    main()
