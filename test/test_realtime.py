"""Real-time levers (issue 13): SCHED_FIFO for every thread of a node's process, the period wait
that spins before its deadline, ``--realtime``; and a run with them over DDS. Behaviour only:
the figures they give are in ``make bench``."""
import json
import os
import subprocess
import sys
import textwrap

import pytest

from backlash_control.cli.common import REALTIME_PRIORITY, parents, settings
from backlash_control.params.specs import NODE_SPECS
from backlash_control.tools.bag import read_bag
from plant_node.realtime import PeriodClock

from conftest import bin_path, children_of, cmdline, wait_for_line

EXE = bin_path('backlash-testbench')

#: Two threads, then every thread of the process at SCHED_FIFO 10; prints each thread's policy,
#: and that of a thread started afterwards (inherited).
THREADS = textwrap.dedent('''
    import json, os, threading, time
    from backlash_control.ros.scheduling import set_process_fifo, scheduling_of_this_thread
    stop = threading.Event()
    seen = {}
    def worker(name):
        seen[name] = threading.get_native_id()
        stop.wait()
    before = threading.Thread(target=worker, args=('before',)); before.start()
    time.sleep(0.2)
    refused = set_process_fifo(10)
    after = threading.Thread(target=worker, args=('after',)); after.start()
    time.sleep(0.2)
    policy = {n: os.sched_getscheduler(t) == os.SCHED_FIFO for n, t in seen.items()}
    policy['main'] = scheduling_of_this_thread()
    stop.set()
    print(json.dumps({'refused': refused, 'fifo': policy}))
''')


@pytest.mark.skipif(os.geteuid() != 0, reason='SCHED_FIFO needs root or CAP_SYS_NICE')
def test_every_thread_of_the_process_goes_fifo_and_new_ones_inherit_it():
    out = subprocess.run([sys.executable, '-c', THREADS], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result == {'refused': None,
                      'fifo': {'before': True, 'after': True, 'main': 'SCHED_FIFO 10'}}


def test_the_period_wait_never_returns_before_its_deadline():
    import time
    clock = PeriodClock(0.002, spin_s=0.002)       # spin the whole period: never sleeps
    for k in range(1, 50):
        began = clock.wait(k)
        assert began >= clock.t0 + k * clock.period
    assert len(clock.lateness) == 49 and min(clock.lateness) >= 0.0
    assert time.perf_counter() >= clock.t0 + 49 * clock.period


def test_realtime_sets_every_nodes_priority_and_a_set_still_wins():
    assert settings([], realtime=40) == {n: {'rt_priority': 40} for n in NODE_SPECS}
    mixed = settings(['plant.rt_priority=60'], realtime=40)
    assert mixed['plant'] == {'rt_priority': 60} and mixed['speed_controller'] == {'rt_priority': 40}
    assert settings([]) == {}
    ap = parents()['nodes']
    assert ap.parse_args(['--realtime']).realtime == REALTIME_PRIORITY
    assert ap.parse_args(['--realtime', '30']).realtime == 30
    assert ap.parse_args([]).realtime is None


@pytest.mark.ros
@pytest.mark.skipif(os.geteuid() != 0, reason='SCHED_FIFO needs root or CAP_SYS_NICE')
def test_a_realtime_run_puts_the_chain_at_fifo_and_leaves_the_launcher(spawn, tmp_path):
    """fig17 on the wall clock with --realtime: while it runs every node process is SCHED_FIFO 50
    and the launcher (which records) is not; every node's executor says so in the bag; the run
    completes."""
    bag = tmp_path / 'rt'
    launcher = spawn.popen([EXE, 'run', '--scenario', 'fig17', '--realtime',
                            '--set', 'plant.backend=sim_realtime', '--set', '*.control_period=0.001',
                            '--set', 'gear_torque_observer.bandwidth=1800.0',
                            '--set', 'plant.scenario.duration=3.0', '--set', 'plant.spin_wait=0.0002',
                            '--set', 'plant.watchdog_periods=1000', '--bag-dir', str(bag), '--json'])
    wait_for_line(launcher.stderr, 'the loop is closed', timeout=120)
    nodes = children_of(launcher.pid)
    policies = {cmdline(p): os.sched_getscheduler(p) for p in nodes}
    launcher_policy = os.sched_getscheduler(launcher.pid)
    out, err = launcher.communicate(timeout=120)
    assert launcher.returncode == 0, err[-3000:]
    assert len(policies) == 4 and set(policies.values()) == {os.SCHED_FIFO}, policies
    assert launcher_policy == os.SCHED_OTHER
    assert json.loads(out)['steps'] == 3000
    run = read_bag(bag, topics=['diagnostics'])
    scheduling = {}
    for d in run.topics['diagnostics']:
        for s in d.status:
            scheduling.update({s.name: v.value for v in s.values if v.key == 'scheduling'})
    assert len(scheduling) == 4 and set(scheduling.values()) == {'SCHED_FIFO 50'}, scheduling
