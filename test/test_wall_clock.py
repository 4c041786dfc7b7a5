"""Issue 24: on the wall clock every loop input keeps the newest sample only, so a chain slower than
the bridge skips samples (and counts them) instead of queueing them, and the command age stays
bounded. Behaviour, never speed: the chain is made slow on purpose, far slower than any machine."""
import json
import statistics
import sys
from pathlib import Path

from backlash_control.params import load_config
from backlash_control.params.files import write_params_file
from backlash_control.params.specs import NODES, OBSERVER, PLANT
from conftest import CONFIG

HERE = Path(__file__).resolve().parent
#: 500 Hz; the compensator sleeps 4 periods in each update.
PERIOD, SLEEP_PERIODS, SECONDS = 0.002, 4, 3.0


def wall_clock_params(path: Path) -> Path:
    overrides = {n: {'control_period': PERIOD} for n in NODES}
    overrides[PLANT].update({'backend': 'sim_realtime', 'scenario.duration': SECONDS,
                             'watchdog_periods': 1_000_000, 'scenario.speed_reference': 0.0,
                             'scenario.disturbance_torque': 0.0})
    overrides[OBSERVER]['bandwidth'] = 900.0
    return write_params_file(load_config(CONFIG).with_overrides(overrides), path)


def test_a_slow_block_skips_samples_and_the_command_age_stays_bounded(spawn, tmp_path):
    params = wall_clock_params(tmp_path / 'params.yaml')
    assert params.read_text().count('wall_clock: true') == 3      # it follows the backend
    res = spawn.run([sys.executable, str(HERE / 'slow_chain.py'), str(params),
                     str(SLEEP_PERIODS)], timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.splitlines()[-1])
    steps = int(SECONDS / PERIOD)
    assert out['steps'] == steps and out['fault'] is None
    slow = out['blocks']['gear_torque_compensator']
    # at most one answer per SLEEP_PERIODS periods: the rest were skipped and counted, not queued
    assert 10 <= slow['outputs'] <= steps / SLEEP_PERIODS + 1
    assert slow['outputs'] + slow['skipped_samples'] >= 0.8 * steps
    assert slow['unpaired_dropped'] == 0             # a skip is not a mismatch
    ages = out['ages']
    assert len(ages) > steps / 2
    # Queued (KEEP_ALL), the chain answers every sample at a fifth of the rate, so the age grows
    # by 0.8 period every period: over 900 in the last quarter (1,185 measured). Newest-only it
    # stays at what one answer takes (about ten periods measured; a quarter of the run only if
    # the machine stalled the chain for most of the last 0.75 s).
    late = statistics.median(ages[3 * len(ages) // 4:])
    assert late < steps / 4, (late, max(ages))
