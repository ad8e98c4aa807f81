"""``afm-fidelity``: the numerical examples of thesis Chapters 5 and 6, regenerated.

Runs each case offline on the truth stage of ``--params`` (sensor noise on)
and writes ``OUTPUT/fidelity.md`` (the table) and one PNG per case (reference,
true and measured displacement, tracking error, field, as ``afm-sim --plot``
draws a run), then prints the table; a terminal shows the cases' progress.  Cases:

* Figs. 5.4-5.5: P and PI at 1 Hz without disturbance (no filter, no hysteresis);
* Figs. 5.6-5.9: PI at 1 and 10 Hz with ``d`` from inversion error (model
  filter) and from uncompensated hysteresis (linear filter);
* Figs. 6.6-6.11: H2 and H-infinity at 0.25 Hz with the three disturbance
  cases (model filter, linear filter, none).

* beyond the thesis: H-infinity with the model inverse at 10 Hz.

Errors are of the true displacement after the transient (1 Hz and 10 Hz: from
0.4 s; 0.25 Hz: from 3 s).  Goals (max error): < 0.2 um for the model-inverse
cases at 1 Hz (PI) and 0.25 Hz (H2, H-infinity) -- the thesis reached < 2 um --,
< 1 um for H-infinity with the model inverse at 10 Hz, and < 2 um (the thesis's
figure) for H2 and H-infinity with the uncompensated hysteresis at 0.25 Hz.
A second table gives each case's sampled-loop margins against the hysteresis's
small-signal gain span through its filter (:mod:`afm_controllers.design.margins`) and
the describing function's verdict (:mod:`afm_controllers.design.describing`); a third,
the controller x filter x reference matrix of
:mod:`afm_controllers.study.robustness_matrix`: each law and filter on the Chapter 5-6
references, a step, and triangles and a sine at scan rates, beside its verdict.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import List, Optional, Tuple

from afm_controllers.loop.engine import load_closed_loop
from afm_controllers.errors import ControllerError
from afm_controllers.loop.loop import run_closed_loop
from afm_controllers.design.margins import LoopMargins, filter_gain_span
from afm_controllers.loop.metrics import tracking_errors
from afm_controllers.plots import plot_run
from afm_controllers.filters.reference import Reference
from afm_controllers.schema import make_controller, make_filter
from afm_controllers.study.robustness_matrix import (MATRIX_CONTROLLERS, MATRIX_REFERENCES,
                                                     matrix_table, robustness_matrix)
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled
from afm_stage_sim.plant.schema import stage_from_parameters

__all__ = ['main', 'CASES', 'GOALS']

#: (figure, controller, filter, frequency Hz) -- filter 'none' = no disturbance d.
CASES = (
    ('5.4', 'p', 'none', 1.0), ('5.5', 'pi', 'none', 1.0),
    ('5.6', 'pi', 'model', 1.0), ('5.7', 'pi', 'linear', 1.0),
    ('5.8', 'pi', 'model', 10.0), ('5.9', 'pi', 'linear', 10.0),
    ('6.6', 'h2', 'model', 0.25), ('6.7', 'h2', 'linear', 0.25), ('6.8', 'h2', 'none', 0.25),
    ('6.9', 'hinf', 'model', 0.25), ('6.10', 'hinf', 'linear', 0.25),
    ('6.11', 'hinf', 'none', 0.25), ('(6.9 at 10 Hz)', 'hinf', 'model', 10.0),
)
#: Maximum-error goals (m) by (controller, filter, frequency).
GOALS = {('pi', 'model', 1.0): 0.2e-6, ('h2', 'model', 0.25): 0.2e-6,
         ('hinf', 'model', 0.25): 0.2e-6, ('hinf', 'model', 10.0): 1.0e-6,
         ('h2', 'linear', 0.25): 2.0e-6, ('hinf', 'linear', 0.25): 2.0e-6}
_D = {'model': 'd from inversion error', 'linear': 'd from uncompensated hysteresis',
      'none': 'no d'}


def _reference(frequency: float) -> Reference:
    if frequency >= 1.0:
        return Reference('crcs', r0=0.0, r1=15e-6, t1=0.05, t2=0.15, t3=0.2, amplitude=10e-6,
                         frequency=frequency)
    return Reference('crcs', r0=0.0, r1=15e-6, t1=0.5, t2=1.5, t3=2.0, amplitude=10e-6,
                     frequency=frequency)


def main(argv: Optional[List[str]] = None) -> int:
    """Run all cases; exit 2 on bad input."""
    parser = argparse.ArgumentParser(prog='afm-fidelity', description=__doc__.split('\n')[0])
    parser.add_argument('--params', default='config/closed_loop.yaml')
    parser.add_argument('--output', default='docs/fidelity')
    add_progress_options(parser)
    args = parser.parse_args(argv)
    matrix_runs = len(MATRIX_CONTROLLERS) * 2 * len(MATRIX_REFERENCES)
    bar = progress(len(CASES) + matrix_runs, 'afm-fidelity', enabled=progress_enabled(args),
                   unit='run')
    try:
        sec = load_closed_loop(args.params)
        out = Path(args.output)
        out.mkdir(parents=True, exist_ok=True)
        rows = []
        robustness: List[Tuple[str, str, str, Tuple[float, float], Optional[LoopMargins]]] = []
        for fig, kind, filt, freq in CASES:
            t0 = time.monotonic()
            stage = stage_from_parameters(sec['stage_sim'])
            inverse = None if filt == 'none' else make_filter(dict(sec['inverse_filter'],
                                                                   control_period=stage.period,
                                                                   **{'filter.type': filt}))
            span = filter_gain_span(stage, inverse)
            controller, _ = make_controller(dict(sec['controller'], control_period=stage.period,
                                                 **{'controller.type': kind,
                                                    'design.gain_span': list(span)}),
                                            actuator=stage.actuator)
            robustness.append((fig, kind, filt, span, controller.margins))
            ref = _reference(freq)
            duration, after = (1.4, 0.4) if freq >= 1.0 else (6.0, 3.0)
            run = run_closed_loop(stage, controller, inverse, ref, int(round(duration /
                                                                             stage.period)))
            rms, worst = tracking_errors(run, after)
            goal = GOALS.get((kind, filt, freq))
            rows.append((fig, kind, _D[filt], freq, rms, worst, goal, time.monotonic() - t0))
            name = fig.strip('()').replace(' at ', '_').replace(' ', '').replace('.', '_')
            plot_run(str(out / f'fig_{name}.png'), run, after=after,
                     title=f'Fig. {fig}: {kind.upper()} at {freq:g} Hz, {_D[filt]}')
            bar.update(1)
        matrix = robustness_matrix(sec, on_row=lambda row: bar.update(1))
    except (AfmStageError, ControllerError) as err:
        print(f'afm-fidelity: error: {err}', file=sys.stderr)
        return 2
    finally:
        bar.close()
    lines = ['| thesis fig. | controller | disturbance | f (Hz) | RMS error (um) | max error (um) '
             '| goal (max) | run (s) |', '|---|---|---|---|---|---|---|---|']
    for fig, kind, d, freq, rms, worst, goal, secs in rows:
        mark = '' if goal is None else \
            f'< {goal * 1e6:g} um: ' + ('met' if worst < goal else '**not met**')
        lines.append(f'| {fig} | {kind} | {d} | {freq:g} | {rms * 1e6:.3f} | {worst * 1e6:.3f} | '
                     f'{mark} | {secs:.1f} |')
    table = '\n'.join(lines)
    verdicts = {(row.controller, row.filter): row.verdict for row in matrix}
    margins = '\n'.join(_margins_table(robustness, verdicts))
    grid = '\n'.join(matrix_table(matrix))
    (out / 'fidelity.md').write_text(
        f'# Chapters 5-6 on the virtual stage\n\nGenerated by `afm-fidelity --params '
        f'{args.params}`.\n\n{table}\n\n## Margins of the sampled loops\n\n'
        'Plant gain k for which the loop (ZOH rod, discrete controller) is stable, against '
        'the small-signal gain span of the hysteresis through the filter, and the '
        'describing function\'s verdict (the hysteresis\'s lag included).\n\n'
        f'{margins}\n\n## Controller x filter x reference\n\n'
        'Errors of the true displacement after the transient; oscillation: the RMS error '
        'above max(20 Hz, 8 f), past the harmonics of the reference a tracking lag lives at '
        '(more than 0.5 um: a limit cycle).\n\n'
        f'{grid}\n')
    print(table)
    print()
    print(margins)
    print()
    print(grid)
    print(f'wrote {out / "fidelity.md"} and {len(rows)} plots')
    return 0


def _margins_table(rows, verdicts) -> List[str]:
    lines = ['| thesis fig. | controller | filter | stable for k in | hysteresis span | '
             'stable with frozen gains | phase margin (deg) | disk margin | unstable '
             'controller poles (Hz) | describing function |',
             '|---|---|---|---|---|---|---|---|---|---|']
    seen = set()
    for fig, kind, filt, span, m in rows:
        if (kind, filt) in seen:
            continue
        seen.add((kind, filt))
        if m is None:
            lines.append(f'| {fig} | {kind} | {filt} | - | - | - | - | - | - | - |')
            continue
        low, high = m.gain_interval
        poles = ', '.join(f'{f:.3g}' for f in m.unstable_controller_poles) or 'none'
        lines.append(f'| {fig} | {kind} | {filt} | ({low:.3g}, {high:.3g}) | '
                     f'({span[0]:.3g}, {span[1]:.3g}) | {"yes" if m.covers(span) else "**no**"} '
                     f'| {m.phase_margin:.1f} | {m.disk_margin:.3g} | {poles} | '
                     f'{verdicts.get((kind, filt), "-")} |')
    return lines


if __name__ == '__main__':
    sys.exit(main())
