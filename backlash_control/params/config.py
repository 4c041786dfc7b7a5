"""A validated configuration: the parameters of all four nodes, from one parameter file."""
from __future__ import annotations

import secrets
from dataclasses import dataclass, field
from typing import Any, Mapping

from ..core.model import PlantModel
from .specs import CONTROLLER, FOLLOWS_THE_PLANT, PLANT, follow_the_plant, validate_node


@dataclass(frozen=True)
class TestbenchConfig:
    """Validated parameters of all four nodes, as read from one parameter file."""

    source: str
    nodes: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: node -> the parameters its file left out and a spec derived (Kpf*, the observer
    #: bandwidth): derived again when an override changes what they are derived from
    derived: Mapping[str, frozenset[str]] = field(default_factory=dict)

    def is_derived(self, node: str, name: str) -> bool:
        """Whether ``node``'s ``name`` was derived rather than given."""
        return name in self.derived.get(node, ())

    def node(self, name: str) -> dict[str, Any]:
        """The validated parameters of one node."""
        return dict(self.nodes[name])

    @property
    def model(self) -> PlantModel:
        """The nominal model (the design model, as the controller node sees it)."""
        return PlantModel.from_params(self.nodes[CONTROLLER])

    @property
    def plant_model(self) -> PlantModel:
        """The simulated bench (the plant node's view; equals the nominal one unless
        overridden)."""
        return PlantModel.from_params(self.nodes[PLANT])

    @property
    def control_period(self) -> float:
        """Tc in seconds."""
        return self.nodes[CONTROLLER]['control_period']

    def with_overrides(self, overrides: Mapping[str, Mapping[str, Any]]) -> 'TestbenchConfig':
        """A copy with ``{node: {name: value}}`` applied and validated again."""
        source = f'{self.source} (with overrides)'

        def given(name: str) -> dict[str, Any]:
            """What ``name`` was given, the overrides applied: a derived value is left out, to
            be derived again from what it depends on (unless an override sets it)."""
            merged = {k: v for k, v in self.nodes[name].items()
                      if not self.is_derived(name, k)}
            merged.update(overrides.get(name, {}))
            return merged

        plant = validate_node(PLANT, given(PLANT), source)
        nodes = {}
        for name in self.nodes:
            if name == PLANT:
                nodes[name] = plant
                continue
            # what followed the plant follows it again, unless the overrides say otherwise
            merged = {k: v for k, v in given(name).items()
                      if k not in FOLLOWS_THE_PLANT or k in overrides.get(name, {})}
            nodes[name] = validate_node(name, follow_the_plant(name, merged, plant, source),
                                        source)
        derived = {n: frozenset(d - set(overrides.get(n, {}))) for n, d in self.derived.items()}
        return TestbenchConfig(self.source, nodes, derived)

    def with_command_token(self) -> 'TestbenchConfig':
        """This configuration with a fresh ``command_token`` (a run's own) unless it has one."""
        if self.nodes[PLANT]['command_token']:
            return self
        # set where it is declared (the plant, and the compensator, which follows it), not
        # validated again: a hex string is a valid token, and a run started on purpose with a
        # value its node must refuse (a test of the launcher's error) keeps it
        token = secrets.token_hex(8)
        return TestbenchConfig(self.source, {
            n: {**p, 'command_token': token} if 'command_token' in p else p
            for n, p in self.nodes.items()}, self.derived)

    def managed(self) -> 'TestbenchConfig':
        """This configuration with the bridge left unconfigured at start-up, for a manager (the
        run launcher) to bring up through its lifecycle services. Not validated again, as
        :meth:`with_command_token`: a choice of the parameter's is always valid."""
        return TestbenchConfig(self.source, {
            **self.nodes, PLANT: {**self.nodes[PLANT], 'initial_state': 'unconfigured'}},
            self.derived)
