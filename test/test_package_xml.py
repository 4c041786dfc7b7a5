"""package.xml says what the code imports: every run-time import is an exec_depend and every test
import a test_depend (as rosdep keys for Jazzy), and nothing is declared that nobody imports; and
the real rosdep resolves every key against the rosdistro snapshot where it is available."""
import ast
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from conftest import ROOT

#: Python module -> rosdep key, where they differ (a ROS package's key is its name).
ROSDEP_KEY = {
    'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib', 'tqdm': 'python3-tqdm', 'can': 'python3-can',
    'canopen': 'canopen-pip', 'rosbags': 'python3-rosbags-pip', 'numba': 'python3-numba',
    'mcap': 'mcap-ros2-support',            # no key of its own; this package depends on it
    'pytest': 'python3-pytest', 'control': 'python-control-pip',
    'websockets': 'python3-websockets',
}
#: Imported at run time with no rosdep key for Jazzy (package.xml says how to install them).
NO_ROSDEP_KEY = {'foxglove',       # foxglove-sdk, for the live view only
                 'distributed'}    # Dask, for robust studies on a cluster only
#: Declared for a command users type, imported by nothing (``ros2 launch`` runs the launch file).
COMMANDS = {'ros2launch'}
#: Where run-time code lives (the launch file runs on a ROS install, as the nodes do).
RUN_TIME = ['backlash_control', 'plant_node', 'launch']
#: Imported by tests, with no rosdep key: installed from requirements-test.txt.
PIP_ONLY = {'grimp'}
OURS = {'backlash_control', 'plant_node', 'conftest', 'generate_reference'}
#: The offline rosdep of this machine: $ROSDEP_CHECK, else beside the clone, else the team's copy.
ROSDEP_CHECK = next((p for p in (Path(os.environ.get('ROSDEP_CHECK', '/nonexistent')),
                                 ROOT.parent / 'shared' / 'tools' / 'rosdep-check',
                                 Path('/work/shared/tools/rosdep-check')) if p.exists()),
                    Path('/nonexistent'))


def _imports(folders) -> set[str]:
    """Top-level modules imported anywhere in ``folders`` (module level and inside functions,
    and the modules of test scripts held in strings are not seen: those are rclpy's and ours)."""
    found = set()
    for folder in folders:
        for path in (ROOT / folder).rglob('*.py'):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    found |= {a.name.split('.')[0] for a in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    found.add(node.module.split('.')[0])
    return {m for m in found if m not in sys.stdlib_module_names and m not in OURS}


def _declared(tag: str) -> set[str]:
    root = ET.parse(ROOT / 'package.xml').getroot()
    return {e.text.strip() for e in root.iter(tag)}


def test_run_time_imports_are_exec_depends():
    imported = _imports(RUN_TIME)
    needed = {ROSDEP_KEY.get(m, m) for m in imported - NO_ROSDEP_KEY}
    assert needed | COMMANDS == _declared('exec_depend')
    assert NO_ROSDEP_KEY <= imported       # an exception nobody needs any more goes
    text = (ROOT / 'package.xml').read_text()
    assert all(f'pip install {m}' in text for m in ('foxglove-sdk', '"dask[distributed]"'))


def test_test_imports_are_test_depends():
    run_time = _imports(RUN_TIME)
    needed = {ROSDEP_KEY.get(m, m) for m in _imports(['test']) - run_time - PIP_ONLY}
    assert needed == _declared('test_depend')


@pytest.mark.skipif(not ROSDEP_CHECK.exists(), reason='no rosdep-check (../shared/tools) here')
def test_rosdep_resolves_every_key(tmp_path):
    # package.xml alone: from the clone, rosdep would also crawl the 70 package.xml of .venv/'s
    # ROS wheels, and skip every key one of them provides (--ignore-src), rclpy's among them
    (tmp_path / 'backlash_control').mkdir()
    shutil.copy(ROOT / 'package.xml', tmp_path / 'backlash_control')
    res = subprocess.run([str(ROSDEP_CHECK), str(tmp_path)], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
