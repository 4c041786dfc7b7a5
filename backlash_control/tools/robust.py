"""The robust-Kpf study: a population of benches x a Kpf grid, in chunks, on Dask or in-process.

The study folder holds everything: ``study.json`` (what was asked, the full parameter file among
it, so that ``--resume`` rebuilds the same benches), ``chunks/`` (one JSON per finished chunk of
benches, written whole or not at all, with a checksum of its content and of the study: an edited
or damaged chunk is named, set aside and recomputed on ``--resume``, never trusted), and at the
end ``robust.json`` (sealed likewise), ``robust.png`` and ``robust.yaml`` (the parameter file
with the robust Kpf). A chunk is a task: the benches
``[first, last)`` at every Kpf as one batch run (:func:`run_chunk`). Results do not depend on the
number of workers or on the chunk size: bench i is drawn and seeded by its index alone.

Dask: ``workers`` > 0 starts a ``distributed.LocalCluster`` on this machine (loopback only, no
dashboard); ``scheduler`` (``tcp://HOST:PORT``) uses an existing cluster instead, whose workers
must have this package installed; ``workers`` = 0 runs the chunks in this process.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from ..core.design import optimal_Kpf
from ..core.robust import summarise
from ..errors import ConfigError
from ..params import COMPENSATOR, CONTROLLER, PLANT, TestbenchConfig
from ..params.files import load_config, params_yaml, write_params_file
from ..params.population import run_population
from ..params.scenarios import get_case
from ..params.spread import Spread, draw_benches

STUDY_FILE = 'study.json'
#: How long a remote Dask scheduler has to answer.
SCHEDULER_TIMEOUT_S = 10
CHUNK_FOLDER = 'chunks'
RESULT_FILE = 'robust.json'


@dataclass(frozen=True)
class Study:
    """What a study runs; written to ``study.json`` as it is. ``params_text`` is the experiment's
    whole configuration (the scenario's settings and ``--set`` applied); the grid's Kpf (and Kd
    margins) replace its own."""

    scenario: str
    values: list[float]
    samples: int
    seed: int
    chunk_size: int
    spread: list[dict] = field(default_factory=list)
    params_text: str = ''
    #: eq. (19)'s Kd margins to try with every Kpf (None: the file's)
    margins: list[float] | None = None

    def spreads(self) -> list[Spread]:
        return [Spread(d['name'], d['kind'], tuple(d['values']), d['relative'])
                for d in self.spread]

    def config(self) -> TestbenchConfig:
        return load_config(text=self.params_text)

    def chunks(self) -> list[tuple[int, int]]:
        return [(i, min(i + self.chunk_size, self.samples))
                for i in range(0, self.samples, self.chunk_size)]

    @classmethod
    def make(cls, config: TestbenchConfig, scenario: str, values: Sequence[float],
             spreads: Sequence[Spread], samples: int, seed: int, chunk_size: int,
             margins: Sequence[float] | None = None) -> 'Study':
        if chunk_size < 1:
            raise ConfigError(f'--chunk-size must be at least 1, got {chunk_size}')
        study = cls(get_case(scenario).name, [float(v) for v in values], int(samples), int(seed),
                    int(chunk_size), [asdict(s) for s in spreads], params_yaml(config),
                    None if margins is None else [float(m) for m in margins])
        controllers(config, study.margins)   # checked now
        return study


def controllers(config: TestbenchConfig, margins: Sequence[float] | None) \
        -> list[TestbenchConfig]:
    """The configuration at each Kd margin of eq. (19) (one: ``config``, without margins)."""
    if margins is None:
        return [config]
    return [config.with_overrides({CONTROLLER: {'Kd_margin': m}}) for m in margins]


def run_chunk(config: TestbenchConfig, benches: Sequence[dict], values: Sequence[float],
              margins: Sequence[float] | None = None) -> list[list[dict | None]]:
    """One task: ``benches`` (validated plant parameters) at every Kpf of ``values`` (and every
    Kd margin: a bench's runs margin by margin)."""
    rows: list[list[dict | None]] = [[] for _ in benches]
    for cfg in controllers(config, margins):
        for row, more in zip(rows, run_population(cfg, benches, values)):
            row.extend(more)
    return rows


def _write_whole(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + '.part')
    tmp.write_text(json.dumps(obj, allow_nan=False))
    os.replace(tmp, path)          # a chunk file is whole or absent, never half written


def _digest(obj: Any) -> str:
    """SHA-256 of ``obj`` as canonical JSON (sorted keys): what a result file's checksum is."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, allow_nan=False).encode()).hexdigest()


def study_digest(study: Study) -> str:
    """The checksum of what a study runs (its whole configuration among it)."""
    return _digest(asdict(study))


def sealed(content: dict, study: Study) -> dict:
    """``content`` with the study's checksum and a checksum of both (``sha256``): a chunk or a
    result that was edited or damaged afterwards no longer matches (:func:`unsealed`). Against
    mistakes and damage, not against someone who recomputes the checksum."""
    body = {**content, 'study_sha256': study_digest(study)}
    return {**body, 'sha256': _digest(body)}


def unsealed(path: Path, study: Study) -> dict:
    """The content of a file :func:`sealed` for ``study``; raises ``ValueError`` saying why it
    cannot be trusted (unreadable, edited or damaged, of another study)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f'unreadable ({exc})') from None
    if not isinstance(doc, dict) or 'sha256' not in doc:
        raise ValueError('no checksum')
    body = {k: v for k, v in doc.items() if k != 'sha256'}
    if _digest(body) != doc['sha256']:
        raise ValueError('its content does not match its checksum (edited or damaged)')
    if body.get('study_sha256') != study_digest(study):
        raise ValueError('it belongs to another study (another configuration or grid)')
    return body


def chunk_path(folder: Path, first: int, last: int) -> Path:
    return folder / CHUNK_FOLDER / f'{first:07d}-{last:07d}.json'


def _trusted_chunk(folder: Path, first: int, last: int, study: Study, log) -> list | None:
    """The metrics of a finished chunk, or None when it is to be (re)computed: absent, or not
    to be trusted (then set aside as ``*.rejected`` and named)."""
    path = chunk_path(folder, first, last)
    if not path.exists():
        return None
    try:
        body = unsealed(path, study)
        if body.get('benches') != [first, last] or len(body.get('metrics', ())) != last - first:
            raise ValueError(f'it does not hold benches {first} to {last}')
    except ValueError as exc:
        rejected = path.with_name(path.name + '.rejected')
        os.replace(path, rejected)
        log(f'robust: {path.name}: {exc}; recomputed (the file is kept as {rejected.name})')
        return None
    return body['metrics']


def start(study: Study, folder: Path) -> None:
    """A new study folder (refuses one that already holds a study: that is ``--resume``)."""
    if (folder / STUDY_FILE).exists():
        raise ConfigError(f'{folder} already holds a study: continue it with --resume {folder}, '
                          'or give another --output')
    (folder / CHUNK_FOLDER).mkdir(parents=True, exist_ok=True)
    _write_whole(folder / STUDY_FILE, asdict(study))


def load(folder: Path) -> Study:
    """The study of a folder, for ``--resume``."""
    try:
        return Study(**json.loads((folder / STUDY_FILE).read_text()))
    except FileNotFoundError:
        raise ConfigError(f'--resume {folder}: no {STUDY_FILE} there (not a study folder)') \
            from None
    except (ValueError, TypeError) as exc:
        raise ConfigError(f'--resume {folder}: {STUDY_FILE} is unreadable: {exc}') from None


def run(study: Study, folder: Path, workers: int = 0, scheduler: str | None = None,
        progress: Callable[[int, int], None] | None = None,
        log: Callable[[str], None] = lambda m: None,
        benches: Sequence[dict] | None = None) -> dict:
    """Run the chunks not yet in ``folder`` and summarise all of them; returns the report.
    ``benches``: the study's benches if already drawn (they are drawn here otherwise)."""
    if workers < 0:
        raise ConfigError(f'--workers must be 0 (in this process) or more, got {workers}')
    config = study.config()
    if benches is None:      # all drawn and checked before anything runs
        benches = draw_benches(config, study.spreads(), study.samples, study.seed)
    found: dict[tuple[int, int], list | None] = {c: _trusted_chunk(folder, *c, study, log)
                                                 for c in study.chunks()}
    todo = [c for c, rows in found.items() if rows is None]
    done = study.samples - sum(b - a for a, b in todo)
    if done:
        log(f'robust: {done} of {study.samples} benches already done in {folder}')
    if progress is not None:
        progress(done, study.samples)
    nominal = run_chunk(config, [config.node(PLANT)], study.values, study.margins)[0]

    def finished(first: int, last: int, rows) -> None:
        nonlocal done
        found[first, last] = rows
        _write_whole(chunk_path(folder, first, last),
                     sealed({'benches': [first, last], 'metrics': rows}, study))
        done += last - first
        if progress is not None:
            progress(done, study.samples)

    if todo and (workers > 0 or scheduler):
        _run_on_dask(config, benches, study, todo, workers, scheduler, finished, log)
    else:
        for first, last in todo:
            finished(first, last, run_chunk(config, benches[first:last], study.values,
                                            study.margins))
    metrics: list = []
    for chunk in study.chunks():
        rows = found[chunk]
        assert rows is not None, 'every chunk was run above'
        metrics.extend(rows)
    return report(study, config, benches, metrics, nominal, folder)


def _run_on_dask(config, benches, study, todo, workers, scheduler, finished, log) -> None:
    from distributed import Client, LocalCluster, as_completed
    if scheduler:
        try:
            cluster, client = None, Client(scheduler, timeout=f'{SCHEDULER_TIMEOUT_S}s')
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f'--scheduler {scheduler}: no Dask scheduler answered within '
                              f'{SCHEDULER_TIMEOUT_S} s ({exc}); is the cluster running, and '
                              'is the address tcp://HOST:PORT?') from None
        log(f'robust: on the Dask cluster at {scheduler} '
            f'({len(client.scheduler_info()["workers"])} workers)')
    else:
        # loopback only, no dashboard: nothing listens beyond this host
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host='127.0.0.1', dashboard_address=None)
        client = Client(cluster)
        log(f'robust: a local Dask cluster of {workers} workers')
    try:
        cfg = client.scatter(config, broadcast=True)
        futures = {client.submit(run_chunk, cfg, benches[a:b], study.values, study.margins,
                                 pure=False): (a, b) for a, b in todo}
        for future in as_completed(futures):
            finished(*futures[future], future.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def report(study: Study, config: TestbenchConfig, benches: Sequence[dict], metrics, nominal,
           folder: Path) -> dict:
    """The summary, the population's parameters, the failures; written with its plot and the
    robust parameter file."""
    from .plots import plot_robust
    table = summarise(study.values, metrics, nominal, study.margins)
    names = [s.name for s in study.spreads()] + ['sensor.noise_seed']
    out = {'scenario': study.scenario, 'samples': [
        {'bench': i, **{n: b[n] for n in dict.fromkeys(names)}} for i, b in enumerate(benches)],
        'nominal_Kpf': optimal_Kpf(config.model).Kpf, **table,
        'failed': [{'bench': i, 'Kpf': study.values[j], 'reason': 'diverged'}
                   for i, row in enumerate(metrics) for j, m in enumerate(row) if m is None],
        'study': {k: v for k, v in asdict(study).items() if k != 'params_text'}}
    out['quantiles'] = {k: out.pop(k) for k in
                        ('backlash_vib_speed', 'shaft_vib', 'overshoot_pct', 'measured_index')}
    out['plot'] = str(plot_robust({**table, 'benches': len(benches)}, folder / 'robust.png',
                                  out['nominal_Kpf']))
    if out['robust_Kpf'] is not None:
        choice = {COMPENSATOR: {'Kpf': out['robust_Kpf']}}
        if study.margins is not None:
            choice[CONTROLLER] = {'Kd_margin': out['robust_Kd_margin']}
        robust = config.with_overrides(choice)
        out['params_file'] = str(write_params_file(robust, folder / 'robust.yaml'))
    out = sealed(out, study)
    _write_whole(folder / RESULT_FILE, out)
    return out
