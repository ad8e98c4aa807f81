"""``afm-record-bench``: what recording costs the lockstep loop, side by side in one run.

For PI and H-infinity (model-inverse filter, the truth stage of
``config/closed_loop.yaml``), runs ``scripts/launch_closed_loop.sh`` (four
processes + the recorder) and ``afm-closed-loop`` (composed; ``--record``
spools to a writer process) for ``--duration`` simulated seconds without and
with recording, and prints the loop's steps/s (from the stage's own count and
wall time), their ratio, the host's CPU steal over each run (a ratio taken
while the host ran others on this machine's cores is not a cost of recording),
and whether the bag holds every step.  Then the offline side: writing a run as
a bag and reading it back (messages/s).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional

import numpy as np

from afm_stage_sim.bench.stage import StealMeter
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

__all__ = ['main']

_ROOT = Path(__file__).resolve().parents[2]
_RATE = re.compile(r'run complete: (\d+) steps .* ([\d.]+) s wall, (\d+) steps/s')


def _launch(controller: str, duration: float, bag: Optional[Path]) -> tuple:
    args = ['bash', str(_ROOT / 'scripts' / 'launch_closed_loop.sh'), '--controller',
            controller, '--duration', repr(duration)]
    args += ['--bag', str(bag)] if bag else ['--no-record']
    env = dict(os.environ, AFM_BIN=str(Path(sys.executable).parent))
    proc = subprocess.run(args, capture_output=True, text=True, env=env, timeout=1800)
    match = _RATE.search(proc.stdout)
    if proc.returncode != 0 or not match:
        raise RuntimeError(f'{controller}: launch failed ({proc.returncode}): '
                           f'{proc.stdout[-500:]}{proc.stderr[-500:]}')
    return int(match.group(1)), float(match.group(3))


def _composed(controller: str, duration: float, bag: Optional[Path]) -> tuple:
    exe = Path(sys.executable).parent / 'afm-closed-loop'
    args = [str(exe)] + (['--record', str(bag)] if bag else []) + [
        '--ros-args', '--params-file', str(_ROOT / 'config' / 'closed_loop.yaml'),
        '-p', f'controller.type:={controller}', '-p', f'run.duration:={duration!r}']
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    proc = subprocess.run(args, capture_output=True, text=True, env=env, timeout=1800,
                          cwd=str(_ROOT))
    match = _RATE.search(proc.stderr)
    if proc.returncode != 0 or not match:
        raise RuntimeError(f'{controller}: composed run failed ({proc.returncode}): '
                           f'{proc.stderr[-800:]}')
    return int(match.group(1)), float(match.group(3))


def _offline_bag_speed(folder: Path) -> tuple:
    from afm_msgs_py.bag.runs import RUN_ARRAYS, read_run, write_run
    n = 20000
    arrays = {name: np.linspace(0.0, 1.0, n) for name in RUN_ARRAYS}
    arrays['time'] = np.arange(n, dtype=np.float64) * 1e-4
    t0 = time.perf_counter()
    count = write_run(folder / 'offline', arrays)
    write = count / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    read_run(folder / 'offline')
    return write, count / (time.perf_counter() - t0)


def main(argv: Optional[List[str]] = None) -> int:
    """Print the table; exit 1 if a run failed."""
    parser = argparse.ArgumentParser(prog='afm-record-bench',
                                     description=__doc__.split('\n')[0])
    parser.add_argument('--duration', type=float, default=1.0, help='simulated s per run')
    add_progress_options(parser)
    args = parser.parse_args(argv)
    from afm_msgs_py.bag import BagReader
    from afm_msgs_py.bag.reader import stamp_of
    rows: List[tuple] = []
    bar = progress(4, 'afm-record-bench', enabled=progress_enabled(args), unit='graph')
    with tempfile.TemporaryDirectory() as tmp:
        for mode, run in (('4 processes + recorder', _launch), ('composed, --record', _composed)):
            for controller in ('pi', 'hinf'):
                bag = Path(tmp) / f'{controller}_{len(rows)}'
                try:
                    with StealMeter() as bare_steal:
                        _, bare = run(controller, args.duration, None)
                    with StealMeter() as recorded_steal:
                        steps, recorded = run(controller, args.duration, bag)
                except RuntimeError as err:
                    print(f'afm-record-bench: error: {err}', file=sys.stderr)
                    return 1
                reader = BagReader(bag)
                truth = len({stamp_of(m.data) for m in reader.messages(['/stage/truth'])})
                rows.append((f'{mode}: {controller}', bare, recorded, truth, steps,
                             f'{bare_steal} / {recorded_steal}'))
                bar.update(1)
        bar.close()
        write, read = _offline_bag_speed(Path(tmp))
    print('| graph: controller (model filter, truth N = 80, thermal on) | not recorded steps/s '
          '| recorded steps/s | ratio | host steal (not recorded / recorded) | '
          'steps in the bag / steps + 1 |')
    print('|---|---|---|---|---|---|')
    for controller, bare, recorded, truth, steps, steal in rows:
        print(f'| {controller} | {bare:,.0f} | {recorded:,.0f} | {recorded / bare:.2f} | '
              f'{steal} | {truth:,} / {steps + 1:,} |')
    print(f'\noffline engine bags: write {write:,.0f} messages/s, read back (afm-compare '
          f'path) {read:,.0f} messages/s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
