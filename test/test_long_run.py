"""Issue 36: a run's memory does not depend on its length. The bridge's timing figures come from
histograms, its per-period ages run-length encoded as they come; the launcher spools the loop's
messages to a file and reads them back once, into columns. A minute on the wall clock holds every
process's memory flat (a bound no machine's speed moves: main grew by 74 MB a minute)."""
import json
import random

import numpy as np
import pytest

from backlash_control.core.loop import run_lengths
from backlash_control.ros import cdr
from backlash_control.ros.interfaces import JOINT_STATES, LOOP, scalar_message
from backlash_control.tools.bag_tap import LoopSpool
from backlash_control.tools.recorded import LoopColumns, trajectory_from_columns
from backlash_control.tools.soak import MemorySampler, quarter_drift, slope_mb_per_min
from conftest import ROOT, bin_path
from plant_node.histograms import (
    COARSE_RESOLUTION_S,
    TIMING_FINE_SPAN_S,
    TIMING_RESOLUTION_S,
    DurationHistogram,
    Histogram,
    RunLengths,
    sorted_quantile,
)
from plant_node.realtime import CommandAge, PeriodTiming

EXE = bin_path('backlash-testbench')


def test_histograms_give_the_sorted_lists_quantiles():
    rng = random.Random(7)
    ages = [rng.choice((1, 1, 1, 1, 2, 3, 17)) for _ in range(5000)]
    h = Histogram()
    for a in ages:
        h.add(a)
    s = sorted(ages)
    for f in (0.0, 0.5, 0.99, 0.9999, 1.0):
        assert h.quantile(f) == sorted_quantile(s, f)             # exact for integers
    # durations: a period's spread, a stall beyond the fine bins, to the 10 ns bin
    durations = [1e-3 + rng.gauss(0, 3e-5) for _ in range(20000)] + [0.25, 0.031]
    d = DurationHistogram()
    for x in durations:
        d.add(x)
    s = sorted(durations)
    for f in (0.5, 0.99, 0.9999, 1.0):
        exact = sorted_quantile(s, f)
        if exact < TIMING_FINE_SPAN_S:                      # the bin's middle
            assert abs(d.quantile(f) - exact) <= TIMING_RESOLUTION_S / 2 + 1e-15, f
        else:                                               # the coarse bin's lower edge
            assert exact - COARSE_RESOLUTION_S <= d.quantile(f) <= exact, f
    assert d.max == max(durations) and len(d) == len(durations)
    assert Histogram().quantile(0.5) is None and DurationHistogram().quantile(0.5) is None


def test_duration_histograms_stay_small_whatever_the_late_periods():
    """Late periods spread over the fine span touch at most its 1.6 MB (10 ns bins touched
    towards 16 MB over an hour's soak)."""
    d = DurationHistogram()
    for k in range(20000):
        d.add(k * TIMING_FINE_SPAN_S / 20000)
    assert len(d._map) <= 2 * 2**20


def test_period_timing_is_the_lists_figures():
    """The figures a run prints (us, to the digit) as the lists of every period gave them."""
    rng = random.Random(3)
    t, ticks, late = 0.0, [], []
    for _ in range(3000):
        t += 1e-3 + rng.gauss(0, 2e-5)
        ticks.append(t)
        late.append(abs(rng.gauss(0, 5e-5)))
    timing = PeriodTiming()
    for k, (tick, lateness) in enumerate(zip(ticks, late)):
        if k:
            timing.periods.add(tick - timing.last_tick)
        else:
            timing.first_tick = tick
        timing.last_tick = tick
        timing.ticks += 1
        timing.lateness.add(lateness)
    s = timing.summary(1e-3)
    periods = sorted(b - a for a, b in zip(ticks, ticks[1:]))
    assert f'{s["period_p50_s"] * 1e6:.0f}' == f'{sorted_quantile(periods, 0.5) * 1e6:.0f}'
    assert f'{s["jitter_p99_s"] * 1e6:.0f}' == f'{sorted_quantile(sorted(late), 0.99) * 1e6:.0f}'
    assert s['jitter_max_s'] == max(late) and s['periods'] == 3000
    assert s['achieved_rate_hz'] == pytest.approx(2999 / (ticks[-1] - ticks[0]), rel=1e-12)


def test_ages_are_run_length_encoded_as_they_come():
    values = [1] * 50 + [2, 2, 1, 3] + [1] * 10
    runs = RunLengths()
    for v in values:
        runs.add(v)
    assert runs.runs == run_lengths(values) and runs.values() == values
    age = CommandAge(skip=4)
    for k in range(len(values) + 1):
        age.sampled(k, k)
    for k, v in enumerate(values):
        age.applied(k + v, k)                  # the command of sample k applied v periods on
    s = age.summary()
    assert s['command_age_runs'] == run_lengths(values)
    assert s['command_age_one_fraction'] == (values[4:].count(1)) / len(values[4:])


def test_a_drift_is_a_drop_beyond_the_minutes_own_noise():
    """The soak's age-1 check: a shared machine's minutes spread by several points; a drop of
    the last quarter within two standard errors of the difference is noise, a steady fall is
    not, and on a quiet machine the bound alone decides."""
    rng = random.Random(11)
    noisy = [90 + rng.gauss(0, 7) for _ in range(60)]
    d = quarter_drift(noisy)
    assert d.minutes == 15 and d.standard_error > 1.5 and not d.drifted(1.0)
    falling = [95 - 0.2 * k + rng.gauss(0, 1) for k in range(60)]
    assert quarter_drift(falling).drifted(1.0)
    quiet = [99.0] * 30 + [97.5] * 30
    assert quarter_drift(quiet).standard_error == 0 and quarter_drift(quiet).drifted(1.0)
    assert quarter_drift([99.0, 98.5]).drop == 0.5 and not quarter_drift([99.0, 98.5]).drifted(1)
    with pytest.raises(ValueError):
        quarter_drift([99.0])


def _joint_state(k: int):
    from sensor_msgs.msg import JointState
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 10**9)
    msg.name = ['load', 'motor', 'gear']       # any order: the columns are motor, gear, load
    msg.position = [3.0 * k, 1.0 * k, 2.0 * k]
    msg.velocity = [-3.0, -1.0, -2.0]
    msg.effort = [0.3, 0.1, 0.2]
    return msg


def test_the_spool_reads_back_as_the_messages_columns(monkeypatch):
    """The launcher's spool (a file, read back a chunk at a time, chunks cutting messages) gives
    the columns the messages give; memory holds counts, not messages."""
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Float64

    import backlash_control.tools.bag_tap as bag_tap
    monkeypatch.setattr(bag_tap, 'READ_CHUNK', 37)
    spool, topics = LoopSpool(), {i.key: [] for i in LOOP}
    for k in range(200):
        for iface in LOOP:
            if iface is JOINT_STATES:
                msg = _joint_state(k)
            elif iface.type == 'std_msgs/msg/Float64':
                msg = Float64(data=0.5 * k)
            else:
                msg = scalar_message(iface, 0.25 * k, Time(sec=0, nanosec=k * 1_000_000))
            topics[iface.key].append(msg)
            spool.append(iface.topic, cdr.ENCODERS[iface.type](msg))
    assert spool.counts == {i.topic: 200 for i in LOOP}
    spooled, listed = spool.columns(), LoopColumns.from_messages(topics)
    spool.close()
    for key, rows in listed.rows.items():
        assert np.array_equal(spooled.rows[key], rows), key
    js = spooled.rows[JOINT_STATES.key]
    assert list(js['position'][7]) == [7.0, 14.0, 21.0] and js['stamp_ns'][7] == 7_000_000
    traj = trajectory_from_columns(spooled, 1e-3)
    assert traj.steps == 200 and traj['theta_load'][5] == 15.0
    assert traj['motor_torque_command'][4] == 1.0


@pytest.mark.ros
def test_a_minute_on_the_wall_clock_holds_every_process_memory_flat(spawn, tmp_path):
    """A recorded minute of fig17 at the bench profile (1 kHz, the layout that owns the period;
    the levers off, to spare the suite's other workers): the memory of the launcher and its
    container together over the run's second half grows by far less than main's 74 MB a
    minute (bound 10: allocator noise, never the run's length). The watchdog is off: the
    figure is memory, and a loaded machine's late commands would trip it."""
    run = spawn.popen([EXE, 'run', '--scenario', 'fig17', '--params',
                       str(ROOT / 'config' / 'bench.yaml'), '--composed', '--json',
                       '--bag-dir', str(tmp_path / 'bag'), '--set', 'plant.scenario.duration=60.0',
                       '--set', 'plant.rt_priority=0', '--set', 'plant.loop_cpu=-1',
                       # memory, not speed: a loaded machine's late commands must not trip it
                       '--set', 'plant.watchdog_periods=1000000'])
    sampler = MemorySampler(run.pid, every_s=1.0).start()
    out, err = run.communicate(timeout=300)
    sampler.stop()
    assert run.returncode == 0, err[-3000:]
    assert json.loads(out)['recording']['joint_states']['written'] == 60_000
    running = [s for s in sampler.samples if 'testbench_container' in s.by_process]
    assert running, [s.by_process for s in sampler.samples[:3]]
    first, last = running[0].t_s, running[-1].t_s
    assert last - first > 50
    growth = slope_mb_per_min(running, since_s=(first + last) / 2, until_s=last - 2.0)
    assert growth < 10.0, (growth, [(round(s.t_s), round(s.total_mb)) for s in running[::5]])
