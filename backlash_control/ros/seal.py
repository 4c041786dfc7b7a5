"""Which loop messages are the run's: every loop sample is sealed by its publisher, and a loop
input takes a message only when its seal holds, it comes from the publisher the input follows,
and its stamp is on the run's schedule (:class:`LoopGate`).

Why a seal: rclpy (Jazzy) tells a subscription nothing of who published a message (its message
info has no publisher id), and SROS2 cannot run here (Fast DDS is built without DDS Security). A
token in the message is copied by anyone who reads the topic. So each message carries, in its
header's ``frame_id`` (which the loop's JointStates do not otherwise use), ``INSTANCE.TAG``:

- ``INSTANCE``: 8 hex digits drawn at random for each publishing node (a second compensator
  started from the same file has another);
- ``TAG``: keyed BLAKE2b (64 bits) of the topic, the instance, the stamp and every name and
  value of the message. The key is derived from the host's loop key file (:func:`host_key`,
  readable by its owner only) and the run's ``command_token`` (which the launcher draws for every
  run), so a node of another run, another user or another host cannot make a message that holds,
  and a copied message changes nothing: its stamp is taken already.

A loop input pins the instance of the first sealed message it takes on a topic and then takes
that instance only. What this keeps out: a stray node (a teleop, a test script, a second
testbench, a joint_state_broadcaster), a left-over node of an earlier run, a second copy of one
of the run's nodes, and a publisher that copies what it reads. What it does not: a process of the
same user on the same host, which can read the key file (and could as well attach to the bridge).

Plain Python (hashlib, struct): no rclpy, tested without DDS.
"""
from __future__ import annotations

import functools
import hashlib
import os
import secrets
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from ..core.timebase import SampleSchedule
from ..errors import ConfigError
from . import cdr
from .interfaces import JOINT_STATE, LOOP

#: Where the host's loop key is kept unless ``BACKLASH_CONTROL_LOOP_KEY`` names a file: beside
#: ROS's own per-user files (``$ROS_HOME``, default ``~/.ros``).
KEY_ENV = 'BACKLASH_CONTROL_LOOP_KEY'
KEY_BYTES = 32
_TAG_BYTES = 8


def key_path() -> Path:
    """The host's loop key file: ``$BACKLASH_CONTROL_LOOP_KEY``, or
    ``$ROS_HOME/backlash_control/loop.key`` (``~/.ros`` without ``ROS_HOME``)."""
    named = os.environ.get(KEY_ENV)
    if named:
        return Path(named)
    home = Path(os.environ.get('ROS_HOME') or Path.home() / '.ros')
    return home / 'backlash_control' / 'loop.key'


def host_key(path: Path | None = None) -> bytes:
    """The host's loop key, made on first use (owner read/write only). Nodes that start at once
    race for it: the key is written to a file of its own and linked into place, so every one of
    them reads the same key. Raises :class:`ConfigError` naming the file when it cannot be read
    or made, or holds something else than a key."""
    path = path or key_path()
    try:
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            draft = path.with_name(f'.{path.name}.{os.getpid()}.{secrets.token_hex(4)}')
            fd = os.open(draft, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            try:
                os.write(fd, secrets.token_bytes(KEY_BYTES))
            finally:
                os.close(fd)
            try:
                os.link(draft, path)          # fails if another node was first: its key counts
            except FileExistsError:
                pass
            finally:
                draft.unlink()
        key = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f'the loop key {path}: {exc.strerror or exc} (set {KEY_ENV} to a file '
                          'this user may write)') from None
    if len(key) != KEY_BYTES:
        raise ConfigError(f'the loop key {path}: {len(key)} bytes, not a key of {KEY_BYTES} '
                          '(remove it: the next node makes a new one)')
    return key


def run_key(token: str, key: bytes | None = None) -> bytes:
    """The key a run's messages are sealed with: the host's key and the run's ``token``."""
    return hashlib.blake2b(token.encode(), key=key if key is not None else host_key(),
                           digest_size=KEY_BYTES).digest()


@functools.lru_cache(maxsize=64)
def _body(values: int) -> struct.Struct:
    """The packing of a message's stamp, its counts and its ``values`` float64s."""
    return struct.Struct(f'<iIIIII{values}d')


def _prefix(topic: str, instance: str, names: Sequence[str]) -> bytes:
    return '\0'.join((topic, instance, *names)).encode()


class _Mac:
    """Keyed BLAKE2b of a loop message's content (the key's setup done once, copied per tag)."""

    def __init__(self, key: bytes):
        self._keyed = hashlib.blake2b(key=key, digest_size=_TAG_BYTES)

    def tag(self, prefix: bytes, sec: int, nanosec: int, names: int,
            position: Sequence[float], velocity: Sequence[float],
            effort: Sequence[float]) -> str:
        body = _body(len(position) + len(velocity) + len(effort)).pack(
            sec, nanosec, names, len(position), len(velocity), len(effort),
            *position, *velocity, *effort)
        h = self._keyed.copy()
        h.update(prefix)
        h.update(body)
        return h.hexdigest()


class Sealer:
    """Seals what one node publishes: ``frame_id(...)`` is the header's ``frame_id`` of a loop
    message of ``topic`` with these fields (as :func:`~.cdr.read_joint_state` reads them)."""

    def __init__(self, key: bytes, instance: str | None = None):
        self._mac = _Mac(key)
        #: this publisher's identity on every topic it seals
        self.instance = instance or secrets.token_hex(4)
        self._prefixes: dict[tuple, bytes] = {}

    def frame_id(self, topic: str, sec: int, nanosec: int, names: Sequence[str],
                 position: Sequence[float] = (), velocity: Sequence[float] = (),
                 effort: Sequence[float] = ()) -> str:
        names = tuple(names)
        prefix = self._prefixes.get((topic, names))
        if prefix is None:
            prefix = self._prefixes[topic, names] = _prefix(topic, self.instance, names)
        return f'{self.instance}.' + self._mac.tag(prefix, sec, nanosec, len(names), position,
                                                   velocity, effort)

    def seal(self, topic: str, msg: Any) -> None:
        """Write the seal into ``msg`` (an rclpy JointState) for ``topic``."""
        stamp = msg.header.stamp
        msg.header.frame_id = self.frame_id(topic, stamp.sec, stamp.nanosec, msg.name,
                                            msg.position, msg.velocity, msg.effort)


class Opener:
    """Checks seals under one key: :meth:`instance` of a message, or None where its seal does
    not hold (the last prefix kept: an input's messages share it)."""

    def __init__(self, key: bytes):
        self._mac = _Mac(key)
        self._last: tuple = ()
        self._prefix = b''

    def instance(self, topic: str, msg: Any) -> str | None:
        instance, _, tag = str(msg.header.frame_id).partition('.')
        if len(instance) != 8 or len(tag) != 2 * _TAG_BYTES:
            return None
        names = tuple(msg.name)
        if self._last != (topic, instance, names):
            self._last, self._prefix = (topic, instance, names), _prefix(topic, instance, names)
        stamp = msg.header.stamp
        try:
            want = self._mac.tag(self._prefix, stamp.sec, stamp.nanosec, len(names),
                                 msg.position, msg.velocity, msg.effort)
        except (struct.error, TypeError, ValueError):
            return None
        return instance if secrets.compare_digest(want, tag) else None


@dataclass
class Refusal:
    """Why a loop input did not take a message: ``kind`` is one of :data:`REFUSAL_KINDS`."""

    kind: str
    text: str


#: What a loop input refuses: no seal of this run's (``unsealed``), the seal of another publisher
#: than the one it follows (``other_publisher``), a stamp off the run's schedule (``schedule``).
REFUSAL_KINDS = ('unsealed', 'other_publisher', 'schedule')


@dataclass
class LoopGate:
    """One loop input's admission: the run's seal, the publisher it follows, the schedule.

    ``admit(msg)`` returns None for a message the input takes (and then takes it: the pin and the
    schedule move on), or the :class:`Refusal`; a refused message changes nothing. ``refused``
    counts refusals by kind.
    """

    topic: str
    key: bytes
    schedule: SampleSchedule
    #: the instance followed: pinned by the first message taken
    instance: str | None = None
    refused: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REFUSAL_KINDS, 0))

    def __post_init__(self) -> None:
        self._opener = Opener(self.key)

    def admit(self, msg: Any, now_ns: int | None = None) -> Refusal | None:
        """Whether to take ``msg`` (its fields as :func:`~.cdr.read_joint_state` reads them);
        ``now_ns``: the system time (the wall clock's schedule refuses stamps ahead of it)."""
        instance = self._opener.instance(self.topic, msg)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if instance is None:
            return self._refuse('unsealed', f'a {self.topic} without this run\'s seal '
                                f'(header.frame_id {str(msg.header.frame_id)[:40]!r}): '
                                'another run\'s or a stray node\'s')
        if self.instance is not None and instance != self.instance:
            return self._refuse('other_publisher', f'a {self.topic} sealed by publisher '
                                f'{instance}, not {self.instance} whose samples this input '
                                'follows: a second copy of its node')
        off = self.schedule.refusal(stamp, time.time_ns() if now_ns is None else now_ns)
        if off is not None:
            return self._refuse('schedule', f'a {self.topic} {off}')
        self.instance = instance
        self.schedule.taken(stamp)
        return None

    def _refuse(self, kind: str, text: str) -> Refusal:
        self.refused[kind] += 1
        return Refusal(kind, text)

    @property
    def refused_total(self) -> int:
        return sum(self.refused.values())



#: The loop topics whose messages carry a seal: its JointStates (``load_torque``, a Float64 for
#: the record, has no header).
SEALED_TOPICS = frozenset(i.key for i in LOOP if i.type == JOINT_STATE)


def resealed(sealer: Sealer, topic: str, data: bytes) -> bytes:
    """A recorded loop message of ``topic`` (a key of :data:`SEALED_TOPICS`, CDR as published)
    sealed anew by ``sealer``: a replay stands in for the recorded run's publishers, for nodes
    that take only the run's seal. Raises ``ValueError`` for bytes that are no JointState."""
    view = cdr.read_joint_state(data)
    stamp = view.header.stamp
    frame_id = sealer.frame_id(topic, stamp.sec, stamp.nanosec, view.name, view.position,
                               view.velocity, view.effort)
    return cdr.joint_state(view._replace(header=cdr.Header(stamp, frame_id)))


def sealed_for(token: str, types: dict[str, str]) -> Callable[[str, bytes], bytes]:
    """``(topic, raw) -> raw`` sealing each recorded loop sample anew for nodes of the run
    ``token`` (:func:`resealed`), for a replay of the topics whose types ``types`` names; other
    messages, and loop messages that are not a JointState of ours, as recorded."""
    sealer = Sealer(run_key(token))

    def reseal(topic: str, data: bytes) -> bytes:
        key = topic.lstrip('/')
        if key not in SEALED_TOPICS or types.get(topic) != JOINT_STATE:
            return data
        try:
            return resealed(sealer, key, data)
        except ValueError:
            return data
    return reseal
