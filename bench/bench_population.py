"""Speed of the population path (issue 15; prints figures, asserts nothing).

    make bench            (all benchmarks)
    .venv/bin/python bench/bench_population.py [--quick]

1. Plant steps per second per core: fig16 run alone (the scalar fast path, and with the realistic
   bench's options on) against a batch of 1,000 benches (the compiled batch path).
2. A study's scaling from 1 to 2 local Dask workers.
3. A 1,000-bench x 21-Kpf fig16 study on this machine, wall time; and on paper, a 10,000-bench
   study on a 32-core Dask cluster at the measured per-core rate and scaling.
"""
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from backlash_control.core.batch import run_batch
from backlash_control.core.loop import ScenarioSignals
from backlash_control.core.robust import DEFAULT_CHUNK
from backlash_control.params import COMPENSATOR, PLANT, load_config
from backlash_control.params.population import batch_controller, bench_column
from backlash_control.params.scenarios import case_config
from backlash_control.params.spread import draw_benches, read_spread
from backlash_control.params.wiring import simulate
from backlash_control.tools import robust

ROOT = Path(__file__).resolve().parents[1]
REALISTIC = {'friction.coulomb_motor': 0.2, 'friction.coulomb_load': 0.2,
             'current_loop_bandwidth': 2 * np.pi * 500, 'sensor.encoder_counts_motor': 2 ** 17,
             'sensor.encoder_counts_load': 2 ** 17, 'sensor.speed_noise': 0.01}


def single_rate(cc, repeat=3):
    steps = cc.node(PLANT)['scenario.duration'] / cc.control_period
    t = min(_timed(lambda: simulate(cc)) for _ in range(repeat))
    return steps / t


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def batch_rate(cc, benches):
    columns = [bench_column(b) for b in benches]
    signals = ScenarioSignals.from_params(cc.node(PLANT))
    Kpf = [cc.node(COMPENSATOR)['Kpf']] * len(benches)
    run_batch(columns[:1], batch_controller(cc), Kpf[:1], signals)      # compiled (cached) once
    t = _timed(lambda: run_batch(columns, batch_controller(cc), Kpf, signals))
    return signals.steps * len(benches) / t


def study_time(cc, spreads, samples, workers, chunk):
    """Wall time of a study on a local cluster of ``workers`` already running (its start, a few
    seconds, is not the study's), the workers warmed up by a small study first."""
    from distributed import LocalCluster

    def one(n, address):
        with tempfile.TemporaryDirectory() as tmp:
            study = robust.Study.make(cc, 'fig16', list(np.round(np.linspace(0, 1, 21), 2)),
                                      spreads, n, 0, chunk)
            robust.start(study, Path(tmp))
            return _timed(lambda: robust.run(study, Path(tmp), scheduler=address))
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=None) as cluster:
        one(2 * workers, cluster.scheduler_address)
        return one(samples, cluster.scheduler_address)


def main():
    quick = '--quick' in sys.argv
    config = load_config()
    cc = case_config('fig16', config)
    spreads = read_spread(ROOT / 'config' / 'spread.yaml')
    n = 200 if quick else 1000
    ideal_single = single_rate(cc)
    real_cc = cc.with_overrides({PLANT: REALISTIC})
    real_single = single_rate(real_cc, 1)
    benches = draw_benches(cc, spreads, n, 0)
    ideal_batch = batch_rate(cc, benches)
    real_batch = batch_rate(real_cc, draw_benches(real_cc, spreads, n, 0))
    print(f'plant steps per second per core (fig16, {cc.node(PLANT)["substeps"]} RK4 substeps, '
          'controller included, metrics not):')
    print(f'  one run alone, ideal bench (scalar fast path):  {ideal_single:>12,.0f}')
    print(f'  one run alone, realistic bench:                 {real_single:>12,.0f}')
    print(f'  batch of {n} benches, ideal:                  {ideal_batch:>12,.0f}   '
          f'{ideal_batch / ideal_single:5.1f}x the single run (aim: 50x)')
    print(f'  batch of {n} benches, realistic:              {real_batch:>12,.0f}   '
          f'{real_batch / real_single:5.1f}x the single run')
    samples = 100 if quick else 400
    t1 = study_time(cc, spreads, samples, 1, DEFAULT_CHUNK)
    t2 = study_time(cc, spreads, samples, 2, DEFAULT_CHUNK)
    print(f'study of {samples} benches x 21 Kpf (chunks of {DEFAULT_CHUNK}, metrics and files '
          f'included): 1 worker {t1:.1f} s, 2 workers {t2:.1f} s: {t1 / t2:.2f}x (aim: 1.7x)')
    if quick:
        return
    t = study_time(cc, spreads, 1000, 2, DEFAULT_CHUNK)
    runs = 1000 * 21
    print(f'study of 1,000 benches x 21 Kpf on 2 local workers: {t:.0f} s '
          f'({runs / t:.0f} runs/s, metrics and files included)')
    per_core = runs / t / (t1 / t2)                     # runs/s one worker delivers
    efficiency = (t1 / t2) / 2.0
    paper = 10000 * 21 / (per_core * 32 * efficiency)
    print(f'on paper, 10,000 benches x 21 Kpf on a 32-core Dask cluster at this per-core rate '
          f'({per_core:.0f} runs/s) and this scaling efficiency ({efficiency:.0%}): '
          f'{paper / 60:.1f} min')


if __name__ == '__main__':
    main()
