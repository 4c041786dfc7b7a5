"""Code that checks itself: the type checker on the core and the parameters, clean."""
import subprocess
import sys

from conftest import ROOT


def test_mypy_is_clean_on_the_core_and_the_parameters(tmp_path):
    res = subprocess.run([sys.executable, '-m', 'mypy', '--config-file', str(ROOT / 'setup.cfg'),
                          '--cache-dir', str(tmp_path / 'mypy')],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-5000:] + res.stderr[-2000:]


def test_ruff_is_clean():
    """pyflakes, pycodestyle at 99 columns, import order and bugbear (ruff.toml)."""
    res = subprocess.run([sys.executable, '-m', 'ruff', 'check', '--no-cache', '.'], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-5000:] + res.stderr[-2000:]
