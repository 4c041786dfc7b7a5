"""A split bag against the same recording in one file (prints figures; exit 1 if they differ).

    python bench/split_check.py BAG [COPY]

Copies every message of the split bag ``BAG`` as it was recorded (serialized, with its log
time) into one unsplit bag ``COPY`` (default ``BAG_unsplit``, same topics, types, offered QoS and
configuration), then runs ``report --json`` on both: the metrics must be equal, to the bit.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import yaml
from rosbags.rosbag2 import Reader

from backlash_control.tools.bag import BagRecorder, raw_messages

EXE = Path(sys.executable).parent / 'backlash-testbench'


def unsplit_copy(bag: Path, copy: Path) -> int:
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    recorder = BagRecorder(copy, info.get('custom_data') or {})
    with Reader(bag) as reader:
        topics = {c.topic.lstrip('/'): c for c in reader.connections}
    for key, conn in topics.items():
        recorder.add_topic('/' + key, conn.msgtype, conn.ext.offered_qos_profiles)
    n = 0
    for key, t_ns, raw in raw_messages(bag, topics):
        recorder.write('/' + key, t_ns, bytes(raw))
        n += 1
        if n % 100_000 == 0:
            recorder.checkpoint()
    recorder.close()
    return n


def report(bag: Path) -> tuple[dict, float]:
    t0 = time.perf_counter()
    res = subprocess.run([str(EXE), 'report', str(bag), '--json'], capture_output=True,
                         text=True)
    if res.returncode != 0:
        sys.exit(f'report {bag} failed: {res.stderr.strip().splitlines()[-1]}')
    return json.loads(res.stdout), time.perf_counter() - t0


def main(argv: list[str]) -> int:
    bag = Path(argv[0])
    copy = Path(argv[1]) if len(argv) > 1 else bag.with_name(bag.name + '_unsplit')
    files = yaml.safe_load((bag / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']['relative_file_paths']
    print(f'{bag}: {len(files)} files')
    print(f'copied {unsplit_copy(bag, copy):,} messages into one file: {copy}')
    (split, t_split), (whole, t_whole) = report(bag), report(copy)
    print(f'report of the split bag: {split["steps"]:,} steps in {t_split:.1f} s; of the copy: '
          f'{whole["steps"]:,} steps in {t_whole:.1f} s')
    differ = {k: (split['metrics'][k], whole['metrics'][k]) for k in split['metrics']
              if split['metrics'][k] != whole['metrics'][k]}
    for k, v in split['metrics'].items():
        print(f'  {k:<22} {v!r:>24}' + ('' if k not in differ else f'  copy: {differ[k][1]!r}'))
    print('the split bag reads as one run: every figure equal to the copy\'s' if not differ
          else f'FAILED: {len(differ)} figures differ')
    return 1 if differ else 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
