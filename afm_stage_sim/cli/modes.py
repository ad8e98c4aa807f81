"""``afm-modes``: the configured actuator's natural frequencies and static gain.

Reads a stage section of a parameter file (the one ``stage_sim`` reads) and
prints the first ``--count`` undamped natural frequencies of its actuator
(rod: lumped or complete; shell: every Fourier mode of ``shell.fourier_modes``,
each frequency with its wave number ``n``) and the static gain, tip
displacement per polarization.  ``--json`` prints
``{"actuator": ..., "frequencies_hz": [...], "static_gain": ...}`` (plus
``"fourier_modes"``, the ``n`` of each frequency, for the shell).  Exit 2 with
one line on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, Dict, List, Optional

from afm_stage_sim.errors import AfmStageError, ParameterFileError
from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
from afm_stage_sim.plant.schema import stage_from_parameters
from afm_stage_sim.plant.shell import Shell, shell_frequencies

__all__ = ['main', 'actuator_modes']


def _section(path: str, node: Optional[str]) -> Dict[str, Any]:
    sections = load_parameter_file(path)
    if node is not None:
        return select_node(sections, node)
    if '/stage_sim' in sections:
        return sections['/stage_sim']
    for section in sections.values():
        if any(k == 'actuator' or k.startswith(('rod.', 'shell.')) for k in section):
            return section
    raise ParameterFileError(f'{path} has no /stage_sim section and none with actuator, rod.* '
                             f'or shell.* parameters; sections: {", ".join(sections)} '
                             '(choose one with --node)')


def actuator_modes(params: Dict[str, Any], count: int) -> Dict[str, Any]:
    """Return the report of the stage section ``params`` (validated as ``stage_sim`` does)."""
    if count < 1:
        raise ParameterFileError(f'--count must be at least 1, got {count}')
    actuator = stage_from_parameters(params).actuator
    report: Dict[str, Any] = {'actuator': actuator.kind}
    if isinstance(actuator, Shell):
        modes = [int(n) for n in params.get('shell.fourier_modes', [0])]
        found = shell_frequencies(actuator.params, actuator.splines, modes, count)
        report['frequencies_hz'] = [f for _, f in found]
        report['fourier_modes'] = [n for n, _ in found]
    else:
        report['frequencies_hz'] = [float(f) for f in actuator.natural_frequencies(count)]
    report['static_gain'] = actuator.static_gain
    return report


def main(argv: Optional[List[str]] = None) -> int:
    """Print the modes; exit 0, or 2 with one line on bad input."""
    parser = argparse.ArgumentParser(prog='afm-modes', description=__doc__.split('\n')[0])
    parser.add_argument('--params', required=True, help='parameter file with a stage section')
    parser.add_argument('--node', help='node section (default: /stage_sim, else the first '
                        'with actuator parameters)')
    parser.add_argument('--count', type=int, default=6, help='frequencies to print')
    parser.add_argument('--json', action='store_true', help='one JSON object on stdout')
    args = parser.parse_args(argv)
    try:
        report = actuator_modes(_section(args.params, args.node), args.count)
    except AfmStageError as err:
        print(f'afm-modes: error: {err}', file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report))
        return 0
    print(f'actuator: {report["actuator"]}; static gain {report["static_gain"]:.6g} m per '
          f'C/m^2 ({report["static_gain"] * 0.37 * 1e6:.2f} um at P = 0.37 C/m^2)')
    modes = report.get('fourier_modes')
    for index, f in enumerate(report['frequencies_hz'], 1):
        n = f'  (n = {modes[index - 1]})' if modes else ''
        print(f'  mode {index}: {f:12.1f} Hz{n}')
    if len(report['frequencies_hz']) < args.count:
        print(f'  (the {report["actuator"]} model has {len(report["frequencies_hz"])} '
              'mode(s))')
    return 0


if __name__ == '__main__':
    sys.exit(main())
