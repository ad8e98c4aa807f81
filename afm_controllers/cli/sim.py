"""``afm-sim``: the closed loop of Figure 6.1 offline (one process, no DDS).

Reads the same parameter file as the nodes (sections ``stage_sim``,
``controller``, ``inverse_filter``, ``reference``), runs the loop for
``--duration`` simulated seconds and writes a CSV (t, r, y, u_true, command,
field), then prints the tracking errors after ``--after`` seconds.
``--filter none`` is the thesis's no-disturbance case (no filter, no
hysteresis).  Exit 2 on bad input, with a message.
"""

from __future__ import annotations

import argparse
import sys
from typing import Dict, List, Optional

from afm_controllers.errors import ControllerError
from afm_controllers.loop import run_closed_loop, tracking_errors
from afm_controllers.params import (CONTROLLER_TYPES, make_controller, make_filter,
                                    make_reference)
from afm_stage_sim.csvio import write_columns
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.paramfile import load_parameter_file
from afm_stage_sim.stage_params import stage_from_parameters

__all__ = ['main', 'load_closed_loop']


def load_closed_loop(path: str) -> Dict[str, Dict[str, object]]:
    """Return the four node sections of a closed-loop parameter file (missing: empty)."""
    sections = load_parameter_file(path)
    return {name: dict(sections.get(f'/{name}', {})) for name in
            ('stage_sim', 'controller', 'inverse_filter', 'reference')}


def main(argv: Optional[List[str]] = None) -> int:
    """Run; exit 0, or 2 with a message on bad input."""
    parser = argparse.ArgumentParser(prog='afm-sim', description=__doc__.split('\n')[0])
    parser.add_argument('--params', required=True, help='closed-loop parameter file')
    parser.add_argument('--controller', choices=CONTROLLER_TYPES, help='override controller.type')
    parser.add_argument('--filter', choices=('model', 'linear', 'none'),
                        help='override filter.type (none: no filter, no hysteresis)')
    parser.add_argument('--duration', type=float, default=6.0, help='simulated seconds')
    parser.add_argument('--after', type=float, default=3.0,
                        help='errors are measured from this time on, s')
    parser.add_argument('--output', required=True, help='CSV of the run')
    parser.add_argument('--force', action='store_true', help='overwrite the output')
    args = parser.parse_args(argv)
    try:
        sec = load_closed_loop(args.params)
        stage = stage_from_parameters(sec['stage_sim'])
        ctl_params = dict(sec['controller'], control_period=stage.period)
        if args.controller:
            ctl_params['controller.type'] = args.controller
        controller, report = make_controller(ctl_params)
        filt_params = dict(sec['inverse_filter'])
        if args.filter:
            filt_params['filter.type'] = args.filter
        inverse = None if filt_params.get('filter.type') == 'none' else make_filter(filt_params)
        reference = make_reference(sec['reference'])
        steps = int(round(args.duration / stage.period))
        if steps < 1:
            raise ControllerError(f'--duration must be at least one control period '
                                  f'({stage.period} s)')
        run = run_closed_loop(stage, controller, inverse, reference, steps)
        write_columns(args.output, {'t': run.time, 'r': run.reference, 'y': run.measurement,
                                    'u_true': run.displacement, 'command': run.command,
                                    'field': run.field}, overwrite=args.force)
    except (AfmStageError, ControllerError, FileExistsError) as err:
        print(f'afm-sim: error: {err}', file=sys.stderr)
        return 2
    rms, worst = tracking_errors(run, args.after)
    print(report)
    print(f'tracking error after {args.after} s: RMS {rms * 1e6:.3f} um, max {worst * 1e6:.3f} um;'
          f' wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
