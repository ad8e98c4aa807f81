"""``afm-compare``: compare recorded runs the way the thesis compares experiments.

``afm-compare BAG [BAG ...] [--output DIR]`` reads each bag (a recording of
the ROS graph or a bag of ``afm-sim``) and prints one table row per run: RMS
and max tracking error after the transient, the residual (4.1) / Table 7.1
over the run, the measured error, control effort, time in saturation, clamps,
late and rejected commands, watchdog trips (see :mod:`afm_controllers.loop.metrics`).
With ``--output`` it also writes PNG plots (reference vs displacement, error,
field; runs overlaid, the error one panel per run when the runs' errors differ by more than
20x, :mod:`afm_controllers.plots`) and ``report.md``.  Reading large bags shows progress on
a terminal.  Every chunk's CRC is checked while reading: a damaged bag is
refused with exit 1 and one line naming the damaged span, unless
``--allow-damaged``, which reads around the damage and reports what was
skipped (the ``skipped`` column counts the steps missing from each run; the
notes under the table and ``report.md`` list each damaged part).  Exit 2 with
one line on a missing, unreadable or unsuitable bag.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from afm_controllers.errors import ControllerError
from afm_controllers.loop.metrics import RunMetrics, as_row, run_metrics
from afm_controllers.schema import CONTROLLER_PARAMETERS
from afm_controllers.plots import plot_runs
from afm_msgs_py.bag.runs import ROLES, RunSeries, read_run
from afm_msgs_py.cli.pipes import tolerate_closed_stdout
from afm_msgs_py.errors import BagError, DamagedBagError
from afm_msgs_py.interventions import interventions
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.parameter_file import parse_parameters
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

__all__ = ['main', 'label_of', 'markdown_table']

_PLOTS = ('tracking.png', 'error.png', 'field.png')


def _node_params(run: RunSeries, node: str) -> Dict[str, object]:
    text = run.parameters.get(f'/{node}')
    if not text:
        return {}
    try:
        return parse_parameters(text).get(f'/{node}', {})
    except AfmStageError:
        return {}


def label_of(run: RunSeries) -> str:
    """Return ``controller / filter`` from the run's stored parameters, else its folder."""
    ctl = _node_params(run, 'controller').get('controller.type')
    filt = _node_params(run, 'inverse_filter').get('filter.type')
    name = Path(run.source).name
    return f'{name} ({ctl} / {filt})' if ctl and filt else name


def _limits(run: RunSeries) -> Tuple[float, float]:
    stage = _node_params(run, 'stage_sim')
    return (float(stage.get('amplifier.E_min', -3.0e6)),  # type: ignore[arg-type]
            float(stage.get('amplifier.E_max', 3.0e6)))  # type: ignore[arg-type]


def _controller_limits(run: RunSeries) -> Tuple[float, float]:
    # The controller's output limits, as its node held them; a run without a
    # recorded controller (an open-loop drive) has none.
    params = _node_params(run, 'controller')
    if not params:
        return (-math.inf, math.inf)
    default = {spec.name: spec.default for spec in CONTROLLER_PARAMETERS}
    names = ('controller.u_min', 'controller.u_max')
    low, high = (params.get(name, default[name]) for name in names)
    return float(low), float(high)  # type: ignore[arg-type]


def markdown_table(rows: Sequence[Dict[str, str]]) -> str:
    """Return rows (dicts with the same keys) as a Markdown table."""
    def cell(text: str) -> str:
        return text.replace('|', '\\|')
    keys = list(rows[0])
    lines = ['| ' + ' | '.join(cell(k) for k in keys) + ' |',
             '|' + '|'.join('---' for _ in keys) + '|']
    lines += ['| ' + ' | '.join(cell(r[k]) for k in keys) + ' |' for r in rows]
    return '\n'.join(lines)


def _text_table(rows: Sequence[Dict[str, str]]) -> str:
    keys = list(rows[0])
    widths = [max(len(k), *(len(r[k]) for r in rows)) for k in keys]
    fmt = '  '.join(f'{{:<{w}}}' if i == 0 else f'{{:>{w}}}' for i, w in enumerate(widths))
    return '\n'.join([fmt.format(*keys)] + [fmt.format(*(r[k] for k in keys)) for r in rows])


def _notes(runs: Sequence[RunSeries]) -> List[str]:
    """Return what was skipped, cut short or intervened in, one line each."""
    out = []
    for run in runs:
        if not run.complete:
            out.append(f'{run.source} was cut short (its writer killed, or the file '
                       'truncated); read up to its last complete chunk')
        out += [f'{run.source}: damaged {line}' for line in run.damage]
        out += [f'{run.source}: {n} steps missing, simulated time t = {a:.4f} .. {b:.4f} s'
                for a, b, n in run.gaps]
        out += [f'{run.source}: TOUCHED: {i.text}: not the run the offline engine makes'
                if i.touches else f'{run.source}: {i.text}'
                for i in interventions(run.counters)]
    return out


def main(argv: Optional[List[str]] = None) -> int:
    """Run; exit 0, 1 for a damaged bag, or 2 with a message."""
    tolerate_closed_stdout()                     # its report files are written all the same
    parser = argparse.ArgumentParser(prog='afm-compare', description=__doc__.split('\n')[0])
    parser.add_argument('bags', nargs='+', metavar='BAG', help='bag folders to compare')
    parser.add_argument('--output', help='folder for the plots and report.md')
    parser.add_argument('--after', type=float, default=2.0,
                        help='errors are measured from this simulated time on, s (default 2)')
    parser.add_argument('--until', type=float, help='... up to this time, s (default: the end)')
    parser.add_argument('--namespace', default='', help='namespace of the recorded graph')
    parser.add_argument('--topic', action='append', default=[], metavar='ROLE=TOPIC',
                        help='read a role from another topic; roles: ' + ', '.join(ROLES)
                        + ' (e.g. --topic truth=/x/stage/truth)')
    parser.add_argument('--labels', nargs='+', help='one label per bag (default: from the '
                        "bag's parameters)")
    parser.add_argument('--force', action='store_true', help='overwrite an existing report')
    parser.add_argument('--allow-damaged', action='store_true', help='read around damaged '
                        'parts of a bag (failed CRCs) and report what was skipped, instead '
                        'of refusing it')
    add_progress_options(parser)
    args = parser.parse_args(argv)
    if args.labels and len(args.labels) != len(args.bags):
        parser.error(f'--labels needs one label per bag ({len(args.bags)}), got '
                     f'{len(args.labels)}')
    overrides: Dict[str, str] = {}
    for item in args.topic:
        role, sep, name = item.partition('=')
        if not sep or role not in ROLES or not name:
            parser.error(f'--topic {item!r}: expected ROLE=TOPIC with ROLE one of '
                         f'{", ".join(ROLES)}')
        overrides[role] = name
    if args.output and not args.force:
        # Any of the files it writes, not only report.md: a PNG is never replaced unasked.
        there = [name for name in ('report.md',) + _PLOTS
                 if (Path(args.output) / name).exists()]
        if there:
            print(f'afm-compare: error: {args.output} holds {", ".join(there)} already; use '
                  '--force or a new folder', file=sys.stderr)
            return 2
    runs: List[RunSeries] = []
    rows: List[Dict[str, str]] = []
    figures: List[RunMetrics] = []
    try:
        with progress(len(args.bags), 'reading bags', enabled=progress_enabled(args),
                      unit='bag') as bar:
            for bag in args.bags:
                runs.append(read_run(bag, args.namespace, overrides,
                                     allow_damaged=args.allow_damaged))
                bar.update(1)
        labels = args.labels or [label_of(r) for r in runs]
        for run, label in zip(runs, labels):
            m = run_metrics(run.time, run.reference, run.displacement, run.measurement,
                            run.field, run.command, after=args.after, until=args.until,
                            limits=_limits(run), controller_limits=_controller_limits(run),
                            counters=run.counters)
            figures.append(m)
            rows.append(dict(as_row(label, m), skipped=f'{run.skipped_steps}'))
    except DamagedBagError as err:
        print(f'afm-compare: error: {err}', file=sys.stderr)
        return 1
    except (BagError, ControllerError) as err:
        print(f'afm-compare: error: {err}', file=sys.stderr)
        return 2
    window = f't >= {args.after:g} s' + (f', t <= {args.until:g} s' if args.until else '')
    print(f'tracking error e = r - u (true displacement) for {window}; R (4.1) over the run')
    print(_text_table(rows))
    notes = _notes(runs)
    for note in notes:
        print(f'note: {note}')
    if args.output:
        out = Path(args.output)
        try:
            out.mkdir(parents=True, exist_ok=True)
            plot_runs(runs, labels, out, args.after)
            report = ['# Run comparison', '', f'Window: {window}; tracking error e = r - u '
                      '(reference minus true displacement); R (4.1) = RMS of e over the run.',
                      '', markdown_table(rows), '']
            if notes:
                report += ['Read around damage, a cut-short recording, or what intervened in '
                           'a run:', '']
                report += [f'- {note}' for note in notes] + ['']
            report += [f'![{name}]({name})' for name in _PLOTS]
            report += ['', 'Runs:', ''] + [f'- `{r.source}`: {lab}' for r, lab in
                                           zip(runs, labels)]
            (out / 'report.md').write_text('\n'.join(report) + '\n', encoding='utf-8')
        except OSError as err:
            print(f'afm-compare: error: cannot write {out}: {err}', file=sys.stderr)
            return 2
        print(f'wrote {os.path.join(args.output, "report.md")} and '
              + ', '.join(os.path.join(args.output, p) for p in _PLOTS))
    return 0


if __name__ == '__main__':
    sys.exit(main())
