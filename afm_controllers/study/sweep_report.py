"""``report.md`` and plots of a sweep's rows.

One plot per grid parameter (RMS and max error against its values; other grid
parameters as separate lines, draws as their median with the 5-95% band), one
per drawn parameter (the errors against the drawn values), and for Monte Carlo
draws the histogram of the max error with its quantiles.
"""

from __future__ import annotations

import math
import os
from typing import Any, Dict, List, Sequence

import numpy as np

from afm_controllers.study.sweep import Study, quantiles

__all__ = ['write_report']

#: How the report names each headline column (all lengths in um).
_LABELS = {'rms_error_m': 'RMS error (um)', 'max_error_m': 'max error (um)',
           'saturated_s': 'saturated (s)', 'x_position_error_rms_m': 'x position error RMS (um)',
           'x_feature_error_max_m': 'x features, max error (um)',
           'x_feature_error_p95_m': 'x features, 95th percentile error (um)',
           'trace_retrace_offset_m': 'trace-retrace offset (um)',
           'parachuting_max_m': 'parachuting, longest (um)',
           'edge_width_down_m': 'edge width down, 10-90% (um)',
           'step_height_error_m': 'step height error (um)'}


def _um(value: float) -> str:
    return 'n/a' if not math.isfinite(value) else f'{value * 1e6:.3f}'


def _plot_parameter(path: str, study: Study, rows: List[Dict[str, Any]], name: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    values = next(v for n, v in study.grid if n == name)
    others = [n for n, _ in study.grid if n != name]
    groups: Dict[tuple, List[Dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[n] for n in others), []).append(row)
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    x = np.asarray(values, dtype=float) if numeric else np.arange(len(values))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharex=True)
    pair = study.headline[:2]
    for label, group in sorted(groups.items(), key=lambda item: repr(item[0])):
        for ax, metric in zip(axes, pair):
            stats = []
            for value in values:
                got = [r[metric] for r in group if r[name] == value]
                stats.append(quantiles(got) if got else [math.nan] * 3)
            low, mid, high = (np.asarray(s) * 1e6 for s in zip(*stats))
            text = ', '.join(f'{n} = {v}' for n, v in zip(others, label)) or None
            line, = ax.plot(x, mid, 'o-', label=text)
            if study.draws:
                ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2)
    for ax, metric in zip(axes, (_LABELS[m] for m in pair)):
        ax.set_xlabel(name)
        ax.set_ylabel(metric)
        ax.grid(True, alpha=0.3)
        if not numeric:
            ax.set_xticks(x, [str(v) for v in values])
    if others:
        axes[1].legend(fontsize=7)
    title = f'after {study.after:g} s' if study.kind == 'loop' else 'virtual scans'
    if study.draws:
        title += f'; median and 5-95% of {study.n_draws} draws'
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_drawn(path: str, study: Study, rows: List[Dict[str, Any]], name: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharex=True)
    x = np.asarray([r[name] for r in rows], dtype=float)
    for ax, metric in zip(axes, study.headline[:2]):
        label = _LABELS[metric]
        ax.plot(x, np.asarray([r[metric] for r in rows]) * 1e6, '.', alpha=0.6)
        ax.set_xlabel(f'{name} (drawn)')
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_histogram(path: str, study: Study, rows: List[Dict[str, Any]]) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    metric = study.headline[1]
    worst = np.asarray([r[metric] for r in rows if math.isfinite(r[metric])])
    fig, ax = plt.subplots(figsize=(6, 3.8))
    ax.hist(worst * 1e6, bins=max(5, min(40, worst.size // 3 or 1)))
    for q, value in zip((0.05, 0.5, 0.95), quantiles(list(worst))):
        ax.axvline(value * 1e6, color='k', ls='--', lw=0.8)
        ax.text(value * 1e6, ax.get_ylim()[1] * 0.95, f' {q:.0%}', fontsize=8)
    ax.set_xlabel(_LABELS[metric] if study.kind == 'scan' else
                  'max error after the transient (um)')
    ax.set_ylabel('runs')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(folder: str, study: Study, rows: Sequence[Dict[str, Any]], total: int,
                 command: str) -> str:
    """Write ``folder/report.md`` and ``folder/plots/*.png``; return the report's path."""
    rows = list(rows)
    ok = [r for r in rows if not r['error']]
    failed = [r for r in rows if r['error']]
    plots = os.path.join(folder, 'plots')
    os.makedirs(plots, exist_ok=True)
    first, second, third = study.headline
    what = (f'Errors are of the true displacement after {study.after:g} s of '
            f'{study.duration:g} s.' if study.kind == 'loop' else
            'Figures are measured on each scan\'s image (afm-scan\'s metrics.json).')
    lines = ['# Sweep report', '', f'`{command}`', '',
             f'{len(rows)} of {total} runs have rows: {len(ok)} succeeded, {len(failed)} failed. '
             + what, '']
    varied = study.varied
    if ok:
        best = min(ok, key=lambda r: r[second])
        lines += [f'| | {_LABELS[first]} | {_LABELS[second]} | {_LABELS[third]} |',
                  '|---|---|---|---|']
        for label, metric in (('5%', 0), ('median', 1), ('95%', 2)):
            a, b, c = (quantiles([r[m] for r in ok])[metric] for m in study.headline)
            tail = f'{c:.4g}' if third == 'saturated_s' else _um(c)
            lines.append(f'| {label} | {_um(a)} | {_um(b)} | {tail} |')
        where = ', '.join(f'{n} = {best[n]!r}' for n in varied) or 'the base file'
        lines += ['', f'Smallest {_LABELS[second].rsplit(" (", 1)[0]}: {where} '
                  f'({_um(best[second])} um; {_LABELS[first].rsplit(" (", 1)[0]} '
                  f'{_um(best[first])} um).', '']
    for name, _ in study.grid:
        if not ok:
            break
        file = f'error_vs_{name.replace(".", "_")}.png'
        _plot_parameter(os.path.join(plots, file), study, ok, name)
        lines += [f'![error against {name}](plots/{file})', '']
    for dist in study.draws if ok else []:
        file = f'error_vs_{dist.name.replace(".", "_")}.png'
        _plot_drawn(os.path.join(plots, file), study, ok, dist.name)
        lines += [f'![error against the drawn {dist.name}](plots/{file})', '']
    if study.draws and ok:
        _plot_histogram(os.path.join(plots, 'max_error_histogram.png'), study, ok)
        q = quantiles([r[second] for r in ok], (0.05, 0.25, 0.5, 0.75, 0.95))
        named = _LABELS[second].rsplit(' (', 1)[0].capitalize()
        lines += [f'{named} over {len(ok)} runs ({study.n_draws} draws of '
                  f'{", ".join(d.name + " ~ " + d.kind + str(d.args) for d in study.draws)}, '
                  f'seed {study.seed}): 5/25/50/75/95% = '
                  + ' / '.join(_um(v) for v in q) + ' um.', '',
                  '![max error histogram](plots/max_error_histogram.png)', '']
    if failed:
        lines += ['## Failed runs', '']
        lines += [f'- {", ".join(f"{n} = {r[n]!r}" for n in varied) or "base"}: {r["error"]}'
                  for r in failed[:50]]
        if len(failed) > 50:
            lines.append(f'- ... and {len(failed) - 50} more (results.csv)')
        lines.append('')
    path = os.path.join(folder, 'report.md')
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write('\n'.join(lines))
    return path
