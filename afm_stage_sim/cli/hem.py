"""``afm-hem``: evaluate, invert, plot and benchmark the hysteresis model.

Subcommands::

    afm-hem forward --params FILE --input IN.csv --output OUT.csv   # t,E -> t,E,P
    afm-hem inverse --params FILE --input IN.csv --output OUT.csv   # t,P -> t,P,E,status
    afm-hem loops   --params FILE --output loops.png                # Figure 4.1 family
    afm-hem bench                                                    # speed table

Bad input exits with status 2 and a message saying what was wrong; no partial
output is written.
"""

from __future__ import annotations

import argparse
import re
import sys
from typing import TYPE_CHECKING, List, Optional

from afm_msgs_py.cli.pipes import tolerate_closed_stdout
from afm_stage_sim.errors import AfmStageError, InputDataError
from afm_stage_sim.io.output import check_output_file
from afm_stage_sim.io.progress import add_progress_options

if TYPE_CHECKING:
    import numpy as np

    from afm_stage_sim.hysteresis.model import HysteresisModel

# The model, numpy and numba are imported by the subcommands that run them, so that
# --help and a refused argument answer at once.

__all__ = ['main']

_NEGATIVE_NUMBER = re.compile(r'^-(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$')


def _load_model(args: argparse.Namespace) -> HysteresisModel:
    from afm_stage_sim.hysteresis.schema import model_from_parameters
    from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
    params = select_node(load_parameter_file(args.params), args.node)
    return model_from_parameters(params)


def _time_steps(t: np.ndarray) -> np.ndarray:
    import numpy as np
    if t.size < 2:
        raise InputDataError('the thermal model needs at least two rows to know its time step')
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        raise InputDataError(f'column t must increase strictly; line {bad[0] + 3} has '
                             f't = {t[bad[0] + 1]!r} after {t[bad[0]]!r}')
    # The first sample is held for one interval, like the others.
    return np.concatenate([dt[:1], dt])


def _forward(args: argparse.Namespace) -> int:
    from afm_stage_sim.hysteresis.hem import RelayHysteresis
    from afm_stage_sim.io.samples import read_columns, write_columns
    check_output_file(args.output, overwrite=args.force)
    model = _load_model(args)
    data = read_columns(args.input, ('t', 'E'))
    if model.thermal is not None:
        from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
        P = ThermalHysteresis(model).run(data['E'], _time_steps(data['t']))
    else:
        P = RelayHysteresis(model).run(data['E'])
    write_columns(args.output, {'t': data['t'], 'E': data['E'], 'P': P}, overwrite=args.force)
    return 0


def _inverse(args: argparse.Namespace) -> int:
    import numpy as np

    from afm_stage_sim.hysteresis.hem import InverseStatus, RelayHysteresis
    from afm_stage_sim.io.samples import read_columns, write_columns
    check_output_file(args.output, overwrite=args.force)
    model = _load_model(args)
    if model.thermal is not None:
        raise InputDataError('afm-hem inverse inverts the rate-independent model (Algorithms '
                             '5-7); set hysteresis.thermal.enabled: false in the parameter file')
    data = read_columns(args.input, ('t', 'P'))
    hem = RelayHysteresis(model, field_limits=tuple(args.field_limits)
                          if args.field_limits else None)
    res = hem.inverse(data['P'], out_of_range=args.out_of_range)
    write_columns(args.output, {'t': data['t'], 'P': data['P'], 'E': res.field,
                                'status': res.status}, overwrite=args.force,
                  formats={'status': 'd'})
    counts = np.bincount(res.status, minlength=len(InverseStatus))
    summary = ', '.join(f'{s.name.lower()}={counts[s]}' for s in InverseStatus if counts[s])
    print(f'{args.output}: {res.field.size} fields ({summary})')
    return 0


def _loops(args: argparse.Namespace) -> int:
    from afm_stage_sim.io.plots import plot_loop_family
    check_output_file(args.output, overwrite=args.force)
    model = _load_model(args)
    plot_loop_family(model, args.output, E_max=args.amplitude)
    print(f'wrote {args.output}')
    return 0


def _bench(args: argparse.Namespace) -> int:
    from afm_stage_sim.bench.hem import format_table, run_benchmark
    from afm_stage_sim.io.progress import progress, progress_enabled
    with progress(4, 'afm-hem bench', enabled=progress_enabled(args), unit='part') as bar:
        result = run_benchmark(quick=args.quick,
                               batch_samples=100_000 if args.quick else 1_000_000,
                               on_progress=lambda: bar.update(1))
    print(format_table(result))
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='afm-hem', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)

    def with_params(p: argparse.ArgumentParser) -> None:
        p.add_argument('--params', required=True,
                       help='ROS 2 parameter file with hysteresis.* parameters')
        p.add_argument('--node', help='node section to read (default: the first one with '
                                      'hysteresis parameters)')
        p.add_argument('--force', action='store_true', help='overwrite an existing output')

    p = sub.add_parser('forward', help='P(E) for a CSV with columns t (s), E (V/m)')
    with_params(p)
    p.add_argument('--input', required=True)
    p.add_argument('--output', required=True)
    p.set_defaults(func=_forward)

    p = sub.add_parser('inverse', help='E(P) for a CSV with columns t (s), P (C/m^2)')
    with_params(p)
    p.add_argument('--input', required=True)
    p.add_argument('--output', required=True)
    p.add_argument('--field-limits', nargs=2, type=float, metavar=('E_MIN', 'E_MAX'),
                   help='field limits in V/m (default: where every kernel is switched)')
    # Let "-3e6" be a value, not an option (argparse only knows "-3" and "-.5").
    p._negative_number_matcher = _NEGATIVE_NUMBER
    p.add_argument('--out-of-range', choices=('clamp', 'raise'), default='clamp',
                   help='unreachable targets: clamp to the limits (status column says so) '
                        'or fail')
    p.set_defaults(func=_inverse)

    p = sub.add_parser('loops', help='plot the Figure 4.1 loop family to a PNG')
    with_params(p)
    p.add_argument('--output', required=True)
    p.add_argument('--amplitude', type=float, default=2.5e6, help='major-loop field, V/m')
    p.set_defaults(func=_loops)

    p = sub.add_parser('bench', help='print the speed table')
    p.add_argument('--quick', action='store_true', help='fewer samples (smoke run)')
    add_progress_options(p)
    p.set_defaults(func=_bench)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point; returns the exit status (2 for bad input)."""
    tolerate_closed_stdout()
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except (AfmStageError, FileExistsError) as err:
        print(f'afm-hem {args.command}: error: {err}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
