"""``backlash-testbench whatif``: one block of the loop, with changed parameters, on recorded data.

The node under test runs as its own process (the same executable as in a run) on a domain of its
own, with the recorded run's parameters changed as asked; a lockstep replay feeds it the recorded
inputs sample by sample; its outputs go into a new bag beside the inputs they answer; and they are
compared with the recorded outputs: RMS and peak difference, the content above the backlash band
edge of both, and a plot.

This is open loop: the plant does not react to the new outputs, so the inputs stay the recorded
ones. With no change the node computes exactly what it computed in the run (for a run without
mid-run changes of that node), which the report shows as identical. For the closed loop, run the
scenario again with ``run --set``.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..core.metrics import BACKLASH_BAND_EDGE, highpass_rms
from ..errors import BacklashControlError
from ..params import load_config
from ..params.files import params_yaml, write_params_file
from ..ros.interfaces import LOOP_QOS, NODE_TABLE, scalar_value, stamp_ns
from .bag import (
    META_PARAMS,
    META_RUN,
    TYPESTORE,
    BagError,
    BagRecorder,
    default_bag_dir,
    read_bag,
)
from .parameter_events import parameter_changes
from .replay import LOCKSTEP_NODES, node_outputs, replay_lockstep

OPEN_LOOP_NOTE = ('open loop: the inputs are the recorded ones and the plant does not react to '
                  'the new outputs; for the closed loop, `backlash-testbench run --set ...`')


@dataclass
class OutputComparison:
    """One output topic, recorded against what-if, over the samples both hold.

    Differences in the topic's unit (``Scalar.unit``); ``hf_rms_*``: RMS above the backlash band
    edge (:data:`~backlash_control.core.metrics.BACKLASH_BAND_EDGE` rad/s), as the backlash
    vibration metrics measure it.
    """

    topic: str
    samples: int
    not_recorded: int
    identical: bool
    rms_difference: float
    peak_difference: float
    hf_rms_recorded: float
    hf_rms_whatif: float


@dataclass
class WhatIfResult:
    bag: str
    node: str
    changes: dict[str, dict[str, Any]]
    samples: int
    incomplete_samples: int
    outputs: dict[str, OutputComparison]
    output_bag: str
    recorded_changes: list[dict[str, Any]] = field(default_factory=list)
    plot: str | None = None
    open_loop: bool = True
    note: str = OPEN_LOOP_NOTE

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out['outputs'] = {k: asdict(v) for k, v in self.outputs.items()}
        return out


def _config(recorded, params: str | None, overrides: dict, node: str):
    """The recorded run's configuration (or ``params``), with ``overrides`` of ``node`` only."""
    if params is None and not recorded.params_yaml:
        raise BagError(f'{recorded.path}: the bag carries no parameter file (not recorded by '
                       'backlash-testbench?): give --params FILE')
    base = load_config(params) if params is not None else recorded.config()
    return base, base.with_overrides(overrides)


def _series(iface, messages) -> dict[int, float]:
    out: dict[int, float] = {}
    for m in messages:
        out.setdefault(stamp_ns(m), scalar_value(iface, m))
    return out


def _compare(iface, recorded: dict[int, float], new: dict[int, float],
             period: float) -> tuple[OutputComparison, np.ndarray, np.ndarray, np.ndarray]:
    common = sorted(set(recorded) & set(new))
    rec = np.array([recorded[s] for s in common])
    wif = np.array([new[s] for s in common])
    diff = wif - rec
    cmp = OutputComparison(
        iface.key, len(common), len(set(new) - set(recorded)),
        identical=bool(len(common) == len(new) and np.array_equal(rec, wif)),
        rms_difference=float(np.sqrt(np.mean(diff ** 2))) if len(common) else float('nan'),
        peak_difference=float(np.max(np.abs(diff))) if len(common) else float('nan'),
        hf_rms_recorded=highpass_rms(rec, period, BACKLASH_BAND_EDGE),
        hf_rms_whatif=highpass_rms(wif, period, BACKLASH_BAND_EDGE))
    t = (np.array(common, dtype=np.int64) - (common[0] if common else 0)) * 1e-9
    return cmp, t, rec, wif


def whatif(bag: str | Path, node: str, overrides: dict | None = None, params: str | None = None,
           output: str | Path | None = None, plot: str | Path | None = None,
           progress: Callable[[str], None] | None = None) -> WhatIfResult:
    """Run ``node`` with the recorded run's parameters changed by ``overrides`` on the bag's
    recorded inputs (lockstep), record its outputs in ``output`` (default a new folder under
    ``bags/``), and compare them with the recorded outputs."""
    from ..ros.dds import dds_environment
    from .launcher import LIFELINE_ENV
    from .processes import LaunchError, ProcessSet, describe_exit
    from .session import DomainClaim

    progress = progress or (lambda msg: None)
    if node not in LOCKSTEP_NODES:
        raise BacklashControlError(f'--node {node!r}: one of {", ".join(LOCKSTEP_NODES)}')
    recorded = read_bag(bag)
    outputs = node_outputs(node)
    for o in outputs:
        if recorded.types.get(o.key) != o.type:
            raise BagError(f'{bag}: no /{o.key} ({o.type}) recorded to compare {node} with')
    base, config = _config(recorded, params, overrides or {}, node)
    changes = {k: {'recorded': v, 'whatif': config.node(node)[k]}
               for k, v in base.node(node).items() if config.node(node)[k] != v}
    for other in (n for n in base.nodes if n != node):
        for k, v in base.node(other).items():
            if config.node(other)[k] != v:
                progress(f'{other}.{k} changed, without effect: only {node} runs in a '
                         'what-if, the other nodes\' outputs are the recorded ones')
    during = [c for c in parameter_changes(recorded.topics.get('parameter_events', []),
                                           recorded.log_times.get('parameter_events', []),
                                           base.nodes) if c['node'] == node]
    for c in during:
        progress(f'the recorded run changed {node}.{c["name"]} {c["old"]} -> {c["new"]} at '
                 f't = {c["time"]:.4f} s; this what-if keeps its starting value throughout, so '
                 'the outputs differ from then on for that reason too')
    out = check_new_bag(output if output is not None else default_bag_dir(f'whatif_{node}'))
    entry = next(e for e in NODE_TABLE if e.name == node)
    work = Path(tempfile.mkdtemp(prefix=f'whatif_{node}_'))
    params_file = write_params_file(config, work / 'params.yaml')
    progress(f'{node} with ' + (', '.join(f'{k} {v["recorded"]} -> {v["whatif"]}'
                                          for k, v in changes.items()) or 'no change')
             + f' on the recorded inputs of {bag} (lockstep)')
    answered = None
    if config.node(node).get('wall_clock'):
        answered = set(_series(outputs[0], recorded.topics.get(outputs[0].key, [])))
        progress(f'the recorded run is on the wall clock: {node} answered {len(answered)} '
                 'samples (it skipped the others, newer ones having come); the what-if feeds it '
                 'those')
    with DomainClaim():
        env = dds_environment()
        env[LIFELINE_ENV] = str(os.getpid())
        procs = ProcessSet(work)
        procs.start((entry,), ['--ros-args', '--params-file', str(params_file)], env)

        def alive(index: int, log_ns: int) -> None:
            exited = procs.first_exit()
            if exited is not None:
                raise LaunchError(f'{node} {describe_exit(exited[1])} during the what-if: '
                                  f'{exited[2]}')
        try:
            run = replay_lockstep(bag, node, progress=progress, before_sample=alive,
                                  stamps=answered, token=config.node(node)['command_token'])
        except BacklashControlError as exc:
            exited = procs.first_exit()
            if exited is not None and not isinstance(exc, LaunchError):
                raise LaunchError(f'{node} {describe_exit(exited[1])}: {exited[2]}') from None
            raise BacklashControlError(f'{exc} (the node\'s log: {work})') from None
        finally:
            codes = procs.stop()
    if codes.get(node) not in (0, None):
        raise LaunchError(f'{node} {describe_exit(codes[node])} on shutdown (log in {work})')
    shutil.rmtree(work, ignore_errors=True)
    _record(out, recorded, run, config, node, changes, bag)
    answers = {o.key: [TYPESTORE.deserialize_cdr(run.answers[o.key][s], o.type)
                       for s in run.samples] for o in outputs}
    comparisons, curves = _comparisons(node, recorded.topics, answers, config.control_period)
    result = WhatIfResult(str(bag), node, changes, len(run.samples), run.incomplete,
                          comparisons, str(out), during)
    if plot is not None:
        from .plots import plot_whatif
        result.plot = str(plot_whatif(curves, plot, f'{node}: ' + (', '.join(
            f'{k} {v["recorded"]:g} -> {v["whatif"]:g}' if isinstance(v['whatif'], float)
            else f'{k} -> {v["whatif"]}' for k, v in changes.items()) or 'no change')
            + f' on {Path(bag).name} (open loop)'))
    return result


def _comparisons(node: str, recorded: dict, answers: dict, period: float) -> tuple[dict, dict]:
    """Each output of ``node``: the recorded messages (``recorded``, topic key -> messages)
    against the what-if's (``answers``), and the curves to plot."""
    comparisons, curves = {}, {}
    for o in node_outputs(node):
        cmp, t, rec, wif = _compare(o, _series(o, recorded[o.key]), _series(o, answers[o.key]),
                                    period)
        comparisons[o.key] = cmp
        curves[o.key] = (t, rec, wif, o.scalar.unit if o.scalar else '')
    return comparisons, curves


def whatif_report(bag: str | Path) -> WhatIfResult:
    """A what-if bag read back (what :func:`whatif` recorded): what it changed, and its outputs
    against those of the bag it was run on, compared again. Raises :class:`BagError` naming the
    bag when it is not a what-if's, or its source bag is gone."""
    recorded = read_bag(bag)
    info = recorded.run_info
    if 'whatif' not in info:
        raise BagError(f'{bag}: not a what-if bag')
    node, source = info['whatif'], info['source_bag']
    if not Path(source).exists():
        raise BagError(f'{bag}: a what-if of {node} on {source}, which is no longer there to '
                       'compare with')
    original = read_bag(source)
    config = recorded.config()
    if config is None:
        raise BagError(f'{bag}: no backlash_control configuration recorded in the what-if bag')
    comparisons, _ = _comparisons(node, original.topics, recorded.topics, config.control_period)
    return WhatIfResult(str(source), node, info.get('changes', {}), info.get('samples', 0), 0,
                        comparisons, str(bag), open_loop=info.get('open_loop', True))


def check_new_bag(out: str | Path) -> Path:
    """``out`` as the folder of a new bag; :class:`BagError` if it exists."""
    out = Path(out)
    if out.exists():
        raise BagError(f'{out}: already exists; a what-if or a recorded replay writes a new bag')
    return out


def record_replay(out: str | Path, bag: str | Path, node: str, run) -> None:
    """A lockstep replay of ``bag`` into ``node`` (``run``: what
    :func:`~backlash_control.tools.replay.replay_lockstep` returned) recorded as a what-if with no
    change: the inputs sent and the node's answers, which ``report`` compares with the bag's."""
    recorded = read_bag(bag)
    config = recorded.config()
    if config is None:
        raise BagError(f'{bag}: the bag carries no parameter file to record the replay with')
    _record(check_new_bag(out), recorded, run, config, node, {}, bag, replay=True)


def _record(out: Path, recorded, run, config, node: str, changes, bag,
            replay: bool = False) -> None:
    """The inputs sent and the outputs answered, at the inputs' recorded log times."""
    info = {'whatif': node, 'source_bag': str(bag), 'changes': changes, 'open_loop': True,
            'samples': len(run.samples), 'replay': replay}
    rec = BagRecorder(out, custom={META_PARAMS: params_yaml(config), META_RUN: json.dumps(info)})
    try:
        for topic in run.sent:
            rec.add_topic(topic, recorded.types[topic.lstrip('/')], [LOOP_QOS.to_rosbags()])
        for o in node_outputs(node):
            rec.add_topic(o.topic, o.type, [o.qos.to_rosbags()])
        for topic, items in run.sent.items():
            for log_ns, raw in items:
                rec.write(topic, log_ns, raw)
        for o in node_outputs(node):
            for stamp in run.samples:
                rec.write(o.topic, run.answer_log_ns[stamp], run.answers[o.key][stamp])
    finally:
        rec.close()
