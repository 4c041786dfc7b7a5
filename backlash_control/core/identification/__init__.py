"""Identification of the bench from recorded experiments (``backlash-testbench identify``).

Two estimators, both on measured signals a real bench has (motor torque applied by the drive, motor
and load speeds and positions; never the gear side):

1. **Frequency response** (chirp or PRBS runs, gear held in contact by a preload). The measured
   responses wm/Tm and wl/Tm are the ratio of the discrete Fourier transforms of the outputs and
   the applied torque over the excitation window. The linear bench model in contact (three
   inertias, mesh stiffness Kg and damping cg, shaft Ks, cs, load friction Bl), discretised exactly
   with the zero-order hold the drive applies, is fitted to both responses by nonlinear least
   squares on the complex logarithm (``scipy.optimize.least_squares``), started from the features
   of the measured response (low-frequency inertia, anti-resonance, resonance, mesh mode). Standard
   uncertainties come from the Jacobian at the solution; a periodic (PRBS) run measures each bin's
   noise over its periods and the fit is weighted by it (:mod:`.fit`). The model includes the run's
   measurement chain (current loop, encoder count differences:
   :class:`~..linear.MeasurementChain`). If the data do not reach the mesh mode, only the
   two-inertia model (J1 = Jm + Jg, Jl, Ks) is fitted.
2. **Backlash** (reversal runs). While the gear torque has one sign the motor-side gear rests on
   one flank: the gap coordinate thm - thg = thm - thl - Ts/Ks sits on +dtheta/2 (plus the mesh
   deflection), and on -dtheta/2 after the reversal. Ts = Jl dwl/dt + Bl wl comes from the measured
   load acceleration and the identified Jl, Ks; the jump between the plateaus is dtheta, and the
   spread over the reversals gives its uncertainty.

A quantity the data do not determine (excitation outside its band, relative uncertainty above
:data:`MAX_RELATIVE_STD`, no reversal crossing the gap) is reported with the reason and no number.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Mapping, Sequence

import numpy as np

from ...errors import IdentificationError
from ..excitation import Excitation
from ..linear import MeasurementChain
from ..loop import Trajectory
from ..model import PlantModel
from .backlash import BacklashEstimate, estimate_backlash
from .estimates import (
    LOAD_RANGE,
    MAX_RELATIVE_STD,
    MIN_INPUT_FRACTION,
    PRIOR_RELATIVE_STD,
    QUANTITIES,
    Estimate,
    undetermined,
)
from .fit import ResponseFit, fit_response, response_estimates
from .response import (
    FrequencyResponse,
    compensated_E,
    contact_loss,
    excitation_window,
    measured_response,
)

__all__ = ['BacklashEstimate', 'Estimate', 'Experiment', 'FrequencyResponse', 'Identification',
           'LOAD_RANGE', 'MAX_RELATIVE_STD', 'MIN_INPUT_FRACTION', 'MODEL_FIELDS', 'QUANTITIES',
           'ResponseFit', 'compensated_E', 'contact_loss', 'estimate_backlash',
           'excitation_window',
           'fit_response', 'identify', 'measured_response', 'response_estimates', 'undetermined']


@dataclass
class Experiment:
    """One recorded run given to :func:`identify`: its columns, plant parameters and name."""

    trajectory: Trajectory
    plant_params: Mapping[str, Any]
    source: str

    @cached_property
    def excitation(self) -> Excitation:
        return Excitation.from_params(self.plant_params)




@dataclass
class Identification:
    """What :func:`identify` found: estimates, the resulting model, and how it got there."""

    estimates: dict[str, Estimate]
    model: PlantModel                    # identified where determined, the prior elsewhere
    prior: PlantModel
    fit: ResponseFit | None
    backlash: list[BacklashEstimate]
    notes: list[str]

    @property
    def undetermined(self) -> list[str]:
        return [n for n, e in self.estimates.items() if not e.determined]

    def as_dict(self) -> dict[str, Any]:
        return {'estimates': {n: e.as_dict() for n, e in self.estimates.items()},
                'undetermined': self.undetermined,
                'model': {n: getattr(self.model, n) for n in MODEL_FIELDS},
                'fit': None if self.fit is None else {
                    'model': 'two-inertia (rigid gear)' if self.fit.rigid else
                    'three-inertia in contact', 'rms_log_error': self.fit.rms_log_error,
                    'band_hz': [min(r.band_hz[0] for r in self.fit.responses),
                                max(r.band_hz[1] for r in self.fit.responses)],
                    'features': self.fit.features},
                'notes': self.notes}


MODEL_FIELDS = ('J_motor', 'J_gear', 'J_load', 'K_shaft', 'c_shaft', 'K_gear', 'c_gear',
                 'B_motor', 'B_load', 'backlash', 'torque_limit')


def identify(experiments: Sequence[Experiment], prior: PlantModel) -> Identification:
    """Estimate the bench from chirp/PRBS runs (frequency response) and reversal runs (backlash).

    ``prior`` is the model the runs were designed with; it starts nothing but the split Jm/Jg of
    a two-inertia fit and fills in what the data do not determine. Raises
    :class:`IdentificationError` when no run is an identification experiment.
    """
    notes: list[str] = []
    responses, reversals = [], []
    for e in experiments:
        kind = e.excitation.kind
        if kind in ('chirp', 'prbs'):
            try:
                responses.append(measured_response(e.trajectory, e.excitation, e.source,
                                                   MeasurementChain.from_params(e.plant_params)))
            except IdentificationError as exc:
                notes.append(str(exc))
                continue
            lost = contact_loss(e.trajectory, e.excitation)
            if lost:
                notes.append(f'{e.source}: the gear was out of contact {lost:.1%} of the window: '
                             'the linear model does not hold there (raise the preload or lower '
                             'the torque amplitude)')
        elif kind == 'reversal':
            reversals.append(e)
        else:
            notes.append(f'{e.source}: not an identification run (scenario.excitation.kind '
                         f'{kind!r}); ignored')
    if not responses and not reversals:
        raise IdentificationError('no identification experiment among the runs: '
                                  + '; '.join(notes))
    estimates: dict[str, Estimate] = {}
    fit = None
    if responses:
        fit = fit_response(responses, prior)
        estimates.update(response_estimates(fit))
        notes.append(f'frequency response: {"two" if fit.rigid else "three"}-inertia model fitted '
                     f'to {sum(len(r.frequency_hz) for r in responses)} bins, rms log error '
                     f'{fit.rms_log_error:.3g}')
    else:
        why = 'no chirp or PRBS run: record one with backlash-testbench excite --kind chirp'
        estimates.update({n: undetermined(n, why) for n in QUANTITIES if n != 'backlash'})
    model = _merge(prior, estimates)
    rel = {n: (e.known[1] / e.known[0] if e.determined and e.value else PRIOR_RELATIVE_STD)
           for n, e in estimates.items()}
    analyses = [estimate_backlash(e.trajectory, e.excitation, model, rel, e.source)
                for e in reversals]
    good = [a.estimate.known for a in analyses if a.estimate.determined]
    if good:
        w = np.array([1.0 / max(std, 1e-12) ** 2 for _, std in good])
        value = float(np.sum(w * [v for v, _ in good]) / np.sum(w))
        estimates['backlash'] = Estimate('backlash', value, float(1.0 / math.sqrt(np.sum(w))),
                                         QUANTITIES['backlash'],
                                         f'from {len(good)} reversal run(s)')
        if not estimates['K_shaft'].determined:
            notes.append('backlash: the shaft twist was corrected with the prior Jl and Ks')
    elif analyses:
        estimates['backlash'] = undetermined('backlash', '; '.join(a.estimate.reason
                                                                     for a in analyses))
    else:
        estimates['backlash'] = undetermined(
            'backlash',
            'no reversal run: record one with backlash-testbench excite --kind reversal')
    estimates = {n: estimates[n] for n in QUANTITIES}
    return Identification(estimates, _merge(prior, estimates), prior, fit, analyses, notes)


def _merge(prior: PlantModel, estimates: Mapping[str, Estimate]) -> PlantModel:
    """``prior`` with every determined estimate; a determined J1 without its split keeps the
    prior's ratio Jm/J1."""
    d = {n: e.known[0] for n, e in estimates.items() if e.determined and n != 'J_1'}
    j1 = estimates.get('J_1')
    if j1 is not None and j1.determined and 'J_motor' not in d and 'J_gear' not in d:
        ratio = prior.J_motor / prior.J_1
        d['J_motor'], d['J_gear'] = ratio * j1.known[0], (1.0 - ratio) * j1.known[0]
    return prior.with_(**d)
