"""What ``ros2 launch backlash_control testbench.launch.py`` starts, as plain data: the nodes of
the interfaces table's ``NODE_TABLE`` (the same table the ``run`` launcher starts), each with the
package's parameter file and the launch arguments' overrides.

``launch/testbench.launch.py`` turns the plan into launch_ros ``Node`` actions; this module imports
neither launch nor rclpy, so the plan is checked (and a bad argument refused with the parameter's
name) where launch is not installed.
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..params import load_config
from ..params.files import default_params_file, params_layers, write_params_file
from ..params.scenarios import CASE_NAMES, case_overrides, get_case
from ..params.specs import FOLLOWS_THE_PLANT, PLANT, is_lockstep
from ..params.wiring import start_refusal
from .interfaces import CONTAINER, NODE_TABLE

#: The launch arguments: name, default ('' = the parameter file's own), description.
LAUNCH_ARGUMENTS = (
    ('params_file', '', 'ROS 2 parameter file of all four nodes (default: the package\'s '
     'config/testbench.yaml)'),
    ('scenario', '', f'paper experiment to set up: {", ".join(CASE_NAMES)} (default: the file '
     'as it is)'),
    ('backend', '',
     'plant backend: sim (lockstep), sim_realtime or cia402 (default: the file\'s)'),
    ('use_sim_time', '', 'nodes take their time from /clock (default: true where the '
     'simulation owns time and publishes /clock, the lockstep backends; false on the wall clock)'),
    ('namespace', '', 'namespace of the whole bench'),
    ('autostart', 'true', 'the plant starts the run once every node is matched (false: '
     'call /plant/start)'),
    ('composed', 'false', 'the four nodes in one process (testbench_container), whose bridge '
     'loop owns the period on a wall-clock backend (run --composed does the same)'),
)


@dataclass(frozen=True)
class NodeLaunch:
    """One node to start: executable of this package, node name (None: a process of several,
    each keeping its own), namespace, and its parameters (the files, an overlay after its base,
    then a dict of overrides, in launch_ros's ``parameters`` order)."""

    name: str | None
    executable: str
    namespace: str
    parameters: list[Any] = field(default_factory=list)
    #: a lifecycle node the launch file drives (configure, then activate once inactive)
    managed: bool = False


def _flag(name: str, text: str | bool) -> bool:
    if isinstance(text, bool):
        return text
    value = str(text).strip().lower()
    if value not in ('true', 'false'):
        raise ConfigError(f'launch argument {name}:={text!r}: true or false')
    return value == 'true'


def launch_plan(params_file: str | Path = '', scenario: str = '', backend: str = '',
                use_sim_time: str | bool = '', namespace: str = '',
                autostart: str | bool = True, composed: str | bool = False) -> list[NodeLaunch]:
    """The nodes ``testbench.launch.py`` starts, from the launch arguments (strings, as launch
    gives them). Raises :class:`ConfigError` naming the argument or parameter that is wrong; the
    configuration is validated as a whole, as ``run`` does, before anything starts.

    ``composed``: one process, ``testbench_container``; its nodes' parameters, one section each,
    in an effective parameter file written for this launch (launch_ros's override dicts would
    apply to every node of the process)."""
    path = Path(params_file) if params_file else default_params_file()
    config = load_config(path)
    overrides: dict[str, dict[str, Any]] = {}
    if scenario:
        try:
            overrides = case_overrides(get_case(scenario), config)
        except KeyError as exc:
            raise ConfigError(f'launch argument scenario:={scenario}: {exc.args[0]}') from None
    if backend:
        overrides.setdefault(PLANT, {})['backend'] = backend
    overrides.setdefault(PLANT, {})['autostart'] = _flag('autostart', autostart)
    composed = _flag('composed', composed)
    if not composed:        # the launch file drives the bridge's lifecycle (a container's own
        overrides[PLANT]['initial_state'] = 'unconfigured'      # plant brings itself up)
    # refuses a bad combination before anything runs; each launch its own command token
    merged = config.with_overrides(overrides).with_command_token()
    refusal = start_refusal(merged)
    if refusal:
        raise ConfigError(f'{path}: {refusal}')
    overrides[PLANT]['command_token'] = merged.node(PLANT)['command_token']
    sim_time = (is_lockstep(merged.node(PLANT)) if use_sim_time in ('', None)
                else _flag('use_sim_time', use_sim_time))
    # what the blocks take from the plant (wall_clock, as use_sim_time, and the token): said to
    # each node, since the file alone does not say it
    follows = {n: {k: p[k] for k in FOLLOWS_THE_PLANT if k in p}
               for n, p in merged.nodes.items() if n != PLANT}
    if composed:
        effective = Path(tempfile.mkstemp(prefix='backlash_launch_', suffix='.yaml')[1])
        write_params_file(merged, effective)
        return [NodeLaunch(None, CONTAINER.executable, namespace.strip('/'),
                           [str(effective), {'use_sim_time': sim_time}])]
    return [NodeLaunch(entry.name, entry.executable, namespace.strip('/'),
                       [*map(str, params_layers(path)),        # an overlay with its base
                        {**overrides.get(entry.name, {}), **follows.get(entry.name, {}),
                         'use_sim_time': sim_time}], managed=entry.name == PLANT)
            for entry in NODE_TABLE]
