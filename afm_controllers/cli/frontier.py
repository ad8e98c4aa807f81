"""``afm-scan-frontier``: the image each scheme leaves, against line rate (``make frontier``).

Scans the default grating of ``config/scan.yaml`` offline at each ``--rates`` line rate
with each scheme of :data:`SCHEMES`: PI and the linear filter; H-infinity and the model
inverse; the same with the fast axis's iterative learning control
(:mod:`afm_controllers.scan.feedforward`), model-based and gain-only; the last with the
z loop closed in contact mode; and that with the z loop's line-to-line feedforward
(:mod:`afm_controllers.scan.z_feedforward`).  Every figure is measured on the truth
over the lines after the first ``--settle`` (the learning's transient, and the same
lines for the schemes that do not learn,
:func:`afm_controllers.scan.engine.settled_metrics`): the x features' error (95th
percentile), the trace-retrace offset, the true x position error's RMS and maximum,
and, with the z loop, the step height's error and the longest parachuting; and whether
a learning law was kept or withdrawn when it diverged on the stage.  A learning law
refused at a rate (its verdict calls it divergent, or the line is no whole number of
control steps) is a refusal in the table, with the reason, not a point; any other
error (a file, a line too short for its pixels) is the input's.

Writes ``DIR/frontier.png`` (the figures against line rate), ``DIR/frontier_images.png``
(each scheme's trace image and ``X error`` channel at ``--image-rate``) and
``DIR/frontier.md`` (the table).  Exit 0; 2 on bad input, with one line.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from typing import Any, Dict, List, Optional, Tuple

from afm_controllers.cli._figures import figure
from afm_controllers.errors import ControllerError, ScanError
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

__all__ = ['main', 'SCHEMES', 'COLUMNS']

_ILC_MODEL = {'feedforward.type': 'ilc', 'feedforward.learning': 'model'}
_ILC_GAIN = {'feedforward.type': 'ilc', 'feedforward.learning': 'gain'}
_Z_LOOP = dict(_ILC_MODEL, **{'scan.z_loop': True, 'scan.mode': 'contact'})

#: (label, controller, filter, scanner overrides) of each scheme.
SCHEMES: Tuple[Tuple[str, str, str, Dict[str, Any]], ...] = (
    ('PI, linear filter', 'pi', 'linear', {}),
    ('H-infinity, model inverse', 'hinf', 'model', {}),
    ('H-infinity, model inverse, ILC (model)', 'hinf', 'model', _ILC_MODEL),
    ('H-infinity, model inverse, ILC (gain)', 'hinf', 'model', _ILC_GAIN),
    ('the last with the z loop (contact)', 'hinf', 'model', _Z_LOOP),
    ('the last, z learning line to line', 'hinf', 'model', dict(_Z_LOOP, **{
        'feedforward.z': 'line'})),
)
#: (metric, heading) of the table and the figure's panels; lateral ones over settled lines.
COLUMNS = (('x_feature_error_p95_m', 'x features, error (95th pct)'),
           ('trace_retrace_offset_m', 'trace-retrace'),
           ('x_position_error_rms_m', 'x error RMS'),
           ('x_position_error_max_m', 'x error max'),
           ('step_height_error_pct', 'step height error'),
           ('parachuting_max_m', 'parachuting, longest'))

Cell = Dict[str, Any]


def _fmt(key: str, value: Any) -> str:
    return figure(key, value, pct_digits=1)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='afm-scan-frontier',
                                     description=__doc__.split('\n')[0])
    parser.add_argument('--params', default='package://afm_stage/config/scan.yaml',
                        help='scan parameter file')
    parser.add_argument('--output', required=True, help='folder for the figures and table')
    parser.add_argument('--rates', type=float, nargs='+',
                        default=[1.0, 2.0, 5.0, 10.0, 20.0, 50.0], help='line rates, lines/s')
    parser.add_argument('--lines', type=int, default=128, help='lines of each scan')
    parser.add_argument('--pixels', type=int, default=64, help='pixels per line')
    parser.add_argument('--settle', type=int, default=8,
                        help='first lines the figures leave out (the learning\'s transient)')
    parser.add_argument('--image-rate', type=float, default=20.0,
                        help='the line rate of the side-by-side images, one of --rates')
    parser.add_argument('--force', action='store_true', help='overwrite the figures and table')
    add_progress_options(parser)
    return parser


def _check(args: argparse.Namespace) -> None:
    if any(not (math.isfinite(v) and v > 0) for v in args.rates):
        raise ScanError(f'--rates must be positive numbers (lines/s), got {args.rates}')
    if args.image_rate not in args.rates:
        raise ScanError(f'--image-rate {args.image_rate:g} must be one of --rates '
                        f'{", ".join(f"{r:g}" for r in args.rates)}')
    if args.pixels < 2:
        raise ScanError(f'--pixels must be at least 2, got {args.pixels}')
    if args.settle < 0 or args.lines <= args.settle:
        raise ScanError(f'--lines ({args.lines}) must exceed --settle ({args.settle}), which '
                        'must be >= 0: the figures are measured on the lines after it')


def _overrides(scheme: int, rate: float, args: argparse.Namespace) -> Dict[str, Any]:
    return dict(SCHEMES[scheme][3], **{'scan.line_rate': rate, 'scan.lines': args.lines,
                                       'scan.pixels': args.pixels,
                                       'feedforward.settle_lines': args.settle})


def _learns(scheme: int) -> bool:
    extra = SCHEMES[scheme][3]
    return extra.get('feedforward.type', 'none') != 'none' or \
        extra.get('feedforward.z', 'none') != 'none'


def _scan(params: str, scheme: int, rate: float, args: argparse.Namespace) -> Cell:
    """Run one scheme at one rate; its figures, or its refusal (``refused``: the reason).

    Only a learning scheme is refused (its law's verdict, built with the loop); any other
    error is the input's and propagates.
    """
    from afm_controllers.scan.engine import run_scan, settled_metrics
    from afm_controllers.scan.schema import load_scan
    _, controller, filt, _ = SCHEMES[scheme]
    setup = load_scan(params, overrides=_overrides(scheme, rate, args), controller=controller,
                      filter_kind=filt)
    start = time.perf_counter()
    try:
        run = run_scan(setup, workers=2)
    except ScanError as err:
        if _learns(scheme) and 'feedforward' in str(err):
            return {'refused': str(err)}
        raise
    wall = time.perf_counter() - start
    cell: Cell = dict(settled_metrics(run, setup, args.settle), wall_s=wall, run=run)
    cell.setdefault('step_reason', 'no z loop')
    said = []
    for what, line in (('x', run.learning_withdrawn_line), ('z', run.z_learning_withdrawn_line)):
        if line >= 0:
            said.append(f'{what} withdrawn after line {line}')
    cell['learning'] = '-' if not _learns(scheme) else (', '.join(said) or 'kept')
    return cell


#: Where each column's reason lives when its figure is NaN.
_REASONS = {'x_feature_error_p95_m': 'x_features_reason',
            'trace_retrace_offset_m': 'trace_retrace_reason',
            'step_height_error_pct': 'step_reason', 'parachuting_max_m': 'step_reason'}


def _unmeasured(cell: Cell) -> List[str]:
    """Return "figure: why" for each of a cell's figures that could not be measured."""
    out = []
    for key, heading in COLUMNS:
        value = cell.get(key, math.nan)
        if not math.isfinite(value):
            why = cell.get(_REASONS.get(key, 'reason')) or cell.get('reason') or 'not measured'
            if why != 'no z loop':
                out.append(f'{heading}: {why}')
    return out


def main(argv: Optional[List[str]] = None) -> int:
    """Run the scans and write the figures and table; exit 0, or 2 on bad input."""
    args = _parser().parse_args(argv)
    from afm_stage_sim.io.paths import resolve_path
    paths = [os.path.join(args.output, name)
             for name in ('frontier.png', 'frontier_images.png', 'frontier.md')]
    results: Dict[Tuple[int, float], Cell] = {}
    try:
        _check(args)
        args.rates = sorted(args.rates)
        for path in paths:
            if os.path.exists(path) and not args.force:
                raise ScanError(f'{path} exists; refusing to overwrite it (use --force)')
        params = resolve_path(args.params)
        # Every scheme must load at every rate: what one refuses then is the user's input.
        from afm_controllers.scan.schema import load_scan
        for i, (_, controller, filt, _) in enumerate(SCHEMES):
            for rate in args.rates:
                load_scan(params, overrides=_overrides(i, rate, args), controller=controller,
                          filter_kind=filt)
        jobs = [(i, rate) for i in range(len(SCHEMES)) for rate in args.rates]
        with progress(len(jobs), 'afm-scan-frontier', enabled=progress_enabled(args),
                      unit='scan') as bar:
            for i, rate in jobs:
                results[(i, rate)] = _scan(params, i, rate, args)
                bar.update(1)
        os.makedirs(args.output, exist_ok=True)
    except (ScanError, ControllerError, AfmStageError, OSError) as err:
        print(f'afm-scan-frontier: error: {err}', file=sys.stderr)
        return 2
    _figure(paths[0], results, args)
    _images(paths[1], results, args)
    _table(paths[2], results, args)
    refused = sum('refused' in c for c in results.values())
    print(f'afm-scan-frontier: {len(results)} scans ({refused} refused); wrote '
          f'{", ".join(paths)}')
    return 0


def _figure(path: str, results: Dict[Tuple[int, float], Cell],
            args: argparse.Namespace) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.4), dpi=80)
    for ax, (key, title) in zip(axes.ravel(), COLUMNS):
        floor = 0.01 if key.endswith('_pct') else 1e-10
        for i, (label, *_) in enumerate(SCHEMES):
            # Each scheme its own colour in every panel; a figure below the floor (a
            # trace-retrace of 0.0 nm) drawn on it, not dropped from a log axis.
            points = [(rate, max(abs(results[(i, rate)][key]), floor)) for rate in args.rates
                      if math.isfinite(results[(i, rate)].get(key, math.nan))]
            if points:
                ax.plot(*zip(*points), 'o-', color=f'C{i}', label=label)
        if key.endswith('_pct'):
            ax.set_ylabel('|error| (%)')
            ax.axhline(3.0, color='0.6', ls=':', lw=1)
        else:
            ax.set_ylabel('|value| (m)')
        ax.set_xscale('log')
        ax.set_yscale('log')
        ax.set_xlabel('line rate (lines/s)')
        ax.set_title(f'{title}, lines {args.settle + 1}-{args.lines} (floor {floor:g})',
                     fontsize=10)
        ax.grid(True, which='both', alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _images(path: str, results: Dict[Tuple[int, float], Cell],
            args: argparse.Namespace) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    cols = len(SCHEMES)
    fig, axes = plt.subplots(2, cols, figsize=(4.2 * cols, 8.0), dpi=80, squeeze=False)
    for i, (label, *_) in enumerate(SCHEMES):
        cell = results[(i, args.image_rate)]
        for row in range(2):
            ax = axes[row][i]
            if 'refused' in cell:
                ax.text(0.5, 0.5, 'refused:\n' + cell['refused'][:160], wrap=True,
                        ha='center', va='center', fontsize=7, transform=ax.transAxes)
                ax.set_axis_off()
                continue
            im = cell['run'].images
            width, length = im.size
            values, cmap, span, what = (
                (im.height_trace, 'afmhot', (-10, 110), 'height (trace)') if row == 0 else
                (im.x_error_trace, 'coolwarm', (-500, 500), 'X error (trace)'))
            shown = ax.imshow(values * 1e9, extent=(0, width * 1e6, length * 1e6, 0),
                              cmap=cmap, interpolation='nearest', vmin=span[0], vmax=span[1])
            ax.set_title(f'{label}\n{args.image_rate:g} lines/s: {what}', fontsize=9)
            ax.set_xlabel('x (um)')
            ax.set_ylabel('y (um)')
            fig.colorbar(shown, ax=ax, fraction=0.046, pad=0.04, label='nm')
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _table(path: str, results: Dict[Tuple[int, float], Cell],
           args: argparse.Namespace) -> None:
    lines = [f'The default grating (3 um pitch, 100 nm steps), 20 x 20 um, {args.pixels} px x '
             f'{args.lines} lines; every figure over lines {args.settle + 1}-{args.lines}, '
             'measured on the truth; `afm-scan-frontier` (`make frontier`).', '',
             '| scheme | lines/s | ' + ' | '.join(t for _, t in COLUMNS) + ' | learning | wall |',
             '|---|---|' + '---|' * (len(COLUMNS) + 2)]
    notes = []
    for (i, rate), cell in sorted(results.items()):
        where = f'{SCHEMES[i][0]} at {rate:g} lines/s'
        if 'refused' in cell:
            notes.append(f'- {where}: refused: {cell["refused"]}')
            cells = ' | '.join(['refused'] * (len(COLUMNS) + 1) + ['-'])
        else:
            notes += [f'- {where}: {why}' for why in _unmeasured(cell)]
            cells = ' | '.join([_fmt(k, cell.get(k)) for k, _ in COLUMNS] +
                               [cell['learning'], _fmt('wall_s', cell['wall_s'])])
        lines.append(f'| {SCHEMES[i][0]} | {rate:g} | {cells} |')
    lines += ['', 'A "-" is a figure not measured: the z figures of a scheme without the z '
              'loop, and those below, each with the reason.  Learning "withdrawn": it diverged '
              'on the stage (its sensor error grew; `feedforward.divergence_ratio`) and the '
              'lines after it were scanned without feedforward.']
    if notes:
        lines += ['', 'Not measured, or refused:', ''] + notes
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write('\n'.join(lines) + '\n')


if __name__ == '__main__':
    sys.exit(main())
