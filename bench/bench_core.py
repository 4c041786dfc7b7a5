"""Speed of the offline core (prints figures; asserts nothing).

    make bench
"""
import time

import numpy as np

from backlash_control.design import optimal_Kpf, tradeoff
from backlash_control.params import load_config
from backlash_control.scenarios import CASE_NAMES, case_config
from backlash_control.testbench import simulate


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
    steps = sum(round(c.node('plant')['scenario.duration'] / c.control_period) for c in cfgs)
    t = best_of(lambda: [simulate(c) for c in cfgs], repeat=3)
    substeps = cfgs[0].node('plant')['substeps']
    print(f'five offline scenarios ({steps} steps, {substeps} RK4 substeps): {t:.2f} s '
          f'({steps / t:,.0f} steps/s; target: a few seconds in all)')


if __name__ == '__main__':
    main()
