"""``afm-identify-stage``: identify an inverse-filter model from open-loop runs of a stage.

``afm-identify-stage --params config/closed_loop.yaml --output FILE.yaml`` drives
the ``stage_sim`` section's (``--stage``: another's) truth stage open loop with Chapter 7's
identification runs (triangles ``0 -> E_max -> 0`` at 0.279, 2.79 and 27.9 Hz,
:data:`afm_controllers.loop.open_loop.IDENTIFICATION_RUNS`), records each as a bag
(``--bags DIR``; without it in a temporary folder, removed afterwards), reads
the bags back and fits one model with thermal activation to the field and
measured displacement of all three
(:func:`afm_controllers.loop.open_loop.identify_thermal_from_runs`: general
densities, ``eta beta`` and ``tau`` by variable projection; ``--minor-loop LOW HIGH``
adds a run of minor loops over the range a scanner is driven in, which the major loops
do not teach the model; ``--rate-independent``
fits general densities to the slowest run instead).  The result is a parameter
file ``filter.model_params`` reads -- the model-inverse filter of the closed
loop identified from data, as the thesis does, rather than the truth's own
model.  A poled stage is identified from its virgin state (said), where the model
starts.  Refuses an existing output without ``--force``.  Exit 0, 1 if the fit
did not converge (nothing written unless ``--write-unconverged``, which writes
it marked so), 2 on bad input.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from typing import Any, List, Optional, Tuple

from afm_controllers.errors import ControllerError
from afm_msgs_py.errors import BagError
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.output import refuse_unconverged
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

__all__ = ['main', 'MINOR_PERIODS']

#: Periods of the ``--minor-loop`` run.
MINOR_PERIODS = 3


def _parser() -> argparse.ArgumentParser:
    """Return afm-identify-stage's argument parser."""
    parser = argparse.ArgumentParser(prog='afm-identify-stage',
                                     description=__doc__.split('\n')[0])
    parser.add_argument('--params', required=True, help='parameter file with a stage_sim '
                        'section (the stage to identify)')
    parser.add_argument('--stage', default='stage_sim', help='the stage\'s node section in '
                        '--params (default stage_sim; /x/open_loop/stage_sim: the scan\'s '
                        'open-loop scanner)')
    parser.add_argument('--output', required=True, help='parameter file to write')
    parser.add_argument('--bags', help='folder for the recorded runs (kept); default: a '
                        'temporary one')
    parser.add_argument('--N', type=int, default=24, help='quadrature nodes per direction of '
                        'the identified densities (a multiple of 4)')
    parser.add_argument('--Ee-max', type=float, default=8.0e5,
                        help='effective-field range of the identified model, V/m')
    parser.add_argument('--minor-loop', type=float, nargs=2, metavar=('LOW', 'HIGH'),
                        help='also fit triangles LOW -> HIGH -> LOW (V/m) at 1 Hz, '
                        f'{MINOR_PERIODS} periods, after the major loops: the range a scanner '
                        'is driven over (with thermal activation)')
    parser.add_argument('--rate-independent', action='store_true',
                        help='general densities without thermal activation, from the '
                        '0.279 Hz run')
    parser.add_argument('--node', default='inverse_filter', help='node name of the output file')
    parser.add_argument('--force', action='store_true', help='overwrite the output')
    parser.add_argument('--write-unconverged', action='store_true',
                        help='write the best model of a fit that did not converge (exit 1 '
                        'still); without it nothing is written then')
    add_progress_options(parser)
    return parser


def _stage_params(args: argparse.Namespace) -> dict:
    """Return the stage's section, checked against the options, unpoled (said)."""
    from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
    if os.path.exists(args.output) and not args.force:
        raise FileExistsError(f'{args.output} exists; refusing to overwrite it (use --force)')
    if args.bags and os.path.exists(args.bags):
        raise FileExistsError(f'bag folder {args.bags} exists; choose a new one')
    if args.rate_independent and args.minor_loop:
        raise ControllerError('--minor-loop fits a model with thermal activation to every '
                              'run; --rate-independent fits the slowest run alone: give one')
    params = select_node(load_parameter_file(args.params), args.stage)
    if float(params.get('poling.field', 0.0)) != 0.0:
        # The fitted model starts virgin: so must the runs it is fitted to.
        params = dict(params, **{'poling.field': 0.0})
        print('afm-identify-stage: note: the stage is identified from its virgin state '
              '(its poling.field is not applied), as the identified model starts; a '
              'model filter follows the poling with filter.poling_field')
    return params


def _record_runs(args: argparse.Namespace, params: dict, stage: Any, bar: Any) -> list:
    """Drive the stage through the identification runs, record each, return them read back."""
    import numpy as np
    from afm_controllers.cli._runbags import bag_recorder
    from afm_controllers.loop.open_loop import IDENTIFICATION_RUNS, drive, triangle
    E_max = stage.limits.E_max
    if args.minor_loop and not 0.0 <= args.minor_loop[0] < args.minor_loop[1] <= E_max:
        raise ControllerError(f'--minor-loop needs 0 <= LOW < HIGH <= the stage\'s E_max '
                              f'{E_max:g} V/m, got {args.minor_loop[0]:g} '
                              f'{args.minor_loop[1]:g}')
    runs = []
    with tempfile.TemporaryDirectory(prefix='afm-identify-stage-') as scratch:
        folder = args.bags or scratch
        os.makedirs(folder, exist_ok=True)
        record = bag_recorder(folder, params)
        for frequency, periods in IDENTIFICATION_RUNS:
            bar.set_postfix_str(f'recording the {frequency} Hz run')
            back = record(f'identification_{frequency:g}Hz',
                          drive(stage, triangle(frequency, E_max, periods, stage.period)))
            runs.append((back['time'], back['field'], back['measurement']))
            bar.update(1)
        if args.minor_loop:
            low, high = args.minor_loop
            bar.set_postfix_str('recording the minor loop')
            # From the major loops' end at zero field up to LOW in 0.5 s, then the loop.
            lead = np.linspace(0.0, low, int(round(0.5 / stage.period)))
            fields = np.concatenate([lead, low + triangle(1.0, high - low, MINOR_PERIODS,
                                                          stage.period)])
            back = record('identification_minor_loop', drive(stage, fields))
            runs.append((back['time'], back['field'], back['measurement']))
    return runs


def _fit(args: argparse.Namespace, runs: list, gain: float) -> Tuple[Any, str]:
    """Return the fit of the runs and a line saying what it fitted."""
    from afm_controllers.loop.open_loop import (IDENTIFICATION_RUNS, identify_from_runs,
                                                identify_thermal_from_runs)
    if args.rate_independent:
        fit = identify_from_runs(runs, gain, which=0, N=args.N, Ee_max=args.Ee_max)
        return fit, (f'general densities, N = {args.N}, from the '
                     f'{IDENTIFICATION_RUNS[0][0]} Hz run')
    fit = identify_thermal_from_runs(runs, gain, N=args.N, Ee_max=args.Ee_max)
    th = fit.model.thermal
    assert th is not None
    runs_used = 'all three runs' + (
        f' and {MINOR_PERIODS} minor loops {args.minor_loop[0]:g} -> '
        f'{args.minor_loop[1]:g} V/m at 1 Hz' if args.minor_loop else '')
    return fit, (f'general densities with thermal activation, N = {args.N}, from '
                 f'{runs_used}:\neta = {fit.model.eta:.4g} V m/C, beta = {th.beta:.4g} C/m^2, '
                 f'tau = {th.tau:.4g} s (rate-independent start: R = '
                 f'{fit.parameters["start_residual"]:.4g} C/m^2)')


def _report(args: argparse.Namespace, fit: Any, what: str, gain: float) -> str:
    """Return the output file's header: the command that made it and the fit's verdict."""
    options = ''.join(f' --{name} {value}' for name, value, default in (
        ('stage', args.stage, 'stage_sim'), ('N', args.N, 24), ('Ee-max', args.Ee_max, 8.0e5),
        ('minor-loop', ' '.join(f'{v:g}' for v in args.minor_loop or ()), ''))
        if value != default)
    return (f'identified by afm-identify-stage --params {os.path.basename(args.params)}'
            f'{options}:\n'
            f'{what};\nresidual (4.1) R = {fit.residual:.4g} C/m^2 '
            f'({fit.residual * gain * 1e6:.3f} um), '
            f'{"converged" if fit.converged else "NOT CONVERGED"} ({fit.message})')


def main(argv: Optional[List[str]] = None) -> int:
    """Record, identify, write; see the module docstring for the exit status."""
    args = _parser().parse_args(argv)
    from afm_controllers.loop.open_loop import IDENTIFICATION_RUNS
    from afm_msgs_py.parameters import format_parameter_file
    from afm_stage_sim.hysteresis.schema import model_to_parameters
    from afm_stage_sim.io.samples import write_text
    from afm_stage_sim.plant.schema import stage_from_parameters
    bar = progress(len(IDENTIFICATION_RUNS) + 1, 'afm-identify-stage',
                   enabled=progress_enabled(args), unit='stage')
    try:
        params = _stage_params(args)
        stage = stage_from_parameters(params)
        gain = stage.actuator.static_gain
        runs = _record_runs(args, params, stage, bar)
        bar.set_postfix_str('identifying')
        fit, what = _fit(args, runs, gain)
        bar.update(1)
    except (AfmStageError, ControllerError, BagError, OSError) as err:
        print(f'afm-identify-stage: error: {err}', file=sys.stderr)
        return 2
    finally:
        bar.close()
    report = _report(args, fit, what, gain)
    print(report)
    if refuse_unconverged('afm-identify-stage', fit.converged, fit.message, args.output,
                          args.write_unconverged):
        return 1
    write_text(args.output, format_parameter_file(args.node, model_to_parameters(
        fit.model, nu_1=fit.parameters['nu_1'], nu_2=fit.parameters['nu_2']), header=report))
    print(f'wrote {args.output}{"" if fit.converged else " (NOT CONVERGED)"}')
    return 0 if fit.converged else 1


if __name__ == '__main__':
    sys.exit(main())
