"""A population of benches: how plant parameters spread, and the benches drawn from it.

A spread file (YAML) maps plant parameters to distributions, one per line::

    model.backlash: {uniform: [0.01745, 0.04363]}        # rad: 1 deg .. 2.5 deg
    model.K_gear: {uniform: [-0.30, 0.0], relative: true} # -30 % .. nominal
    model.J_load: {normal: [0.0, 0.1], relative: true}    # mean, standard deviation: +-10 % (1
    sigma) sensor.encoder_counts_motor: {list: [65536, 131072, 262144]}

``uniform: [low, high]`` (low < high), ``normal: [mean, std]`` (std > 0) or ``list: [a, b, ...]``
(each equally likely); ``relative: true`` makes the numbers fractions of the nominal value
(value = nominal x (1 + x)). Names are the ``plant`` node's (``plant.`` in front is allowed); only
the bench's own values may spread (:data:`~.population.VARIABLE`). Integer parameters are rounded.

The benches are a Latin hypercube sample (scipy.stats.qmc), seeded; each bench's speed noise gets
its own seed from the study's seed and its index (unless the spread sets ``sensor.noise_seed``), so
bench i is the same bench whatever the chunking and the number of workers. Every bench is validated
like a parameter file before anything runs: a draw outside a parameter's range is an error naming
the bench.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import ConfigError
from .config import TestbenchConfig
from .files import load_yaml
from .population import VARIABLE, varies
from .specs import NODE_SPECS, PLANT, did_you_mean, validate_node

KINDS = ('uniform', 'normal', 'list')


@dataclass(frozen=True)
class Spread:
    """One parameter's distribution (``kind`` of :data:`KINDS`, its numbers, relative or not)."""

    name: str
    kind: str
    values: tuple[float, ...]
    relative: bool = False

    def draw(self, u: np.ndarray, nominal: float, integer: bool) -> list:
        """Values for uniform numbers ``u`` in [0, 1) (one per bench)."""
        from scipy.stats import norm
        if self.kind == 'uniform':
            x = self.values[0] + u * (self.values[1] - self.values[0])
        elif self.kind == 'normal':
            x = self.values[0] + self.values[1] * norm.ppf(u)
        else:
            x = np.asarray(self.values)[np.minimum((u * len(self.values)).astype(int),
                                                   len(self.values) - 1)]
        if self.relative:
            x = nominal * (1.0 + x)
        return [int(round(v)) for v in x] if integer else [float(v) for v in x]

    def as_dict(self) -> dict:
        return {self.kind: list(self.values), 'relative': self.relative}


def parse_spread(tree: Any, source: str) -> list[Spread]:
    """The spreads of a parsed spread file; raises naming ``source`` and the parameter."""
    if not isinstance(tree, Mapping) or not tree:
        raise ConfigError(f'{source}: expected a mapping of plant parameters to distributions, '
                          'e.g. "model.K_gear: {uniform: [-0.3, 0.0], relative: true}"')
    specs = {s.name: s for s in NODE_SPECS[PLANT]}
    out = []
    for raw, dist in tree.items():
        name = str(raw)
        name = name[len(PLANT) + 1:] if name.startswith(PLANT + '.') else name
        where = f'{source}: {raw}'
        if name not in specs:
            raise ConfigError(f'{where}: unknown plant parameter{did_you_mean(name, specs)}')
        if not varies(name):
            raise ConfigError(f'{where}: cannot differ between benches (what may: '
                              f'{", ".join(VARIABLE)})')
        if specs[name].kind not in ('double', 'integer'):
            raise ConfigError(f'{where}: a {specs[name].kind} cannot spread')
        if not isinstance(dist, Mapping):
            raise ConfigError(f'{where}: expected {{uniform|normal|list: [...]}}, got {dist!r}')
        unknown = set(dist) - set(KINDS) - {'relative'}
        kinds = [k for k in KINDS if k in dist]
        if unknown or len(kinds) != 1:
            raise ConfigError(f'{where}: expected exactly one of {", ".join(KINDS)} (and '
                              f'optionally relative: true), got {", ".join(map(str, dist))}')
        kind, numbers = kinds[0], dist[kinds[0]]
        relative = dist.get('relative', False)
        if not isinstance(relative, bool):
            raise ConfigError(f'{where}: relative must be true or false, got {relative!r}')
        if (not isinstance(numbers, (list, tuple)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in numbers)
                or not all(math.isfinite(v) for v in numbers)):
            raise ConfigError(f'{where}: {kind} takes a list of finite numbers, got {numbers!r}')
        values = tuple(float(v) for v in numbers)
        if kind == 'uniform' and (len(values) != 2 or not values[0] < values[1]):
            raise ConfigError(f'{where}: uniform takes [low, high] with low < high, got '
                              f'{numbers!r} (an empty range; a fixed value is a --set)')
        if kind == 'normal' and (len(values) != 2 or not values[1] > 0.0):
            raise ConfigError(f'{where}: normal takes [mean, std] with std > 0, got {numbers!r}')
        if kind == 'list' and not values:
            raise ConfigError(f'{where}: list is empty')
        out.append(Spread(name, kind, values, relative))
    return out


def read_spread(path: str | Path) -> list[Spread]:
    """:func:`parse_spread` of a file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f'spread file {path}: {exc.strerror}') from None
    return parse_spread(load_yaml(text) if text.strip() else None, str(path))


def bench_seed(seed: int, index: int) -> int:
    """The noise seed of bench ``index`` in a study seeded ``seed`` (independent streams)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint64)[0] >> 1)


def draw_benches(config: TestbenchConfig, spreads: Sequence[Spread], samples: int,
                 seed: int) -> list[dict[str, Any]]:
    """``samples`` benches (validated ``plant`` parameters), Latin hypercube, seeded."""
    from scipy.stats import qmc
    if samples < 1:
        raise ConfigError(f'--samples must be at least 1, got {samples}')
    nominal = config.node(PLANT)
    specs = {s.name: s for s in NODE_SPECS[PLANT]}
    u = qmc.LatinHypercube(d=max(1, len(spreads)), seed=seed).random(samples)
    columns = {s.name: s.draw(u[:, i], nominal[s.name], specs[s.name].kind == 'integer')
               for i, s in enumerate(spreads)}
    benches = []
    for i in range(samples):
        values = {**nominal, **{name: col[i] for name, col in columns.items()}}
        if 'sensor.noise_seed' not in columns:
            values['sensor.noise_seed'] = bench_seed(seed, i)
        benches.append(validate_node(PLANT, values, f'spread: bench {i}'))
    return benches
