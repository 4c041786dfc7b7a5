"""Speed of the offline core (prints figures; asserts nothing).

    make bench
"""
import time

import numpy as np

from backlash_control.core.design import optimal_Kpf, tradeoff
from backlash_control.core.identification import Experiment, identify
from backlash_control.core.timebase import run_steps
from backlash_control.params import PLANT, load_config
from backlash_control.params.scenarios import CASE_NAMES, case_config
from backlash_control.params.wiring import simulate


def best_of(fn, repeat=5):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    config = load_config()
    model = config.model
    ks = np.linspace(0.0, 0.999, 1000)
    t = best_of(lambda: tradeoff(model, ks))
    print(f'Z(Kpf) sweep, 1000 values, ideal observer: {t * 1e3:.2f} ms (target: well under 1 s)')
    t = best_of(lambda: optimal_Kpf(model), repeat=3)
    print(f'Kpf* with flat band (refined to 1e-9):     {t * 1e3:.2f} ms')
    t = best_of(lambda: tradeoff(model, ks[::20], bandwidth=8000.0), repeat=1)
    print(f'Z(Kpf) with g = 8000 rad/s, 50 values:     {t * 1e3:.1f} ms')
    cfgs = [case_config(n, config) for n in CASE_NAMES]
    steps = sum(run_steps(c.node('plant')) for c in cfgs)
    t = best_of(lambda: [simulate(c) for c in cfgs], repeat=3)
    substeps = cfgs[0].node('plant')['substeps']
    print(f'five offline scenarios ({steps} steps, {substeps} RK4 substeps): {t:.2f} s '
          f'({steps / t:,.0f} steps/s; target: a few seconds in all)')
    chirp = case_config('fig16', config).with_overrides({PLANT: {
        'scenario.disturbance_torque': 1.0, 'scenario.disturbance_time': 0.0,
        'scenario.duration': 4.5, 'scenario.excitation.kind': 'chirp',
        'scenario.excitation.start': 0.5, 'scenario.excitation.torque_amplitude': 0.2,
        'scenario.excitation.frequency_low': 2.0, 'scenario.excitation.frequency_high': 500.0}})
    run = Experiment(simulate(chirp), chirp.node(PLANT), 'chirp')
    t = best_of(lambda: identify([run], model), repeat=3)
    print(f'identify from a 4 s chirp (2,000 bins, 8-parameter fit, uncertainties): {t:.2f} s')


if __name__ == '__main__':
    main()
