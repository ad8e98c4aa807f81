"""``afm-scan-bench``: the virtual scan's speed and image quality against its goals.

Side by side in one run: the offline engine on one process against two (the axes side
by side) on the same short scan; the full offline scan (``--lines`` x ``--pixels``,
default 256 x 256 at 1 line/s, the shipped H-infinity + model inverse) with its image
metrics; the same scan with the z loop of contact mode closed, against it; the same in
tapping mode, against contact mode's; the fast axis's learned feedforward against none at 10
and 20 lines/s, and the z loop's line-to-line feedforward against none at 10 lines/s
(``--feedforward-only``: these alone); and, unless
``--no-graph`` (``--graph-only``: this alone), a 64 x 64 scan at 10 lines/s end to end
(start to image file) offline, composed in one process (``launch_scan.sh --composed``) and
as nine processes (``launch_scan.sh``), the images compared.  Prints a Markdown table per part with
PASS/FAIL against the goals of ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional

__all__ = ['main', 'graph_table']

_REPO = Path(__file__).resolve().parents[2]


def _timed_scan(overrides: dict, workers: int, controller: Optional[str] = None,
                filter_kind: Optional[str] = None, engine: str = 'auto'):
    from afm_controllers.scan.engine import run_scan, scan_metrics
    from afm_controllers.scan.schema import load_scan
    from afm_stage_sim.io.paths import resolve_path
    setup = load_scan(resolve_path('package://afm_stage/config/scan.yaml'),
                      overrides=overrides, controller=controller, filter_kind=filter_kind)
    start = time.perf_counter()
    run = run_scan(setup, workers=workers, engine=engine)
    wall = time.perf_counter() - start
    return wall, setup, scan_metrics(run, setup)


def _verdict(ok: bool) -> str:
    return 'PASS' if ok else 'FAIL'


def _z_loop_tables(args: argparse.Namespace, short: dict, full: dict, lateral: float) -> None:
    """Print the z loop's tables: its compiled kernel, then the full scan against ``lateral``."""
    z_short = dict(short, **{'scan.z_loop': True})
    walls: dict = {}
    for _ in range(2):
        for engine in ('python', 'auto'):
            wall, setup, _ = _timed_scan(z_short, workers=2, engine=engine)
            walls.setdefault(engine, []).append(wall)
    print(f'\n## Offline: the z loop stepped in Python against compiled, '
          f'{short["scan.lines"]} lines\n')
    print('| loops | wall (s) | speed-up |')
    print('|---|---|---|')
    for engine in ('python', 'auto'):
        print(f'| {"compiled" if engine == "auto" else "Python"}, x y z | '
              f'{min(walls[engine]):.1f} | {min(walls["python"]) / min(walls[engine]):.2f}x |')
    wall, setup, m = _timed_scan(dict(full, **{'scan.z_loop': True}), workers=2)
    dx = setup.raster.pixel_size[0]
    step, para = m['step_height_error_pct'], m['parachuting_max_m']
    print(f'\n## Offline: {args.lines} x {args.pixels} at 1 line/s with the z loop closed\n')
    print('| lateral only (s) | with z (s) | ratio | goal | step height error (%) | goal '
          '| parachuting (nm) | goal | edges up / down (nm) | lost contact |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    print(f'| {lateral:.1f} | {wall:.1f} | {wall / lateral:.2f} | '
          f'{_verdict(wall <= 2 * lateral)} <= 2 | {step:+.2f} | {_verdict(abs(step) < 2)} '
          f'within 2 | {para * 1e9:.1f} | {_verdict(para < dx)} < 1 px ({dx * 1e9:.0f}) | '
          f'{m["edge_width_up_m"] * 1e9:.0f} / {m["edge_width_down_m"] * 1e9:.0f} | '
          f'{m["free_intervals"]} times, {m["free_steps"]} steps |')
    _tapping_table(args, full, wall)
    _feedforward_table(args, full)
    _z_feedforward_table(args, full)


def _feedforward_table(args: argparse.Namespace, full: dict) -> None:
    """Print the fast axis's learning against none on the full scan at 10 and 20 lines/s."""
    import numpy as np
    print(f'\n## Offline: {args.lines} x {args.pixels}, feedforward (ILC) against none\n')
    print('| lines/s | feedforward | wall (s) | ratio | goal | x error after 8 lines, RMS / max '
          '(nm) | goal | trace-retrace, after 8 lines for ilc (nm) | goal |')
    print('|---|---|---|---|---|---|---|---|---|')
    for rate, goal in ((10.0, 50e-9), (20.0, 100e-9)):
        walls = {}
        # A trace needs a control step a pixel: at 20 lines/s (250 steps a trace, 10% of
        # overscan each end) 128 pixels.
        pixels = args.pixels if rate <= 10.0 else min(args.pixels, 128)
        for kind in ('none', 'ilc'):
            wall, _, m = _timed_scan(dict(full, **{'scan.line_rate': rate, 'scan.pixels': pixels,
                                                   'feedforward.type': kind}), workers=2)
            walls[kind] = wall
            if kind == 'none':
                rms, peak = m['x_position_error_rms_m'], m['x_position_error_max_m']
                print(f'| {rate:g} ({pixels} px) | none | {wall:.1f} | 1.00 | | {rms * 1e9:.1f} / '
                      f'{peak * 1e9:.1f} (all lines) | | {m["trace_retrace_offset_m"] * 1e9:.1f} '
                      '| |')
                continue
            rms, peak = m['x_position_error_rms_learned_m'], m['x_position_error_max_learned_m']
            ratio = wall / walls['none']
            offset = m['trace_retrace_offset_learned_m']
            print(f'| {rate:g} ({pixels} px) | ilc | {wall:.1f} | {ratio:.2f} | '
                  f'{_verdict(ratio <= 1.3)} <= 1.3 | {rms * 1e9:.1f} / {peak * 1e9:.1f} | '
                  f'{_verdict(bool(peak <= goal))} max <= {goal * 1e9:.0f} | '
                  f'{offset * 1e9:.1f} | '
                  f'{_verdict(bool(np.abs(offset) <= 25e-9))} within 25 |')


def _z_feedforward_table(args: argparse.Namespace, full: dict) -> None:
    """Print the z loop with the line before's command against without, at 10 lines/s."""
    from afm_controllers.scan.engine import run_scan, scan_metrics, settled_metrics
    from afm_controllers.scan.schema import load_scan
    from afm_stage_sim.io.paths import resolve_path
    print(f'\n## Offline: {args.lines} x {args.pixels} at 10 lines/s, the z loop with the line '
          'before\'s command against without (x learning on in both)\n')
    print('| z feedforward | wall (s) | ratio | step height error after 8 lines (%) | goal '
          '| parachuting after 8 lines (nm) | goal | whole image: step (%) / parachuting (nm) |')
    print('|---|---|---|---|---|---|---|---|')
    walls = {}
    for kind in ('none', 'line'):
        setup = load_scan(resolve_path('package://afm_stage/config/scan.yaml'), overrides=dict(
            full, **{'scan.line_rate': 10.0, 'scan.z_loop': True, 'feedforward.type': 'ilc',
                     'feedforward.z': kind}))
        start = time.perf_counter()
        run = run_scan(setup, workers=2)
        walls[kind] = time.perf_counter() - start
        whole, m = scan_metrics(run, setup), settled_metrics(run, setup, 8)
        dx = setup.raster.pixel_size[0]
        step, para = m['step_height_error_pct'], m['parachuting_max_m']
        goals = ('', '') if kind == 'none' else (
            f'{_verdict(abs(step) <= 3)} within 3', f'{_verdict(para < dx)} < 1 px '
            f'({dx * 1e9:.0f})')
        print(f'| {kind} | {walls[kind]:.1f} | {walls[kind] / walls["none"]:.2f} | '
              f'{step:+.2f} | {goals[0]} | {para * 1e9:.0f} | {goals[1]} | '
              f'{whole["step_height_error_pct"]:+.2f} / {whole["parachuting_max_m"] * 1e9:.0f} |')


def _tapping_table(args: argparse.Namespace, full: dict, contact: float) -> None:
    """Print tapping mode's full scan against contact mode's (``contact`` s, same run)."""
    wall, _, m = _timed_scan(dict(full, **{'scan.z_loop': True, 'scan.mode': 'tapping'}),
                             workers=2)
    step, pinned = m['step_height_error_pct'], m['pinned_pixel_fraction']
    print(f'\n## Offline: {args.lines} x {args.pixels} at 1 line/s in tapping mode\n')
    print('| contact (s) | tapping (s) | ratio | goal | step height error (%) | goal '
          '| pixels pinned | goal | pixels free | edges up / down (nm) |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    print(f'| {contact:.1f} | {wall:.1f} | {wall / contact:.2f} | '
          f'{_verdict(wall <= 2 * contact)} <= 2 | {step:+.2f} | {_verdict(abs(step) < 3)} '
          f'within 3 | {100 * pinned:.2f} % | {_verdict(pinned == 0)} none | '
          f'{100 * m["free_pixel_fraction"]:.2f} % | '
          f'{m["edge_width_up_m"] * 1e9:.0f} / {m["edge_width_down_m"] * 1e9:.0f} |')


def main(argv: Optional[List[str]] = None) -> int:
    """Run the benches and print the tables."""
    parser = argparse.ArgumentParser(prog='afm-scan-bench', description=__doc__.split('\n')[0])
    parser.add_argument('--lines', type=int, default=256, help='lines of the full scan')
    parser.add_argument('--pixels', type=int, default=256, help='pixels of the full scan')
    parser.add_argument('--no-graph', action='store_true', help='skip the ROS graph part')
    parser.add_argument('--graph-only', action='store_true',
                        help='only the ROS graph part: offline, composed and nine processes')
    parser.add_argument('--feedforward-only', action='store_true',
                        help='only the feedforward parts: x learning, z line to line')
    args = parser.parse_args(argv)
    if args.graph_only:
        graph_table()
        return 0
    if args.feedforward_only:
        full = {'scan.lines': args.lines, 'scan.pixels': args.pixels, 'scan.line_rate': 1.0}
        _feedforward_table(args, full)
        _z_feedforward_table(args, full)
        return 0
    short = {'scan.lines': 16, 'scan.pixels': args.pixels, 'scan.line_rate': 1.0}
    # Interleaved, twice each: this host's speed moves by 2x from one block to the next.
    walls: dict = {}
    images = {}
    for _ in range(2):
        for key in (('python', 1), ('python', 2), ('auto', 1), ('auto', 2)):
            wall, setup, metrics = _timed_scan(short, workers=key[1], engine=key[0])
            walls.setdefault(key, []).append(wall)
            images[key[0]] = metrics
    best = {key: min(v) for key, v in walls.items()}
    steps = setup.raster.steps
    print('## Offline: the Python loop against the compiled loop, one process against two\n')
    print(f'{short["scan.lines"]} lines x {args.pixels} px at 1 line/s, {steps} steps per axis, '
          'H-infinity + model inverse on both axes; best of two interleaved runs\n')
    print('| loop | processes | wall (s) | steps/s (both axes) | speed-up |')
    print('|---|---|---|---|---|')
    base = best[('python', 1)]
    for (engine, workers), wall in best.items():
        name = 'compiled' if engine == 'auto' else 'Python'
        print(f'| {name} | {workers} | {wall:.1f} | {2 * steps / wall:,.0f} | '
              f'{base / wall:.2f}x |')
    same = repr(images['python']) == repr(images['auto'])      # NaN == NaN in a repr
    print(f'\nThe image metrics of both loops are {"identical" if same else "DIFFERENT"}.')
    full = {'scan.lines': args.lines, 'scan.pixels': args.pixels, 'scan.line_rate': 1.0}
    wall, setup, m = _timed_scan(full, workers=2)
    sim = setup.raster.duration
    print(f'\n## Offline: {args.lines} x {args.pixels} at 1 line/s\n')
    print('| simulated (s) | wall (s) | sim s / wall s | goal | feature max error (nm) | goal '
          '| trace-retrace (nm) | goal | height RMS error (nm) |')
    print('|---|---|---|---|---|---|---|---|---|')
    feat, trr = m['x_feature_error_max_m'], m['trace_retrace_offset_m']
    print(f'| {sim:.1f} | {wall:.1f} | {sim / wall:.2f} | {_verdict(wall <= 60)} <= 60 s | '
          f'{feat * 1e9:.1f} | {_verdict(feat < 100e-9)} < 100 | {trr * 1e9:.1f} | '
          f'{_verdict(abs(trr) < 50e-9)} < 50 | {m["height_rms_error_m"] * 1e9:.1f} |')
    _z_loop_tables(args, short, full, wall)
    if not args.no_graph:
        graph_table()
    return 0


def graph_table() -> bool:
    """Print the 64 x 64 scan at 10 lines/s end to end: offline, composed, nine processes.

    Each from start to image file, one after the other in this run: ``afm-scan``,
    ``launch_scan.sh --composed`` and ``launch_scan.sh``; the images are compared.
    Returns whether every goal passed.
    """
    from afm_controllers.scan.gwyddion import read_gwy
    import numpy as np
    scan = ['--lines', '64', '--pixels', '64', '--line-rate', '10']
    bindir = Path(sys.executable).parent
    launch = ['bash', str(_REPO / 'scripts' / 'launch_scan.sh')]
    env = dict(os.environ, AFM_BIN=str(bindir))
    walls, codes, images = {}, {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, cmd in (
                ('offline (afm-scan)', [str(bindir / 'afm-scan'), '--output', f'{tmp}/o1', *scan]),
                ('composed (launch_scan.sh --composed)',
                 [*launch, '--composed', '--bag', f'{tmp}/b2', '--output', f'{tmp}/o2', *scan]),
                ('nine processes (launch_scan.sh)',
                 [*launch, '--bag', f'{tmp}/b3', '--output', f'{tmp}/o3', *scan])):
            start = time.perf_counter()
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp)
            walls[name] = time.perf_counter() - start
            codes[name] = proc.returncode
            if proc.returncode:
                print(proc.stdout[-2000:], proc.stderr[-2000:], file=sys.stderr)
            out = cmd[cmd.index('--output') + 1]
            images[name] = [c.values for c in read_gwy(f'{out}/scan.gwy')] \
                if proc.returncode == 0 else None
    offline = walls['offline (afm-scan)']
    reference = images['offline (afm-scan)']
    goals = {'offline (afm-scan)': (None, ''),
             'composed (launch_scan.sh --composed)': (3.0 * offline, '<= 3x offline'),
             'nine processes (launch_scan.sh)': (60.0, '<= 60 s')}
    print('\n## ROS graph: 64 x 64 at 10 lines/s, start to image file\n')
    print('| run | wall (s) | x offline | exit | image = offline | goal |')
    print('|---|---|---|---|---|---|')
    passed = True
    for name, wall in walls.items():
        mine = images[name]
        same = mine is not None and reference is not None and all(
            np.array_equal(a, b) for a, b in zip(mine, reference))
        limit, words = goals[name]
        ok = codes[name] == 0 and same and (limit is None or wall <= limit)
        passed = passed and ok
        verdict = f'{_verdict(ok)} {words}' if limit is not None else ''
        print(f'| {name} | {wall:.1f} | {wall / offline:.1f} | {codes[name]} | '
              f'{"yes" if same else "NO"} | {verdict} |')
    return passed


if __name__ == '__main__':
    sys.exit(main())
