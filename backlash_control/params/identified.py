"""An identified model written as a parameter file: the template's format, the identified values
in its ``/**`` section, the estimates with their uncertainties in the header."""
from __future__ import annotations

from typing import Sequence

import yaml

from ..core.identification import MODEL_FIELDS, Identification
from .files import load_yaml
from .specs import COMPENSATOR, CONTROLLER, OBSERVER


def identified_params_text(template_text: str, result: Identification, sources: Sequence[str],
                           template_name: str) -> str:
    """A parameter file like ``template_text`` with the identified model in its ``/**`` section.

    The design-model copies in the controller, observer and compensator sections are removed, so
    that the shared values apply; the plant's own section (a simulated bench's true values) stays.
    """
    doc = load_yaml(template_text) or {}
    shared = doc.setdefault('/**', {}).setdefault('ros__parameters', {})
    model = shared.setdefault('model', {})
    for n in MODEL_FIELDS:
        model[n] = float(getattr(result.model, n))
    for node in (OBSERVER, CONTROLLER, COMPENSATOR):
        params = (doc.get(node) or {}).get('ros__parameters') or {}
        if isinstance(params.get('model'), dict):
            for n in MODEL_FIELDS:
                params['model'].pop(n, None)
            if not params['model']:
                params.pop('model')
    lines = ['# Identified by backlash-testbench identify from:']
    lines += [f'#   {s}' for s in sources]
    lines.append(f'# on the template {template_name}. Estimates (value +/- standard uncertainty, '
                 f'SI):')
    for n, e in result.estimates.items():
        if e.determined:
            lines.append(f'#   {n:<9} = {e.value:.6g} +/- {e.std:.2g} {e.unit}'
                         + (f'  ({e.reason})' if e.reason else ''))
        else:
            lines.append(f'#   {n:<9}   not determined ({e.reason}); the template\'s value kept')
    return '\n'.join(lines) + '\n' + yaml.safe_dump(doc, sort_keys=False)
