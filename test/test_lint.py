"""Code that checks itself: the type checker on every package directory, clean."""
import subprocess
import sys

from conftest import ROOT


def test_mypy_is_clean_on_every_package_directory(tmp_path):
    res = subprocess.run([sys.executable, '-m', 'mypy', '--config-file', str(ROOT / 'setup.cfg'),
                          '--cache-dir', str(tmp_path / 'mypy')],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-5000:] + res.stderr[-2000:]


def test_ruff_is_clean():
    """pyflakes, pycodestyle at 99 columns, import order and bugbear (ruff.toml)."""
    res = subprocess.run([sys.executable, '-m', 'ruff', 'check', '--no-cache', '.'], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-5000:] + res.stderr[-2000:]


def test_the_tools_return_data_and_only_the_command_line_prints():
    """tools/ never prints, writes to a standard stream or exits: it returns results and raises
    the package's errors (its progress is a log record); cli/ renders them."""
    import ast
    found = []
    for path in sorted((ROOT / 'backlash_control' / 'tools').rglob('*.py')):
        for node in ast.walk(ast.parse(path.read_text())):
            name = ''
            if isinstance(node, ast.Call):
                f = node.func
                name = (f.id if isinstance(f, ast.Name) else
                        f'{getattr(f.value, "id", "")}.{f.attr}' if isinstance(f, ast.Attribute)
                        else '')
            elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                name = f'{node.value.id}.{node.attr}'
            if name in ('print', 'exit', 'sys.exit', 'os._exit', 'sys.stdout', 'sys.stderr'):
                found.append(f'{path.relative_to(ROOT)}:{node.lineno}: {name}')
    assert not found, found


def test_every_backend_the_parameter_names_is_in_the_registry_and_speaks_the_protocol():
    """One registry of backends (plant_node.registry.BACKENDS): the plant parameter's choices are
    its names, and what each builds satisfies the PlantBackend protocol."""
    from backlash_control.params import load_config
    from backlash_control.params.specs import PLANT_SPECS
    from conftest import CONFIG
    from plant_node.backends import PlantBackend, Unconfigured
    from plant_node.registry import BACKENDS
    choices = next(s.choices for s in PLANT_SPECS if s.name == 'backend')
    assert set(BACKENDS) == set(choices)
    plant = load_config(CONFIG).node('plant')
    assert isinstance(BACKENDS['sim'](plant), PlantBackend)
    assert isinstance(Unconfigured(), PlantBackend)
