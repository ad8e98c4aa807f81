"""``afm-table41``: the thesis's Table 4.1 on the shipped PZT5H-like seven-loop data.

Subcommands::

    afm-table41 data --output data/pzt5h_seven_loops.csv   # make the data set (t,E,P,loop)
    afm-table41 fit --input data/pzt5h_seven_loops.csv --output docs/table41 [--rows ...]

``data`` writes the data set of :mod:`afm_stage_sim.identification.table41` (its truth and
noise are documented there).  ``fit`` fits every row of Table 4.1 in columns
(a)-(d) and writes ``table.md`` (ours beside the thesis's) and one figure per
row (data vs model over all seven loops and the identified density, like
Figures 4.2-4.13).  Neither overwrites without ``--force``.  Exit 0 when every
fit converged, 1 if one did not, 2 on bad input.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from typing import List, Optional

from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.progress import add_progress_options

__all__ = ['main']


def _slug(label: str) -> str:
    return re.sub(r'[^a-z0-9]+', '_', label.lower()).strip('_')


def _data(args: argparse.Namespace) -> int:
    from afm_stage_sim.io.samples import write_columns
    from afm_stage_sim.identification.table41 import seven_loop_data
    data = seven_loop_data()
    write_columns(args.output, data, overwrite=args.force,
                  formats={'t': '.6f', 'loop': '.0f'})
    print(f'wrote {args.output}: {data["E"].size} samples (t s, E V/m, P C/m^2, loop)')
    return 0


def _fit(args: argparse.Namespace) -> int:
    from afm_stage_sim.io.samples import read_columns, write_text
    from afm_stage_sim.io.plots import plot_fit
    from afm_stage_sim.identification.table41 import ROWS, fit_table, format_table
    from afm_stage_sim.io.progress import progress, progress_enabled
    table_path = os.path.join(args.output, 'table.md')
    if os.path.exists(table_path) and not args.force:
        raise FileExistsError(f'{table_path} exists; refusing to overwrite it (use --force)')
    cols = read_columns(args.input, ('t', 'E', 'P', 'loop'))
    labels = args.rows or list(ROWS)
    started: List[str] = []
    with progress(len(labels), 'afm-table41', enabled=progress_enabled(args),
                  unit='row') as bar:
        def advance(label: str) -> None:        # called as each row's fit starts
            if started:
                bar.update(1)
            started.append(label)
            bar.set_postfix_str(label)
        rows = fit_table(cols['E'], cols['P'], cols['loop'], labels=args.rows,
                         progress=advance)
        bar.update(1)
    os.makedirs(args.output, exist_ok=True)
    table = format_table(rows)
    figures = []
    for row in rows:
        name = f'{_slug(row.label)}.png'
        plot_fit(os.path.join(args.output, name), cols['E'], cols['P'], row.model,
                 title=f'{row.label}: identified from all seven loops, R = '
                       f'{row.residuals[3]:.4f} C/m$^2$')
        figures.append(f'- [{row.label}]({name})')
    text = (f'# Table 4.1 on {os.path.basename(args.input)}\n\n'
            'Residual (4.1) in C/m^2, ours (thesis\'s). (a) identified on and evaluated over '
            'the major and Rayleigh loops; (b) identified on them, evaluated over all seven; '
            '(c) identified on all seven, evaluated over the major and Rayleigh loops; (d) '
            'identified on and evaluated over all seven.\n\n'
            f'{table}\n\nFigures (identified from all seven loops):\n\n' + '\n'.join(figures)
            + '\n')
    write_text(table_path, text)
    print(table)
    print(f'wrote {table_path} and {len(figures)} figures')
    return 0 if all(row.converged for row in rows) else 1


def main(argv: Optional[List[str]] = None) -> int:
    """Run a subcommand; see the module docstring for the exit status."""
    parser = argparse.ArgumentParser(prog='afm-table41', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    data = sub.add_parser('data', help='write the seven-loop data set (CSV t,E,P,loop)')
    data.add_argument('--output', required=True, help='CSV file to write')
    data.add_argument('--force', action='store_true', help='overwrite the output')
    fit = sub.add_parser('fit', help='fit the rows of Table 4.1, write table.md and figures')
    fit.add_argument('--input', required=True, help='CSV with columns t, E, P, loop')
    fit.add_argument('--output', required=True, help='directory for table.md and figures')
    fit.add_argument('--rows', nargs='+', metavar='ROW',
                     help='only these rows (labels as in the table, e.g. "joint nu, N = 24")')
    fit.add_argument('--force', action='store_true', help='overwrite table.md')
    add_progress_options(fit)
    args = parser.parse_args(argv)
    try:
        return _data(args) if args.command == 'data' else _fit(args)
    except (AfmStageError, OSError) as err:
        print(f'afm-table41: error: {err}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
