"""``afm-chapter7``: the thesis's open-loop inverse experiment (Chapter 7) on the virtual stage.

``afm-chapter7 --params config/chapter7.yaml --output DIR`` runs
:func:`afm_controllers.loop.open_loop.run_experiment` on the ``stage_sim`` section's
truth stage (drift on): the identification runs are written as bags
(``DIR/bags/identification_*Hz``) and identification reads them back; the
identified models go to ``DIR/model_*Hz.yaml`` (files ``filter.model_params``
reads), and one model with thermal activation fitted to all three runs to
``DIR/model_thermal.yaml`` (``--thermal-N``; its inverse is rate dependent);
``DIR/table.md`` holds Table 7.1 beside the thesis's, with the fits,
the travel and Figure 7.7's repeatability; one figure per case (like Figures
7.1-7.6) and ``repeatability.png`` (Figure 7.7).  Refuses an existing
``DIR/table.md`` without ``--force``.  Exit 0, 1 if a fit did not converge,
2 on bad input.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from typing import List, Optional

from afm_controllers.errors import ControllerError
from afm_msgs_py.errors import BagError
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

__all__ = ['main']

#: Model / linear residual ratio the issue asks for in every case.
GOAL_RATIO = 0.10


def _figure(path: str, case, title: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    model, linear = case.runs['model'], case.runs['linear']
    shown = [(model, 'C0', 'model inverse'), (linear, 'C3', 'linear scaling')]
    if 'thermal' in case.runs:
        shown.insert(1, (case.runs['thermal'], 'C2', 'thermal model inverse'))
    t = model['time'] - model['time'][0]
    fig, ax = plt.subplots(2, 2, figsize=(10, 6), dpi=80, sharex=True)
    ax[0, 0].plot(t, model['reference'] * 1e6, 'k', lw=1, label='desired')
    for run, colour, label in shown:
        ax[0, 0].plot(t, run['measurement'] * 1e6, colour, lw=0.8, label=label)
        ax[0, 1].plot(t, run['field'] / 1e6, colour, lw=0.8, label=label)
    ax[0, 0].set_ylabel('displacement (um)')
    ax[0, 0].legend(fontsize=7)
    ax[0, 1].set_ylabel('field E (MV/m)')
    ax[0, 1].legend(fontsize=7)
    for run, colour, label in shown[:-1]:
        ax[1, 0].plot(t, (run['measurement'] - run['reference']) * 1e6, colour, lw=0.8,
                      label=label)
    ax[1, 0].set_ylabel('error, model inverses (um)')
    ax[1, 0].legend(fontsize=7)
    ax[1, 1].plot(t, (linear['measurement'] - linear['reference']) * 1e6, 'C3', lw=0.8)
    ax[1, 1].set_ylabel('error, linear scaling (um)')
    for axis in ax[1]:
        axis.set_xlabel('time (s)')
        axis.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _repeatability(path: str, experiment) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from afm_controllers.loop.open_loop import IDENTIFICATION_RUNS
    fig, ax = plt.subplots(1, 2, figsize=(10, 4), dpi=80)
    for axis, index, repeat, res in zip(ax, (0, 2), experiment.repeats,
                                        experiment.repeat_residuals):
        frequency = IDENTIFICATION_RUNS[index][0]
        before = experiment.identification[index]
        last = int(round(1.0 / (frequency * (before['time'][1] - before['time'][0]))))
        axis.plot(before['field'][-last:] / 1e6, before['measurement'][-last:] * 1e6, 'C0',
                  lw=0.8, label='before the experiment')
        axis.plot(repeat['field'][-last:] / 1e6, repeat['measurement'][-last:] * 1e6, 'C3',
                  lw=0.8, label='after it')
        axis.set_title(f'{frequency} Hz: R = {res * 1e6:.3f} um', fontsize=9)
        axis.set_xlabel('field E (MV/m)')
        axis.set_ylabel('displacement (um)')
        axis.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _table(experiment) -> str:
    from afm_controllers.loop.open_loop import THESIS_TABLE_71
    lines = ['| frequency (Hz) | amplitude (um) | linear R (um) | model R (um) | ratio | '
             f'ratio <= {GOAL_RATIO} | thermal model R (um) | thermal ratio | '
             'adaptive R (um) | adaptive ratio | thesis: amplitude, model, linear, ratio |',
             '|---|---|---|---|---|---|---|---|---|---|---|']

    def column(residual: Optional[float], linear: float) -> str:
        if residual is None:
            return '- | -'
        ratio = residual / linear
        verdict = 'met' if ratio <= GOAL_RATIO else 'NOT met'
        return f'{residual * 1e6:.4f} | {ratio:.3f} ({verdict})'

    for case, (f, a, m, lin) in zip(experiment.cases, THESIS_TABLE_71):
        lines.append(f'| {case.frequency} | {case.amplitude * 1e6:.2f} | '
                     f'{case.linear_residual * 1e6:.4f} | {case.model_residual * 1e6:.4f} | '
                     f'{case.ratio:.3f} | {"met" if case.ratio <= GOAL_RATIO else "NOT met"} | '
                     f'{column(case.thermal_residual, case.linear_residual)} | '
                     f'{column(case.adaptive_residual, case.linear_residual)} | '
                     f'{a:.2f}, {m:.4f}, {lin:.4f}, {m / lin:.3f} |')
    return '\n'.join(lines)


def _write_models(args: argparse.Namespace, experiment, stage) -> List[str]:
    """Write the identified models' parameter files; return their lines of the table."""
    from afm_msgs_py.parameters import format_parameter_file
    from afm_stage_sim.hysteresis.schema import model_to_parameters
    fits = []
    for frequency, fit in experiment.fits.items():
        name = f'model_{frequency:g}Hz.yaml'
        header = (f'identified by afm-chapter7 from bags/identification_{frequency:g}Hz: '
                  f'general densities, N = {args.N}, residual (4.1) {fit.residual:.4g} C/m^2, '
                  f'{"converged" if fit.converged else "NOT CONVERGED"}')
        with open(os.path.join(args.output, name), 'w', encoding='utf-8') as fh:
            fh.write(format_parameter_file('inverse_filter', model_to_parameters(
                fit.model, nu_1=fit.parameters['nu_1'], nu_2=fit.parameters['nu_2']),
                header=header))
        fits.append(f'- {frequency} Hz: residual (4.1) {fit.residual:.4g} C/m^2 '
                    f'({fit.residual * 1e6 * stage.actuator.static_gain:.3f} um), '
                    f'{"converged" if fit.converged else "NOT converged"} -> [{name}]({name})')
    thermal = experiment.thermal_fit
    if thermal is not None:
        th = thermal.model.thermal
        assert th is not None
        summary = (f'general densities with thermal activation, N = {args.thermal_N}, from all '
                   f'three runs: residual (4.1) {thermal.residual:.4g} C/m^2 (rate-independent '
                   f'start {thermal.parameters["start_residual"]:.4g}), eta = '
                   f'{thermal.model.eta:.4g} V m/C, beta = {th.beta:.4g} C/m^2, tau = '
                   f'{th.tau:.4g} s, {"converged" if thermal.converged else "NOT converged"}')
        with open(os.path.join(args.output, 'model_thermal.yaml'), 'w', encoding='utf-8') as fh:
            fh.write(format_parameter_file('inverse_filter', model_to_parameters(
                thermal.model, nu_1=thermal.parameters['nu_1'],
                nu_2=thermal.parameters['nu_2']), header='identified by afm-chapter7: ' + summary))
        fits.append(f'- one model for all rates: {summary} -> '
                    '[model_thermal.yaml](model_thermal.yaml)')
    return fits


def _parser() -> argparse.ArgumentParser:
    """Return the command line of ``afm-chapter7``."""
    parser = argparse.ArgumentParser(prog='afm-chapter7', description=__doc__.split('\n')[0])
    parser.add_argument('--params', required=True, help='parameter file with a stage_sim '
                        'section (the truth stage; e.g. config/chapter7.yaml)')
    parser.add_argument('--output', required=True, help='directory for bags, models, table')
    parser.add_argument('--N', type=int, default=64, help='quadrature nodes of the identified '
                        'general densities (a multiple of 4)')
    parser.add_argument('--Ee-max', type=float, default=1.2e6,
                        help='effective-field range of the identified model, V/m')
    parser.add_argument('--dynamic', action='store_true',
                        help='invert the lumped rod ODE for P instead of P = y / gain')
    parser.add_argument('--thermal-N', type=int, default=32,
                        help='quadrature nodes of the one thermally activated model fitted to '
                        'all runs (a multiple of 4; 0: none)')
    parser.add_argument('--no-adaptive', action='store_true',
                        help='skip the adaptive inverse (one learning run per case)')
    parser.add_argument('--force', action='store_true', help='replace an existing output')
    add_progress_options(parser)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Run the experiment; see the module docstring for the exit status."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.thermal_N < 0:
        parser.error(f'--thermal-N must be >= 0, got {args.thermal_N}')
    from afm_controllers.cli._runbags import bag_recorder
    from afm_controllers.loop.open_loop import CASES, run_experiment
    from afm_stage_sim.io.samples import write_text
    from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
    from afm_stage_sim.plant.schema import stage_from_parameters
    table_path = os.path.join(args.output, 'table.md')
    # The experiment's stages: 3 recordings, 3 fits, the thermal fit, each case with its
    # thermal and adaptive tracking, 2 repeats.
    per_case = 1 + bool(args.thermal_N) + (not args.no_adaptive)
    stages = 3 + 3 + bool(args.thermal_N) + len(CASES) * per_case + 2
    bar = progress(stages, 'afm-chapter7', enabled=progress_enabled(args), unit='stage')
    started: List[str] = []

    def advance(text: str) -> None:         # called as each stage starts
        if started:
            bar.update(1)
        started.append(text)
        bar.set_postfix_str(text)

    try:
        if os.path.exists(table_path) and not args.force:
            raise FileExistsError(f'{table_path} exists; refusing to overwrite it (use --force)')
        params = select_node(load_parameter_file(args.params), 'stage_sim')
        stage = stage_from_parameters(params)
        E_max = stage.limits.E_max
        bags = os.path.join(args.output, 'bags')
        if os.path.isdir(bags):
            shutil.rmtree(bags)                      # --force given (or no table yet)
        os.makedirs(bags)

        from afm_controllers.loop.adaptive import track_adaptive
        experiment = run_experiment(stage, E_max=E_max, N=args.N, dynamic=args.dynamic,
                                    Ee_max=args.Ee_max, record=bag_recorder(bags, params),
                                    thermal_N=args.thermal_N or None,
                                    adaptive=None if args.no_adaptive else track_adaptive,
                                    progress=advance)
        bar.update(1)
    except (AfmStageError, ControllerError, BagError, OSError) as err:
        print(f'afm-chapter7: error: {err}', file=sys.stderr)
        return 2
    finally:
        bar.close()
    fits = _write_models(args, experiment, stage)
    thermal = experiment.thermal_fit
    figures = []
    for case in experiment.cases:
        name = f'case_{case.frequency:g}Hz_{case.amplitude * 1e6:.2f}um.png'
        _figure(os.path.join(args.output, name), case,
                f'{case.frequency} Hz, {case.amplitude * 1e6:.2f} um: model R = '
                f'{case.model_residual * 1e6:.3f} um, linear R = '
                f'{case.linear_residual * 1e6:.3f} um')
        figures.append(f'- [{name}]({name})')
    _repeatability(os.path.join(args.output, 'repeatability.png'), experiment)
    table = _table(experiment)
    repeat = ', '.join(f'{f} Hz R = {r * 1e6:.3f} um' for f, r in
                       zip((0.279, 27.9), experiment.repeat_residuals))
    text = (f'# Table 7.1 on the virtual stage ({os.path.basename(args.params)})\n\n'
            f'Travel (0 -> {E_max / 1e6:g} MV/m, first 0.279 Hz run): '
            f'{experiment.travel * 1e6:.2f} um; amplitudes = the thesis\'s as fractions of its '
            '48.02 um. Residual R = RMS of measured minus desired displacement over the two '
            'tracked periods.\n\n'
            f'{table}\n\nIdentified models (rate independent: one per frequency -- the truth '
            'has thermal activation and such a model fits one rate; with thermal activation: '
            'one for all, inverted rate dependently):\n\n' + '\n'.join(fits) +
            f'\n\nRepeatability (Figure 7.7, drift on; the thesis: 1.51 and 1.97): {repeat}. '
            f'Stack temperature rise at the end: {stage.temperature:.3f} K.\n\n'
            'Figures: [repeatability](repeatability.png)\n\n' + '\n'.join(figures) + '\n')
    write_text(table_path, text)
    print(table)
    print(f'wrote {table_path}')
    converged = all(f.converged for f in experiment.fits.values())
    return 0 if converged and (thermal is None or thermal.converged) else 1


if __name__ == '__main__':
    sys.exit(main())
