"""Issue 35: the bench procedure of docs/bench.md without a ROS install — `backlash-testbench bench
up|start|stop|reset|status|down` against the emulated CiA 402 drive, the nodes started as `ros2
run` starts them, the bridge driven through its lifecycle and Trigger services. Real processes,
real DDS, the bench profile config/bench.yaml."""
import json
import os
import signal

import pytest

from backlash_control.tools.bench import BenchState
from conftest import CONFIG, bin_path

EXE = bin_path('backlash-testbench')
PROFILE = str(CONFIG.parent / 'bench.yaml')
#: A good neighbour on a shared machine, and a watchdog that a slow one cannot trip: the test is
#: of the procedure, not of the rate.
GENTLE = ['--set', 'plant.rt_priority=0', '--set', 'plant.loop_cpu=-1',
          '--set', 'plant.watchdog_periods=1000', '--set', 'plant.first_command_timeout=30.0',
          '--set', 'plant.preflight_s=0.0', '--set', 'plant.scenario.duration=60.0']


@pytest.fixture
def bench(spawn, tmp_path):
    """`backlash-testbench bench ACTION ...` on this test's domain, with a ROS_HOME of its own;
    whatever `bench up` left running is killed at the end."""
    spawn.env = {**spawn.env, 'ROS_HOME': str(tmp_path / 'ros_home')}

    def run(*args, timeout=120):
        return spawn.run([EXE, 'bench', *args], timeout=timeout)
    yield run
    state = BenchState.load(tmp_path / 'ros_home' / 'backlash_control' / 'bench'
                            / f'domain-{spawn.env["ROS_DOMAIN_ID"]}')
    for pid in (state.pids.values() if state else ()):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _ok(res, code=0):
    assert res.returncode == code, (res.returncode, res.stdout, res.stderr)
    return res.stdout


@pytest.mark.ros
def test_the_bench_procedure_over_the_emulated_cia402_drive(bench):
    """up (configure, activate) -> status -> start -> stop (a latched fault, exit 3 in status) ->
    reset -> status -> down; then nothing answers and a second down says there is nothing."""
    _ok(bench('up', '--params', PROFILE, '--set', 'plant.backend=cia402', *GENTLE))
    status = json.loads(_ok(bench('status', '--json')))
    assert status['lifecycle'] == 'active' and status['state'] == 'ready', status
    assert status['backend'] == 'cia402' and status['fault'] is None
    # the loop's share of the CAN bus, from the mapping the bridge read from the drive
    assert status['bus_load']['frames'][0] == ['SYNC', 0] and status['bus_load']['rate_hz'] == 1e3
    assert 0.4 < status['bus_load']['fraction'] < 0.7, status['bus_load']
    assert 'CAN bus load ' in _ok(bench('status'))
    assert _ok(bench('start')).startswith('running from step 0')
    twice = bench('start')
    assert twice.returncode == 1 and '/plant/start refused: already running' in twice.stderr
    out = _ok(bench('stop'))
    assert out.startswith('stopped at step')
    tripped = bench('status')
    assert 'fault: stop requested (~/stop) (at step' in _ok(tripped, 3)
    assert 'lifecycle: active' in tripped.stdout
    assert _ok(bench('reset')).startswith('cleared: stop requested')
    assert 'fault: none' in _ok(bench('status'))
    out = bench('down')
    assert out.returncode == 0 and 'testbench_container stopped' in out.stderr, out.stderr
    gone = bench('status', '--timeout', '2')
    assert gone.returncode == 2 and 'no /plant/get_state service within 2 s' in gone.stderr
    again = bench('down')
    assert again.returncode == 2 and 'nothing to take down' in again.stderr


@pytest.mark.ros
def test_a_block_on_another_period_is_refused_at_start_naming_both(bench):
    """Four processes from files that disagree on the period: ~/start refuses in one line that
    names the parameter, the node and both values (it used to start, and trip the watchdog)."""
    _ok(bench('up', '--processes', '--params', PROFILE, *GENTLE,
              '--set', 'gear_torque_observer.control_period=0.0001'))
    refused = bench('start')
    assert refused.returncode == 1, (refused.stdout, refused.stderr)
    assert ('/plant/start refused: gear_torque_observer.control_period is 0.0001 s, the '
            "plant's 0.001 s") in refused.stderr
    _ok(bench('down'))


@pytest.mark.ros
def test_a_rate_the_can_bus_cannot_carry_is_refused_at_start(bench):
    """2 kHz with the drive's full mapping (SYNC, RPDO1, three TPDOs: about 545 bits a period)
    needs more than a 1 Mbit/s bus: ~/start refuses, naming the load and what fits."""
    _ok(bench('up', '--params', PROFILE, '--control-period', '0.0005',
              '--set', 'plant.backend=cia402', *GENTLE))
    refused = bench('start')
    assert refused.returncode == 1, (refused.stdout, refused.stderr)
    assert '/plant/start refused: CAN bus load 109 % at 2,000 Hz on 1 Mbit/s' in refused.stderr
    assert 'a leaner PDO mapping' in refused.stderr
    _ok(bench('down'))
