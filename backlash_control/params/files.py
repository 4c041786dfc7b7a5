"""ROS 2 parameter files, read offline with the rules rcl applies to the nodes.

``config/testbench.yaml`` is a ROS 2 parameter file (``node: ros__parameters: ...``). The nodes
read it through ``--ros-args --params-file``; the offline tools read it here, with the same rules:
entries for ``/**`` apply to every node, a node's own section overrides them, nested keys become
dotted names (``model.J_motor``), and a double parameter must be written as a double (``10.0``, not
``10``), exactly as rclpy insists.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Mapping

import yaml

from ..errors import ConfigError
from .config import TestbenchConfig
from .specs import NODE_SPECS, NODES, PLANT, follow_the_plant, validate_node


class ParamsLoader(yaml.SafeLoader):
    """YAML as rcl reads parameter files: floats in the YAML 1.2 sense too (``5e-1``, ``8e3``,
    ``1.0e8``, which YAML 1.1 and so PyYAML's safe loader take for strings); integers stay
    integers. A key twice in one mapping is an error (PyYAML keeps the last silently: a second
    ``J_motor`` changed the design)."""

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, (str, int, float, bool)) and key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f'duplicate key {key!r} (first at line {seen[key]})',
                    key_node.start_mark)
            if isinstance(key, (str, int, float, bool)):
                seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep)


ParamsLoader.add_implicit_resolver(   # a dot or an exponent makes a float; the exponent's sign
    'tag:yaml.org,2002:float',         # may be left out (YAML 1.1 insists on it)
    re.compile(r'^[-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$'
               r'|^[-+]?[0-9]+[eE][-+]?[0-9]+$'), list('-+.0123456789'))


def load_yaml(text: str) -> Any:
    """Parse YAML text with :class:`ParamsLoader` (every tool reads numbers the same way)."""
    return yaml.load(text, Loader=ParamsLoader)  # noqa: S506 - a SafeLoader subclass


def _flatten(prefix: str, tree: Mapping[str, Any], out: dict[str, Any], where: str) -> None:
    for key, value in tree.items():
        if not isinstance(key, str):
            raise ConfigError(f'{where}: parameter name {key!r} is not a string')
        name = f'{prefix}.{key}' if prefix else key
        if isinstance(value, Mapping):
            _flatten(name, value, out, where)
        else:
            out[name] = value


def read_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a ROS 2 parameter file into ``{node_pattern: {dotted_name: value}}``.

    Raises :class:`ConfigError` naming the file (and the line, for YAML syntax errors).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as exc:
        raise ConfigError(f'{path}: cannot read parameter file: {exc.strerror or exc}') from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f'{path}: not a parameter file: not UTF-8 text (byte {exc.start})') \
            from None
    return parse_params_text(text, path)


def parse_params_text(text: str, path: str | Path) -> dict[str, dict[str, Any]]:
    """:func:`read_params_file` on text; ``path`` names its origin in error messages."""
    try:
        doc = load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        at = f' (line {mark.line + 1}, column {mark.column + 1})' if mark else ''
        problem = getattr(exc, 'problem', None) or str(exc)
        raise ConfigError(f'{path}: not valid YAML{at}: {problem}') from exc
    if not isinstance(doc, Mapping):
        raise ConfigError(f'{path}: expected a mapping of node names to ros__parameters')
    nodes: dict[str, dict[str, Any]] = {}
    for node, body in doc.items():
        where = f'{path}: {node}'
        if not isinstance(body, Mapping) or 'ros__parameters' not in body:
            raise ConfigError(f'{where}: expected "ros__parameters:" under the node name')
        params = body['ros__parameters']
        if not isinstance(params, Mapping):
            raise ConfigError(f'{where}.ros__parameters: expected a mapping of parameters')
        flat: dict[str, Any] = {}
        _flatten('', params, flat, where)
        nodes[str(node)] = flat
    return nodes


def _matches(pattern: str, node: str) -> bool:
    return pattern in ('/**', '/*', '**', '*') or pattern.lstrip('/') == node


def node_values(file_nodes: Mapping[str, Mapping[str, Any]], node: str) -> dict[str, Any]:
    """The raw values a node named ``node`` receives: wildcard sections first, its own after."""
    out: dict[str, Any] = {}
    for pattern in sorted(file_nodes, key=lambda p: p.lstrip('/') == node):
        if _matches(pattern, node):
            out.update(file_nodes[pattern])
    return out


def parse_setting(text: str) -> dict[str, dict[str, Any]]:
    """``NODE.NAME=VALUE`` (``*.NAME`` for every node that has NAME) as overrides.

    VALUE is read as a YAML scalar; an integer given for a double parameter is taken as a double.
    """
    try:
        target, raw = text.split('=', 1)
        node, name = target.split('.', 1)
    except ValueError:
        raise ConfigError(f'--set {text!r}: expected NODE.NAME=VALUE, for example '
                          'plant.backend=sim_realtime or *.control_period=0.001') from None
    nodes = NODES if node == '*' else (node,)
    if node != '*' and node not in NODES:
        raise ConfigError(f'--set {text!r}: no node {node!r} (nodes: {", ".join(NODES)})')
    try:
        value = load_yaml(raw)
    except yaml.YAMLError:
        value = raw
    out: dict[str, dict[str, Any]] = {}
    for n in nodes:
        spec = next((sp for sp in NODE_SPECS[n] if sp.name == name), None)
        if spec is None:
            continue
        v = float(value) if spec.kind == 'double' and type(value) is int else value
        if spec.kind == 'string' and not isinstance(value, str):
            v = raw.strip()               # a channel '0' or a node name '1' stays text
        out[n] = {name: v}
    if not out:
        raise ConfigError(f'--set {text!r}: no node has a parameter {name!r}')
    return out


def default_params_file() -> Path:
    """``config/testbench.yaml`` of the source tree, or of the installed share directory."""
    here = Path(__file__).resolve().parents[2] / 'config' / 'testbench.yaml'
    if here.exists():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('backlash_control')) / 'config' / 'testbench.yaml'
    except Exception:  # noqa: BLE001 - no ament index: report the source-tree path
        return here


#: An overlay's first comment lines may name the file it is layered over, relative to itself:
#: ``# layered over: testbench.yaml``. rcl reads the overlay alone (a comment), so a node is given
#: the whole chain (``--params-file testbench.yaml --params-file bench.yaml``, as
#: :func:`params_layers` lists it); the tools follow the line themselves.
LAYERED_OVER = re.compile(r'^#\s*layered over:\s*(\S+)\s*$')


def params_layers(path: str | Path) -> list[Path]:
    """The parameter files ``path`` stands for, the bottom layer first and ``path`` last: the
    chain of ``# layered over:`` lines in each file's leading comment block. Raises
    :class:`ConfigError` naming a file that is missing or a chain that loops."""
    chain = [Path(path)]
    while True:
        try:
            lines = chain[0].read_text(encoding='utf-8').splitlines()
        except (OSError, UnicodeDecodeError):
            break                       # read_params_file says what is wrong with it
        base = None
        for line in lines:
            if not line.startswith('#'):
                break
            match = LAYERED_OVER.match(line)
            if match:
                base = chain[0].parent / match.group(1)
                break
        if base is None:
            return chain
        if not base.is_file():
            raise ConfigError(f'{chain[0]}: layered over {base}, which is not a file')
        if any(base.resolve() == c.resolve() for c in chain):
            raise ConfigError(f'{chain[0]}: layered over {base}, which is layered over it')
        chain.insert(0, base)
    return chain


def load_config(path: str | Path | None = None, text: str | None = None) -> TestbenchConfig:
    """Read and validate the parameters of every node from a parameter file, layered over the
    files its ``# layered over:`` line names (:func:`params_layers`), as rcl layers several
    ``--params-file`` s: each later file's values win, node by node.

    With ``text``, parse that instead of reading the file (``path`` then only names the source,
    and no layer is followed).
    """
    path = Path(path) if path is not None else default_params_file()
    layers = ([(p, read_params_file(p)) for p in params_layers(path)] if text is None
              else [(path, parse_params_text(text, path))])
    known = set(NODES) | {'/**', '/*', '**', '*'}
    raw: dict[str, dict[str, Any]] = {n: {} for n in NODES}
    for layer, file_nodes in layers:
        for pattern in file_nodes:
            if pattern not in known and pattern.lstrip('/') not in NODES:
                raise ConfigError(f'{layer}: {pattern}: no such node (nodes: {", ".join(NODES)})')
        for n in NODES:
            raw[n].update(node_values(file_nodes, n))
    source = ' over '.join(str(p) for p, _ in reversed(layers))
    plant = validate_node(PLANT, raw[PLANT], source)
    nodes = {n: plant if n == PLANT else validate_node(
        n, follow_the_plant(n, raw[n], plant, source), source) for n in NODES}
    derived = {n: frozenset(s.name for s in NODE_SPECS[n] if s.derive is not None
                            and s.name not in raw[n]) for n in NODES}
    return TestbenchConfig(source, nodes, derived)


def _nested(flat: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split('.')
        d = out
        for p in parents:
            d = d.setdefault(p, {})
        d[leaf] = value
    return out


def params_yaml(config: TestbenchConfig) -> str:
    """Every node's validated parameters, explicitly, as the text of a ROS 2 parameter file."""
    doc = {name: {'ros__parameters': _nested(config.node(name))} for name in NODES}
    return ('# effective parameters of this run, written by backlash-testbench run\n'
            + yaml.dump(doc, Dumper=_NoAliases, sort_keys=False))


class _NoAliases(yaml.SafeDumper):
    """rcl's parameter-file parser refuses YAML aliases: a value used twice is written twice."""

    def ignore_aliases(self, data):
        return True


def write_params_file(config: TestbenchConfig, path: Path) -> Path:
    """:func:`params_yaml` into ``path``."""
    path.write_text(params_yaml(config))
    return path
