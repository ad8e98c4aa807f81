"""``afm-sim``: the closed loop of Figure 6.1 offline (one process, no DDS).

Reads the same parameter file as the nodes (sections ``stage_sim``,
``controller``, ``inverse_filter``, ``reference``), runs the loop for
``--duration`` simulated seconds and writes the run as a bag (``--bag``: the
same topics, types and stamps as a recording of the ROS graph, log time =
simulated time, the parameters stored) and/or a CSV (``--output``: t, r, y,
u_true, command, field), then prints the tracking errors after ``--after``
seconds.
``--filter none`` is the thesis's no-disturbance case (no filter, no
hysteresis).  A reference above the loop's Nyquist frequency or beyond the stage's
travel is refused; a run that sat at its limits most of the time, or did not follow the
reference's variation, ends with a ``WARNING`` line on stderr
(:mod:`afm_controllers.loop.run_checks`).  Exit 2 on bad input, with a message.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Dict, List, Optional

import numpy as np

from afm_controllers.loop.engine import build_loop, judged, load_closed_loop, loop_steps, simulate
from afm_controllers.errors import ControllerError
from afm_controllers.loop.metrics import tracking_errors
from afm_controllers.loop.run_checks import check_reference, run_warnings, stage_travel
from afm_controllers.plots import plot_run
from afm_controllers.schema import CONTROLLER_TYPES
from afm_msgs_py.bag.runs import write_run
from afm_msgs_py.errors import BagError
from afm_msgs_py.cli.pipes import tolerate_closed_stdout
from afm_msgs_py.parameters import format_parameter_file
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.output import check_output_file
from afm_stage_sim.io.paths import PATH_PARAMETERS, portable_path
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled
from afm_stage_sim.io.samples import write_columns

__all__ = ['main']


def main(argv: Optional[List[str]] = None) -> int:
    """Run; exit 0, or 2 with a message on bad input."""
    tolerate_closed_stdout()
    parser = argparse.ArgumentParser(prog='afm-sim', description=__doc__.split('\n')[0])
    parser.add_argument('--params', required=True, help='closed-loop parameter file')
    parser.add_argument('--controller', choices=CONTROLLER_TYPES, help='override controller.type')
    parser.add_argument('--filter', choices=('model', 'linear', 'none'),
                        help='override filter.type (none: no filter, no hysteresis)')
    parser.add_argument('--duration', type=float, default=6.0, help='simulated seconds')
    parser.add_argument('--after', type=float, default=3.0,
                        help='errors are measured from this time on, s')
    parser.add_argument('--output', help='CSV of the run')
    parser.add_argument('--force', action='store_true', help='overwrite the CSV')
    parser.add_argument('--bag', help='bag folder to write the run to (must not exist)')
    parser.add_argument('--decimation', type=int, default=1,
                        help='write every n-th step to the bag (small reference bags)')
    parser.add_argument('--describe', action=argparse.BooleanOptionalAction, default=True,
                        help='give the describing-function verdict: whether the hysteresis '
                             'through the filter closes a limit cycle (default; its table of '
                             'the stage and filter is computed once, seconds, then cached)')
    parser.add_argument('--plot', help='PNG of the run: reference, true and measured '
                        'displacement, error, field')
    add_progress_options(parser)
    args = parser.parse_args(argv)
    if not args.output and not args.bag and not args.plot:
        parser.error('give --bag DIR, --output FILE.csv and/or --plot FILE.png')
    if args.bag and os.path.exists(args.bag):
        print(f'afm-sim: error: bag {args.bag} exists already; choose a new folder',
              file=sys.stderr)
        return 2
    try:        # before the run: a result that cannot be written wastes it
        for path in (args.output, args.plot, args.bag):
            if path:
                check_output_file(path, overwrite=args.force)
    except (AfmStageError, FileExistsError) as err:
        print(f'afm-sim: error: {err}', file=sys.stderr)
        return 2
    try:
        sec = load_closed_loop(args.params)
        parts = build_loop(sec, controller=args.controller, filter_kind=args.filter)
        steps = loop_steps(args.duration, args.after, parts.stage.period)
        check_reference(parts.reference, parts.stage.period, steps * parts.stage.period,
                        stage_travel(parts.stage, parts.controller_params))
        if args.describe:           # after the refusals: a run refused costs nothing more
            parts = judged(parts)
        ctl_params, filt_params, report = (parts.controller_params, parts.filter_params,
                                           parts.report)
        with progress(steps, 'afm-sim', enabled=progress_enabled(args)) as bar:
            run = simulate(parts, steps, on_progress=bar.update)
        if args.output:
            write_columns(args.output, {'t': run.time, 'r': run.reference,
                                        'y': run.measurement, 'u_true': run.displacement,
                                        'command': run.command, 'field': run.field},
                          overwrite=args.force)
        if args.bag:
            _write_bag(args.bag, run, sec, ctl_params, filt_params, args.decimation)
        if args.plot:
            plot_run(args.plot, run, after=args.after,
                     title=f'{ctl_params.get("controller.type", "pi")} / '
                           f'{filt_params.get("filter.type", "model")}')
    except (AfmStageError, ControllerError, BagError, FileExistsError) as err:
        print(f'afm-sim: error: {err}', file=sys.stderr)
        return 2
    rms, worst = tracking_errors(run, args.after)
    for line in run_warnings(run, parts.controller, args.after):
        print(f'afm-sim: WARNING: {line}', file=sys.stderr)
    print(report)
    if args.describe and parts.verdict is None:
        print('describing function: nothing to describe (no filter, so no hysteresis, or no '
              'linear law)')
    wrote = ' and '.join(p for p in (args.bag, args.output, args.plot) if p)
    print(f'tracking error after {args.after} s: RMS {rms * 1e6:.3f} um, max {worst * 1e6:.3f} um;'
          f' wrote {wrote}')
    return 0


def _write_bag(path: str, run, sections: Dict[str, Dict[str, object]],
               ctl_params: Dict[str, object], filt_params: Dict[str, object],
               decimation: int) -> None:
    """Write the run as a contract bag with the effective parameters of each node."""
    effective = dict(sections, controller=ctl_params, inverse_filter=filt_params)
    for node in ('controller', 'inverse_filter'):   # the stage's period, not theirs
        effective[node] = {k: v for k, v in effective[node].items() if k != 'control_period'}
    # Stored as a node's dump stores them: a path that means the same on any machine.
    effective = {node: {k: portable_path(v) if k in PATH_PARAMETERS and isinstance(v, str)
                        else v for k, v in values.items()}
                 for node, values in effective.items()}
    parameters = {f'/{node}': format_parameter_file(node, values)
                  for node, values in effective.items()}
    clamps = int(np.sum(run.clamped))
    counters = {'stage_sim': {'steps': len(run.time), 'clamped': clamps, 'late_commands': 0,
                              'engine': 'offline'}}
    write_run(path, run._asdict(), parameters, counters, decimation=decimation)


if __name__ == '__main__':
    sys.exit(main())
