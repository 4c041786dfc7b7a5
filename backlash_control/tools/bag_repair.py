"""``bag repair``: a bag whose recorder died (or whose file was cut short afterwards) rebuilt
from what its MCAP files hold, streamed record by record into a new, finalized bag (split as the
recorder split it). Like :mod:`.bag`, no rclpy.
"""
from __future__ import annotations

import shutil
import struct
import tempfile
from pathlib import Path
from typing import Any

import yaml

from ..ros.interfaces import RECORDED, QosSpec
from .bag import RECOVERY_FILE, BagError, BagRecorder, BagSplit, read_bag


def _bag_files(path: Path) -> list[Path]:
    """The MCAP files of a bag folder in recording order: a split bag's ``<bag>_<i>.mcap`` by
    ``i``, then the file a split recorder still had open (in its ``.split_<i>`` staging
    folder); an unsplit bag's one file."""
    def index(f: Path) -> tuple[int, str]:
        tail = f.stem.rsplit('_', 1)[-1]
        return (int(tail), f.name) if tail.isdigit() else (-1, f.name)
    closed = sorted(path.glob('*.mcap'), key=index)
    staged = sorted(path.glob('.split_*/*.mcap'), key=lambda f: index(f.parent))
    return closed + staged


def repair_bag(path: str | Path) -> dict[str, int]:
    """Rebuild an unfinalized bag (a recorder that died) from what its MCAP files hold.

    Each file is read record by record up to where it ends (a split bag's files in their order,
    the one its recorder had open last); every whole message is written, as it is read, into a
    new, finalized bag with the configuration, QoS and split the recorder left in
    ``recovery.yaml`` (else the interfaces table's QoS, no configuration, one file). A finalized
    bag whose file was cut short afterwards (it no longer reads) is rebuilt the same way, its
    configuration from its metadata. The damaged files are kept beside it as
    ``<name>.mcap.unfinalized`` (and an old metadata as ``metadata.yaml.damaged``); nothing is
    deleted. A file that is no MCAP, or a bag without a channel, is refused and left as it is.
    Returns the messages recovered per topic.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import InvalidMagic, StreamReader
    path = Path(path)
    recovery: dict[str, Any] = {}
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
    files = _bag_files(path)
    if not files:
        raise BagError(f'{path}: no .mcap file to repair')
    if (path / RECOVERY_FILE).is_file():
        recovery = yaml.safe_load((path / RECOVERY_FILE).read_text()) or {}
    known_qos = {'/' + i.key: i.qos for i in RECORDED}
    offered = recovery.get('topics') or {}
    staging = Path(tempfile.mkdtemp(prefix='.repair-', dir=path.parent))
    try:
        rebuilt = BagRecorder(staging / path.name, recovery.get('custom') or {},
                              compress=bool(recovery.get('compress')),
                              split=BagSplit(**(recovery.get('split') or {})))
        declared: set[str] = set()
        for file in files:
            schemas: dict[int, str] = {}
            channels: dict[int, str] = {}
            with file.open('rb') as f:
                try:
                    for record in StreamReader(f, emit_chunks=False).records:
                        if isinstance(record, Schema):
                            schemas[record.id] = record.name
                        elif isinstance(record, Channel):
                            channels[record.id] = record.topic
                            if record.topic not in declared:
                                qos = [QosSpec(**q) for q in offered.get(record.topic, [])] or (
                                    [known_qos[record.topic]] if record.topic in known_qos
                                    else [])
                                rebuilt.add_topic(record.topic, schemas.get(record.schema_id, ''),
                                                  [q.to_rosbags() for q in qos])
                                declared.add(record.topic)
                        elif isinstance(record, Message) and record.channel_id in channels:
                            rebuilt.write(channels[record.channel_id], record.log_time,
                                          bytes(record.data))
                except InvalidMagic:
                    raise BagError(f'{file}: not an MCAP file (its first bytes are not MCAP\'s '
                                   'magic); nothing repaired, the file is left as it is') from None
                except (McapError, EOFError, ValueError, OSError, struct.error):
                    pass                # the file ends where the recorder died (or the disk)
        if not declared:
            raise BagError(f'{path}: no channel in what the files hold; nothing to rebuild, the '
                           'files are left as they are')
        counts = rebuilt.close()
        for original in files:
            # a split recorder's open file keeps the name it would have had
            name = original.name if not original.parent.name.startswith('.split_') else \
                f'{path.name}_{original.parent.name.rsplit("_", 1)[1]}.mcap'
            original.rename(path / (name + '.unfinalized'))
        for folder in path.glob('.split_*'):
            shutil.rmtree(folder, ignore_errors=True)       # emptied: its file moved above
        if metadata.is_file():
            metadata.rename(metadata.with_name('metadata.yaml.damaged'))
        for rebuilt_file in (staging / path.name).iterdir():
            shutil.move(str(rebuilt_file), path / rebuilt_file.name)
        (path / RECOVERY_FILE).unlink(missing_ok=True)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return {t.lstrip('/'): n for t, n in counts.items()}
