"""Issue 35: every verdict line of a run — its exit status, and that no two contradict each other.
docs/robustness.md lists them, each with the test that produces it; this file checks the list and
holds the tests of the lines no other test produces."""
import inspect
import os
import re
import signal
import sys

import pytest

from conftest import ROOT, bin_path, children_of, cmdline, wait_for_line

EXE = bin_path('backlash-testbench')
ROW = re.compile(r'^\s*\| `(?P<line>[^`]+)`.*\| (?P<exit>\d) \| `(?P<test>test_\w+)` \|$', re.M)


def _tests() -> dict[str, str]:
    """Every test function of the suite: name -> its source, with the source of the module's
    own helpers (``_name``) it calls."""
    import importlib
    sys.path.insert(0, str(ROOT / 'test'))
    found = {}
    for path in sorted((ROOT / 'test').glob('test_*.py')):
        module = importlib.import_module(path.stem)
        helpers = {n: inspect.getsource(f) for n, f in vars(module).items()
                   if n.startswith('_') and inspect.isfunction(f)}
        for name, fn in vars(module).items():
            if name.startswith('test_') and inspect.isfunction(fn):
                source = inspect.getsource(fn)
                found[name] = source + ''.join(h for n, h in helpers.items()
                                               if f'{n}(' in source)
    return found


def test_every_documented_verdict_line_is_produced_by_the_test_it_names():
    rows = ROW.findall((ROOT / 'docs' / 'robustness.md').read_text())
    assert len(rows) >= 12, rows
    tests = _tests()
    for line, code, name in rows:
        assert name in tests, f'docs/robustness.md names {name}, which is not a test'
        source = tests[name]
        # the line's words (Python source escapes quotes its own way: compare without them)
        words = line.replace("'", '').replace('\\', '')
        assert words in source.replace("\\'", '').replace("'", '').replace('\\', ''), \
            f'{name} does not check {line!r}'
        if code != '0':
            assert re.search(rf'(returncode|code)\)? ?== ?{code}\b|, {code}\)', source), \
                f'{name} does not check exit {code} for {line!r}'


def test_a_start_the_loop_refuses_is_one_line_and_exit_2(spawn):
    """Refused before any node starts: an unstable loop (with how to run it on purpose) and a
    plant on another period than its blocks (naming both)."""
    res = spawn.run([EXE, 'run', '--scenario', 'fig16', '--no-record',
                     '--set', 'gear_torque_compensator.Kpf=0.0'], timeout=120)
    assert res.returncode == 2, res.stderr
    assert 'the loop as configured is unstable' in res.stderr
    assert res.stderr.rstrip().endswith('set plant.allow_unstable_start: true to run it on '
                                        'purpose')
    res = spawn.run([EXE, 'run', '--scenario', 'fig16', '--no-record',
                     '--set', 'plant.control_period=0.001'], timeout=120)
    assert res.returncode == 2, res.stderr
    assert ("gear_torque_observer.control_period is 0.0001 s, the plant's 0.001 s: every node of "
            'the loop runs at one period') in res.stderr
    assert 'Traceback' not in res.stderr


@pytest.mark.ros
def test_a_run_that_stalls_says_so_and_exits_2(spawn):
    """A lockstep run whose observer stops (SIGSTOP) and never answers: no fault, nobody else on
    the topics, so the launcher says the run stalled, where, and what it received."""
    launcher = spawn.popen([EXE, 'run', '--scenario', 'fig16', '--no-record',
                            '--set', 'plant.scenario.duration=30.0'])
    wait_for_line(launcher.stderr, 'all nodes up and matched', timeout=90)
    (victim,) = [p for p in children_of(launcher.pid) if 'gear_torque_observer' in cmdline(p)]
    os.kill(victim, signal.SIGSTOP)
    try:
        _, err = launcher.communicate(timeout=120)
    finally:
        try:
            os.kill(victim, signal.SIGCONT)   # unless the launcher has stopped it
        except ProcessLookupError:
            pass
    assert launcher.returncode == 2, err[-3000:]
    assert 'the run stalled at step' in err and 'no message for 20 s' in err, err[-3000:]


def _runaway(spawn, *sets):
    """fig17 at 500 Hz on the wall clock with a load torque far above the motor's limit."""
    return spawn.run([EXE, 'run', '--scenario', 'fig17', '--no-record', '--preflight', '0',
                      '--set', 'plant.backend=sim_realtime', '--set', '*.control_period=0.002',
                      '--set', 'plant.watchdog_periods=1000000',
                      '--set', 'plant.allow_unstable_start=true',
                      '--set', 'plant.scenario.disturbance_torque=200.0',
                      '--set', 'plant.scenario.duration=3.0',
                      *[a for kv in sets for a in ('--set', kv)]], timeout=240)


@pytest.mark.ros
def test_a_loop_that_ends_on_an_error_says_where_and_a_trip_stops_the_load(spawn):
    """A load the motor cannot hold runs the bench away. Without a speed limit the simulated
    bench diverges and a period of the bridge's loop raises: the run says where its loop stopped
    and why (exit 3), never "run complete" and counts that do not add up. With the speed limit
    the bridge trips at 1000 rad/s, and a tripped bench applies no torque, the load machine's
    included: it coasts to the run's end instead of spinning up until the simulation gives way
    (an hour's soak once ended that way, in silence, 70 s after a trip)."""
    res = _runaway(spawn, 'plant.speed_limit=1.0e9')
    assert res.returncode == 3, res.stderr[-3000:]
    line = next(x for x in res.stderr.splitlines() if "the bridge's loop stopped at step" in x)
    assert 'of 1500: SimulationError: the simulated bench diverged' in line, line
    assert line.endswith('zero torque from there on')
    assert 'Traceback' not in res.stderr
    res = _runaway(spawn)
    assert res.returncode == 3, res.stderr[-3000:]
    assert 'FAULT in fig17: the bridge tripped at step' in res.stderr
    assert 'overspeed' in res.stderr and 'loop stopped' not in res.stderr, res.stderr[-3000:]


@pytest.mark.ros
def test_a_rate_the_chain_cannot_hold_is_said_after_its_preflight(spawn):
    """A watchdog of one period at 10 kHz: no Python chain answers within 0.1 ms, so the run
    will trip it. The preflight says so in one line, naming the rate this machine holds and the
    profile to use; the run goes on, trips, and says that (exit 3)."""
    res = spawn.run([EXE, 'run', '--scenario', 'fig16', '--no-record', '--preflight', '0.2',
                     '--set', 'plant.backend=sim_realtime', '--set', 'plant.watchdog_periods=1'],
                    timeout=240)
    assert res.returncode == 3, res.stderr[-3000:]
    line = next(x for x in res.stderr.splitlines() if x.startswith('warning: preflight:'))
    assert 'preflight: this machine holds about' in line and 'not 10,000 Hz' in line
    assert 'config/bench.yaml' in line and line.endswith('The run goes on: a preflight only '
                                                         'warns (run --strict, '
                                                         'plant.preflight_strict: true, refuses)')
    assert 'FAULT in fig16: the bridge tripped at step' in res.stderr
    assert 'Traceback' not in res.stderr


def test_a_preflight_warns_or_refuses_never_both():
    """A preflight that fell short says the run goes on (and what refuses it); one that refused
    the run says nothing of going on."""
    from backlash_control.tools.launcher import preflight_text
    figures = {'seconds': 1.0, 'age_one_fraction': 0.5, 'age_p99_periods': 3,
               'age_max_periods': 4, 'rate_held_hz': 400.0, 'answer_p99_s': 2.5e-3,
               'shortfall': 'the previous sample\'s command in 50.0 % of 750 periods'}
    warned = preflight_text(figures, 1e-3).splitlines()
    assert warned[1].startswith('warning: preflight:')
    assert warned[1].endswith('The run goes on: a preflight only warns (run --strict, '
                              'plant.preflight_strict: true, refuses)')
    refused = preflight_text({**figures, 'refused': figures['shortfall']}, 1e-3)
    assert 'warning' not in refused and 'goes on' not in refused


def test_the_twin_verdict_is_within_not_within_or_none(capsys):
    from backlash_control.cli.experiments import print_twin
    row = {'metric': 'shaft_vib', 'kind': 'relative', 'run': 1.0, 'reference': 1.0,
           'difference': 0.0, 'tolerance': 0.1, 'within': True}
    print_twin({'command_delay_periods': 1, 'comparison': [row], 'within': True})
    assert capsys.readouterr().out.rstrip().endswith("the run is within its twin's tolerances")
    print_twin({'command_delay_periods': 1, 'comparison': [{**row, 'within': False}],
                'within': False})
    assert "the run is NOT within its twin's tolerances" in capsys.readouterr().out
    print_twin({'command_delay_periods': 1, 'comparison': [row], 'within': False,
                'tripped_at_step': 27, 'steps': 3000})
    out = capsys.readouterr().out
    assert 'against the lockstep twin: the bench tripped at step 27 of 3000' in out
    assert out.rstrip().endswith('(no verdict)') and 'within' not in out

