"""``afm-scan``: the virtual AFM scan offline -- x and y closed loops raster a sample.

Reads a scan parameter file (default: the installed ``config/scan.yaml``), scans the
sample with both lateral axes (each the closed loop of its sections; ``--controller
none`` drives them open loop through the filter alone) and writes ``DIR/scan.gwy``
(every channel with its physical size and units; channel 0 ``Height (trace)``), PNGs of
the trace, retrace and position-error images, ``metrics.json`` and ``report.md``.
``--z-loop`` closes the z loop of contact mode (the ``/z`` sections and
``cantilever.*``): the heights are then the z loop's, with the z sensor's heights and
the deflection error as further channels, the step metrics, and the contact lost
counted and said.  ``--mode tapping`` closes it in tapping mode (``tapping.*``): the z loop
holds the lever's oscillation amplitude, and the channels are the height, the z sensor,
the amplitude error and the phase, the lost contact and the pinned tip said.
``--feedforward ilc`` learns the fast axis's feedforward line by line
(:mod:`afm_controllers.scan.feedforward`; its verdict in the x report, the true x error
after the learning's first lines printed); ``--z-feedforward line`` feeds the z loop the
line before's command (:mod:`afm_controllers.scan.z_feedforward`; implies ``--z-loop``).
``--record B`` runs the scan on the ROS graph instead, its nodes composed in this process
(``afm-scan-graph``'s, what ``launch_scan.sh --composed`` runs), records it into ``B`` and
forms the output from that recording.
``--bag B`` forms the same image from a recorded scan instead (``launch_scan.sh``): a
bag the one verdict calls damaged (:mod:`afm_msgs_py.bag.verdict`) exits 1 with one line
unless ``--allow-damaged``; what was read around, a recording cut short or short of
lines is a ``WARNING`` line (and in ``report.md`` and ``metrics.json``).
Sizes in m.  Exit 0; 1 on a damaged bag; 2 on bad input, with one line; 130 on Ctrl-C,
after writing the lines done.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from afm_controllers.errors import ControllerError, ScanError
from afm_msgs_py.errors import BagError, DamagedBagError
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

__all__ = ['main', 'parse_overrides']

DEFAULT_PARAMS = 'package://afm_stage/config/scan.yaml'


def parse_overrides(args: argparse.Namespace) -> Dict[str, Any]:
    """Return the scanner parameters the command line sets (``--set`` last)."""
    from afm_controllers.scan.schema import check_scanner_value, coerce_scanner_value
    from afm_controllers.study.sweep import scalar_value
    out: Dict[str, Any] = {}
    if args.sample is not None:
        from afm_controllers.scan.samples import SAMPLE_KINDS
        if args.sample in SAMPLE_KINDS and args.sample != 'file':
            out['sample.kind'] = args.sample
        else:
            out.update({'sample.kind': 'file', 'sample.file': os.path.abspath(args.sample)})
    if args.size is not None:
        out['scan.size_x'] = args.size[0]
        out['scan.size_y'] = args.size[-1]
        if len(args.size) > 2:
            raise ScanError(f'--size takes X [Y] in m, got {len(args.size)} values')
    if args.offset is not None:
        out['scan.offset_x'], out['scan.offset_y'] = args.offset
    if getattr(args, 'z_loop', False):
        out['scan.z_loop'] = True
    if getattr(args, 'mode', None):
        out['scan.mode'] = args.mode
        out['scan.z_loop'] = True
    if getattr(args, 'feedforward', None):
        out['feedforward.type'] = args.feedforward
    if getattr(args, 'z_feedforward', None):
        out['feedforward.z'] = args.z_feedforward
        if args.z_feedforward != 'none':
            out['scan.z_loop'] = True
    for flag, name in (('lines', 'scan.lines'), ('pixels', 'scan.pixels'),
                       ('line_rate', 'scan.line_rate')):
        if getattr(args, flag) is not None:
            out[name] = getattr(args, flag)
    for text in args.set or ():
        name, sep, value = text.partition('=')
        if not sep or not name.strip():
            raise ScanError(f'--set {text!r}: expected NAME=VALUE (e.g. scan.overscan=0.2)')
        out[name.strip()] = scalar_value(value)
    for name in ('sample.file', 'tip.file'):
        # The nodes of a graph may start elsewhere: a file named here is this folder's.
        if isinstance(out.get(name), str) and out[name]:
            out[name] = os.path.abspath(out[name])
    for name, value in out.items():
        out[name] = value = coerce_scanner_value(name, value)
        reason = check_scanner_value(name, value)
        if reason:
            raise ScanError(reason)
    return out


def _meta(setup: Any, args: argparse.Namespace, loops: Dict[str, str]) -> Dict[str, str]:
    from afm_controllers.scan.drift import drift_from, tilt_from
    from afm_controllers.scan.tip import tip_from
    r = setup.raster
    tilt = tilt_from(setup.scanner)
    ox, oy = setup.offset
    lever = {'Cantilever' if setup.mode == 'contact' else 'Tapping':
             setup.cantilever().describe()} if setup.z_loop else {}
    return {**lever, 'Sample': setup.sample.describe(),
            'Tip': tip_from(setup.scanner).describe(),
            'Drift': drift_from(setup.scanner, r.duration).describe(),
            'Tilt': f'{tilt[0]:g} along x, {tilt[1]:g} along y (m/m)',
            'Scan': f'{r.size_x * 1e6:g} x {r.size_y * 1e6:g} um at ({ox * 1e6:g}, '
                    f'{oy * 1e6:g}) um on the sample',
            'Raster': f'{r.pixels} px x {r.lines} lines, {r.line_rate:g} lines/s, '
                      f'{r.y_motion}, overscan {r.overscan:g}',
            'Loops': '; '.join(f'{a}: {v}' for a, v in loops.items()),
            'Placement': str(setup.scanner['image.placement']),
            'Control period': f'{r.period:g} s',
            'Parameters': str(args.params)}


def _loops(setup: Any) -> Dict[str, str]:
    out = {}
    for axis, sec in setup.axes.items():
        law = 'none (open loop)' if setup.drive == 'open_loop' else (
            setup.controller or sec['controller'].get('controller.type', 'pi'))
        filt = setup.filter_kind or sec['inverse_filter'].get('filter.type', 'model')
        out[axis] = f'{law} / {filt}'
    if setup.z is not None:
        law = setup.z_controller or setup.z['controller'].get('controller.type', 'pi')
        filt = setup.z_filter or setup.z['inverse_filter'].get('filter.type', 'model')
        out['z'] = f'{law} / {filt}'
    return out


def _parser() -> argparse.ArgumentParser:
    """Return afm-scan's argument parser."""
    from afm_controllers.schema import CONTROLLER_TYPES
    parser = argparse.ArgumentParser(prog='afm-scan', description=__doc__.split('\n')[0])
    parser.add_argument('--params', default=DEFAULT_PARAMS,
                        help='scan parameter file (default: the installed config/scan.yaml)')
    parser.add_argument('--sample', help='pillars | lines | step | rough, or a height map file '
                        '(.gwy, .gsf, .npy, 16-bit .png)')
    parser.add_argument('--set', action='append', metavar='NAME=VALUE',
                        help='a scanner parameter (sample.pitch=2e-6, scan.overscan=0.2, ...)')
    parser.add_argument('--size', type=float, nargs='+', metavar=('X', 'Y'),
                        help='scan size in x [and y], m')
    parser.add_argument('--offset', type=float, nargs=2, metavar=('X', 'Y'),
                        help='the scan\'s centre on the sample, m (default: its centre)')
    parser.add_argument('--lines', type=int, help='lines')
    parser.add_argument('--pixels', type=int, help='pixels per line')
    parser.add_argument('--line-rate', type=float, help='lines per second, Hz')
    parser.add_argument('--controller', choices=CONTROLLER_TYPES + ('none',),
                        help='both axes\' controller.type; none: open loop through the filter')
    parser.add_argument('--filter', choices=('model', 'linear', 'none'),
                        help='both axes\' filter.type')
    parser.add_argument('--z-loop', action='store_true',
                        help='close the z loop of contact mode (scan.z_loop: the /z sections '
                        'and cantilever.*)')
    parser.add_argument('--feedforward', choices=('none', 'ilc'),
                        help='feedforward of the fast axis (feedforward.type; ilc: learned '
                        'line to line, offline)')
    parser.add_argument('--z-feedforward', choices=('none', 'line'),
                        help='feedforward of the z loop (feedforward.z; line: the line '
                        'before\'s command, offline; closes the z loop)')
    parser.add_argument('--mode', choices=('contact', 'tapping'),
                        help='close the z loop in this mode (scan.mode; tapping: the lever\'s '
                        'amplitude held, tapping.*)')
    parser.add_argument('--z-controller', choices=('pi', 'p', 'h2', 'hinf'),
                        help='the z axis\'s controller.type (with --z-loop)')
    parser.add_argument('--z-filter', choices=('model', 'linear', 'none'),
                        help='the z axis\'s filter.type (with --z-loop)')
    parser.add_argument('--output', help='output folder (required but with --graph-params)')
    parser.add_argument('--force', action='store_true', help='overwrite the output files')
    parser.add_argument('--workers', type=int, default=2,
                        help='processes: 2 runs the axes side by side, 1 in this process')
    parser.add_argument('--bag', help='form the image from this recorded scan instead')
    parser.add_argument('--allow-damaged', action='store_true',
                        help='with --bag: read around damaged parts of the bag (failed CRCs, '
                        'a bad metadata.yaml) and say what was skipped, instead of refusing it')
    parser.add_argument('--record', metavar='BAG',
                        help='run the scan on the ROS graph, its nodes composed in this '
                        'process (afm-scan-graph\'s), record it into BAG and form the output '
                        'from the recording (what launch_scan.sh --composed runs)')
    parser.add_argument('--graph-params', metavar='FILE',
                        help='write the ROS graph\'s parameter file (scripts/launch_scan.sh), '
                        'print the scan\'s simulated duration in s, and exit')
    parser.add_argument('--calibrate', metavar='FILE',
                        help='calibrate each axis\'s open-loop scanner over this scan (its '
                        'size, line rate and overscan) with its position sensor, write the '
                        'scan file with the calibration to FILE, print it, and exit')
    parser.add_argument('--composed', action='store_true',
                        help='with --graph-params: for afm-scan-graph, the nodes in one '
                        'process (no stage waits for a DDS subscriber)')
    add_progress_options(parser)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Run; exit 0, 2 on bad input, 130 on Ctrl-C (the lines done are written)."""
    parser = _parser()
    args = parser.parse_args(argv)
    if not args.output and not args.graph_params and not args.calibrate:
        parser.error('give --output DIR (or --graph-params FILE, or --calibrate FILE)')
    if args.allow_damaged and not args.bag:
        parser.error('--allow-damaged reads a recorded scan: give --bag BAG')
    if args.record and (args.bag or not args.output):
        parser.error('--record BAG runs and records a scan and forms --output DIR from it; '
                     '--bag BAG forms the output of a recording made before: give one')
    from afm_controllers.scan.engine import (check_travel, check_z_reach, run_scan,
                                             saturation_warnings, scan_metrics)
    from afm_controllers.scan.output import prepare_folder, write_outputs
    from afm_controllers.scan.schema import load_scan
    from afm_stage_sim.io.paths import resolve_path
    try:
        if args.workers < 1:
            raise ScanError(f'--workers must be >= 1, got {args.workers}')
        overrides = parse_overrides(args)
        if args.calibrate:
            return _calibrate(args, overrides)
        setup = load_scan(resolve_path(args.params), overrides=overrides,
                          controller=args.controller, filter_kind=args.filter,
                          z_controller=args.z_controller, z_filter=args.z_filter)
        check_travel(setup)
        check_z_reach(setup)
        if args.graph_params and not args.record:
            return _write_graph_params(args.graph_params, setup, force=args.force,
                                       composed=args.composed)
        if args.composed and not args.record:
            raise ScanError('--composed writes the graph file for afm-scan-graph: give '
                            '--graph-params FILE (or run it here: --record BAG)')
        graph_text = _graph_text(args, setup) if args.record else ''
        prepare_folder(args.output, force=args.force)
        started = time.monotonic()
        if args.record:
            status, run = _scan_on_graph(args, setup, graph_text)
            if run is None:
                return status
        elif args.bag:
            from afm_controllers.scan.graph import images_from_bag
            run = images_from_bag(args.bag, setup, allow_damaged=args.allow_damaged)
        else:
            with progress(setup.raster.lines, 'afm-scan', enabled=progress_enabled(args),
                          unit='line') as bar:
                run = run_scan(setup, workers=args.workers, on_lines=bar.update)
        wall = time.monotonic() - started
        run.warnings.extend(saturation_warnings(run))
        metrics = scan_metrics(run, setup)
        metrics['wall_s'] = wall
        loops = _loops(setup)
        write_outputs(args.output, run.images, metrics, meta=_meta(setup, args, loops),
                      reports=run.reports, warnings=run.warnings,
                      title=f'Virtual scan: {setup.sample.kind}, '
                            + ', '.join(f'{a} {v}' for a, v in loops.items()))
    except KeyboardInterrupt:
        print('afm-scan: interrupted before the first line was done; nothing written',
              file=sys.stderr)
        return 130
    except DamagedBagError as err:
        print(f'afm-scan: error: {err}', file=sys.stderr)
        return 1
    except (ScanError, ControllerError, AfmStageError, BagError) as err:
        print(f'afm-scan: error: {err}', file=sys.stderr)
        return 2
    for line in run.warnings:
        print(f'afm-scan: WARNING: {line}', file=sys.stderr)
    done = run.images.lines_done
    if run.images.z_loop:
        print(_z_line(metrics), file=sys.stderr if metrics.get('free_intervals')
              or metrics.get('pinned_steps') else sys.stdout)
    if 'x_position_error_rms_learned_m' in metrics:
        reason = metrics.get('learned_reason')
        learned = (f'true x error after line {setup.scanner["feedforward.settle_lines"]}: '
                   f'RMS {_nm(metrics["x_position_error_rms_learned_m"])}, max '
                   f'{_nm(metrics["x_position_error_max_learned_m"])}, trace-retrace '
                   f'{_nm(metrics["trace_retrace_offset_learned_m"])}')
        print('afm-scan: feedforward: ' + (f'not measured ({reason})' if reason else learned))
    print(f'afm-scan: {done} of {setup.raster.lines} lines in {wall:.1f} s; '
          f'{_features_text(metrics)}, height RMS error '
          f'{_nm(metrics.get("height_rms_error_m"))}; wrote {args.output}')
    # A recording holds what it holds: only a scan this command ran can be interrupted.
    if args.record:
        return 130 if done < setup.raster.lines else 0
    return 130 if run.interrupted and not args.bag else 0


def _graph_text(args: argparse.Namespace, setup: Any) -> str:
    """Return the graph file of ``--record``; refuse what it would overwrite, before any output."""
    from afm_controllers.scan.graph import graph_parameters
    text = graph_parameters(setup, composed=True)
    if os.path.exists(args.record):
        raise ScanError(f'bag {args.record} exists already; choose a new folder (bags are '
                        'never overwritten)')
    if args.graph_params and os.path.exists(args.graph_params) and not args.force:
        raise ScanError(f'{args.graph_params} exists; refusing to overwrite it (use --force)')
    return text


def _scan_on_graph(args: argparse.Namespace, setup: Any, graph_text: str) -> Tuple[int, Any]:
    """Run the scan's nodes composed here, recording into ``--record``; read the image back.

    ``graph_text``: the graph's parameter file, written to ``--graph-params`` (kept) or a
    temporary file.  Return ``(status, run)``: the graph's exit status and the scan formed
    from the bag (``None`` when the graph did not start).  Why in this process: starting
    a second ``afm-scan`` before and after the graph was a tenth of ``launch_scan.sh
    --composed`` (docs/benchmarks.md).  The image comes from the recording, as with ``--bag``.
    """
    import tempfile

    from afm_controllers.nodes.scan_composed import run_scan_graph
    from afm_controllers.scan.graph import images_from_bag
    from afm_stage_sim.io.parameter_file import load_parameter_file
    with tempfile.TemporaryDirectory(prefix='afm_scan_graph.') as tmp:
        graph = args.graph_params or os.path.join(tmp, 'graph.yaml')
        _write_new_file(graph, graph_text, force=args.force)
        r = setup.raster
        print(f'afm-scan: {r.steps * r.period_ns * 1e-9:g} s of simulated time on the ROS '
              f'graph, composed in this process; recording into {args.record}',
              file=sys.stderr)
        status = run_scan_graph(load_parameter_file(graph), ['--ros-args', '--params-file',
                                                             graph], args.record,
                                prog='afm-scan')
    if status or not os.path.isdir(args.record):
        return status or 1, None
    return 0, images_from_bag(args.record, setup)


def _write_graph_params(path: str, setup: Any, *, force: bool, composed: bool) -> int:
    from afm_controllers.scan.graph import graph_parameters
    _write_new_file(path, graph_parameters(setup, composed=composed), force=force)
    r = setup.raster
    print(f'{r.steps * r.period_ns * 1e-9!r}')
    return 0


def _calibrate(args: argparse.Namespace, overrides: Dict[str, Any]) -> int:
    """Write ``--calibrate FILE``: the scan file with both open-loop drives calibrated."""
    from afm_controllers.scan.calibration import calibrated_sections
    from afm_msgs_py.parameters import format_parameter_file
    from afm_stage_sim.io.parameter_file import load_parameter_file
    from afm_stage_sim.io.paths import resolve_path
    if os.path.exists(args.calibrate) and not args.force:
        raise ScanError(f'{args.calibrate} exists; refusing to overwrite it (use --force)')
    sections, calibrations = calibrated_sections(
        load_parameter_file(resolve_path(args.params)), overrides)
    lines = [c.summary() for c in calibrations]
    title = (f'The scan of {args.params} with its open-loop scanner calibrated by afm-scan '
             '--calibrate (filter.sensitivity, filter.centre):')
    header = '\n'.join([title] + lines)
    _write_new_file(args.calibrate, '\n'.join(
        format_parameter_file(node, values, header if node == '/scanner' else '')
        for node, values in sections.items()), force=args.force)
    for line in lines:
        print(f'afm-scan: calibrated {line}')
    print(f'afm-scan: wrote {args.calibrate}')
    return 0


def _write_new_file(path: str, text: str, *, force: bool) -> None:
    try:
        with open(path, 'w' if force else 'x', encoding='utf-8') as fh:
            fh.write(text)
    except FileExistsError:
        raise ScanError(f'{path} exists; refusing to overwrite it (use --force)') from None
    except OSError as err:
        raise ScanError(f'cannot write {path}: {err.strerror}') from err


def _z_line(metrics: Dict[str, Any]) -> str:
    """Return the z loop's summary: step height, edges and the contact lost, said plainly."""
    reason = metrics.get('step_reason')
    step = (f'step height not measured ({reason})' if reason else
            f'step height {_nm(metrics.get("step_height_m"))} '
            f'({_pct(metrics.get("step_height_error_pct"))} from the sample; '
            f'{_pct(metrics.get("step_height_at_tip_error_pct"))} on the plateaus the tip '
            'was on)')
    line = (f'afm-scan: z loop: {step}, edges '
            f'{_nm(metrics.get("edge_width_up_m"))} up / '
            f'{_nm(metrics.get("edge_width_down_m"))} down (10-90%)')
    intervals = int(metrics.get('free_intervals') or 0)
    pinned = metrics.get('pinned_steps')
    held = ('the tip tapped throughout' if metrics.get('z_mode') == 'tapping'
            else 'the tip stayed in contact')
    if pinned:
        share = float(metrics.get('pinned_pixel_fraction') or 0.0)
        line += (f'; WARNING: the tip was pinned (pressed in, amplitude 0) {pinned} steps, '
                 + (f'{100.0 * share:.2f} % of the pixels masked' if share else
                    'no pixel for half its readings'))
    if not intervals:
        return line + ('' if pinned else f'; {held}')
    return (line + f'; WARNING: the tip lost contact {intervals} times ('
            f'{metrics.get("free_steps")} steps, '
            f'{100.0 * float(metrics.get("free_pixel_fraction") or 0.0):.2f} % of the pixels), '
            f'parachuting up to {_nm(metrics.get("parachuting_max_m"))} after steps down')


def _pct(value: Any) -> str:
    return f'{value:+.2f} %' if isinstance(value, float) and np.isfinite(value) else '-'


def _features_text(metrics: Dict[str, Any]) -> str:
    """Return the summary's feature and trace-retrace figures, or why they are not measured."""
    if metrics.get('x_features_reliable'):
        row = metrics.get('x_feature_error_max_row')
        features = (f'x features {_nm(metrics.get("x_feature_error_p95_m"))} from the truth '
                    f'(95th percentile; max {_nm(metrics.get("x_feature_error_max_m"))}, row '
                    f'{int(row) if isinstance(row, float) and np.isfinite(row) else "-"})')
    else:
        features = f'x features not measured ({metrics.get("x_features_reason") or "-"})'
    reason = metrics.get('trace_retrace_reason')
    offset = (f'trace-retrace not measured ({reason})' if reason else
              f'trace-retrace {_nm(metrics.get("trace_retrace_offset_m"))}')
    return f'{features}, {offset}'


def _nm(value: Any) -> str:
    return f'{value * 1e9:.1f} nm' if isinstance(value, float) and np.isfinite(value) else '-'


if __name__ == '__main__':
    sys.exit(main())
