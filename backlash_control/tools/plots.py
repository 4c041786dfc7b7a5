"""Figures in the style of the paper: Figs. 7-10 (design) and Figs. 13-17 (responses).

matplotlib with the Agg backend (no screen needed); every function writes one PNG (or any format
matplotlib knows from the file name) and returns its path.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..core.design import E_response, F_response, tradeoff  # noqa: E402
from ..core.loop import Trajectory  # noqa: E402
from ..core.model import PlantModel  # noqa: E402
from ..errors import BacklashControlError  # noqa: E402

KPF_FAMILY = (0.0, 0.25, 0.5, 0.75, 0.9, 1.0)


def _save(fig, path) -> Path:
    """Write ``fig`` to ``path`` (PNG unless the name says otherwise); returns the file written."""
    path = Path(path)
    if not path.suffix:
        path = path.with_suffix('.png')       # what matplotlib would write: say that name
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110, bbox_inches='tight')
    except (OSError, ValueError) as exc:
        raise BacklashControlError(f'{path}: cannot write the plot: '
                                   f'{getattr(exc, "strerror", None) or exc}') from None
    finally:
        plt.close(fig)
    return path


def _db(x):
    with np.errstate(divide='ignore'):
        return 20.0 * np.log10(np.abs(x))


def plot_tradeoff(ax, model: PlantModel, Kpf_opt: float, band: Sequence[float]) -> None:
    """Fig. 9: Ep, Fr (normalised by the one-inertia value) and Z against Kpf."""
    ks = np.linspace(0.0, 0.99, 400)
    Ep, Fr, Z = tradeoff(model, ks)
    ax.plot(ks, Ep, label='Ep')
    ax.plot(ks, Fr * model.J_1 * model.omega_r, label='Fr (Jm+Jg) wr')
    ax.plot(ks, Z, label='Z', lw=2)
    ax.axvspan(band[0], band[1], color='tab:green', alpha=0.12, label='Z within 1 % of min')
    ax.axvline(Kpf_opt, color='k', ls='--', lw=1)
    ax.annotate(f'Kpf* = {Kpf_opt:.3f}', (Kpf_opt, ax.get_ylim()[1] * 0.5), ha='left',
                xytext=(5, 0), textcoords='offset points')
    ax.set_yscale('log')
    ax.set_xlabel('compensation gain Kpf (0: off, 1: full)')
    ax.set_ylabel('Ep, Fr (Jm+Jg) wr, Z (dimensionless)')
    ax.set_title('Fig. 9  Ep, Fr and Z against Kpf')
    ax.legend(fontsize=8)
    ax.grid(True, which='both', alpha=0.3)


def plot_design(model: PlantModel, Kpf_opt: float, band: Sequence[float], path) -> Path:
    """Figs. 7-10 on one page: ``|E|`` and ``|F|`` for several Kpf, the trade-off, E and F at
    Kpf*."""
    w = np.logspace(1, 5, 2000)
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    ax = axes[0, 0]
    for k in KPF_FAMILY:
        ax.semilogx(w, _db(E_response(model, k, w)), label=f'Kpf = {k:g}')
    ax.set_title('Fig. 7  |E(jw)| = |(Jmn+Jgn) s wm / Tm*|')
    ax.set_ylabel('|E| (dB)')
    ax = axes[0, 1]
    for k in KPF_FAMILY[:-1]:
        ax.semilogx(w, _db(F_response(model, k, w)), label=f'Kpf = {k:g}')
    ax.axvline(model.omega_r, color='k', ls=':', lw=1)
    ax.set_title('Fig. 8  |F(jw)| = |wm / Ts|   (dotted: wr)')
    ax.set_ylabel('|F| (dB re 1 rad/s per N*m)')
    plot_tradeoff(axes[1, 0], model, Kpf_opt, band)
    ax = axes[1, 1]
    ax.semilogx(w, _db(E_response(model, Kpf_opt, w)), label='|E|, dB')
    ax.semilogx(w, _db(F_response(model, Kpf_opt, w) * model.J_1 * model.omega_r),
                label='|F| (Jm+Jg) wr, dB')
    ax.axvline(model.omega_r, color='k', ls=':', lw=1)
    ax.set_title(f'Fig. 10  E and F at Kpf* = {Kpf_opt:.3f}')
    ax.set_ylabel('|E|, |F| (Jm+Jg) wr (dB)')
    for ax in (axes[0, 0], axes[0, 1], axes[1, 1]):
        ax.set_xlabel('angular frequency w (rad/s)')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle('Choice of Kpf (ideal observer, Kl = 1)')
    fig.tight_layout()
    return _save(fig, path)


def plot_tradeoff_only(model: PlantModel, Kpf_opt: float, band: Sequence[float], path) -> Path:
    """Fig. 9 alone."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot_tradeoff(ax, model, Kpf_opt, band)
    return _save(fig, path)


def _response_axes(axs, name: str, traj: Trajectory, title: str, torque_limit: float,
                   marks: Sequence[Mapping] = ()) -> None:
    t_ms = traj['time'] * 1e3
    ax = axs[0]
    ax.plot(t_ms, traj['speed_reference'], 'k:', lw=1, label='w*')
    ax.plot(t_ms, traj['omega_motor'], lw=0.8, label='wm (motor)')
    ax.plot(t_ms, traj['omega_load'], lw=1.4, label='wl (load)')
    ax.set_ylabel('speed (rad/s)')
    ax.set_title(f'{name}: {title}', fontsize=10)
    ax.legend(fontsize=7, loc='best')
    ax = axs[1]
    ax.plot(t_ms, np.clip(traj['motor_torque_command'], -torque_limit, torque_limit), lw=0.8,
            label='Tm applied')
    ax.plot(t_ms, traj['gear_torque'], lw=0.8, label='Tg (mesh)')
    ax.plot(t_ms, traj['gear_torque_estimate'], lw=0.8, ls='--', label='Tg estimate')
    ax.set_ylabel('torque (N*m)')
    ax.legend(fontsize=7, loc='best')
    step = _load_step(traj)
    for a in axs:
        a.grid(True, alpha=0.3)
        if step is not None:      # the load disturbance's step, as the paper marks it
            a.axvline(step * 1e3, color='0.4', ls='-.', lw=0.8)
        for m in marks:       # parameter changes, e.g. a live Kpf retune
            a.axvline(m['time'] * 1e3, color='tab:red', ls='--', lw=1)
    for m in marks:
        axs[0].annotate(f'{m["name"]} = {m["new"]:.4g}' if isinstance(m['new'], float)
                        else f'{m["name"]} = {m["new"]}', (m['time'] * 1e3, 1.0),
                        xycoords=('data', 'axes fraction'), rotation=90, va='top', ha='right',
                        fontsize=7, color='tab:red',
                        bbox=dict(facecolor='white', edgecolor='none', alpha=0.8, pad=1))
    if step is not None:
        axs[1].annotate('load step', (step * 1e3, 0.02), xycoords=('data', 'axes fraction'),
                        xytext=(3, 0), textcoords='offset points', fontsize=7, color='0.3')
    axs[-1].set_xlabel('time (ms)')


def _load_step(traj: Trajectory) -> float | None:
    """When the load torque first steps (s), or None for a run without one."""
    load = traj['load_torque']
    if not len(load):
        return None
    moved = np.flatnonzero(load != load[0])
    return float(traj['time'][moved[0]]) if len(moved) else None


def plot_responses(runs: Mapping[str, Trajectory], titles: Mapping[str, str], path,
                   torque_limit: float = np.inf,
                   marks: Mapping[str, Sequence[Mapping]] | None = None) -> Path:
    """Paper-style step responses (speeds above, torques below), one column per run.

    ``marks[name]`` lists parameter changes (``time`` in s, ``name``, ``new``) to draw as lines.
    """
    n = len(runs)
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 6.0), squeeze=False, sharex=True)
    for j, (name, traj) in enumerate(runs.items()):
        _response_axes(axes[:, j], name, traj, titles.get(name, ''), torque_limit,
                       (marks or {}).get(name, ()))
    fig.tight_layout()
    return _save(fig, path)


def plot_identification(result, path) -> Path:
    """Measured against fitted frequency responses (wm/Tm, wl/Tm), and the backlash plateaus."""
    from ..core.identification import LOAD_RANGE
    from ..core.linear import model_response
    fit = result.fit
    rows = 2 if result.backlash else 1
    fig, axes = plt.subplots(rows, 2, figsize=(13, 4.6 * rows), squeeze=False)
    if fit is not None:
        for r in fit.responses:
            f = r.frequency_hz
            gm, gl = model_response(fit.model, f, r.period, fit.rigid, r.chain)
            used_load = np.abs(r.load) > LOAD_RANGE * np.max(np.abs(r.load))
            for col, (meas, model, what, used) in enumerate((
                    (r.motor, gm, 'wm/Tm', np.ones(len(f), bool)),
                    (r.load, gl, 'wl/Tm', used_load))):
                ax = axes[0, col]
                ax.semilogx(f[used], _db(meas[used]), '.', ms=2, alpha=0.5,
                            label=f'measured ({r.source})')
                if not np.all(used):
                    ax.semilogx(f[~used], _db(meas[~used]), '.', ms=2, color='0.75',
                                label='measured, not fitted (60 dB below the peak)')
                ax.semilogx(f, _db(model), lw=1.5, label='fitted '
                            + ('two-inertia' if fit.rigid else 'three-inertia') + ' model')
                ax.set_title(what)
                ax.set_ylabel('magnitude (dB re 1 rad/s per N*m)')
                ax.set_xlabel('frequency (Hz)')
                ax.grid(True, which='both', alpha=0.3)
                ax.legend(fontsize=8)
        m = fit.model
        for ax in axes[0]:
            for w, lab in ((m.omega_a, 'wa'), (m.omega_r, 'wr')):
                ax.axvline(w / (2 * np.pi), color='k', ls=':', lw=0.8)
                ax.annotate(lab, (w / (2 * np.pi), 0.95), xycoords=('data', 'axes fraction'),
                            fontsize=8)
    else:
        for ax in axes[0]:
            ax.text(0.5, 0.5, 'no chirp or PRBS run', ha='center', transform=ax.transAxes)
    if result.backlash:
        ax = axes[1, 0]
        for b in result.backlash:
            ax.plot(b.time, b.gap * 1e3, lw=0.8, label=f'thm - thl - Ts/Ks ({b.source})')
            for t0, t1, level in b.plateaus:
                ax.hlines(level * 1e3, t0, t1, color='k', lw=2)
        est = result.estimates['backlash']
        ax.set_title('backlash: gap coordinate and its plateaus; dtheta = '
                     + (f'{est.value * 1e3:.3f} +/- {est.std * 1e3:.2g} mrad' if est.determined
                        else 'not determined'))
        ax.set_xlabel('time (s)')
        ax.set_ylabel('gap coordinate (mrad)')
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        ax = axes[1, 1]
        ax.axis('off')
        lines = [f'{n:<9} ' + (f'{e.value:.5g} +/- {e.std:.2g} {e.unit}' if e.determined
                               else 'not determined')
                 for n, e in result.estimates.items()]
        ax.text(0.0, 1.0, '\n'.join(lines), va='top', family='monospace', fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def plot_sweep(table: dict, parameter: str, path, model: PlantModel | None = None,
               Kpf_opt: float | None = None) -> Path:
    """The measured trade-off of a sweep; for a Kpf sweep over the design's Z(Kpf) (Fig. 9)."""
    x = np.array(table['values'], dtype=float)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 8), sharex=True)
    series = (('backlash_vib_speed', 'backlash vibration: wm above 600 rad/s (rad/s rms)'),
              ('backlash_vib_torque', 'backlash vibration: Tm above 600 rad/s (N*m rms)'),
              ('shaft_vib', 'shaft vibration: wl around wr (rad/s rms)'))
    for key, label in series:
        y = np.array([np.nan if v is None else v for v in table[key]], dtype=float)
        top.plot(x, y, 'o-', label=label)
    top.set_yscale('log')
    top.set_title(f'measured on the bench: one recorded run per value of {parameter}')
    top.grid(True, which='both', alpha=0.3)
    top.legend(fontsize=8)
    if 'measured_index' in table:
        y = np.array([np.nan if v is None else v for v in table['measured_index']], dtype=float)
        bottom.plot(x, y, 'o-', color='tab:red',
                    label=f'measured index: backlash x shaft vibration, relative to {x[0]:g}')
        if np.any(np.isfinite(y)):
            best = x[int(np.nanargmin(y))]
            bottom.axvline(best, color='tab:red', ls=':', lw=1)
            bottom.annotate(f'measured best {best:g}', (best, 0.75),   # clear of the curves
                            xycoords=('data', 'axes fraction'), xytext=(-5, 0), ha='right',
                            textcoords='offset points', color='tab:red')
    if model is not None:
        ks = np.linspace(max(0.0, x.min()), min(0.99, x.max()), 300)
        Z = tradeoff(model, ks)[2]
        z0 = tradeoff(model, [x[0]])[2][0] if x[0] < 1.0 else Z[0]
        bottom.plot(ks, Z / z0, lw=2, label=f'design Z(Kpf) (eq. 14), relative to {x[0]:g}')
        if Kpf_opt is not None:
            for ax in (top, bottom):
                ax.axvline(Kpf_opt, color='k', ls='--', lw=1)
            bottom.annotate(f'Kpf* = {Kpf_opt:.3f}', (Kpf_opt, 0.9),
                            xycoords=('data', 'axes fraction'), xytext=(5, 0),
                            textcoords='offset points')
    if 'measured_index' in table or model is not None:
        bottom.set_yscale('log')
        bottom.set_title('the trade-off: measured index over the design\'s Z (Fig. 9)')
        bottom.legend(fontsize=8)
        bottom.grid(True, which='both', alpha=0.3)
    else:
        bottom.axis('off')
    top.set_ylabel('vibration (rms, units as labelled)')
    if 'measured_index' in table or model is not None:
        bottom.set_ylabel('index relative to the first value')
    bottom.set_xlabel(parameter)
    return _save(fig, path)


def plot_measured_E(results, path) -> Path:
    """Fig. 7 on the bench: ``|E|`` measured (dots) over the designed E (ideal observer dashed, the
    run's observer bandwidth solid) for each recorded Kpf."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, r in enumerate(sorted(results, key=lambda r: r['Kpf'])):
        color = f'C{i}'
        f = r['frequency_hz']
        ax.semilogx(f, _db(r['E']), '.', ms=3, color=color, alpha=0.35,
                    label=f'measured, Kpf = {r["Kpf"]:g}')
        ax.semilogx(f, _db(r['E_design_observer']), '-', lw=1.4, color='k' if i == 0 else
                    'tab:red', zorder=3, label=f'design, Kpf = {r["Kpf"]:g}')
        ax.semilogx(f, _db(r['E_design']), '--', lw=0.9, color='k' if i == 0 else 'tab:red',
                    zorder=3)
    if results:
        ax.axvspan(results[0]['frequency_hz'][0], results[0]['compare_from_hz'], color='0.92',
                   zorder=0, label='shaft band (not compared)')
    ax.axhline(0.0, color='k', lw=0.6)
    ax.set_xlabel('frequency (Hz)')
    ax.set_ylabel('|E| (dB)')
    ax.set_title('Fig. 7 on the bench: E = (Jmn + Jgn) s wm / Tm* (lines: design; dashed: ideal '
                 'observer)', fontsize=9)
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_whatif(curves: Mapping[str, tuple], path, title: str) -> Path:
    """A what-if against its recording: per output, both series over time (s) and their
    difference below. ``curves``: topic -> (t, recorded, whatif, unit)."""
    fig, axs = plt.subplots(2 * len(curves), 1, figsize=(9, 2.6 * 2 * len(curves)), sharex=True,
                            squeeze=False, gridspec_kw={'height_ratios': [2, 1] * len(curves)})
    for k, (topic, (t, rec, wif, unit)) in enumerate(curves.items()):
        top, bottom = axs[2 * k, 0], axs[2 * k + 1, 0]
        top.plot(t, rec, color='0.55', lw=1.6, label='recorded')
        top.plot(t, wif, color='tab:red', lw=0.8, label='what-if')
        top.set_ylabel(f'{topic} ({unit})', fontsize=8)
        top.legend(fontsize=8, loc='upper right')
        bottom.plot(t, wif - rec, color='tab:blue', lw=0.8)
        bottom.set_ylabel(f'what-if - recorded ({unit})', fontsize=8)
        for ax in (top, bottom):
            ax.grid(True, alpha=0.3)
    axs[-1, 0].set_xlabel('time from the first sample (s)')
    axs[0, 0].set_title(title, fontsize=9)
    return _save(fig, path)


def _margin_columns(table: dict, margin: float) -> dict:
    """The part of a study's table at one Kd margin (its columns, in Kpf order)."""
    cols = [j for j, m in enumerate(table['Kd_margin']) if m == margin]

    def pick(v):
        if isinstance(v, dict):
            return {k: pick(e) for k, e in v.items()}
        return [v[j] for j in cols]
    keys = ('values', 'backlash_vib_speed', 'shaft_vib', 'measured_index', 'unstable_fraction',
            'saturated_fraction', 'nominal_measured_index')
    return {**table, **{k: pick(table[k]) for k in keys}}


def plot_robust(table: dict, path, nominal_Kpf: float | None = None) -> Path:
    """The population's fan chart: per Kpf, median, 95th percentile and worst bench of each side of
    the trade-off and of the measured index, the robust and the nominal Kpf marked. A study over
    Kd margins draws the robust margin's fan and the others' p95 index beside it."""
    others = {}
    if 'Kd_margin' in table:
        margins = list(dict.fromkeys(table['Kd_margin']))
        chosen = table.get('robust_Kd_margin')
        chosen = margins[0] if chosen is None else chosen
        others = {m: _margin_columns(table, m) for m in margins if m != chosen}
        table = {**_margin_columns(table, chosen), 'margin_label': f' at Kd margin {chosen:g}'}
    x = np.array(table['values'], dtype=float)
    keys = (('backlash_vib_speed', 'backlash vibration: wm above 600 rad/s (rad/s rms)'),
            ('shaft_vib', 'shaft vibration: wl around wr (rad/s rms)'),
            ('measured_index', 'measured index: backlash x shaft, relative to the nominal bench'))
    fig, axs = plt.subplots(len(keys) + 1, 1, figsize=(9, 11), sharex=True,
                            gridspec_kw={'height_ratios': [3] * len(keys) + [1]})

    def arr(v):
        return np.array([np.nan if e is None else e for e in v], dtype=float)

    for ax, (key, label) in zip(axs, keys):
        q = table[key]
        med, p95, worst = arr(q['median']), arr(q['p95']), arr(q['worst'])
        ax.fill_between(x, med, worst, color='tab:blue', alpha=0.15, label='median .. worst')
        ax.fill_between(x, med, p95, color='tab:blue', alpha=0.35, label='median .. p95')
        ax.plot(x, med, 'o-', color='tab:blue', ms=3, label='median')
        if key == 'measured_index':
            ax.plot(x, arr(table['nominal_measured_index']), 'k.--', lw=1, label='nominal bench')
            for m, part in others.items():
                ax.plot(x, arr(part['measured_index']['p95']), lw=1, alpha=0.7,
                        label=f'p95 at Kd margin {m:g}')
            if others:
                ax.legend(fontsize=7, loc='lower left')
        ax.set_yscale('log')
        ax.set_title(label, fontsize=9)
        ax.set_ylabel('rad/s rms' if key != 'measured_index' else 'index (relative)', fontsize=8)
        ax.grid(True, which='both', alpha=0.3)
    for ax in axs:
        if table.get('robust_Kpf') is not None:
            ax.axvline(table['robust_Kpf'], color='tab:red', lw=1.5)
        if nominal_Kpf is not None:
            ax.axvline(nominal_Kpf, color='k', ls='--', lw=1)
    axs[0].legend(fontsize=8)
    if table.get('robust_Kpf') is not None:
        right = table['robust_Kpf'] > 0.5 * (x[0] + x[-1])      # the label inside the axes
        axs[2].annotate(f'robust Kpf = {table["robust_Kpf"]:g} (best p95)',
                        (table['robust_Kpf'], 0.9), xycoords=('data', 'axes fraction'),
                        xytext=(-5 if right else 5, 0), textcoords='offset points',
                        ha='right' if right else 'left', color='tab:red')
    if nominal_Kpf is not None:
        axs[2].annotate(f'nominal Kpf* = {nominal_Kpf:.3f} (Z)', (nominal_Kpf, 0.8),
                        xycoords=('data', 'axes fraction'),
                        xytext=(-5 if nominal_Kpf > 0.5 * (x[0] + x[-1]) else 5, 0),
                        ha='right' if nominal_Kpf > 0.5 * (x[0] + x[-1]) else 'left',
                        textcoords='offset points')
    share = axs[-1]
    share.plot(x, 100 * np.array(table['unstable_fraction']), 'o-', color='tab:red', ms=3,
               label='unstable (diverged)')
    share.plot(x, 100 * np.array(table['saturated_fraction']), 's-', color='tab:orange', ms=3,
               label='saturated')
    share.set_ylabel('% of benches')
    share.set_xlabel('compensation gain Kpf')
    share.legend(fontsize=8)
    share.grid(True, alpha=0.3)
    fig.suptitle(f'{table["benches"]} benches: the measured trade-off over the population'
                 + table.get('margin_label', ''))
    return _save(fig, path)
