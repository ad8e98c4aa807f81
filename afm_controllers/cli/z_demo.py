"""``afm-z-demo``: contact and tapping mode side by side, and tapping's speed limit.

``make z-demo`` runs it into ``docs/scan``.

Scans the default grating of ``config/scan.yaml`` offline with the z loop closed, in
contact mode and in tapping mode, at each ``--rates`` line rate, and writes
``DIR/z_demo.png`` (the height trace and the error image of each, side by side) and
``DIR/z_demo.md`` (their z figures).  With ``--q`` it also scans tapping mode at each of
``--study-rates`` for each lever quality ``Q`` and reports, per ``Q``, the line rate at
which the step height's error first reaches ``--limit`` percent (interpolated in log
rate between the rates scanned; ``beyond`` when it never does over them; an image whose
lines no longer step as the sample's counts as reached), the table in ``z_demo.md`` too.
A sample without steps has no step height to study: refused.  Exit 0; 2 on bad input,
with one line.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from afm_controllers.cli._figures import figure
from afm_controllers.errors import ControllerError, ScanError
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

__all__ = ['main', 'MODES', 'rate_at_limit']

#: (label, scanner overrides) of each row of the figure.
MODES: Tuple[Tuple[str, Dict[str, Any]], ...] = (
    ('contact', {'scan.z_loop': True, 'scan.mode': 'contact'}),
    ('tapping', {'scan.z_loop': True, 'scan.mode': 'tapping'}),
)
_COLUMNS = (('step_height_error_pct', 'step height error'),
            ('edge_width_up_m', 'edge up (10-90%)'),
            ('edge_width_down_m', 'edge down (10-90%)'),
            ('parachuting_max_m', 'parachuting, longest'),
            ('free_pixel_fraction', 'pixels free'),
            ('pinned_pixel_fraction', 'pixels pinned'))


def rate_at_limit(rates: Sequence[float], errors: Sequence[float],
                  limit: float) -> Optional[float]:
    """Return the line rate at which ``|error|`` first reaches ``limit`` (%), or None.

    Interpolated in ``log(rate)`` between the last rate below the limit and the first at or
    above it; an unmeasured error (NaN: no step left in the image) counts as reached.
    ``rates`` ascending.  None when no rate reaches it; the first rate when it already does.

    Examples
    --------
    >>> round(rate_at_limit([1.0, 4.0], [2.0, 18.0], 10.0), 3)     # halfway in log rate
    2.0
    >>> rate_at_limit([1.0, 2.0], [1.0, 3.0], 10.0) is None
    True
    """
    previous: Optional[Tuple[float, float]] = None
    for rate, error in zip(rates, errors):
        size = abs(error) if math.isfinite(error) else math.inf
        if size >= limit:
            if previous is None:
                return float(rate)
            r0, e0 = previous
            if not math.isfinite(size):
                return float(rate)
            share = (limit - e0) / (size - e0)
            return float(math.exp(math.log(r0) + share * (math.log(rate) - math.log(r0))))
        previous = (float(rate), size)
    return None


def _scan(params: str, overrides: Dict[str, Any]) -> Tuple[Any, Dict[str, Any]]:
    from afm_controllers.scan.engine import run_scan, scan_metrics
    from afm_controllers.scan.schema import load_scan
    setup = load_scan(params, overrides=overrides)
    run = run_scan(setup, workers=2)
    metrics = scan_metrics(run, setup)
    lever = getattr(setup.cantilever(), 'lever', None)
    metrics['lever_tau_s'] = lever.time_constant if lever is not None else math.nan
    return run, metrics


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='afm-z-demo', description=__doc__.split('\n')[0])
    parser.add_argument('--params', default='package://afm_stage/config/scan.yaml',
                        help='scan parameter file')
    parser.add_argument('--output', required=True, help='folder for the figure and table')
    parser.add_argument('--rates', type=float, nargs='+', default=[1.0, 2.0, 5.0],
                        help='line rates of the figure, lines/s')
    parser.add_argument('--lines', type=int, default=64, help='lines of each scan')
    parser.add_argument('--pixels', type=int, default=128, help='pixels per line')
    parser.add_argument('--q', type=float, nargs='*', default=[],
                        help='lever qualities Q of the speed study (e.g. 100 400 1000)')
    parser.add_argument('--study-rates', type=float, nargs='+',
                        default=[1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 7.0, 10.0],
                        help='line rates of the speed study, ascending, lines/s')
    parser.add_argument('--study-lines', type=int, default=8, help='lines of each study scan')
    parser.add_argument('--limit', type=float, default=10.0,
                        help='the step height error the study finds the line rate of, %%')
    parser.add_argument('--force', action='store_true', help='overwrite the figure and table')
    add_progress_options(parser)
    return parser


def _check(args: argparse.Namespace) -> None:
    for name in ('rates', 'study_rates', 'q'):
        values = getattr(args, name)
        if any(not (math.isfinite(v) and v > 0) for v in values):
            raise ScanError(f'--{name.replace("_", "-")} must be positive numbers, got '
                            f'{values}')
    if list(args.study_rates) != sorted(args.study_rates):
        raise ScanError(f'--study-rates must ascend, got {args.study_rates}')
    if not (math.isfinite(args.limit) and args.limit > 0):
        raise ScanError(f'--limit must be a positive percentage, got {args.limit}')
    for name in ('lines', 'pixels', 'study_lines'):
        if getattr(args, name) < 2:
            raise ScanError(f'--{name.replace("_", "-")} must be at least 2')


def main(argv: Optional[List[str]] = None) -> int:
    """Run the scans and write the figure and table; exit 0, or 2 on bad input."""
    args = _parser().parse_args(argv)
    from afm_stage_sim.io.paths import resolve_path
    figure = os.path.join(args.output, 'z_demo.png')
    table = os.path.join(args.output, 'z_demo.md')
    results: Dict[Tuple[int, float], Tuple[Any, Dict[str, Any]]] = {}
    study: Dict[float, List[float]] = {}
    taus: Dict[float, float] = {}
    try:
        _check(args)
        for path in (figure, table):
            if os.path.exists(path) and not args.force:
                raise ScanError(f'{path} exists; refusing to overwrite it (use --force)')
        params = resolve_path(args.params)
        jobs = len(MODES) * len(args.rates) + len(args.q) * len(args.study_rates)
        with progress(jobs, 'afm-z-demo', enabled=progress_enabled(args), unit='scan') as bar:
            for i, (_, mode) in enumerate(MODES):
                for rate in args.rates:
                    results[(i, rate)] = _scan(params, dict(
                        mode, **{'scan.line_rate': rate, 'scan.lines': args.lines,
                                 'scan.pixels': args.pixels}))
                    bar.update(1)
            for q in args.q:
                study[q] = []
                for rate in args.study_rates:
                    _, m = _scan(params, dict(MODES[1][1], **{
                        'scan.line_rate': rate, 'scan.lines': args.study_lines,
                        'scan.pixels': args.pixels, 'tapping.quality': q}))
                    if m['step_reason'].startswith('the sample has no'):
                        # Not the loop's failing: nothing to measure it by.
                        raise ScanError(f'the speed study measures step heights, and '
                                        f'{m["step_reason"]}: scan a grating or a step')
                    study[q].append(float(m['step_height_error_pct']))
                    taus[q] = float(m['lever_tau_s'])
                    bar.update(1)
        os.makedirs(args.output, exist_ok=True)
    except (ScanError, ControllerError, AfmStageError, OSError) as err:
        print(f'afm-z-demo: error: {err}', file=sys.stderr)
        return 2
    _figure(figure, results, args.rates)
    _table(table, results, study, taus, args)
    print(f'afm-z-demo: {len(results) + sum(map(len, study.values()))} scans; wrote {figure} '
          f'and {table}')
    return 0


def _figure(path: str, results: Dict[Tuple[int, float], Tuple[Any, Dict[str, Any]]],
            rates: List[float]) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    cols = len(rates)
    # Per mode: its height trace, then its error image (deflection or amplitude).
    fig, axes = plt.subplots(2 * len(MODES), cols, figsize=(4.6 * cols, 4.1 * 2 * len(MODES)),
                             dpi=80, squeeze=False)
    for (i, rate), (run, m) in sorted(results.items()):
        im = run.images
        width, length = im.size
        extent = (0, width * 1e6, length * 1e6, 0)
        error = im.amplitude_trace if im.tapping else im.deflection_trace
        # Each height from its own lower plateau (its absolute level is the tube's creep).
        height = im.height_trace - np.nanpercentile(im.height_trace, 5.0)
        for row, values, cmap, span, what in (
                (2 * i, height, 'afmhot', (-10, 110), 'height, from its lower plateau'),
                (2 * i + 1, error, 'coolwarm', (-20, 20),
                 'amplitude error' if im.tapping else 'deflection error')):
            ax = axes[row][rates.index(rate)]
            shown = ax.imshow(values * 1e9, extent=extent, cmap=cmap, interpolation='nearest',
                              vmin=span[0], vmax=span[1])
            ax.set_title(f'{MODES[i][0]}, {rate:g} lines/s: {what}\nstep '
                         f'{figure("_pct", m["step_height_error_pct"])}, free '
                         f'{figure("_fraction", m["free_pixel_fraction"])}', fontsize=9)
            ax.set_xlabel('x (um)')
            ax.set_ylabel('y (um)')
            fig.colorbar(shown, ax=ax, fraction=0.046, pad=0.04, label='nm')
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _table(path: str, results: Dict[Tuple[int, float], Tuple[Any, Dict[str, Any]]],
           study: Dict[float, List[float]], taus: Dict[float, float],
           args: argparse.Namespace) -> None:
    lines = [f'The default grating (3 um pitch, 100 nm steps), 20 x 20 um, {args.pixels} px x '
             f'{args.lines} lines, z loop closed; `afm-z-demo` (`make z-demo`).', '',
             '| mode | lines/s | ' + ' | '.join(t for _, t in _COLUMNS) + ' |',
             '|---|---|' + '---|' * len(_COLUMNS)]
    for (i, rate), (_, m) in sorted(results.items()):
        cells = ' | '.join(figure(k, m.get(k)) for k, _ in _COLUMNS)
        lines.append(f'| {MODES[i][0]} | {rate:g} | {cells} |')
    if study:
        lines += ['', f'Tapping mode\'s speed limit: the line rate at which the step height\'s '
                  f'error reaches {args.limit:g} % ({args.study_lines} lines each, rates '
                  f'{", ".join(f"{r:g}" for r in args.study_rates)} lines/s).', '',
                  '| Q | tau = 2Q/omega_0 | line rate at the limit | step height error at '
                  'each rate |', '|---|---|---|---|']
        for q, errors in study.items():
            reached = rate_at_limit(args.study_rates, errors, args.limit)
            tau = taus[q]
            first = args.study_rates[0]
            if reached is None:
                at = f'beyond {args.study_rates[-1]:g} lines/s'
            elif reached == first:
                at = f'at or below {first:g} lines/s'     # already at the first rate
            else:
                at = f'{reached:.2f} lines/s'
            each = ', '.join(figure('_pct', e) for e in errors)
            lines.append(f'| {q:g} | {tau * 1e3:.3g} ms | {at} | {each} |')
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write('\n'.join(lines) + '\n')


if __name__ == '__main__':
    sys.exit(main())
