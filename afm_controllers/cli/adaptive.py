"""``afm-adaptive``: the fixed against the adaptive model inverse on a drifting stage.

``afm-adaptive --params config/chapter7.yaml --output DIR [--heating 1e-5]
[--frequency 2.79] [--runs 8]`` runs :func:`afm_controllers.adaptive.run_adaptive`:
repeated open-loop tracking runs (a triangle of 60% of the travel) on two
copies of the ``stage_sim`` section's stage, one with the inverse identified
once, one re-identifying after every run; writes ``DIR/table.md`` (residual per
run, the stack's temperature, the time per online update) and
``DIR/adaptive.png``.  ``--heating`` (K m^3/W) overrides ``drift.heating`` to
make the drift visible within a few runs.  Refuses an existing table without
``--force``.  Exit 0, 2 on bad input.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import List, Optional

from afm_controllers.errors import ControllerError
from afm_stage_sim.errors import AfmStageError

__all__ = ['main']


def _plot(path: str, result) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    runs = range(1, len(result.fixed) + 1)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4), dpi=80)
    ax[0].plot(runs, [r * 1e6 for r in result.fixed], 'o-', color='C3', label='fixed inverse')
    ax[0].plot(runs, [r * 1e6 for r in result.adaptive], 'o-', color='C0',
               label='adaptive inverse')
    ax[0].set_xlabel('run')
    ax[0].set_ylabel('tracking residual R (um)')
    ax[0].legend(fontsize=8)
    ax[0].grid(alpha=0.3)
    ax[1].plot(runs, result.temperature, 'o-', color='k')
    ax[1].set_xlabel('run')
    ax[1].set_ylabel('stack temperature rise (K)')
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: Optional[List[str]] = None) -> int:
    """Run the comparison; see the module docstring for the exit status."""
    parser = argparse.ArgumentParser(prog='afm-adaptive', description=__doc__.split('\n')[0])
    parser.add_argument('--params', required=True, help='parameter file with a stage_sim '
                        'section (e.g. config/chapter7.yaml)')
    parser.add_argument('--output', required=True, help='directory for table.md and the plot')
    parser.add_argument('--heating', type=float, help='drift.heating override, K m^3/W')
    parser.add_argument('--frequency', type=float, default=2.79, help='triangle frequency, Hz')
    parser.add_argument('--runs', type=int, default=8, help='tracking runs')
    parser.add_argument('--N', type=int, default=32, help='grid of the identified densities')
    parser.add_argument('--force', action='store_true', help='replace an existing table')
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f'--runs must be >= 1, got {args.runs}')
    if not (0.0 < args.frequency <= 100.0):
        parser.error(f'--frequency must lie in (0, 100] Hz, got {args.frequency}')
    from afm_controllers.adaptive import run_adaptive
    from afm_stage_sim.csvio import write_text
    from afm_stage_sim.paramfile import load_parameter_file, select_node
    from afm_stage_sim.stage_params import stage_from_parameters
    table_path = os.path.join(args.output, 'table.md')
    try:
        if os.path.exists(table_path) and not args.force:
            raise FileExistsError(f'{table_path} exists; refusing to overwrite it (use --force)')
        params = select_node(load_parameter_file(args.params), 'stage_sim')
        if args.heating is not None:
            params['drift.heating'] = args.heating
        stage_from_parameters(params)               # refuse bad parameters before running
        result = run_adaptive(lambda: stage_from_parameters(params), frequency=args.frequency,
                              runs=args.runs, N=args.N)
    except (AfmStageError, ControllerError, OSError) as err:
        print(f'afm-adaptive: error: {err}', file=sys.stderr)
        return 2
    os.makedirs(args.output, exist_ok=True)
    _plot(os.path.join(args.output, 'adaptive.png'), result)
    lines = ['| run | temperature rise (K) | fixed inverse R (um) | adaptive inverse R (um) |',
             '|---|---|---|---|']
    for i, (f, a, t) in enumerate(zip(result.fixed, result.adaptive, result.temperature), 1):
        lines.append(f'| {i} | {t:.2f} | {f * 1e6:.3f} | {a * 1e6:.3f} |')
    updates = result.update_seconds
    text = (f'# Fixed vs adaptive model inverse ({os.path.basename(args.params)}, '
            f'{args.frequency} Hz, drift.heating = {params.get("drift.heating", "default")})\n\n'
            + '\n'.join(lines) + '\n\n'
            f'Time per online update (general densities, N = {args.N}, worker thread): '
            f'{min(updates):.2f}-{max(updates):.2f} s, mean {sum(updates) / len(updates):.2f} s '
            f'over {len(updates)} updates.\n\n![adaptive](adaptive.png)\n')
    write_text(table_path, text)
    print('\n'.join(lines))
    print(f'online update: mean {sum(updates) / len(updates):.2f} s; wrote {table_path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
