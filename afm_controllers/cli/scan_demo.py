"""``afm-scan-demo``: what each controller and filter leaves in the image (``make scan-demo``).

Scans the default grating of ``config/scan.yaml`` offline with the open-loop scanner
(no feedback) through its calibrated linear drive (an uncompensated scanner) and through
the model inverse (Chapter 7's compensation), with PI and the linear filter, with
H-infinity and the model inverse, and with the same under what a real frame adds (a
20 nm tip on a 20 degree cone, 5 nm/s of x drift with a random walk, a tilted
sample), at each ``--rates`` line rate, and writes
``DIR/scan_demo.png`` (the trace images side by side with their metrics) and
``DIR/scan_demo.md`` (the table).  Exit 0; 2 on bad input, with one line.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import Any, Dict, List, Optional, Tuple

from afm_controllers.errors import ControllerError, ScanError
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

__all__ = ['main', 'CASES']

#: What a real frame adds: a tip, drift, a tilted sample.
REAL_FRAME: Dict[str, Any] = {'tip.radius': 20e-9, 'tip.half_angle': 0.349,
                              'drift.x': 5e-9, 'drift.walk': 1e-9, 'tilt.x': 2e-3}

#: (label, controller, filter, scanner overrides) of each row of the figure.
CASES: Tuple[Tuple[str, str, str, Dict[str, Any]], ...] = (
    ('open loop, calibrated linear drive', 'none', 'linear', {}),
    ('open loop, model inverse', 'none', 'model', {}),
    ('PI, linear filter', 'pi', 'linear', {}),
    ('H-infinity, model inverse', 'hinf', 'model', {}),
    ('H-infinity, model inverse; tip, drift, tilt', 'hinf', 'model', REAL_FRAME),
)
_COLUMNS = (('x_feature_error_p95_m', 'x features, error (95th percentile)'),
            ('x_feature_error_max_m', 'x features, max error'),
            ('trace_retrace_offset_m', 'trace-retrace'),
            ('x_pitch_error_pct', 'x pitch error'),
            ('x_nonlinearity_m', 'x non-linearity'),
            ('x_position_error_rms_m', 'x position error RMS'),
            ('height_rms_error_m', 'height RMS error'))


def _fmt(key: str, value: Any) -> str:
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        return '-'
    return f'{value:.2f} %' if key.endswith('_pct') else f'{value * 1e9:.0f} nm'


def main(argv: Optional[List[str]] = None) -> int:
    """Run the scans and write the figure and table; exit 0, or 2 on bad input."""
    parser = argparse.ArgumentParser(prog='afm-scan-demo', description=__doc__.split('\n')[0])
    parser.add_argument('--params', default='package://afm_stage/config/scan.yaml',
                        help='scan parameter file')
    parser.add_argument('--output', required=True, help='folder for the figure and table')
    parser.add_argument('--rates', type=float, nargs='+', default=[1.0, 5.0],
                        help='line rates, lines/s')
    parser.add_argument('--lines', type=int, default=64, help='lines of each scan')
    parser.add_argument('--pixels', type=int, default=128, help='pixels per line')
    parser.add_argument('--force', action='store_true', help='overwrite the figure and table')
    add_progress_options(parser)
    args = parser.parse_args(argv)
    from afm_controllers.scan.engine import run_scan, scan_metrics
    from afm_controllers.scan.schema import load_scan
    from afm_stage_sim.io.paths import resolve_path
    figure = os.path.join(args.output, 'scan_demo.png')
    table = os.path.join(args.output, 'scan_demo.md')
    results: Dict[Tuple[int, float], Tuple[Any, Dict[str, Any]]] = {}
    try:
        for path in (figure, table):
            if os.path.exists(path) and not args.force:
                raise ScanError(f'{path} exists; refusing to overwrite it (use --force)')
        os.makedirs(args.output, exist_ok=True)
        jobs = [(i, rate) for i in range(len(CASES)) for rate in args.rates]
        with progress(len(jobs), 'afm-scan-demo', enabled=progress_enabled(args),
                      unit='scan') as bar:
            for i, rate in jobs:
                _, controller, filt, extra = CASES[i]
                setup = load_scan(resolve_path(args.params),
                                  overrides={'scan.line_rate': rate, 'scan.lines': args.lines,
                                             'scan.pixels': args.pixels, **extra},
                                  controller=controller, filter_kind=filt)
                run = run_scan(setup, workers=2)
                results[(i, rate)] = (run, scan_metrics(run, setup))
                bar.update(1)
    except (ScanError, ControllerError, AfmStageError, OSError) as err:
        print(f'afm-scan-demo: error: {err}', file=sys.stderr)
        return 2
    _figure(figure, results, args.rates)
    _table(table, results, args)
    print(f'afm-scan-demo: {len(results)} scans; wrote {figure} and {table}')
    return 0


def _figure(path: str, results: Dict[Tuple[int, float], Tuple[Any, Dict[str, Any]]],
            rates: List[float]) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    rows, cols = len(CASES), len(rates)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.3 * rows), dpi=90,
                             squeeze=False)
    for (i, rate), (run, m) in sorted(results.items()):
        ax = axes[i][rates.index(rate)]
        im = run.images
        width, length = im.size
        ax.imshow(im.height_trace * 1e9, extent=(0, width * 1e6, length * 1e6, 0),
                  cmap='afmhot', interpolation='nearest', vmin=-10, vmax=110)
        ax.set_title(f'{CASES[i][0]}, {rate:g} lines/s\n'
                     f'features {_fmt("m", m["x_feature_error_p95_m"])}, trace-retrace '
                     f'{_fmt("m", m["trace_retrace_offset_m"])}', fontsize=9)
        ax.set_xlabel('x (um)')
        ax.set_ylabel('y (um)')
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _table(path: str, results: Dict[Tuple[int, float], Tuple[Any, Dict[str, Any]]],
           args: argparse.Namespace) -> None:
    lines = [f'Trace images of the default grating (3 um pitch, 100 nm), 20 x 20 um, '
             f'{args.pixels} px x {args.lines} lines; `afm-scan-demo` (`make scan-demo`).', '',
             '| scanner | lines/s | ' + ' | '.join(t for _, t in _COLUMNS) +
             ' | features reliable |',
             '|---|---|' + '---|' * (len(_COLUMNS) + 1)]
    for (i, rate), (_, m) in sorted(results.items()):
        cells = ' | '.join(_fmt(k, m.get(k)) for k, _ in _COLUMNS)
        lines.append(f'| {CASES[i][0]} | {rate:g} | {cells} | '
                     f'{"yes" if m["features_reliable"] else "no"} |')
    lines += ['', 'Tip, drift, tilt: a 20 nm sphere on a 20 degree cone, 5 nm/s of x drift with '
              'a 1 nm/sqrt(s) random walk, the sample tilted 2 nm/um along x '
              '(`afm_controllers/cli/scan_demo.py` `REAL_FRAME`); its figures are measured '
              'against the tip\'s own undistorted image, levelled.']
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write('\n'.join(lines) + '\n')


if __name__ == '__main__':
    sys.exit(main())
