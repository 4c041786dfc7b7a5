"""The front door and the manual: a short README that starts with the two commands, pages that
speak of the product (not of how it was made), links and cited names that resolve, references
generated from the code and up to date, and the manual building with warnings as errors."""
import builtins
import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT

DOCS = ROOT / 'docs'
PAGES = [ROOT / 'README.md', ROOT / 'CHANGELOG.md',
         *sorted(p for p in DOCS.rglob('*.md') if '_build' not in p.parts)]
SOURCES = sorted([*(ROOT / 'backlash_control').rglob('*.py'),
                  *(ROOT / 'plant_node').rglob('*.py')])
sys.path.insert(0, str(DOCS))
import generate_reference  # noqa: E402  (docs/ is not a package)

#: What a page about the product does not say: who worked on it when.
HISTORY = re.compile(r'\b(issues? #?\d+|sessions? \d+|(this|last|next|previous|earlier) '
                     r'session|shared/method\.md|before this\b|the default (now|before))',
                     re.IGNORECASE)
#: Dotted names that are not Python objects: keys the package writes into a bag's metadata.
NOT_PYTHON = {'backlash_control.foreign', 'backlash_control.run'}
ABSOLUTE = re.compile(r'\b(?:backlash_control|plant_node)(?:\.[A-Za-z_]\w*)+')
#: In the manual, names under the package written without it (`core.plant.mesh_torque`).
SHORT = re.compile(r'`((?:core|params|ros|tools|cli)\.[A-Za-z_][\w.]*)`')
ROLE = re.compile(r':(?:class|func|meth|mod|data|attr|exc):`~?([.\w]+)`')


def test_the_readme_is_a_front_door():
    text = (ROOT / 'README.md').read_text()
    assert len(text.splitlines()) <= 150
    first = re.search(r'```sh\n(.*?)```', text, re.S).group(1).splitlines()
    assert [line.split()[:2] for line in first] == [['make', 'demo'], ['make', 'test']], first
    assert 'make test' in (ROOT / '.ci' / 'run').read_text()


@pytest.mark.parametrize('page', PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_a_page_speaks_of_the_product_and_its_links_resolve(page):
    text = page.read_text()
    said = HISTORY.findall(text)
    assert not said, f'{page.name} speaks of its own history: {said}'
    for target in re.findall(r'\]\(([^)#\s]+)(?:#[^)]*)?\)', text):
        if re.match(r'[a-z]+:', target):
            continue                                      # a URL
        assert (page.parent / target).exists(), f'{page.name}: link to {target} goes nowhere'


@pytest.mark.parametrize('package', ['backlash_control', 'plant_node', 'launch', 'config'])
def test_the_docstrings_and_comments_speak_of_the_product(package):
    """The API pages are the docstrings: they, and the comments beside them, say what the code
    does and why, not when it was decided (that is the changelog's and the commits')."""
    said = [f'{p.relative_to(ROOT)}: {m.group(0)}' for p in sorted((ROOT / package).rglob('*'))
            if p.suffix in ('.py', '.yaml') for m in HISTORY.finditer(p.read_text())]
    assert not said, said


def resolves(name: str) -> bool:
    """Whether ``a.b.c`` names a module or an attribute of one."""
    parts = name.rstrip('.').split('.')
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module('.'.join(parts[:cut]))
        except ImportError:
            continue
        try:
            for attr in parts[cut:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return False
        return True
    return False


def in_a_class(module: str, ref: str) -> bool:
    """Whether ``ref`` is a member of a class of ``module`` (Sphinx looks in the current class)."""
    mod = importlib.import_module(module)
    return any(isinstance(cls, type) and resolves_on(cls, ref) for cls in vars(mod).values())


def resolves_on(obj, ref: str) -> bool:
    try:
        for attr in ref.split('.'):
            obj = getattr(obj, attr)
    except AttributeError:
        return False
    return True


def unresolved_names(path: Path, text: str) -> list[str]:
    """The dotted names ``text`` (of the file ``path``) cites that name nothing."""
    names = set(ABSOLUTE.findall(text)) - NOT_PYTHON
    if path.suffix == '.md':
        names |= {f'backlash_control.{n}' for n in SHORT.findall(text)}
    else:
        module = '.'.join(path.relative_to(ROOT).with_suffix('').parts).removesuffix('.__init__')
        package = module if path.name == '__init__.py' else module.rsplit('.', 1)[0]
        for ref in ROLE.findall(text):
            if ref.startswith('.'):                       # relative to the module's package
                dots = len(ref) - len(ref.lstrip('.'))
                base = package.rsplit('.', dots - 1)[0] if dots > 1 else package
                names.add(f'{base}.{ref.lstrip(".")}')
            elif '.' not in ref or ref.split('.')[0] not in ('backlash_control', 'plant_node'):
                if resolves(f'{module}.{ref}') or in_a_class(module, ref) or \
                        ref.split('.')[0] in dir(builtins) or re.search(
                            rf'self\.{re.escape(ref.split(".")[-1])}\s*[:=]', text):
                    continue
                if ref.split('.')[0] in ('np', 'numpy', 'rclpy', 'scipy', 'math'):
                    continue                              # another project's name
                names.add(f'{module}.{ref}')
    return sorted(n for n in names if not resolves(n))


def test_every_dotted_name_a_docstring_or_page_cites_resolves():
    bad = {str(p.relative_to(ROOT)): unresolved_names(p, p.read_text())
           for p in [*SOURCES, *PAGES]}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, bad


def test_the_name_check_finds_a_stale_name(tmp_path):
    """The check above can fail: a name that no longer exists is reported."""
    page = DOCS / 'stale.md'
    text = 'The trajectory is a `backlash_control.testbench.Trajectory`; see `core.plant.nope`.'
    assert unresolved_names(page, text) == ['backlash_control.core.plant.nope',
                                            'backlash_control.testbench.Trajectory']


def test_the_generated_references_are_what_the_code_says(monkeypatch):
    stale = [p for p, text in generate_reference.reference_pages().items()
             if not p.is_file() or p.read_text() != text]
    assert not stale, f'run `make docs-reference`: {stale}'
    # ... and the check sees a change of the code: a parameter described otherwise
    from backlash_control.params import specs
    kpf = specs.COMPENSATOR_SPECS[0]
    monkeypatch.setattr(specs, 'COMPENSATOR_SPECS',
                        (specs.ParamSpec(kpf.name, kpf.kind, 'changed', low=0.0, high=1.0),))
    assert generate_reference.main(['--check']) == 1


def test_the_manual_builds_with_warnings_as_errors(tmp_path):
    res = subprocess.run([sys.executable, '-m', 'sphinx', '-W', '--keep-going', '-q', '-b', 'html',
                          '-d', str(tmp_path / 'doctrees'), str(DOCS), str(tmp_path / 'html')],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-5000:]
    assert (tmp_path / 'html' / 'reference' / 'parameters.html').is_file()
    api = (tmp_path / 'html' / 'api' / 'backlash_control.core.html').read_text()
    assert 'mesh_torque' in api                           # the docstrings are in it
    # units as written (issue 35: six rendered as N<em>m</em>s/rad), and the page's own styles
    # that keep the wide tables and --help blocks inside the page
    params = (tmp_path / 'html' / 'reference' / 'parameters.html').read_text()
    assert 'N*m*s/rad' in params and '<em>m</em>' not in params
    assert 'Kpf*, the minimum of Z(Kpf)' in params
    assert '_static/custom.css' in params
    assert 'overflow-x: auto' in (tmp_path / 'html' / '_static' / 'custom.css').read_text()


def test_every_command_says_what_it_does_with_an_example_and_every_choice_is_explained():
    from backlash_control.cli import build_parser
    parser = build_parser()
    commands = dict(generate_reference._subcommands(parser))
    assert commands
    for name, command in commands.items():
        assert command.description and 'example:\n  backlash-testbench ' + name in \
            command.epilog and 'exit status:' in command.epilog, name
        for action in command._actions:
            if not action.option_strings or action.choices:
                assert action.help, f'{name} {action.dest}: no help text'
            assert '*' not in (action.metavar or '') or action.dest == 'set', (
                f'{name} {action.dest}: metavar {action.metavar!r} reads as arithmetic')
    outputs = {name: [a.option_strings for a in c._actions if '--output' in a.option_strings]
               for name, c in commands.items()}
    for name in ('run', 'excite', 'reproduce', 'sweep', 'whatif', 'robust'):
        assert outputs[name], f'{name}: no --output'
