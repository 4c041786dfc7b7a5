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
import struct
import tempfile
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
from ..ros.interfaces import LOOP, RECORDED, QosSpec

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

#: Custom metadata keys of a bag written by backlash_control.
META_PARAMS = 'backlash_control.params'         # effective parameter file of the run (YAML)
META_RUN = 'backlash_control.run'               # JSON: scenario, steps, period, mode, ...
META_FOREIGN = 'backlash_control.foreign'       # JSON: messages from publishers not of this run

#: Beside an unfinished bag: what :func:`repair_bag` needs that only metadata.yaml would hold.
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


class BagRecorder:
    """Streams serialized messages into a new bag; :meth:`close` finalizes index and metadata.

    Parameters
    ----------
    path : Path
        The bag directory; must not exist, its parent must be writable.
    custom : dict
        Custom metadata (string keys and values).
    """

    def __init__(self, path: str | Path, custom: dict[str, str] | None = None,
                 compress: bool = False):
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
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:   # zstd-compressed MCAP chunks ("storage" compression in rosbag2 terms)
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in (custom or {}).items():
            self._writer.set_custom_data(key, value)
        try:
            self._writer.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises WriterError or OSError
            raise BagError(f'{self.path}: cannot open the bag for writing: {exc}') from None
        self._connections: dict[str, Any] = {}
        self.received: dict[str, int] = {}
        #: Messages for topics never declared (a publisher this run does not know), per topic.
        self.foreign: Counter = Counter()
        self.closed = False
        #: the write that failed (a full disk, say): nothing more is written, the file is left
        #: as it is for :func:`repair_bag`
        self.failed: BagError | None = None
        self._recovery = {'custom': dict(custom or {}), 'compress': compress, 'topics': {}}
        self._save_recovery()
        self._last_checkpoint = time.monotonic()

    def add_topic(self, topic: str, msgtype: str, offered: Iterable[Qos] = ()) -> None:
        """Declare a topic before its first message (the type's definition and hash come along).

        ``topic`` is the name :meth:`write` is called with; relative names are stored absolute.
        """
        name = topic if topic.startswith('/') else '/' + topic
        offered = list(offered)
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
                self._writer.write(connection, log_time_ns, data)
        except OSError as exc:
            raise self._fail(exc) from None
        finally:
            interrupts.leave()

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
        :func:`repair_bag` rebuilds the rest.

        rosbags keeps up to 1 MiB of messages in memory before it writes a chunk; this closes the
        pending chunk early through its MCAP storage (``storage.close_chunk``), when it has one.
        """
        now = time.monotonic()
        if self.closed or self.failed is not None:
            return
        storage = getattr(self._writer, 'storage', None)
        chunk = getattr(storage, 'chunk', None)
        if chunk is None or not hasattr(storage, 'close_chunk'):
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
        """Messages written per topic so far."""
        return {t: self._writer.counts[c.id] for t, c in self._connections.items()}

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
                    self._writer.close()
                except OSError as exc:
                    raise self._fail(exc) from None
                (self.path / RECOVERY_FILE).unlink(missing_ok=True)
        return self._final


# --------------------------------------------------------------------------- reading
_PARAMETER_FIELDS = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
                     5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
                     8: 'double_array_value', 9: 'string_array_value'}


def parameter_value(msg) -> Any:
    """The Python value of an rcl_interfaces/ParameterValue (rclpy's or rosbags' message)."""
    field_name = _PARAMETER_FIELDS.get(msg.type)
    if field_name is None:
        return None
    value = getattr(msg, field_name)
    return value if msg.type <= 4 else [v.item() if hasattr(v, 'item') else v for v in value]


def parameter_changes(events: list, log_times: list[int],
                      initial: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Every changed parameter in recorded /parameter_events: time (s), node, name, old, new.

    ``initial`` gives each node's parameters at the start (the recorded configuration), so the
    first change of a parameter has its old value too.
    """
    current = {node: dict(params) for node, params in initial.items()}
    out = []
    for event, t_ns in zip(events, log_times):
        node = event.node.lstrip('/')
        values = current.setdefault(node, {})
        for p in event.changed_parameters:
            new = parameter_value(p.value)
            out.append({'time': t_ns * 1e-9, 'node': node, 'name': p.name,
                        'old': values.get(p.name), 'new': new})
            values[p.name] = new
    return out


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
        with Reader(path) as reader:
            run.params_yaml = custom.get(META_PARAMS)
            run.invalid = custom.get(META_FOREIGN)
            if custom.get(META_RUN):
                run.run_info = json.loads(custom[META_RUN])
            run.duration_ns = reader.duration
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            for c in conns:
                key = c.topic.lstrip('/')
                run.types[key] = c.msgtype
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


def check_run_topics(run: RecordedRun) -> None:
    """Raise :class:`BagError` unless the bag holds the loop's topics with the loop's types."""
    for topic, msgtype in REQUIRED_TOPICS.items():
        if topic not in run.types:
            raise BagError(f'{run.path}: topic /{topic} ({msgtype}) is missing; this is not a '
                           'backlash_control run')
        if run.types[topic] not in ACCEPTED_TYPES[topic]:
            raise BagError(f'{run.path}: topic /{topic} has type {run.types[topic]}, '
                           f'expected {msgtype}')


# --------------------------------------------------------------------------- repair
def repair_bag(path: str | Path) -> dict[str, int]:
    """Rebuild an unfinalized bag (a recorder that died) from what its MCAP file holds.

    The file is read record by record up to where it ends; every whole message is written into a
    new, finalized bag with the configuration and QoS the recorder left in ``recovery.yaml``
    (else the interfaces table's QoS and no configuration). A finalized bag whose file was cut
    short afterwards (it no longer reads) is rebuilt the same way, its configuration from its
    metadata. The damaged file is kept beside it as ``<name>.mcap.unfinalized`` (and an old
    metadata as ``metadata.yaml.damaged``); nothing is deleted. A file that is no MCAP, or holds
    no channel, is refused and left as it is. Returns the messages recovered per topic.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import InvalidMagic, StreamReader
    path = Path(path)
    recovery = {}
    metadata = path / 'metadata.yaml'
    if metadata.is_file():
        try:
            read_bag(path)
        except BagError:     # finalized, then damaged (a copy cut short): rebuild it too
            info = (yaml.safe_load(metadata.read_text()) or {}).get(
                'rosbag2_bagfile_information') or {}
            recovery = {'custom': info.get('custom_data') or {},
                        'compress': bool(info.get('compression_format'))}
        else:
            raise BagError(f'{path}: reads whole; nothing to repair')
    files = sorted(path.glob('*.mcap'))
    if len(files) != 1:
        raise BagError(f'{path}: expected one .mcap file to repair, found {len(files)}')
    if (path / RECOVERY_FILE).is_file():
        recovery = yaml.safe_load((path / RECOVERY_FILE).read_text()) or {}
    known_qos = {'/' + i.key: i.qos for i in RECORDED}
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    messages: list[tuple[str, int, bytes]] = []
    with files[0].open('rb') as f:
        try:
            for record in StreamReader(f, emit_chunks=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ''))
                elif isinstance(record, Message) and record.channel_id in channels:
                    messages.append((channels[record.channel_id][0], record.log_time,
                                     bytes(record.data)))
        except InvalidMagic:
            raise BagError(f'{files[0]}: not an MCAP file (its first bytes are not MCAP\'s '
                           'magic); nothing repaired, the file is left as it is') from None
        except (McapError, EOFError, ValueError, OSError, struct.error):
            pass                        # the file ends where the recorder died (or the disk)
    if not channels:
        raise BagError(f'{files[0]}: no channel in what the file holds; nothing to rebuild, the '
                       'file is left as it is')
    staging = Path(tempfile.mkdtemp(prefix='.repair-', dir=path.parent))
    try:
        rebuilt = BagRecorder(staging / path.name, recovery.get('custom') or {},
                              compress=bool(recovery.get('compress')))
        offered = recovery.get('topics') or {}
        for topic, msgtype in channels.values():
            qos = [QosSpec(**q) for q in offered.get(topic, [])] or \
                ([known_qos[topic]] if topic in known_qos else [])
            rebuilt.add_topic(topic, msgtype, [q.to_rosbags() for q in qos])
        for topic, t_ns, data in messages:
            rebuilt.write(topic, t_ns, data)
        counts = rebuilt.close()
        original = files[0]
        original.rename(original.with_name(original.name + '.unfinalized'))
        if metadata.is_file():
            metadata.rename(metadata.with_name('metadata.yaml.damaged'))
        for f in (staging / path.name).iterdir():
            shutil.move(str(f), path / f.name)
        (path / RECOVERY_FILE).unlink(missing_ok=True)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return {t.lstrip('/'): n for t, n in counts.items()}
