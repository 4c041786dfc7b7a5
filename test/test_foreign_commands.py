"""Only the run's own compensator commands the motor (issue 25, item 1): a foreign node that
joins a run and publishes motor_torque_command (joint ``motor``, 5 N*m, the current sample's
stamp, default QoS) never has its torque applied; the bridge refuses and records every such
message, trips on the wall clock, and the run fails naming the intruder."""
import json
import sys

import numpy as np
import pytest

from backlash_control.errors import ConfigError
from backlash_control.params import COMPENSATOR, CONTROLLER, OBSERVER, PLANT, load_config
from backlash_control.params.scenarios import case_config
from backlash_control.params.wiring import simulate
from backlash_control.ros.interfaces import (
    JOINT_STATES,
    REFUSED_COMMANDS,
    REFUSED_INPUTS,
    RUN_STATUS,
)
from backlash_control.ros.launch_plan import launch_plan
from backlash_control.tools.bag import read_bag
from backlash_control.tools.recorded import trajectory_from_topics
from conftest import CONFIG, ROOT, bin_path, wait_for_line

EXE = bin_path('backlash-testbench')
ROGUE_TORQUE = 5.0     # bench/rogue.py's

#: The rogue of ``make faults``: answers every sample with 5 N*m, stamped like it.
ROGUE = ROOT / 'bench' / 'rogue.py'


def _run_with_a_rogue(spawn, tmp_path, *sets, join_after, modes=((),)):
    """A recorded run that a rogue joins while it runs; (stderr, exit code, bag). The rogue
    starts before the run, listening, and publishes from the first sample stamped ``join_after``
    seconds after the first it heard: it joins at a point of the run, not of the wall clock, so
    however slowly a loaded machine starts it, it joins a short run. ``modes``: one rogue for
    each, with these options of bench/rogue.py (``--copy-seal``, ``--stray TOPIC``)."""
    bag = tmp_path / 'bag'
    for mode in modes:
        rogue = spawn.popen([sys.executable, str(ROGUE), str(ROGUE_TORQUE),
                             '--join-after', str(join_after), *mode])
        wait_for_line(rogue.stdout, 'rogue: listening', timeout=60)
    run = spawn.popen([EXE, 'run', '--scenario', 'fig16', '--composed', '--bag-dir', str(bag),
                       *[a for kv in sets for a in ('--set', kv)]])
    seen = wait_for_line(run.stderr, 'the loop is closed', timeout=120)
    _, err = run.communicate(timeout=240)
    return seen + err, run.returncode, read_bag(bag)


def _refused_and_status(rec):
    refused = rec.topics[REFUSED_COMMANDS.key]
    status = json.loads(rec.topics[RUN_STATUS.key][-1].data)
    return refused, status


def _check_the_record(err, code, rec, copied=False):
    assert code == 4, err[-3000:]              # the run is not valid
    assert 'another publisher on ROS_DOMAIN_ID=' in err and '/rogue' in err, err[-3000:]
    assert 'Traceback' not in err
    refused, status = _refused_and_status(rec)
    # every command the bridge refused is in the bag, as it came (none, when the wall-clock
    # bridge tripped as the rogue's publisher matched, before its first command came)
    assert status['foreign_commands'] <= len(refused), (status, len(refused))
    assert status['foreign_commands'] or (status['fault'] or '').startswith('foreign publisher')
    assert all(list(m.name) == ['motor'] and list(m.effort) == [ROGUE_TORQUE] for m in refused)
    # a copier's commands carry the run's seal from the first it heard (before: none)
    sealed = [m.header.frame_id != '' for m in refused]
    assert any(sealed) if copied else not any(sealed), sealed[:20]
    return status


def _is_the_simulation(rec, config, duration):
    """The recorded lockstep fig16 run of ``duration`` s is the offline simulation of it: not
    one of its motor commands moved."""
    cc = case_config('fig16', config).with_overrides({PLANT: {'scenario.duration': duration}})
    run = trajectory_from_topics(rec.topics, cc.control_period)
    ref = simulate(cc)
    assert run.steps == ref.steps
    for column in ('omega_motor', 'omega_load', 'motor_torque_command'):
        np.testing.assert_allclose(run[column], ref[column], rtol=1e-9, atol=1e-12)


def test_a_rogue_on_the_wall_clock_trips_the_bridge_and_moves_nothing(spawn, tmp_path):
    err, code, rec = _run_with_a_rogue(
        spawn, tmp_path, 'plant.backend=sim_realtime', '*.control_period=0.001',
        'gear_torque_observer.bandwidth=2000.0', 'plant.watchdog_periods=1000',
        'plant.scenario.duration=4.0', join_after=1.5)   # 0.5 s after the 1 s preflight
    status = _check_the_record(err, code, rec)
    assert status['fault'].startswith('foreign '), status      # publisher matched, or command
    assert 'the bridge tripped: foreign ' in err
    # the applied torque (each sample's motor effort: the torque over the period before it) is
    # never the rogue's; after the trip it is zero
    applied = np.array([m.effort[0] for m in rec.topics[JOINT_STATES.key]])
    assert not np.any(applied == ROGUE_TORQUE)
    tail = applied[status['fault_step'] + 1:]
    assert len(tail) and np.all(tail == 0.0), status


def test_a_rogue_in_lockstep_is_dropped_and_the_run_is_the_simulation(spawn, tmp_path, config):
    err, code, rec = _run_with_a_rogue(spawn, tmp_path, 'plant.scenario.duration=0.8',
                                       join_after=0.01)   # at step 100
    status = _check_the_record(err, code, rec)
    assert status['fault'] is None and status['state'] == 'done'
    assert status['foreign_commands'] > 0          # lockstep: refused one by one, no trip
    # zero foreign torque: the recorded run is the offline simulation of the scenario
    _is_the_simulation(rec, config, 0.8)


def test_strays_on_each_loop_input_and_a_seal_copier_change_no_command(spawn, tmp_path, config):
    """Issue 34's first rows in one lockstep fig16 run (3,000 steps): one joint_states and one
    speed_reference stamped with the wall clock, as any ROS node stamps, and a rogue that copies
    the run's seal into its commands. The observer's state and the PID's pairing never see the
    strays and the bridge applies none of the copier's commands (each carries a seal of another
    value, or of a stamp already taken): not one command differs from the simulation, the run
    does not stall, and what was refused is in the bag as it came and in ``report``."""
    err, code, rec = _run_with_a_rogue(
        spawn, tmp_path, join_after=0.01,
        modes=(('--stray', 'joint_states'), ('--stray', 'speed_reference'), ('--copy-seal',)))
    assert 'stalled' not in err, err[-3000:]
    status = _check_the_record(err, code, rec, copied=True)
    assert status['fault'] is None and status['foreign_commands'] > 0
    _is_the_simulation(rec, config, case_config('fig16', config).node(PLANT)['scenario.duration'])
    refused = {node: rec.topics.get(REFUSED_INPUTS[node].key, [])
               for node in (OBSERVER, CONTROLLER)}
    # each stray that reached a node is in the bag, as it came (a volatile reader that had not
    # matched the stray's writer yet when it sent its one message never got it)
    assert refused[OBSERVER] or refused[CONTROLLER], refused
    assert all(list(m.velocity) == [1.0] * len(m.name) and m.header.frame_id == ''
               for m in refused[OBSERVER] + refused[CONTROLLER]), refused
    report = spawn.run([EXE, 'report', str(tmp_path / 'bag')], timeout=120)
    commands = len(rec.topics[REFUSED_COMMANDS.key])
    assert report.returncode == 2 and '/rogue' in report.stderr, report.stderr
    assert f'{REFUSED_COMMANDS.key} {commands}' in report.stderr, report.stderr


def test_each_launch_draws_its_token_and_the_compensator_follows_the_plant(tmp_path):
    plans = [{n.name: n.parameters[1] for n in launch_plan(CONFIG)} for _ in range(2)]
    tokens = [p[PLANT]['command_token'] for p in plans]
    assert all(len(t) == 16 for t in tokens) and tokens[0] != tokens[1]
    assert all(p[COMPENSATOR]['command_token'] == p[PLANT]['command_token'] for p in plans)
    config = load_config(CONFIG).with_command_token()
    assert config.node(COMPENSATOR)['command_token'] == config.node(PLANT)['command_token'] != ''
    assert config.with_command_token() is config           # a stated token is kept
    bad = tmp_path / 'bad.yaml'
    bad.write_text(CONFIG.read_text()
                   + 'gear_torque_compensator:\n  ros__parameters:\n    command_token: abc\n')
    with pytest.raises(ConfigError, match="gear_torque_compensator.command_token: 'abc', but the "
                                          "plant's command_token is ''"):
        load_config(bad)
