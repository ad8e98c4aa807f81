"""Benchmark of the hysteresis core: ``afm-hem bench``.

Measures, side by side in one run, per-sample microseconds of Algorithm 1
(the baseline), the streaming and batch forward model, the inverse and the
thermal model at N = 24, 48, 80 on the Figure 4.1 loop-family input, the
peak memory of a 1e6-sample batch, and ``afm-hem forward`` end to end (its
own process: start, reading a 1e6-sample CSV and Parquet file, the model,
writing) against Algorithm 1 on the same samples; prints the ratios against
the goals.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from typing import Any, Callable, Dict, List

import numpy as np

from afm_stage_sim.hysteresis.algorithm1 import forward_matrix
from afm_stage_sim.hysteresis.hem import RelayHysteresis
from afm_stage_sim.hysteresis.model import HysteresisModel, ThermalParameters
from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
from afm_stage_sim.plant.waveforms import loop_family

__all__ = ['run_benchmark', 'format_table']


def _best(fn: Callable[[], object], repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _model(n: int) -> HysteresisModel:
    return HysteresisModel.lognormal_normal(
        eta=1.03e7, Ec_bar=7.58e5, c=0.239, b=2.98e10, C=1.42e-12, N_i=n, N_j=n,
        thermal=ThermalParameters(beta=0.005, tau=1e-3))


def run_benchmark(sizes=(24, 48, 80), batch_samples: int = 1_000_000,
                  quick: bool = False,
                  on_progress: Callable[[], None] = lambda: None) -> Dict[str, Any]:
    """Run the measurements; returns rows per N plus the memory figure.

    ``on_progress()`` is called after each size and after the end-to-end part.
    """
    _, E, _ = loop_family(samples_per_period=1000)        # ~11.8k samples at 200 Hz
    dt = 1.0 / 200.0
    n_alg1 = 300 if quick else 1500
    rows: List[Dict[str, float]] = []
    for n in sizes:
        model = _model(n)
        relay = RelayHysteresis(model)
        P = relay.run(E)
        relay.reset()
        relay.run(E[:10])                                   # compile / warm up
        RelayHysteresis(model).inverse(P[:10])
        ThermalHysteresis(model).run(E[:10], dt)

        t_alg1 = _best(lambda: forward_matrix(model, E[:n_alg1]), 1 if quick else 2) / n_alg1

        def stream_forward() -> None:
            h = RelayHysteresis(model)
            step = h.step
            for e in E:
                step(e)

        def stream_inverse() -> None:
            h = RelayHysteresis(model)
            step = h.inverse_step
            for p in P:
                step(p)

        t_stream = _best(stream_forward) / E.size
        t_inv = _best(stream_inverse) / E.size
        t_batch_inv = _best(lambda: RelayHysteresis(model).inverse(P)) / E.size

        def stream_thermal() -> None:
            h = ThermalHysteresis(model)
            step = h.step
            for e in E[:2000]:
                step(e, dt)

        t_thermal = _best(stream_thermal, 1 if quick else 2) / 2000
        rows.append({'N': n, 'alg1_us': t_alg1 * 1e6, 'stream_us': t_stream * 1e6,
                     'inverse_us': t_inv * 1e6, 'batch_inverse_us': t_batch_inv * 1e6,
                     'thermal_us': t_thermal * 1e6})
        on_progress()
    # Batch forward on a long record (the same loop family, finer sampling).
    _, E_big, _ = loop_family(samples_per_period=max(1000, batch_samples // 11))
    E_big = E_big[:batch_samples]
    for row in rows:
        model = _model(int(row['N']))
        h = RelayHysteresis(model)
        h.run(E_big[:10])
        row['batch_us'] = _best(lambda: RelayHysteresis(model).run(E_big), 2) / E_big.size * 1e6
    model = _model(sizes[-1])
    h = RelayHysteresis(model)
    tracemalloc.start()
    h.run(E_big)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    end_to_end = _command_end_to_end(E_big, sizes[-1])
    on_progress()
    return {'rows': rows, 'batch_samples': int(E_big.size), 'batch_peak_mb': peak / 2**20,
            'stream_samples': int(E.size), 'end_to_end': end_to_end}


def _command_end_to_end(E: np.ndarray, n: int) -> Dict[str, float]:
    """Time ``afm-hem forward`` as a user runs it, on a CSV and a Parquet file of ``E``."""
    from afm_stage_sim.hysteresis.schema import model_to_parameters
    from afm_stage_sim.io.samples import write_columns
    from afm_msgs_py.parameters import format_parameter_file
    out: Dict[str, float] = {'samples': float(E.size)}
    with tempfile.TemporaryDirectory(prefix='afm-hem-bench-') as work:
        params = os.path.join(work, 'model.yaml')
        with open(params, 'w', encoding='utf-8') as fh:
            fh.write(format_parameter_file('stage_sim',
                                           model_to_parameters(_model(n).with_thermal(None))))
        t = np.arange(E.size) * 1e-3
        for ext in ('csv', 'parquet'):
            source = os.path.join(work, f'in.{ext}')
            write_columns(source, {'t': t, 'E': E})
            target = os.path.join(work, f'out.{ext}')
            cmd = [sys.executable, '-m', 'afm_stage_sim.cli.hem', 'forward', '--params', params,
                   '--input', source, '--output', target, '--force']

            def run() -> None:
                subprocess.run(cmd, check=True, capture_output=True, timeout=600)

            out[f'{ext}_s'] = _best(run, 2)
    return out


def format_table(result: Dict[str, Any]) -> str:
    """Markdown table of figures and ratios, then the goals at the largest N."""
    rows = result['rows']
    head = ('| N | Algorithm 1 (us) | streaming fwd (us) | Alg1 / streaming | batch fwd (us) | '
            'batch samples/s | streaming inverse (us) | inverse / fwd | batch inverse (us) | '
            'thermal (us) | thermal / Alg1 |')
    lines = [head, '|' + '---|' * 11]
    for r in rows:
        lines.append(
            f"| {r['N']} | {r['alg1_us']:.1f} | {r['stream_us']:.2f} | "
            f"{r['alg1_us'] / r['stream_us']:.1f}x | {r['batch_us']:.3f} | "
            f"{1e6 / r['batch_us']:.3g} | {r['inverse_us']:.2f} | "
            f"{r['inverse_us'] / r['stream_us']:.2f} | {r['batch_inverse_us']:.3f} | "
            f"{r['thermal_us']:.1f} | {r['thermal_us'] / r['alg1_us']:.2f} |")
    last = rows[-1]
    goals = [
        ('streaming forward >= 20x faster than Algorithm 1',
         last['alg1_us'] / last['stream_us'] >= 20.0,
         f"{last['alg1_us'] / last['stream_us']:.1f}x"),
        ('batch forward >= 1e6 samples/s', 1e6 / last['batch_us'] >= 1e6,
         f"{1e6 / last['batch_us']:.3g}/s"),
        ('inverse <= 1.5x streaming forward', last['inverse_us'] / last['stream_us'] <= 1.5,
         f"{last['inverse_us'] / last['stream_us']:.2f}x"),
        ('thermal <= 1.5x Algorithm 1', last['thermal_us'] / last['alg1_us'] <= 1.5,
         f"{last['thermal_us'] / last['alg1_us']:.2f}x"),
        (f"1e6-sample batch peak memory < 300 MB ({result['batch_samples']} samples)",
         result['batch_peak_mb'] < 300.0, f"{result['batch_peak_mb']:.1f} MB"),
    ]
    e2e = result['end_to_end']
    samples = e2e['samples']
    alg1_s = last['alg1_us'] * 1e-6 * samples        # Algorithm 1 per sample, this run
    lines += ['', f"`afm-hem forward` end to end on {samples:,.0f} samples (its own process, "
              f"read, model N = {last['N']}, write) against Algorithm 1 on as many, "
              f"{alg1_s:.1f} s:", '',
              '| input and output | wall time (s) | Algorithm 1 / command |', '|---|---|---|',
              f"| CSV | {e2e['csv_s']:.2f} | {alg1_s / e2e['csv_s']:.1f}x |",
              f"| Parquet | {e2e['parquet_s']:.2f} | {alg1_s / e2e['parquet_s']:.1f}x |"]
    goals.append(('afm-hem forward on a CSV, end to end, >= 20x faster than Algorithm 1',
                  alg1_s / e2e['csv_s'] >= 20.0, f"{alg1_s / e2e['csv_s']:.1f}x"))
    lines += ['', f"Goals at N = {last['N']}:", '']
    lines += [f"- {'PASS' if ok else 'FAIL'} {name}: {value}" for name, ok, value in goals]
    return '\n'.join(lines)
