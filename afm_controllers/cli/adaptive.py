"""``afm-adaptive``: the fixed against the adaptive model inverse on a drifting stage.

``afm-adaptive --params config/chapter7.yaml --output DIR [--heating 1e-5]
[--frequency 2.79] [--runs 8]`` runs :func:`afm_controllers.loop.adaptive.run_adaptive`:
repeated open-loop tracking runs (a triangle of 60% of the travel) on two
copies of the ``stage_sim`` section's stage, one with the inverse identified
once, one re-identifying after every run; writes ``DIR/table.md`` (residual per
run, the stack's temperature, the time per online update) and
``DIR/adaptive.png``.  ``--heating`` (K m^3/W) overrides ``drift.heating`` to
make the drift visible within a few runs.  Refuses an existing table without
``--force``.  Exit 0, 2 on bad input.

``afm-adaptive --closed-loop --params config/closed_loop.yaml --output DIR
[--heating H] [--frequency 10] [--duration 8] [--window 0.5]`` runs
:func:`afm_controllers.loop.adaptive_loop.run_adaptive_loop` instead: the
``controller`` section's controller (H-infinity in the shipped file) tracking
the constant-ramp-constant-sine reference on two copies of the ``stage_sim``
stage with drift on, one with the ``inverse_filter`` section's fixed model
inverse, one with :class:`~afm_controllers.loop.adaptive_loop.OnlineInverse`
starting from the same model; writes the error per window, the stack's
temperature and the time per online update.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import List, Optional

from afm_controllers.errors import ControllerError
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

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


def _plot_loop(path: str, result) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fixed, online = result.runs
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), dpi=80, sharex=True)
    for run, colour, label in ((fixed, 'C3', 'fixed inverse'), (online, 'C0', 'adaptive inverse')):
        ax[0].plot(run.time, (run.reference - run.displacement) * 1e6, lw=0.6, color=colour,
                   label=label)
    ax[0].set_ylabel('error r - u (um)')
    ax[0].legend(fontsize=8)
    ax[1].plot(online.time, online.temperature, color='k')
    ax[1].set_ylabel('stack temperature rise (K)')
    ax[1].set_xlabel('t (s)')
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _closed_loop(args, params_path: str, table_path: str) -> None:
    from afm_controllers.loop.adaptive_loop import run_adaptive_loop
    from afm_controllers.loop.engine import load_closed_loop
    from afm_controllers.schema import make_controller, make_filter
    from afm_controllers.filters.reference import Reference
    from afm_stage_sim.plant.schema import stage_from_parameters
    sec = load_closed_loop(params_path)
    stage_params = dict(sec['stage_sim'], **{'drift.enabled': True})
    if args.heating is not None:
        stage_params['drift.heating'] = args.heating
    actuator = stage_from_parameters(stage_params).actuator   # refuse bad parameters first
    period = actuator.period
    controller = dict(sec['controller'], control_period=period)
    make_controller(controller, actuator=actuator)
    inverse = make_filter(dict(sec['inverse_filter'], control_period=period,
                               **{'filter.adaptive': False}))
    if inverse.model is None:
        raise ControllerError('--closed-loop needs filter.type model (the fixed inverse to '
                              f'compare with), got {inverse.kind!r}')
    reference = Reference('crcs', r0=0.0, r1=15e-6, t1=0.05, t2=0.15, t3=0.2,
                          amplitude=10e-6, frequency=args.frequency)
    steps = 2 * int(round(args.duration / period))       # the fixed loop, then the online one
    with progress(steps, 'afm-adaptive', enabled=progress_enabled(args)) as bar:
        result = run_adaptive_loop(lambda: stage_from_parameters(stage_params),
                                   lambda: make_controller(controller, actuator=actuator)[0],
                                   inverse.model,
                                   reference, duration=args.duration, window=args.window,
                                   after=args.window, E_min=inverse.E_min,
                                   E_max=inverse.E_max, on_progress=bar.update)
    os.makedirs(args.output, exist_ok=True)
    _plot_loop(os.path.join(args.output, 'adaptive_loop.png'), result)
    lines = ['| window ends (s) | temperature rise (K) | fixed: RMS, max error (um) | '
             'adaptive: RMS, max error (um) | fixed: RMS d (C/m^2) | adaptive: RMS d (C/m^2) |',
             '|---|---|---|---|---|---|']
    for i, end in enumerate(result.window_end):
        lines.append(f'| {end:.1f} | {result.temperature[i]:.2f} | '
                     f'{result.fixed_rms[i] * 1e6:.3f}, {result.fixed_max[i] * 1e6:.3f} | '
                     f'{result.adaptive_rms[i] * 1e6:.3f}, {result.adaptive_max[i] * 1e6:.3f} | '
                     f'{result.fixed_d_rms[i]:.2e} | {result.adaptive_d_rms[i]:.2e} |')
    seconds = [u.seconds for u in result.updates]
    accepted = sum(1 for u in result.updates if u.weights is not None)
    refused = sum(1 for u in result.updates if u.reason)
    kind = controller.get('controller.type', 'pi')
    heating = stage_params.get('drift.heating')
    text = (f'# Fixed vs adaptive inverse inside the {kind} loop '
            f'({os.path.basename(params_path)}, {args.frequency:g} Hz reference, '
            f'drift.heating = {heating})\n\n' + '\n'.join(lines) + '\n\n'
            f'{len(result.updates)} online updates ({accepted} candidates accepted on the next '
            f'window, {refused} refused, {result.skipped} windows skipped while the worker was '
            f'busy), {args.window:g} s windows; time per update '
            f'(worker thread): {min(seconds):.2f}-{max(seconds):.2f} s, mean '
            f'{sum(seconds) / len(seconds):.2f} s.\n\n![adaptive loop](adaptive_loop.png)\n')
    from afm_stage_sim.io.samples import write_text
    write_text(table_path, text)
    print('\n'.join(lines))


def main(argv: Optional[List[str]] = None) -> int:
    """Run the comparison; see the module docstring for the exit status."""
    parser = argparse.ArgumentParser(prog='afm-adaptive', description=__doc__.split('\n')[0])
    parser.add_argument('--params', required=True, help='parameter file with a stage_sim '
                        'section (e.g. config/chapter7.yaml)')
    parser.add_argument('--output', required=True, help='directory for table.md and the plot')
    parser.add_argument('--heating', type=float, help='drift.heating override, K m^3/W')
    parser.add_argument('--frequency', type=float, help='triangle frequency (open loop, '
                        'default 2.79) or reference sine frequency (--closed-loop, default 10), '
                        'Hz')
    parser.add_argument('--runs', type=int, default=8, help='tracking runs')
    parser.add_argument('--N', type=int, default=32, help='grid of the identified densities')
    parser.add_argument('--force', action='store_true', help='replace an existing table')
    parser.add_argument('--closed-loop', action='store_true',
                        help='compare inside the closed loop (a closed-loop parameter file)')
    parser.add_argument('--duration', type=float, default=8.0,
                        help='--closed-loop: simulated time, s')
    parser.add_argument('--window', type=float, default=0.5,
                        help='--closed-loop: re-identification window, s')
    add_progress_options(parser)
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f'--runs must be >= 1, got {args.runs}')
    if args.frequency is None:
        args.frequency = 10.0 if args.closed_loop else 2.79
    if not (0.0 < args.frequency <= 100.0):
        parser.error(f'--frequency must lie in (0, 100] Hz, got {args.frequency}')
    if not (0.0 < args.window < args.duration):
        parser.error(f'--window must lie in (0, --duration), got {args.window}')
    from afm_controllers.loop.adaptive import run_adaptive
    from afm_stage_sim.io.samples import write_text
    from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
    from afm_stage_sim.plant.schema import stage_from_parameters
    table_path = os.path.join(args.output, 'table.md')
    try:
        if os.path.exists(table_path) and not args.force:
            raise FileExistsError(f'{table_path} exists; refusing to overwrite it (use --force)')
        if args.closed_loop:
            _closed_loop(args, args.params, table_path)
            print(f'wrote {table_path}')
            return 0
        params = select_node(load_parameter_file(args.params), 'stage_sim')
        if args.heating is not None:
            params['drift.heating'] = args.heating
        stage_from_parameters(params)               # refuse bad parameters before running
        with progress(args.runs, 'afm-adaptive', enabled=progress_enabled(args),
                      unit='run') as bar:
            result = run_adaptive(lambda: stage_from_parameters(params),
                                  frequency=args.frequency, runs=args.runs, N=args.N,
                                  on_run=lambda: bar.update(1))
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
