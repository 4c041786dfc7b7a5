"""The architecture, enforced: import-linter's contracts (setup.cfg), no import cycle between any
two modules, short modules, one table of nodes and executables, bags readable without rclpy."""
import ast
import subprocess
import sys

import pytest

# import-linter and grimp have no rosdep key (package.xml): a ROS install without
# requirements-test.txt skips this module rather than fail it
grimp = pytest.importorskip('grimp',
                            reason='grimp and import-linter come from requirements-test.txt')

from backlash_control.ros.interfaces import CONTAINER, NODE_TABLE  # noqa: E402 (after the skip)
from conftest import ROOT, bin_path  # noqa: E402

PACKAGES = ('backlash_control', 'plant_node')
LONG_MODULE_LINES = 500


def test_import_linter_contracts_are_kept():
    res = subprocess.run([bin_path('lint-imports'), '--no-cache'], cwd=ROOT, capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert '0 broken' in res.stdout


def _strongly_connected(graph):
    """Tarjan's algorithm over every import (module-level and inside functions)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.find_modules_directly_imported_by(v):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            out.append(comp)

    sys.setrecursionlimit(10000)
    for v in sorted(graph.modules):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_between_any_two_modules():
    graph = grimp.build_graph(*PACKAGES)
    cycles = [sorted(c) for c in _strongly_connected(graph) if len(c) > 1]
    assert not cycles, cycles
    # the two packages depend one way only
    assert not graph.chain_exists('backlash_control', 'plant_node', as_packages=True)


def test_modules_are_short_or_say_why():
    long = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob('*.py')):
            text = path.read_text()
            doc = ast.get_docstring(ast.parse(text)) or ''
            if len(text.splitlines()) > LONG_MODULE_LINES and 'Long because' not in doc:
                long.append(str(path.relative_to(ROOT)))
    assert not long, f'over {LONG_MODULE_LINES} lines without a reason in the docstring: {long}'


def test_console_scripts_are_the_node_table():
    """setup.py's executables and the launcher's node table are one list."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    scripts = next(ast.literal_eval(v) for node in ast.walk(tree) if isinstance(node, ast.Dict)
                   for k, v in zip(node.keys, node.values)
                   if isinstance(k, ast.Constant) and k.value == 'console_scripts')
    nodes = {s for s in scripts if not s.startswith('backlash-testbench')}
    assert nodes == {entry.entry_point for entry in NODE_TABLE + (CONTAINER,)}
    for entry in NODE_TABLE + (CONTAINER,):     # and each names a real class (a composition)
        assert entry.load().__name__ == entry.implementation.split(':')[1]


def _python(script: str) -> subprocess.CompletedProcess:
    """``script`` in a fresh interpreter (nothing imported by this test process leaks in)."""
    res = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return res


def test_recorded_runs_are_read_without_rclpy():
    script = ("import sys\n"
              "from backlash_control.tools.recorded import load_recorded_run\n"
              f"run, cc, traj = load_recorded_run({str(ROOT / 'bags/reference/fig13')!r})\n"
              "assert 'rclpy' not in sys.modules, 'rclpy was imported'\n"
              "print(traj.steps)\n")
    assert int(_python(script).stdout) > 0


def test_core_imports_without_ros():
    script = ("import sys\n"
              "import backlash_control.core.identification, backlash_control.params.wiring\n"
              "from backlash_control.params import load_config\n"
              "from backlash_control.params.wiring import simulate\n"
              "from backlash_control.params.scenarios import case_config\n"
              f"simulate(case_config('fig13', "
              f"load_config({str(ROOT / 'config/testbench.yaml')!r})))\n"
              "bad = [m for m in ('rclpy', 'rosbags', 'canopen', 'matplotlib') if m in "
              "sys.modules]\n"
              "assert not bad, bad\n")
    _python(script)
