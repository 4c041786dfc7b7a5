"""Bags: every run recorded as a rosbag2 bag (version 9, MCAP storage), and read back.

Written with rosbags' ``Writer`` (``StoragePlugin.MCAP``): ``metadata.yaml``, message definitions
and RIHS01 type hashes from the ROS 2 Jazzy type store, the offered QoS of each topic, and the
run's configuration in the bag's custom metadata. Messages are written as they travelled
(serialized CDR, never re-serialized). Read back with rosbags' ``Reader`` into the per-topic
message lists that :func:`~backlash_control.tools.recorded.trajectory_from_topics` turns into a
run.

This module does not import rclpy: a bag can be analysed on a machine without ROS.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import yaml
from rosbags.interfaces import Qos
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from .. import interrupts
from ..errors import BacklashControlError
from ..params import TestbenchConfig, load_config
from ..ros.interfaces import LOOP, QosSpec

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

#: Custom metadata keys of a bag written by backlash_control.
META_PARAMS = 'backlash_control.params'         # effective parameter file of the run (YAML)
META_RUN = 'backlash_control.run'               # JSON: scenario, steps, period, mode, ...
META_FOREIGN = 'backlash_control.foreign'       # JSON: messages from publishers not of this run

#: Beside an unfinished bag: what :func:`~.bag_repair.repair_bag` needs (metadata.yaml's part).
RECOVERY_FILE = 'recovery.yaml'
#: How often (s of wall time) the recorder puts what it holds into the file: a writer killed
#: with SIGKILL loses at most this much.
CHECKPOINT_S = 0.5
#: ... or once the pending chunk holds this many bytes: a disk that fills keeps all but one
#: small chunk (at 0.5 s alone a lockstep run's chunk grew past a small disk's free space, and
#: the bag kept nothing).
CHECKPOINT_BYTES = 64 * 1024

#: What a bag needs to be turned into a run: the loop's topics, topic -> message type.
REQUIRED_TOPICS = {i.key: i.type for i in LOOP}
#: What each loop topic may hold: its type, or what older recordings used for it.
ACCEPTED_TYPES = {i.key: (i.type, *i.legacy_types) for i in LOOP}


class BagError(BacklashControlError):
    """A bag that cannot be written or read: names the bag and what is wrong with it."""


# --------------------------------------------------------------------------- writing
def default_bag_dir(scenario: str, root: str | Path = 'bags') -> Path:
    """``bags/<YYYYmmdd-HHMMSS>_<scenario>``, with ``_2``, ``_3`` ... if that already exists."""
    base = Path(root) / f'{time.strftime("%Y%m%d-%H%M%S")}_{scenario}'
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f'{base.name}_{n}')
    return path


@dataclass(frozen=True)
class BagSplit:
    """When a bag goes on in a new file, as rosbag2 records with ``--max-bag-size`` and
    ``--max-bag-duration``: once the open file holds ``max_bytes`` (0: no limit) or spans
    ``max_duration_s`` of log time (0: no limit). The files are ``<bag>_0.mcap``,
    ``<bag>_1.mcap`` ... each finalized as it closes; ``metadata.yaml`` lists them all, and
    every reader takes them as one run."""

    max_bytes: int = 0
    max_duration_s: float = 0.0

    def __post_init__(self):
        for name in ('max_bytes', 'max_duration_s'):
            value = getattr(self, name)
            if not (value >= 0 and value < float('inf')):
                raise BagError(f'{name}: {value!r} must be a finite number >= 0 (0: no limit)')

    def __bool__(self) -> bool:
        return bool(self.max_bytes or self.max_duration_s)


class BagRecorder:
    """Streams serialized messages into a new bag; :meth:`close` finalizes index and metadata.

    Parameters
    ----------
    path : Path
        The bag directory; must not exist, its parent must be writable.
    custom : dict
        Custom metadata (string keys and values).
    compress : bool
        zstd-compressed MCAP chunks.
    split : BagSplit
        Go on in a new file at a size or a duration (default: one file).
    """

    def __init__(self, path: str | Path, custom: dict[str, str] | None = None,
                 compress: bool = False, split: BagSplit | None = None):
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path}: exists already; a bag is never overwritten '
                           '(choose another --bag-dir)')
        parent = self.path.parent
        if parent.exists() and not parent.is_dir():
            raise BagError(f'{parent}: not a folder, cannot record the bag in it')
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f'{parent}: cannot create the bag folder: {exc.strerror}') from None
        if not os.access(parent, os.W_OK | os.X_OK):
            raise BagError(f'{parent}: not writable, cannot record the bag there')
        self.split = split or BagSplit()
        self._compress = compress
        self._custom = dict(custom or {})
        #: the topics declared: name -> (stored name, type, offered QoS), for each new file
        self._declared: dict[str, tuple[str, str, list]] = {}
        self._connections: dict[str, Any] = {}
        #: the files closed so far (a split bag): their metadata, and messages per topic
        self._files: list[dict[str, Any]] = []
        self._closed_counts: Counter = Counter()
        self._file_start_ns: int | None = None
        if self.split:
            self.path.mkdir()
        self._open_file()
        self.received: dict[str, int] = {}
        #: Messages for topics never declared (a publisher this run does not know), per topic.
        self.foreign: Counter = Counter()
        self.closed = False
        #: the write that failed (a full disk, say): nothing more is written, the file is left
        #: as it is for :func:`~.bag_repair.repair_bag`
        self.failed: BagError | None = None
        self._recovery: dict[str, Any] = {'custom': dict(custom or {}), 'compress': compress,
                                          'topics': {},
                          'split': {'max_bytes': self.split.max_bytes,
                                    'max_duration_s': self.split.max_duration_s}}
        self._save_recovery()
        self._last_checkpoint = time.monotonic()

    def _open_file(self) -> None:
        """The writer of the next file: the bag itself (one file), or a staging bag whose file
        becomes ``<bag>_<i>.mcap`` when it closes (a split bag)."""
        where = self.path / f'.split_{len(self._files)}' if self.split else self.path
        self._writer = Writer(where, version=9, storage_plugin=StoragePlugin.MCAP)
        if self._compress:   # zstd-compressed MCAP chunks ("storage" compression in rosbag2 terms)
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in self._custom.items():
            self._writer.set_custom_data(key, value)
        try:
            self._writer.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises WriterError or OSError
            raise BagError(f'{self.path}: cannot open the bag for writing: {exc}') from None
        self._file_start_ns = None
        for topic, (name, msgtype, offered) in self._declared.items():
            self._connections[topic] = self._writer.add_connection(
                name, msgtype, typestore=TYPESTORE, offered_qos_profiles=offered)

    def _next_file(self) -> None:
        """Close the open file of a split bag (finalized: summary, index, metadata) and go on in
        a new one."""
        with interrupts.atomic():
            counts = {t: self._writer.counts[c.id] for t, c in self._connections.items()}
            staging = self._writer.path
            try:
                self._writer.close()
                info = yaml.safe_load((staging / 'metadata.yaml').read_text())[
                    'rosbag2_bagfile_information']
                name = f'{self.path.name}_{len(self._files)}.mcap'
                (staging / f'{staging.name}.mcap').replace(self.path / name)
                shutil.rmtree(staging)
            except OSError as exc:
                raise self._fail(exc) from None
            entry = dict(info['files'][0], path=name)
            self._files.append({'entry': entry, 'topics': info['topics_with_message_count']})
            self._closed_counts.update(counts)
            self._save_recovery()
            if not self.closed:
                self._open_file()

    def add_topic(self, topic: str, msgtype: str, offered: Iterable[Qos] = ()) -> None:
        """Declare a topic before its first message (the type's definition and hash come along).

        ``topic`` is the name :meth:`write` is called with; relative names are stored absolute.
        """
        name = topic if topic.startswith('/') else '/' + topic
        offered = list(offered)
        self._declared[topic] = (name, msgtype, offered)
        self._connections[topic] = self._writer.add_connection(
            name, msgtype, typestore=TYPESTORE, offered_qos_profiles=offered)
        self.received[topic] = 0
        self._recovery['topics'][name] = [vars(QosSpec.from_profile(q)) for q in offered]
        self._save_recovery()

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """One serialized message with its log time (ns); a signal waits until it is written.

        A topic never declared is counted in :attr:`foreign`, not written.
        """
        connection = self._connections.get(topic)
        if connection is None:
            self.foreign[topic] += 1
            return
        interrupts.enter()          # the hot path: no context manager
        try:
            self.received[topic] += 1
            if self.failed is None:
                if self.split and self._split_due(log_time_ns):
                    self._next_file()
                    connection = self._connections[topic]
                self._writer.write(connection, log_time_ns, data)
        except OSError as exc:
            raise self._fail(exc) from None
        finally:
            interrupts.leave()

    def _split_due(self, log_time_ns: int) -> bool:
        """Whether the message logged at ``log_time_ns`` opens a new file (the open one is full
        or spans the duration); a file holds one message at least."""
        if self._file_start_ns is None:
            self._file_start_ns = log_time_ns
            return False
        split = self.split
        if split.max_duration_s and \
                log_time_ns - self._file_start_ns >= split.max_duration_s * 1e9:
            return True
        if split.max_bytes:
            storage: Any = self._writer.storage        # rosbags' MCAP writer: file, pending chunk
            return storage.bio.tell() + storage.chunk.bio.tell() >= split.max_bytes
        return False

    def _fail(self, exc: OSError) -> BagError:
        """The first failed write, as one error that says what is left and how to mend it."""
        if self.failed is None:
            try:
                free = f', {shutil.disk_usage(self.path).free:,} bytes free there'
            except OSError:
                free = ''
            self.failed = BagError(
                f'{self.path}: cannot write the bag: {exc.strerror or exc}{free}. What was '
                'written up to here is kept (the file and recovery.yaml); once there is room, '
                f'`backlash-testbench bag repair {self.path}` makes a readable bag of it')
        return self.failed

    def checkpoint(self, force: bool = False) -> None:
        """Put the messages held in memory into the file (a chunk) and flush it, every
        :data:`CHECKPOINT_S` or :data:`CHECKPOINT_BYTES`, whichever comes first, or at once with
        ``force``: a recorder killed with SIGKILL then loses only the last moments, and
        :func:`~.bag_repair.repair_bag` rebuilds the rest.

        rosbags keeps up to 1 MiB of messages in memory before it writes a chunk; this closes the
        pending chunk early through its MCAP storage (``storage.close_chunk``), when it has one.
        """
        now = time.monotonic()
        if self.closed or self.failed is not None:
            return
        storage = getattr(self._writer, 'storage', None)
        chunk = getattr(storage, 'chunk', None)
        if storage is None or chunk is None or not hasattr(storage, 'close_chunk'):
            return
        if not force and now - self._last_checkpoint < CHECKPOINT_S \
                and chunk.bio.tell() < CHECKPOINT_BYTES:
            return
        self._last_checkpoint = now
        with interrupts.atomic():
            try:
                if chunk.bio.tell():
                    storage.close_chunk()
                storage.bio.flush()
            except OSError as exc:
                raise self._fail(exc) from None

    def set_custom(self, key: str, value: str) -> None:
        self._writer.set_custom_data(key, value)
        self._custom[key] = value
        self._recovery['custom'][key] = value
        self._save_recovery()

    def _save_recovery(self) -> None:
        if self.failed is not None:
            return
        tmp = self.path / (RECOVERY_FILE + '.tmp')
        try:
            tmp.write_text(yaml.safe_dump(self._recovery, sort_keys=False))
            tmp.replace(self.path / RECOVERY_FILE)
        except OSError as exc:
            raise self._fail(exc) from None

    def written(self) -> dict[str, int]:
        """Messages written per topic so far (every file of a split bag)."""
        return {t: self._closed_counts[t] + self._writer.counts[c.id]
                for t, c in self._connections.items()}

    @property
    def files(self) -> list[str]:
        """The bag's files closed so far (a split bag's; the one file of an unsplit bag)."""
        return [f['entry']['path'] for f in self._files]

    def close(self) -> dict[str, int]:
        """Write the summary, the index and metadata.yaml; return messages written per topic."""
        if not self.closed:
            with interrupts.atomic():   # a second Ctrl-C must not leave the bag half finalized
                counts = self.written()
                self.closed = True
                self._final = counts
                if self.failed is not None:
                    return self._final  # left for repair_bag
                try:
                    if self.split:
                        self._next_file()
                        self._write_split_metadata(counts)
                    else:
                        self._writer.close()
                except OSError as exc:
                    raise self._fail(exc) from None
                (self.path / RECOVERY_FILE).unlink(missing_ok=True)
        return self._final

    def _write_split_metadata(self, counts: dict[str, int]) -> None:
        """metadata.yaml of a split bag: every file, as rosbag2 lists them (each file's start,
        duration and count; the topics' counts over all of them)."""
        entries = [f['entry'] for f in self._files]
        # a file without a message (a bag that recorded nothing) has no time of its own
        timed = [e for e in entries if e['message_count']] or [
            {'starting_time': {'nanoseconds_since_epoch': 0}, 'duration': {'nanoseconds': 0}}]
        start = min(e['starting_time']['nanoseconds_since_epoch'] for e in timed)
        end = max(e['starting_time']['nanoseconds_since_epoch'] + e['duration']['nanoseconds']
                  for e in timed)
        topics = {t['topic_metadata']['name']: t['topic_metadata']
                  for f in self._files for t in f['topics']}
        total = {name: counts[topic] for topic, (name, _, _) in self._declared.items()}
        info = {
            'version': 9, 'storage_identifier': 'mcap',
            'relative_file_paths': [e['path'] for e in entries],
            'duration': {'nanoseconds': end - start},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': sum(total.values()),
            'topics_with_message_count': [{'topic_metadata': meta, 'message_count': total[name]}
                                          for name, meta in topics.items()],
            'compression_format': 'zstd' if self._compress else '',
            'compression_mode': '',
            'files': entries,
            'custom_data': dict(self._writer.custom_data) or None,
            'ros_distro': 'rosbags'}
        tmp = self.path / 'metadata.yaml.tmp'
        tmp.write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False))
        tmp.replace(self.path / 'metadata.yaml')


# --------------------------------------------------------------------------- reading
@dataclass
class RecordedRun:
    """A bag read back: messages per topic (rosbags message objects), log times, configuration.

    Topics are keyed by their names without the leading slash (``joint_states``, ``clock``).
    """

    path: Path
    topics: dict[str, list] = field(default_factory=dict)
    log_times: dict[str, list[int]] = field(default_factory=dict)
    types: dict[str, str] = field(default_factory=dict)
    params_yaml: str | None = None
    run_info: dict[str, Any] = field(default_factory=dict)
    #: Set when the recording holds messages that were not the run's own (why).
    invalid: str | None = None
    duration_ns: int = 0
    #: the bag's files in order (several for a split bag), and messages per topic as its
    #: metadata.yaml counts them (every topic, read or not)
    files: list[str] = field(default_factory=list)
    message_counts: dict[str, int] = field(default_factory=dict)

    def config(self) -> TestbenchConfig | None:
        """The configuration the bag recorded (the run's effective parameter file), or None for
        a bag without one (not recorded by backlash-testbench)."""
        if not self.params_yaml:
            return None
        return load_config(f'{self.path} (recorded parameters)', text=self.params_yaml)


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> RecordedRun:
    """Read a rosbag2 bag (MCAP or SQLite3) written by any tool.

    Raises :class:`BagError`, naming the bag, if it is missing, truncated or corrupt.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag')
    if path.is_file():
        raise BagError(f'{path}: a bag is a folder with metadata.yaml; give the folder')
    if not (path / 'metadata.yaml').is_file():
        if (path / RECOVERY_FILE).is_file() or list(path.glob('*.mcap')):
            raise BagError(f'{path}: no metadata.yaml: the bag was not finalized (its recorder '
                           f'was killed?); `backlash-testbench bag repair {path}` rebuilds it '
                           'from what the file holds')
        raise BagError(f'{path}: no metadata.yaml; the bag was not finalized or is not a '
                       'rosbag2 bag')
    wanted = None if topics is None else {'/' + t.lstrip('/') for t in topics}
    run = RecordedRun(path)
    try:
        info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        custom = info.get('custom_data') or {}
        run.files = list(info.get('relative_file_paths') or [])
        run.message_counts = {e['topic_metadata']['name'].lstrip('/'): e['message_count']
                              for e in info.get('topics_with_message_count') or []}
        with Reader(path) as reader:
            run.params_yaml = custom.get(META_PARAMS)
            run.invalid = custom.get(META_FOREIGN)
            if custom.get(META_RUN):
                run.run_info = json.loads(custom[META_RUN])
            run.duration_ns = reader.duration
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            for c in reader.connections:            # every topic's type, read or not
                run.types[c.topic.lstrip('/')] = c.msgtype
            for c in conns:
                key = c.topic.lstrip('/')
                run.topics.setdefault(key, [])
                run.log_times.setdefault(key, [])
            # (an empty list would mean every connection to rosbags)
            for conn, t_ns, raw in (reader.messages(connections=conns) if conns else ()):
                key = conn.topic.lstrip('/')
                run.topics[key].append(TYPESTORE.deserialize_cdr(raw, conn.msgtype))
                run.log_times[key].append(t_ns)
        # The file must hold what metadata.yaml says it holds.
        for entry in info.get('topics_with_message_count') or []:
            key = entry['topic_metadata']['name'].lstrip('/')
            if key in run.topics and len(run.topics[key]) != entry['message_count']:
                raise BagError(f'{path}: /{key} holds {len(run.topics[key])} messages, '
                               f'metadata.yaml says {entry["message_count"]}; the bag is '
                               'truncated or corrupt')
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags/mcap raise many types on a damaged file
        what = ' '.join(str(exc).split())[:200]           # one line, however the reader words it
        raise BagError(f'{path}: cannot read the bag ({type(exc).__name__}: {what}); it may be '
                       'truncated or corrupt') from None
    return run


def raw_messages(path: str | Path, topics: Iterable[str]):
    """The messages of ``topics`` (keys, without the leading slash) of a bag :func:`read_bag`
    has opened, as they were recorded: ``(key, log time ns, serialized CDR)`` in log-time order,
    one at a time (a long bag is never held in memory). Errors as :func:`read_bag`'s."""
    path = Path(path)
    wanted = {'/' + t.lstrip('/') for t in topics}
    try:
        with Reader(path) as reader:
            conns = [c for c in reader.connections if c.topic in wanted]
            for conn, t_ns, raw in (reader.messages(connections=conns) if conns else ()):
                yield conn.topic.lstrip('/'), t_ns, raw
    except Exception as exc:  # noqa: BLE001 - rosbags/mcap raise many types on a damaged file
        what = ' '.join(str(exc).split())[:200]
        raise BagError(f'{path}: cannot read the bag ({type(exc).__name__}: {what}); it may be '
                       'truncated or corrupt') from None


def check_run_topics(run: RecordedRun) -> None:
    """Raise :class:`BagError` unless the bag holds the loop's topics with the loop's types."""
    for topic, msgtype in REQUIRED_TOPICS.items():
        if topic not in run.types:
            raise BagError(f'{run.path}: topic /{topic} ({msgtype}) is missing; this is not a '
                           'backlash_control run')
        if run.types[topic] not in ACCEPTED_TYPES[topic]:
            raise BagError(f'{run.path}: topic /{topic} has type {run.types[topic]}, '
                           f'expected {msgtype}')
