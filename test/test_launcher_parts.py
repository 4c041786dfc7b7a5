"""The launcher's parts, each alone: process set, retune schedule, the bag tap's bookkeeping."""
import time

import pytest

from backlash_control.ros.interfaces import LOOP, NodeEntry
from backlash_control.tools.bag_tap import BagTap
from backlash_control.tools.processes import LaunchError, ProcessSet, describe_exit
from backlash_control.tools.retune import Retune, RetuneScheduler


def test_process_set_reports_the_first_exit_and_stops_the_rest(tmp_path):
    python = NodeEntry('quick', 'python', 'x:y')      # found beside sys.executable
    procs = ProcessSet(tmp_path)
    procs.start((python,), ['-c', 'print("bye"); raise SystemExit(3)'], env={})
    deadline = time.monotonic() + 20
    while procs.first_exit() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert procs.first_exit() == ('quick', 3, 'bye')
    assert procs.executables['quick'].endswith('python')
    sleeper = ProcessSet(tmp_path)
    sleeper.start((NodeEntry('slow', 'python', 'x:y'),), ['-c', 'import time; time.sleep(60)'],
                  env={})
    assert sleeper.first_exit() is None
    codes = sleeper.stop()                          # SIGINT: KeyboardInterrupt in the child
    assert codes['slow'] not in (None, 0)
    assert describe_exit(-9) == 'was killed by SIGKILL'


def test_process_set_names_a_missing_executable(tmp_path):
    with pytest.raises(LaunchError, match='no_such_executable'):
        ProcessSet(tmp_path).start((NodeEntry('x', 'no_such_executable', 'x:y'),), [], env={})


def test_retune_schedule_in_step_order():
    rs = [Retune.parse('0.2:gear_torque_compensator.Kpf=0.5'),
          Retune.parse('0:speed_controller.Kp=0.4'),
          Retune.parse('0.1:gear_torque_observer.bandwidth=4000.0')]
    s = RetuneScheduler(rs, 1e-4, progress=lambda m: None)
    assert s.hold_steps() == [1000, 2000]           # step 0 needs no hold
    assert s.due(0) and not s.due(1000)
    for bad in ('0.2:Kpf=1', '0.2:nobody.Kpf=1', '-1:gear_torque_compensator.Kpf=1',
                'nan:gear_torque_compensator.Kpf=1'):
        with pytest.raises(LaunchError):
            Retune.parse(bad)


def test_bag_tap_counts_what_the_protocol_fixes():
    lockstep = BagTap.published_counts(42, lockstep=True)
    assert lockstep == {**{i.topic: 42 for i in LOOP}, '/clock': 42}
    wall = BagTap.published_counts(42, lockstep=False)
    assert set(wall) == {'joint_states', 'speed_reference', 'load_torque'}     # no /clock
    tap = BagTap(None, 100_000, on_status=lambda d: None)
    assert tap.received() == 0 and set(tap.loop.counts) == {i.topic for i in LOOP}
    tap.record_now('/rosout', b'')                  # not recording: nothing kept, no error
