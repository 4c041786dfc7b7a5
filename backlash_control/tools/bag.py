"""Bags: every run recorded as a rosbag2 bag (version 9, MCAP storage), and read back.

Written with rosbags' ``Writer`` (``StoragePlugin.MCAP``): ``metadata.yaml``, message definitions and
RIHS01 type hashes from the ROS 2 Jazzy type store, the offered QoS of each topic, and the run's
configuration in the bag's custom metadata. Messages are written as they travelled (serialized CDR,
never re-serialized). Read back with rosbags' ``Reader`` into the per-topic message lists that
:func:`~backlash_control.tools.recorded.trajectory_from_topics` turns into a run.

This module does not import rclpy: a bag can be analysed on a machine without ROS.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import yaml
from rosbags.interfaces import Qos
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from .. import interrupts
from ..errors import BacklashControlError
from ..ros.interfaces import LOOP

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

#: Custom metadata keys of a bag written by backlash_control.
META_PARAMS = 'backlash_control.params'         # effective parameter file of the run (YAML)
META_RUN = 'backlash_control.run'               # JSON: scenario, steps, period, mode, ...

#: What a bag needs to be turned into a run: the loop's topics, topic -> message type.
REQUIRED_TOPICS = {i.key: i.type for i in LOOP}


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
        self.closed = False

    def add_topic(self, topic: str, msgtype: str, offered: Iterable[Qos] = ()) -> None:
        """Declare a topic before its first message (the type's definition and hash come along).

        ``topic`` is the name :meth:`write` is called with; relative names are stored absolute.
        """
        name = topic if topic.startswith('/') else '/' + topic
        self._connections[topic] = self._writer.add_connection(
            name, msgtype, typestore=TYPESTORE, offered_qos_profiles=list(offered))
        self.received[topic] = 0

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """One serialized message with its log time (ns); a signal waits until it is written."""
        interrupts.enter()          # the hot path: no context manager
        try:
            self.received[topic] += 1
            self._writer.write(self._connections[topic], log_time_ns, data)
        finally:
            interrupts.leave()

    def set_custom(self, key: str, value: str) -> None:
        self._writer.set_custom_data(key, value)

    def written(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return {t: self._writer.counts[c.id] for t, c in self._connections.items()}

    def close(self) -> dict[str, int]:
        """Write the summary, the index and metadata.yaml; return messages written per topic."""
        if not self.closed:
            with interrupts.atomic():   # a second Ctrl-C must not leave the bag half finalized
                counts = self.written()
                self._writer.close()
                self.closed = True
                self._final = counts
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
    duration_ns: int = 0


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
        raise BagError(f'{path}: no metadata.yaml; the bag was not finalized or is not a '
                       'rosbag2 bag')
    wanted = None if topics is None else {'/' + t.lstrip('/') for t in topics}
    run = RecordedRun(path)
    try:
        info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        custom = info.get('custom_data') or {}
        with Reader(path) as reader:
            run.params_yaml = custom.get(META_PARAMS)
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
        raise BagError(f'{path}: cannot read the bag ({type(exc).__name__}: {exc}); it may be '
                       'truncated or corrupt') from None
    return run


def check_run_topics(run: RecordedRun) -> None:
    """Raise :class:`BagError` unless the bag holds the loop's topics with the loop's types."""
    for topic, msgtype in REQUIRED_TOPICS.items():
        if topic not in run.types:
            raise BagError(f'{run.path}: topic /{topic} ({msgtype}) is missing; this is not a '
                           'backlash_control run')
        if run.types[topic] != msgtype:
            raise BagError(f'{run.path}: topic /{topic} has type {run.types[topic]}, '
                           f'expected {msgtype}')
