"""Issue 24: on the wall clock every loop input keeps the newest sample only, so a chain slower
than the bridge skips samples (and counts them) instead of queueing them, and the command age stays
bounded. Behaviour, never speed: the chain is made slow on purpose, far slower than any machine."""
import json
import signal
import statistics
import sys
import textwrap
from pathlib import Path

import pytest

from backlash_control.params import load_config
from backlash_control.params.files import write_params_file
from backlash_control.params.specs import NODES, OBSERVER, PLANT
from backlash_control.ros.interfaces import LOOP, NODE_TABLE, stamp_ns
from backlash_control.ros.readiness import reported_matches
from conftest import CONFIG, bin_path, wait_for_line
from plant_node.node import CHAIN_BEHIND_PERIODS

HERE = Path(__file__).resolve().parent
#: 500 Hz; the compensator sleeps 4 periods in each update.
PERIOD, SLEEP_PERIODS, SECONDS = 0.002, 4, 3.0


def wall_clock_params(path: Path, seconds: float = SECONDS, **plant) -> Path:
    overrides = {n: {'control_period': PERIOD} for n in NODES}
    overrides[PLANT].update({'backend': 'sim_realtime', 'scenario.duration': seconds,
                             'watchdog_periods': 1_000_000, 'scenario.speed_reference': 0.0,
                             'scenario.disturbance_torque': 0.0, **plant})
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


def test_a_bridge_process_stopped_with_the_gil_held_ends_saying_where(spawn, tmp_path):
    """A native call that never returns and keeps the GIL (as the middleware's lock-order
    deadlock would) stops every Python thread, the watchdog's too: the freeze guard's native
    timer writes every thread's traceback and exits the process within freeze_timeout_s, long
    before the 30 s call would have returned."""
    import time
    params = wall_clock_params(tmp_path / 'params.yaml', seconds=60.0, freeze_timeout_s=1.0)
    began = time.monotonic()
    res = spawn.run([sys.executable, str(HERE / 'slow_chain.py'), str(params), 'hold-gil'],
                    timeout=120)
    assert res.returncode != 0 and time.monotonic() - began < 25, res.stderr[-3000:]
    assert 'Timeout (0:00:01)!' in res.stderr, res.stderr[-3000:]
    assert 'in on_step' in res.stderr and 'slow_chain.py' in res.stderr     # where it hung


@pytest.mark.parametrize('layout', ['processes', 'composed'])
def test_the_twin_of_a_wall_clock_run_is_the_run_that_happened(spawn, tmp_path, layout):
    """Issue 24: replayed offline with each period's recorded command age and each block's
    recorded skipped samples, the simulated bench moves exactly as the bridge's did (1e-9),
    whatever the machine made of the run's timing; and ``run --twin`` compares with that twin.
    Composed on the wall clock, the four nodes run in ``testbench_container``, whose bridge loop
    runs the executor itself, and the launcher records them from its own process."""
    from backlash_control.params.wiring import simulate_trace, twin_config
    from backlash_control.tools.bag import read_bag
    from backlash_control.tools.recorded import recorded_trace
    bag = tmp_path / 'bag'
    sets = ['plant.backend=sim_realtime', f'*.control_period={PERIOD!r}',
            'gear_torque_observer.bandwidth=900.0', 'plant.watchdog_periods=1000000',
            'plant.scenario.duration=1.0', 'plant.scenario.reference_time=0.1',
            'plant.scenario.disturbance_time=0.5']
    res = spawn.run([bin_path('backlash-testbench'), 'run', '--scenario', 'fig17',
                     '--twin', '--json', '--bag-dir', str(bag),
                     *(['--composed'] if layout == 'composed' else []),
                     *[a for kv in sets for a in ('--set', kv)]], timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout)
    assert out['twin']['command_delay_periods']['recorded'] is True
    levers = out['bridge']['timing']['levers']
    owner = 'testbench_container' if layout == 'composed' else 'plant_node'
    assert {Path(exe).name for exe in out['executables'].values()} == (
        {owner} if layout == 'composed' else {e.executable for e in NODE_TABLE})
    assert levers['layout'] == ('owns the executor' if layout == 'composed' else 'loop thread')
    assert f'loop: {levers["layout"]}' in res.stderr
    for topic, c in out['recording'].items():       # the recorder, elsewhere, lost nothing
        assert c['published'] in (None, c['received']) and c['received'] == c['written'], topic
    # run's preflight (1 s) timed the chain first, on the run's schedule; the bag holds the run
    preflight = out['bridge']['preflight']
    # (how many samples the chain answered in it is the machine's: none, on a starved one)
    assert preflight['periods'] == round(1.0 / PERIOD)
    assert isinstance(preflight['answered_samples'], int)
    assert 'preflight: 1 s at 500 Hz, zero torque: age 1 in' in res.stderr
    run = read_bag(bag)
    t0 = json.loads(run.topics['testbench_status'][-1].data)['t0_ns']
    assert stamp_ns(run.topics['joint_states'][0]) == t0         # every sample of the run
    assert min(stamp_ns(m) for m in run.topics['motor_torque_command']) >= t0     # none before
    # the recorder reads the loop topics (processes) or the container's batches of them: then
    # no loop writer has a reader outside its process (each matched its table's subscribers)
    matched: dict = {}       # the most each reported (a node stopped first lowers the rest)
    for d in run.topics['diagnostics']:
        for s in d.status:
            for topic, n in reported_matches(s.values).items():
                matched[topic] = max(n, matched.get(topic, 0))
    launcher = 0 if layout == 'composed' else 1
    assert matched == {i.topic: len(i.subscribers) + launcher for i in LOOP if i.subscribers}
    cc = load_config(bag / 'params', text=run.params_yaml)
    trace = recorded_trace(run, cc.control_period)
    assert (trace.ages[trace.ages >= 0] >= 1).all()
    twin = simulate_trace(twin_config(cc), trace)
    js = run.topics['joint_states']
    n = min(len(js), twin.steps)
    assert n == int(1.0 / PERIOD)
    for i, joint in enumerate(('motor', 'gear', 'load')):
        recorded = [m.velocity[i] for m in js[:n]]
        assert max(abs(a - b) for a, b in zip(recorded, twin[f'omega_{joint}'][:n])) < 1e-9


def test_a_preflight_below_the_bar_refuses_a_strict_run(spawn):
    """At a rate no machine holds in Python (20 kHz), ``--strict`` refuses the run after its
    preflight, saying what the chain gave and what rate the machine holds; the bench never left
    zero torque (the run never began)."""
    sets = ['plant.backend=sim_realtime', '*.control_period=5e-05',
            'plant.watchdog_periods=1000000', 'plant.scenario.duration=0.2']
    res = spawn.run([bin_path('backlash-testbench'), 'run', '--scenario', 'fig17', '--composed',
                     '--no-record', '--preflight', '0.1', '--strict',
                     *[a for kv in sets for a in ('--set', kv)]], timeout=300)
    assert res.returncode == 2, res.stderr[-3000:]
    assert ("preflight: the previous sample's command in" in res.stderr
            and 'at 20,000 Hz (at least 99 % wanted)' in res.stderr), res.stderr[-3000:]
    assert 'the run was not started (--strict' in res.stderr and 'Traceback' not in res.stderr


def test_a_one_period_wall_clock_run_ends_without_period_figures(spawn):
    """One period has no period to measure: the run ends, exit 0, with the levers and no rate
    figures (the bridge's end-of-run line and the launcher's summary both asked for them)."""
    sets = ['plant.backend=sim_realtime', '*.control_period=0.001',
            'gear_torque_observer.bandwidth=1800.0', 'plant.scenario.duration=0.001']
    res = spawn.run([bin_path('backlash-testbench'), 'run', '--scenario', 'fig16', '--composed',
                     '--no-record', '--json', *[a for kv in sets for a in ('--set', kv)]],
                    timeout=300)
    assert res.returncode == 0 and 'Traceback' not in res.stderr, res.stderr[-3000:]
    timing = json.loads(res.stdout)['bridge']['timing']
    assert 'levers' in timing and 'achieved_rate_hz' not in timing, timing
    assert 'wall clock:' not in res.stderr and 'loop: ' in res.stderr


def test_a_trace_of_a_drive_is_the_one_period_twin(config):
    """A trace where every block answered every sample and every period applied the previous
    sample's command (a drive) replays exactly as the lockstep twin with one period of delay, bit
    for bit; skipping samples changes the run."""
    import numpy as np

    from backlash_control.core.loop import LoopTrace
    from backlash_control.core.timebase import run_steps
    from backlash_control.params.scenarios import case_config
    from backlash_control.params.wiring import simulate, simulate_trace, twin_config
    cc = twin_config(case_config('fig17', config).with_overrides(
        {PLANT: {'backend': 'sim_realtime'}}))
    steps = run_steps(cc.node(PLANT))
    every = {b: np.ones(steps, bool) for b in ('observer', 'controller', 'compensator')}
    drive = LoopTrace.from_ages(steps, 1, [[1, steps - 1]], every)
    assert list(drive.sources[:3]) == [-1, 0, 1] and list(drive.ages[:3]) == [-1, 1, 1]
    one_period, traced = simulate(cc), simulate_trace(cc, drive)
    for c in ('omega_motor', 'omega_load', 'motor_torque_command', 'gear_torque_estimate'):
        assert np.array_equal(one_period[c], traced[c]), c
    skipping = dict(every, controller=np.arange(steps) % 2 == 0)
    skipped = simulate_trace(cc, LoopTrace.from_ages(steps, 1, [[1, steps - 1]], skipping))
    assert np.isnan(skipped['torque_reference'][1]) and not np.array_equal(
        skipped['omega_motor'], traced['omega_motor'])
    # a sample the drive had not answered in time is the bench of the period before; all fresh
    # is the trace without sample ages
    fresh = LoopTrace.from_ages(steps, 1, [[1, steps - 1]], every, [[0, steps]])
    assert np.array_equal(simulate_trace(cc, fresh)['omega_motor'], traced['omega_motor'])
    late = LoopTrace.from_ages(steps, 1, [[1, steps - 1]], every,
                               [[0, 200], [1, 1], [0, 100], [2, 1], [0, steps - 302]])
    held = simulate_trace(cc, late)
    for k, behind in ((200, 1), (301, 2)):
        assert held['omega_motor'][k] == held['omega_motor'][k - behind] != \
            traced['omega_motor'][k], k
    assert np.array_equal(held['omega_motor'][:200], traced['omega_motor'][:200])
    assert not np.array_equal(held['omega_motor'][202:], traced['omega_motor'][202:])


#: Waits until the plant's status says it runs, 100 periods in (it publishes the status twice a
#: second while running), and says so.
UNTIL_RUNNING = textwrap.dedent('''
    import json
    import rclpy
    from std_msgs.msg import String
    from backlash_control.ros.interfaces import RUN_STATUS
    rclpy.init()
    node = rclpy.create_node('until_running')
    status = {}
    node.create_subscription(String, RUN_STATUS.topic, lambda m: status.update(
        json.loads(m.data)), RUN_STATUS.qos.to_rclpy())
    while status.get('state') != 'running' or status.get('step', 0) < 100:
        rclpy.spin_once(node, timeout_sec=0.1)
    print('running', flush=True)
''')


def test_the_container_runs_by_itself_and_stops_cleanly_mid_run(spawn, tmp_path):
    """``ros2 run backlash_control testbench_container`` with autostart: the four nodes in one
    process start the wall-clock run by themselves; a SIGTERM in the middle of it ends the loop
    that owns the executor at its next period and the process exits 0, without a traceback."""
    params = wall_clock_params(tmp_path / 'params.yaml', seconds=600.0, autostart=True)
    watcher = spawn.popen([sys.executable, '-c', UNTIL_RUNNING])
    proc = spawn.popen([bin_path('testbench_container'), '--ros-args', '--params-file',
                        str(params)])
    # the loop is running, owning the executor: its status says so, a hundred periods in
    wait_for_line(watcher.stdout, 'running', timeout=120)
    assert proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err[-3000:]
    assert 'Traceback' not in err and 'FATAL' not in err, err[-3000:]


def test_the_loop_that_owns_the_period_never_starves_its_chain(spawn, tmp_path):
    """At a rate no machine holds in Python (20 kHz: six publishes alone take longer than a
    period), the loop that owns the executor skips the periods it missed instead of publishing
    sample after sample with no time left for the chain (which then answered none: ages of 1,200
    periods at 2 kHz, then the watchdog); the chain keeps answering, the age stays at a few
    periods, and the run says that the rate was not held."""
    sets = ['plant.backend=sim_realtime', '*.control_period=5e-05',
            'plant.watchdog_periods=1000000', 'plant.scenario.duration=0.2']
    res = spawn.run([bin_path('backlash-testbench'), 'run', '--scenario', 'fig17', '--composed',
                     '--json', '--no-record', *[a for kv in sets for a in ('--set', kv)]],
                    timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    timing = json.loads(res.stdout)['bridge']['timing']
    assert timing['periods'] == 4000 and timing['skipped_periods'] > 0
    # a chain CHAIN_BEHIND_PERIODS behind is waited for: the age stays at two or three (it ran
    # away before: a p50 of 55 periods at 2 kHz, growing with the run)
    assert timing['command_age_p50_periods'] <= CHAIN_BEHIND_PERIODS + 1, timing
    assert 'warning: the loop did not hold 20,000 Hz' in res.stderr
