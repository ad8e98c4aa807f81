"""``afm-sweep-bench``: a sweep's runs per second on 1 and 2 Dask workers, side by side.

The study is the shipped closed loop (H-infinity, model filter, thermal truth)
over a grid of ``weights.Wd.gain``, so every run designs its controller, as in
a tuning study.  Measured in one run, in this order: the same runs serially in
this process (the per-run cost), on a ``LocalCluster`` of 1 and of 2 worker
processes (after one warm-up run per worker: imports, compiled kernels), the
scheduler's overhead per task (no-op tasks on the 2 workers, over the
cluster's TLS and, beside it, over plain TCP), and one run of
the length a study uses (``--study-duration``).  From them it prints what a
1,000-run study would cost on 50 workers: ``ceil(1000 / 50)`` runs per worker
plus 1,000 tasks through one scheduler.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

from afm_controllers.loop.engine import load_closed_loop
from afm_controllers.study.sweep_cluster import local_cluster
from afm_controllers.study.sweep import Study, parse_set, run_one

__all__ = ['main']

_CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'closed_loop.yaml'


def _noop() -> None:
    return None


def _study(duration: float, runs: int) -> Study:
    gains = ','.join(f'{0.01 + 0.005 * k:g}' for k in range(runs))
    return Study(load_closed_loop(str(_CONFIG)), grid=[parse_set(f'weights.Wd.gain={gains}')],
                 duration=duration, after=duration / 2)


def _on_cluster(study: Study, workers: int) -> Dict[str, Any]:
    from distributed import Client
    with local_cluster(workers) as cluster, Client(cluster) as client:
        warm = study.sections_for(study.runs()[0])
        # One warm-up run on every worker: imports, kernels, a first synthesis.
        client.run(run_one, warm, 0.02, 0.01, None, None)
        runs = study.runs()
        t0 = time.perf_counter()
        futures = [client.submit(run_one, study.sections_for(run), study.duration,
                                 study.after, None, None, pure=False) for run in runs]
        rows = client.gather(futures)
        elapsed = time.perf_counter() - t0
        out: Dict[str, Any] = {'runs_per_s': len(runs) / elapsed, 'elapsed': elapsed,
                               'errors': sum(1 for r in rows if r['error'])}
        if workers > 1:
            out['overhead'] = _overhead(client)
    return out


def _overhead(client, n: int = 2000) -> float:
    """Return the seconds per no-op task through ``client``'s scheduler."""
    from distributed import wait
    t0 = time.perf_counter()
    wait([client.submit(_noop, pure=False) for _ in range(n)])
    return (time.perf_counter() - t0) / n


def _plain_tcp_overhead(workers: int) -> float:
    from distributed import Client
    with local_cluster(workers, tls=False) as cluster, Client(cluster) as client:
        client.wait_for_workers(workers)
        return _overhead(client)


def main(argv: Optional[List[str]] = None) -> int:
    """Print the table."""
    parser = argparse.ArgumentParser(prog='afm-sweep-bench', description=__doc__.split('\n')[0])
    parser.add_argument('--runs', type=int, default=8, help='runs per measurement')
    parser.add_argument('--duration', type=float, default=1.0, help='simulated s per run')
    parser.add_argument('--study-duration', type=float, default=4.0,
                        help='simulated s of the run whose cost the estimate uses')
    args = parser.parse_args(argv)
    study = _study(args.duration, args.runs)
    sections = [study.sections_for(run) for run in study.runs()]
    run_one(sections[0], 0.02, 0.01, None, None)                  # warm up this process
    t0 = time.perf_counter()
    for s in sections:
        row = run_one(s, study.duration, study.after, None, None)
        if row['error']:
            print(f'afm-sweep-bench: error: {row["error"]}', file=sys.stderr)
            return 1
    serial = (time.perf_counter() - t0) / len(sections)
    one = _on_cluster(study, 1)
    two = _on_cluster(study, 2)
    plain = _plain_tcp_overhead(2)
    t0 = time.perf_counter()
    run_one(sections[0], args.study_duration, args.study_duration / 2, None, None)
    per_study_run = time.perf_counter() - t0
    ratio = two['runs_per_s'] / one['runs_per_s']
    print(f'| {args.runs} runs of {args.duration:g} s (H-infinity, each designs) | runs/s | '
          'per run (s) | goal |')
    print('|---|---|---|---|')
    print(f'| serial, in this process | {1 / serial:.3f} | {serial:.2f} | |')
    print(f"| LocalCluster, 1 worker | {one['runs_per_s']:.3f} | "
          f"{1 / one['runs_per_s']:.2f} | |")
    print(f"| LocalCluster, 2 workers | {two['runs_per_s']:.3f} | "
          f"{1 / two['runs_per_s']:.2f} | {ratio:.2f}x 1 worker: "
          f"{'PASS' if ratio >= 1.8 else 'FAIL'} >= 1.8x |")
    overhead = two['overhead']
    per_worker = math.ceil(1000 / 50)
    estimate = per_worker * per_study_run + 1000 * overhead
    print()
    print(f'scheduler overhead per task (2,000 no-op tasks, 2 workers): {overhead * 1e3:.2f} ms '
          f'over TLS (the cluster afm-sweep starts), {plain * 1e3:.2f} ms over plain TCP '
          f'({overhead / plain:.2f}x)')
    print(f'one {args.study_duration:g} s run (H-infinity design + loop): {per_study_run:.2f} s')
    print(f'1,000 such runs on 50 workers: {per_worker} runs per worker x {per_study_run:.2f} s '
          f'+ 1,000 tasks x {overhead * 1e3:.2f} ms = {estimate:.0f} s '
          f'({estimate / 60:.1f} min; serially {1000 * per_study_run / 3600:.1f} h)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
