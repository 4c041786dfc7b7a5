"""The loop hears only its own (issue 34): every loop message sealed, every loop input gated —
the run's seal, the one publisher it follows, the run's schedule. The seal and the gate without
DDS; docs/tuning.md's nodes started by hand with a second compensator beside them, over DDS."""
import stat

import pytest

from backlash_control.core.timebase import NewestSample, SampleSchedule
from backlash_control.errors import ConfigError
from backlash_control.ros import cdr
from backlash_control.ros.interfaces import JOINT_NAMES
from backlash_control.ros.seal import LoopGate, Sealer, host_key, run_key
from conftest import CONFIG, bin_path, wait_for_line

PERIOD_NS = 100_000
KEY = bytes(range(32))


def _message(sealer, stamp, velocity=(1.0, 2.0, 3.0), topic='joint_states', frame_id=None):
    """A joint_states as the gate reads it (cdr's view), sealed by ``sealer`` unless
    ``frame_id`` says otherwise."""
    sec, nanosec = divmod(stamp, 1_000_000_000)
    fields = dict(names=list(JOINT_NAMES), position=(0.0,) * 3, velocity=velocity,
                  effort=(0.5,) * 3)
    if frame_id is None:
        frame_id = sealer.frame_id(topic, sec, nanosec, fields['names'], fields['position'],
                                   fields['velocity'], fields['effort'])
    header = cdr.Header(cdr.Stamp(sec, nanosec), frame_id)
    return cdr.JointStateView(header, fields['names'], fields['position'], fields['velocity'],
                              fields['effort'], b'')


def _gate(lockstep=True):
    return LoopGate('joint_states', KEY, SampleSchedule(PERIOD_NS, lockstep))


def test_the_run_s_own_samples_pass_and_pin_their_publisher():
    gate, own = _gate(), Sealer(KEY)
    for k in range(5):
        assert gate.admit(_message(own, k * PERIOD_NS)) is None
    assert gate.instance == own.instance and gate.refused_total == 0


@pytest.mark.parametrize('why, message, kind', [
    ('no seal (any ROS node)', lambda own: _message(own, PERIOD_NS, frame_id=''), 'unsealed'),
    ('another run\'s key', lambda own: _message(Sealer(bytes(32)), PERIOD_NS), 'unsealed'),
    ('a copied seal on another value', lambda own: _message(
        own, PERIOD_NS, velocity=(9.0, 9.0, 9.0),
        frame_id=_message(own, PERIOD_NS).header.frame_id), 'unsealed'),
    ('the seal of another topic', lambda own: _message(own, PERIOD_NS, topic='speed_reference'),
     'unsealed'),
    ('a second copy of the node', lambda own: _message(Sealer(KEY), PERIOD_NS),
     'other_publisher'),
    ('a wall-clock stamp in lockstep', lambda own: _message(own, 1_797_913_443_331_191_927),
     'schedule'),
    ('not a whole period', lambda own: _message(own, PERIOD_NS + 1), 'schedule'),
    ('a duplicate', lambda own: _message(own, 0), 'schedule'),
    ('two periods ahead', lambda own: _message(own, 2 * PERIOD_NS), 'schedule'),
])
def test_what_is_not_the_run_s_is_refused_and_changes_nothing(why, message, kind):
    gate, own = _gate(), Sealer(KEY)
    assert gate.admit(_message(own, 0)) is None
    refusal = gate.admit(message(own))
    assert refusal is not None and refusal.kind == kind, (why, refusal)
    assert gate.refused[kind] == 1 and gate.schedule.last == 0 and gate.instance == own.instance
    assert gate.admit(_message(own, PERIOD_NS)) is None        # the run goes on


def test_a_copied_message_is_a_duplicate():
    gate, own = _gate(), Sealer(KEY)
    msg = _message(own, 0)
    assert gate.admit(msg) is None
    assert gate.admit(msg).kind == 'schedule'


def test_the_wall_clock_schedule_learns_its_origin_and_refuses_the_future():
    origin = 1_797_913_443_000_000_000
    schedule = SampleSchedule(PERIOD_NS, lockstep=False, clock_slack_ns=0)
    now = origin + 10 * PERIOD_NS
    assert schedule.refusal(origin, now) is None
    schedule.taken(origin)
    assert schedule.refusal(origin + 3 * PERIOD_NS, now) is None        # skipped samples: fine
    assert 'whole number of periods' in schedule.refusal(origin + 3 * PERIOD_NS + 7, now)
    assert 'not newer' in schedule.refusal(origin, now)
    assert 'ahead of now' in schedule.refusal(now + 2 * PERIOD_NS, now)
    assert schedule.refusal(now + PERIOD_NS, now) is None                # one period: fine
    assert 'before the run' in SampleSchedule(PERIOD_NS, True).refusal(-PERIOD_NS, 0)


def test_a_sample_one_input_never_got_leaves_the_other_on_time():
    """Lockstep's "now" is the newest sample any input of the node took: an observer that
    skipped sample 2 (a malformed joint_states) sends 3 next, one period after the PID's 2."""
    newest = NewestSample()
    reference, estimate = (SampleSchedule(PERIOD_NS, True, newest=newest) for _ in range(2))
    for k in (0, 1):
        reference.taken(k * PERIOD_NS)
        estimate.taken(k * PERIOD_NS)
    reference.taken(2 * PERIOD_NS)
    assert estimate.refusal(3 * PERIOD_NS, 0) is None
    assert 'ahead of the newest sample taken' in estimate.refusal(4 * PERIOD_NS, 0)


def test_the_seal_covers_every_value_and_nan():
    own = Sealer(KEY)
    nan = _message(own, 0, velocity=(float('nan'), 0.0, 0.0))
    assert _gate().admit(nan) is None               # NaN is the supervisor's to refuse
    assert run_key('a', KEY) != run_key('b', KEY) != run_key('a', bytes(32))


def test_the_host_key_is_made_once_for_its_owner_only(tmp_path):
    path = tmp_path / 'keys' / 'loop.key'
    first = host_key(path)
    assert host_key(path) == first and len(first) == 32
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert not [p for p in path.parent.iterdir() if p != path]         # no draft left behind
    path.write_bytes(b'short')
    with pytest.raises(ConfigError, match='loop.key: 5 bytes, not a key of 32'):
        host_key(path)


@pytest.mark.ros
def test_a_second_compensator_beside_the_readme_s_nodes_never_reaches_the_motor(spawn, tmp_path):
    """docs/tuning.md's live-retuning block (nodes by hand, lockstep, autostart) with a second
    compensator started from the same file once the run is under way: the bridge follows the
    compensator it started with and refuses every command of the second, naming it."""
    args = ['--ros-args', '--params-file', str(CONFIG)]
    for node in ('gear_torque_observer', 'speed_controller', 'gear_torque_compensator'):
        spawn.popen([bin_path(node), *args])
    plant = spawn.popen([bin_path('plant_node'), *args, '-p', 'plant:autostart:=true',
                         '-p', 'plant:scenario.duration:=60.0'])
    wait_for_line(plant.stderr, 'autostart: every loop topic matched', timeout=120)
    second = spawn.popen([bin_path('gear_torque_compensator'), *args, '-p', 'Kpf:=0.2'])
    line = wait_for_line(plant.stderr, 'a second copy of its node: refused', timeout=120)
    assert 'motor_torque_command sealed by publisher' in line, line
    assert plant.poll() is None and second.poll() is None
    assert 'FAULT' not in line


def test_the_key_file_can_be_named(tmp_path, monkeypatch):
    from backlash_control.ros import seal
    monkeypatch.setenv(seal.KEY_ENV, str(tmp_path / 'k'))
    assert seal.key_path() == tmp_path / 'k'
    monkeypatch.delenv(seal.KEY_ENV)
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    assert seal.key_path() == tmp_path / 'backlash_control' / 'loop.key'

