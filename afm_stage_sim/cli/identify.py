"""``afm-identify``: fit a hysteresis model to field/polarization data (thesis Section 3.3).

``afm-identify --input DATA.csv --density lognormal_normal|general|joint --N 24
--output FILE.yaml`` reads the CSV columns ``t`` (s), ``E`` (V/m), ``P`` (C/m^2)
-- or ``--bag BAG``, the ``stage/truth`` field and polarization of a recorded
run, or with ``--signal displacement [--dynamic]`` its field commands and
measured displacement through the recorded rod -- fits the model with
:mod:`afm_stage_sim.identification.estimators` (``--thermal``: general densities with thermal
activation, ``eta``, ``beta`` and ``tau``, :mod:`afm_stage_sim.identification.thermal`,
the time steps from the CSV's ``t`` or the bag's stamps) and writes a parameter
file that the inverse filter (``filter.model_params``), ``stage_sim`` and
``afm-hem --params`` read,
with the fit report in its header (the residual of each loop when the CSV has a
``loop`` column numbering them, 0 for history).  ``--plot
FILE.png`` draws data and model.  Exit 0 on a converged fit (the file
written), 1 if the fit did not converge, 2 on bad input.  A fit that did not
converge is reported (why, in the estimator's words) and its model written only
with ``--write-unconverged``, marked so in the file's header: never silently as a
usable file.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any, List, Optional, Tuple

import numpy as np

from afm_msgs_py.parameters import format_parameter_file
from afm_stage_sim.errors import AfmStageError, InputDataError
from afm_stage_sim.hysteresis.densities import DENSITY_KINDS
from afm_stage_sim.hysteresis.schema import model_to_parameters
from afm_stage_sim.io.output import refuse_unconverged
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

__all__ = ['main', 'load_bag', 'load_bag_displacement', 'bag_period', 'time_steps']


def load_bag(path: str) -> Tuple[np.ndarray, np.ndarray]:
    """Return ``(E, P)`` from the recorded ``stage/truth`` of a bag (every stamp once)."""
    from afm_msgs_py.bag import BagReader
    from afm_msgs_py.bag.reader import stamp_of
    from afm_msgs_py.errors import BagError
    try:
        reader = BagReader(path)
        topic = next((t for t in reader.topics if t.endswith('/stage/truth')), None)
        if topic is None or reader.counts.get(topic, 0) == 0:
            raise InputDataError(f'bag {path} has no stage/truth messages; identification '
                                 'needs the recorded field and polarization of the truth')
        rows: dict = {}
        for msg in reader.messages([topic]):
            ns = stamp_of(msg.data)
            if ns not in rows:
                d = reader.decode(msg)
                values = dict(zip(d.name, d.position))
                rows[ns] = (values.get('field', np.nan), values.get('polarization', np.nan))
    except BagError as err:
        raise InputDataError(str(err)) from err
    data = np.array([rows[k] for k in sorted(rows)][1:])   # the first has no applied field
    return data[:, 0], data[:, 1]


def _loop_residuals(model, E: np.ndarray, P: np.ndarray, loops: np.ndarray) -> str:
    """Return the residual (4.1) of each numbered loop (a CSV's ``loop`` column; 0 = history)."""
    from afm_stage_sim.hysteresis.hem import RelayHysteresis
    error = RelayHysteresis(model).run(E) - P
    parts = [f'loop {int(n)}: {np.sqrt(np.mean(error[loops == n] ** 2)):.4g}'
             for n in np.unique(loops) if n > 0]
    return 'residual (4.1) per loop (C/m^2): ' + ', '.join(parts)


class _ProgressBar:
    """The progress helper's bar, fed by the fits' progress callback."""

    def __init__(self, enabled: bool) -> None:
        self._bar: Any = None
        self._enabled = enabled

    def __call__(self, done: int, total: int, what: str) -> None:
        if self._bar is None:
            self._bar = progress(total or None, what, enabled=self._enabled,
                                 unit='solve' if not total else 'eval')
        self._bar.set_description(what, refresh=False)
        self._bar.update(done - self._bar.n if done > self._bar.n else 1)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def load_bag_displacement(path: str, dynamic: bool = False) -> Tuple[np.ndarray, np.ndarray]:
    """Return ``(E, P)`` from a bag's field commands and measured displacement.

    ``P`` comes through the lumped rod of the bag's recorded ``stage_sim``
    parameters: ``y / (gamma_r / k)``, or with ``dynamic`` its ODE inverted
    (:func:`afm_stage_sim.identification.estimators.polarization_from_displacement`).  The field
    held over ``[t_k, t_k+1)`` pairs with the displacement at ``t_k+1``.
    """
    from afm_msgs_py.bag.runs import read_run
    from afm_msgs_py.errors import BagError
    from afm_stage_sim.identification.estimators import polarization_from_displacement
    from afm_stage_sim.io.parameter_file import parse_parameters, select_node
    from afm_stage_sim.plant.schema import stage_from_parameters
    try:
        run = read_run(path)
    except BagError as err:
        raise InputDataError(str(err)) from err
    text = next((t for node, t in run.parameters.items() if node.endswith('stage_sim')), None)
    if text is None:
        raise InputDataError(f'bag {path} holds no stage_sim parameters; the displacement '
                             'needs the actuator they describe (record with the recorder, which '
                             'stores every node\'s parameters)')
    actuator = stage_from_parameters(select_node(parse_parameters(text, path), 'stage_sim'),
                                     strict=False).actuator
    E, y = run.field[:-1], run.measurement[1:]
    keep = np.isfinite(E) & np.isfinite(y)
    if keep.sum() < 2:
        raise InputDataError(f'bag {path} has no field commands with measurements after them')
    E, y = E[keep], y[keep]
    if dynamic:
        period = float(np.median(np.diff(run.time)))
        return E, polarization_from_displacement(y, period, rod=actuator.design_plant())
    return E, y / actuator.static_gain


def bag_period(path: str) -> float:
    """Return the median sample period (s) of a recorded run."""
    from afm_msgs_py.bag.runs import read_run
    from afm_msgs_py.errors import BagError
    try:
        run = read_run(path)
    except BagError as err:
        raise InputDataError(str(err)) from err
    period = float(np.median(np.diff(run.time))) if run.time.size > 1 else 0.0
    if not period > 0.0:
        raise InputDataError(f'bag {path} has no two samples apart in time')
    return period


def time_steps(t: np.ndarray) -> np.ndarray:
    """Return the step ``dt_k = t_k - t_k-1`` (s) ending at each sample (the first repeats)."""
    if t.size < 2:
        raise InputDataError('the time column needs at least two samples')
    steps = np.diff(t)
    if not np.all(steps > 0.0):
        k = int(np.flatnonzero(~(steps > 0.0))[0]) + 1
        raise InputDataError(f'time t must increase from sample to sample; t[{k}] = {t[k]!r} '
                             f'follows t[{k - 1}] = {t[k - 1]!r}')
    return np.r_[steps[0], steps]


def _fit_rate_independent(identify: Any, args: argparse.Namespace, E: np.ndarray,
                          P: np.ndarray, common: dict) -> Tuple[Any, dict]:
    """Return the fit of ``--density`` and the density arrays its parameter file needs."""
    if args.density == 'lognormal_normal':
        return identify.fit_lognormal_normal(E, P, **common), {}
    if args.density == 'general':
        fit = identify.fit_general(E, P, **common)
        return fit, {'nu_1': fit.parameters['nu_1'], 'nu_2': fit.parameters['nu_2']}
    fit = identify.fit_joint(E, P, regularize=args.regularize, alpha=args.alpha, eta=args.eta,
                             rcond=args.rcond, **common)
    return fit, {'nu': fit.parameters['nu']}


def _parser() -> argparse.ArgumentParser:
    """Return the command line of ``afm-identify``."""
    parser = argparse.ArgumentParser(prog='afm-identify', description=__doc__.split('\n')[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument('--input', help='CSV with columns t, E, P')
    source.add_argument('--bag', help='recorded bag (stage/truth field and polarization)')
    parser.add_argument('--signal', choices=('polarization', 'displacement'),
                        default='polarization', help='--bag: fit the truth\'s polarization, '
                        'or the measured displacement through the recorded rod')
    parser.add_argument('--dynamic', action='store_true',
                        help='--signal displacement: invert the rod ODE, not P = y / gain')
    parser.add_argument('--density', required=True, choices=DENSITY_KINDS)
    parser.add_argument('--N', type=int, default=24, help='quadrature nodes per direction '
                        '(a multiple of 4)')
    parser.add_argument('--Ec-max', type=float, default=4.0e6, help='coercive-field range, V/m')
    parser.add_argument('--Ee-max', type=float, default=6.0e5, help='effective-field range, V/m')
    parser.add_argument('--regularize', action='store_true',
                        help='joint: Tikhonov (3.31), alpha by GCV unless --alpha')
    parser.add_argument('--alpha', type=float, help='joint: this Tikhonov alpha')
    parser.add_argument('--eta', type=float, help='joint: fix eta (V m/C) instead of searching')
    parser.add_argument('--rcond', type=float, default=1e-7,
                        help='joint: singular values below rcond x the largest are dropped '
                        '(3.27)')
    parser.add_argument('--thermal', action='store_true',
                        help='general densities with thermal activation (2.8)-(2.14): also '
                        'fit eta, beta and tau; --decimate then thins the objective only')
    parser.add_argument('--beta', type=float, default=5e-3,
                        help='--thermal: start value of beta, C/m^2')
    parser.add_argument('--tau', type=float, default=1e-3,
                        help='--thermal: start value of tau, s')
    parser.add_argument('--decimate', type=int, default=1, help='use every n-th sample')
    parser.add_argument('--node', default='inverse_filter', help='node name of the output file')
    parser.add_argument('--output', required=True, help='parameter file to write')
    parser.add_argument('--plot', help='PNG of data vs model and the identified weights')
    parser.add_argument('--force', action='store_true', help='overwrite the output')
    parser.add_argument('--write-unconverged', action='store_true',
                        help='write the best model of a fit that did not converge (exit 1 '
                        'still); without it nothing is written then')
    add_progress_options(parser)
    return parser


def _check_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse options that do not go together (``parser.error``: exit 2)."""
    joint_only = [name for name, given in (('--regularize', args.regularize),
                                           ('--alpha', args.alpha is not None),
                                           ('--eta', args.eta is not None),
                                           ('--rcond', args.rcond != 1e-7)) if given]
    if args.density != 'joint' and joint_only:
        parser.error(f'{", ".join(joint_only)} apply to --density joint only')
    if (args.signal == 'displacement' or args.dynamic) and not args.bag:
        parser.error('--signal displacement and --dynamic apply to --bag input')
    if args.dynamic and args.signal != 'displacement':
        parser.error('--dynamic needs --signal displacement')
    if args.thermal and args.density != 'general':
        parser.error('--thermal fits general densities: give --density general')
    if not args.thermal and (args.beta != 5e-3 or args.tau != 1e-3):
        parser.error('--beta and --tau apply to --thermal only')
    if args.decimate < 1:
        parser.error(f'--decimate must be >= 1, got {args.decimate}')


def _fit(args: argparse.Namespace) -> Tuple[Any, ...]:
    """Read the data and fit; return ``(E, P, loops, steps, fit, arrays)``."""
    from afm_stage_sim.identification import estimators as identify
    from afm_stage_sim.io.samples import read_columns
    loops = None
    if args.input:
        cols = read_columns(args.input, ('t', 'E', 'P'), optional=('loop',))
        E, P = cols['E'], cols['P']
        steps = time_steps(cols['t']) if args.thermal else None
        loops = cols.get('loop')
        if loops is not None and not args.thermal:
            loops = loops[::args.decimate]
    else:
        if args.signal == 'displacement':
            E, P = load_bag_displacement(args.bag, dynamic=args.dynamic)
        else:
            E, P = load_bag(args.bag)
        steps = np.full(E.size, bag_period(args.bag)) if args.thermal else None
    bar = _ProgressBar(progress_enabled(args))
    common = dict(N=args.N, Ec_max=args.Ec_max, Ee_max=args.Ee_max, progress=bar)
    if args.thermal:
        # The relaxation ODE steps with the sampling: decimation thins the objective.
        from afm_stage_sim.identification.thermal import fit_thermal
        E, P = identify.check_data(E, P)
        use = np.zeros(E.size, dtype=bool)
        use[::args.decimate] = True
        assert steps is not None
        fit = fit_thermal(E, P, steps, beta=args.beta, tau=args.tau, use=use, **common)
        arrays = {'nu_1': fit.parameters['nu_1'], 'nu_2': fit.parameters['nu_2']}
    else:
        E, P = identify.check_data(E[::args.decimate], P[::args.decimate])
        fit, arrays = _fit_rate_independent(identify, args, E, P, common)
    bar.close()
    return E, P, loops, steps, fit, arrays


def _report(args: argparse.Namespace, fit: Any, E: np.ndarray, P: np.ndarray,
            loops: Optional[np.ndarray]) -> str:
    """Return the fit report (also the output file's header)."""
    report = (f'identified by afm-identify from {args.input or args.bag} ({E.size} samples)\n'
              f'density {args.density}{" with thermal activation" if args.thermal else ""}, '
              f'N = {args.N}: residual (4.1) R = {fit.residual:.4g} '
              f'C/m^2, {"converged" if fit.converged else "NOT CONVERGED"} after '
              f'{fit.evaluations} evaluations ({fit.message})')
    if args.density == 'joint':
        report += (f'\nSVD reduction (3.25)-(3.30): rank {fit.parameters["rank"]} of '
                   f'{args.N ** 2} kernels; Tikhonov alpha = {fit.parameters["alpha"]:.4g}'
                   f'{" (GCV)" if args.regularize and args.alpha is None else ""}')
    if args.thermal:
        th = fit.model.thermal
        assert th is not None
        report += (f'\nthermal activation: beta = {th.beta:.4g} C/m^2, tau = {th.tau:.4g} s '
                   f'(rate-independent start: R = {fit.parameters["start_residual"]:.4g})')
    elif loops is not None:
        report += '\n' + _loop_residuals(fit.model, E, P, loops)
    return report


def main(argv: Optional[List[str]] = None) -> int:
    """Run one fit; see the module docstring for the exit status."""
    parser = _parser()
    args = parser.parse_args(argv)
    _check_options(parser, args)
    if os.path.exists(args.output) and not args.force:
        print(f'afm-identify: error: {args.output} exists; use --force to overwrite',
              file=sys.stderr)
        return 2
    try:
        E, P, loops, steps, fit, arrays = _fit(args)
    except (AfmStageError, OSError) as err:
        print(f'afm-identify: error: {err}', file=sys.stderr)
        return 2
    report = _report(args, fit, E, P, loops)
    if args.plot:
        from afm_stage_sim.io.plots import plot_fit
        plot_fit(args.plot, E, P, fit.model, dt=steps)
    print(report)
    if refuse_unconverged('afm-identify', fit.converged, fit.message, args.output,
                          args.write_unconverged):
        return 1
    params = model_to_parameters(fit.model, **arrays)
    with open(args.output, 'w', encoding='utf-8') as f:
        f.write(format_parameter_file(args.node, params, header=report))
    print(f'eta = {fit.model.eta:.6g} V m/C; wrote {args.output}'
          f'{"" if fit.converged else " (NOT CONVERGED)"}')
    return 0 if fit.converged else 1


if __name__ == '__main__':
    sys.exit(main())
