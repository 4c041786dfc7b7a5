"""A population of benches under one controller: the batch path built from validated parameters.

A *bench* is the ``plant`` node's validated parameters (its ``model.*``, ``friction.*``,
``current_loop_bandwidth`` and ``sensor.*`` may differ from the nominal file; the controller, the
observer and the compensator keep the file's nominal model). :func:`run_population` runs every
bench at every Kpf of a grid as one batch (:mod:`backlash_control.core.batch`) and returns each
run's metrics, the same numbers :func:`~.wiring.simulate` and
:func:`~backlash_control.core.metrics. run_metrics` give for that bench alone.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

from ..core.batch import BatchController, BenchColumn, run_batch
from ..core.compensator import ideal_gear_torque_ratio
from ..core.design import speed_controller_design
from ..core.imperfections import Friction, Sensors
from ..core.inputs import InputBounds
from ..core.loop import ScenarioSignals
from ..core.metrics import run_metrics, vibration
from ..core.model import PlantModel
from ..errors import ConfigError
from .config import TestbenchConfig
from .specs import COMPENSATOR, CONTROLLER, OBSERVER, PLANT, is_lockstep

#: The plant parameters that may differ from bench to bench (prefixes end in a dot).
VARIABLE = ('model.', 'friction.', 'sensor.', 'current_loop_bandwidth')


def varies(name: str) -> bool:
    """Whether plant parameter ``name`` may differ between the benches of a population."""
    return any(name == v or (v.endswith('.') and name.startswith(v)) for v in VARIABLE)


def bench_column(bench: Mapping[str, Any]) -> BenchColumn:
    """One bench's validated ``plant`` parameters as a column of the batch."""
    return BenchColumn(PlantModel.from_params(bench), Friction.from_params(bench),
                       bench['current_loop_bandwidth'], Sensors.from_params(bench))


def check_population(benches: Sequence[Mapping[str, Any]]) -> None:
    """Benches of one population differ only where :data:`VARIABLE` allows."""
    first = benches[0]
    for i, b in enumerate(benches):
        for key, value in b.items():
            if not varies(key) and value != first[key]:
                raise ConfigError(f'bench {i}: plant.{key} = {value!r} differs from bench 0 '
                                  f'({first[key]!r}); only {", ".join(VARIABLE)} may vary')


def batch_controller(config: TestbenchConfig) -> BatchController:
    """The observer, PID and compensator of ``config``, shared by every column."""
    obs, ctl, comp = config.node(OBSERVER), config.node(CONTROLLER), config.node(COMPENSATOR)
    design = speed_controller_design(PlantModel.from_params(ctl), ctl)
    return BatchController(obs['model.J_motor'], obs['bandwidth'], obs['discretization'],
                           design.gains, ctl['torque_reference_limit'], ctl['derivative_filter'],
                           ideal_gear_torque_ratio(comp['model.J_motor'], comp['model.J_gear']))


def run_population(config: TestbenchConfig, benches: Sequence[Mapping[str, Any]],
                   Kpf_values: Sequence[float]) -> list[list[dict | None]]:
    """``metrics[i][j]``: bench i at Kpf_values[j] (None where that run diverged).

    ``config`` gives the scenario and the controller; its plant section is replaced by each bench.
    """
    plant_p = config.node(PLANT)
    if not is_lockstep(plant_p):
        raise ConfigError('a population runs offline: the plant backend must be sim')
    check_population(benches)
    m = len(Kpf_values)
    columns = [bench_column(b) for b in benches for _ in range(m)]
    Kpf = [float(k) for _ in benches for k in Kpf_values]
    first = benches[0]
    run = run_batch(columns, batch_controller(config), Kpf, ScenarioSignals.from_params(plant_p),
                    plant_p['command_delay_periods'], first['substeps'], first['rigid_gear'],
                    InputBounds.from_params(first))
    out: list[list[dict | None]] = []
    for i, bench in enumerate(benches):
        cols = slice(i * m, (i + 1) * m)
        model = PlantModel.from_params(bench)
        # the filters of a bench's m runs in one call each (the costly part of the metrics)
        vib = vibration(run.columns['omega_motor'][:, cols],
                        run.columns['motor_torque_command'][:, cols],
                        run.columns['omega_load'][:, cols], bench['control_period'],
                        model.omega_r, model.torque_limit)
        out.append([None if run.diverged_at[i * m + j] >= 0 else
                    run_metrics(run.trajectory(i * m + j), dict(bench),
                                {k: v[j] for k, v in vib.items()}) for j in range(m)])
    return out
