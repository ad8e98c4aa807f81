"""``afm-open-loop-demo``: a triangle-field run of the ROS graph, plotted.

Starts ``stage_sim`` (with ``--params``) and ``field_source`` (a 0..E_max
triangle, thesis Chapter 7) as separate processes on a private DDS domain,
listens to ``stage/truth`` and ``stage/measurement`` until ``--duration``
simulated seconds, stops both by PID, then writes a CSV of the run and a PNG
of field, polarization and displacement -- and checks the run against the
offline engine fed the same waveform.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from afm_msgs_py.ros.node import stop_processes

__all__ = ['main']


def _record(params: str, amplitude: float, frequency: float, duration: float,
            period_ns: int) -> Dict[int, tuple]:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from afm_msgs_py import convert, topics
    bindir = Path(sys.executable).parent
    env = dict(os.environ)
    procs: List[subprocess.Popen] = [
        # The stage waits for the source and this listener (measurement) and for this
        # listener (truth): a graph that started before it matched ran past the end
        # unseen (a stall seen in CI once the loop ran faster).
        subprocess.Popen([str(bindir / 'stage_sim'), '--ros-args', '--params-file', params,
                          '-p', 'start.measurement_subscribers:=2',
                          '-p', 'start.truth_subscribers:=1'], env=env),
        subprocess.Popen([str(bindir / 'field_source'), '--ros-args', '-p',
                          'waveform.type:=triangle', '-p', f'waveform.amplitude:={amplitude!r}',
                          '-p', f'waveform.frequency:={frequency!r}'], env=env),
    ]
    rows: Dict[int, tuple] = {}
    measured: Dict[int, float] = {}
    last_ns = int(round(duration * 1e9 / period_ns)) * period_ns
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = Node('open_loop_demo', context=context)
        # Every step is kept: a listener of a free-running loop falls behind.
        qos = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)

        def on_truth(msg) -> None:
            ns, values = convert.read_truth(msg)
            rows[ns] = (values['field'], values['polarization'], values['displacement'])

        def on_measurement(msg) -> None:
            ns, y = convert.read_measurement(msg)
            measured[ns] = y

        node.create_subscription(topics.TRUTH.message_class(), topics.TRUTH.name, on_truth, qos)
        node.create_subscription(topics.MEASUREMENT.message_class(), topics.MEASUREMENT.name,
                                 on_measurement, qos)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 120.0 + 5.0 * duration
        while last_ns not in rows or last_ns not in measured:
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                raise RuntimeError('the graph stopped or stalled before the end of the run')
            executor.spin_once(timeout_sec=0.1)
        executor.shutdown()
        node.destroy_node()
    finally:
        stop_processes(procs)
        rclpy.try_shutdown(context=context)
    return {ns: rows[ns] + (measured[ns],) for ns in sorted(rows) if ns <= last_ns and
            ns in measured}


def main(argv: Optional[List[str]] = None) -> int:
    """Run the demo; exit 1 if the graph failed, 2 on bad arguments."""
    from afm_stage_sim.io.samples import write_columns
    from afm_stage_sim.errors import AfmStageError
    from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
    from afm_stage_sim.plant.stage import run_open_loop
    from afm_stage_sim.plant.schema import period_ns, stage_from_parameters
    from afm_stage_sim.plant.waveforms import FieldWaveform

    parser = argparse.ArgumentParser(prog='afm-open-loop-demo',
                                     description=__doc__.split('\n')[0])
    parser.add_argument('--params', default='config/stage.yaml')
    parser.add_argument('--amplitude', type=float, default=2.5e6, help='E_max, V/m')
    parser.add_argument('--frequency', type=float, default=2.79, help='triangle frequency, Hz')
    parser.add_argument('--duration', type=float, default=1.0, help='simulated seconds')
    parser.add_argument('--output', default='bags/demo', help='directory for CSV and PNG')
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    try:
        params = select_node(load_parameter_file(args.params), 'stage_sim')
        step_ns = period_ns(params)
        offline_stage = stage_from_parameters(params)
    except AfmStageError as err:
        print(f'afm-open-loop-demo: error: {err}', file=sys.stderr)
        return 2
    t0 = time.monotonic()
    try:
        run = _record(args.params, args.amplitude, args.frequency, args.duration, step_ns)
    except RuntimeError as err:
        print(f'afm-open-loop-demo: error: {err}', file=sys.stderr)
        return 1
    wall = time.monotonic() - t0
    ns = np.array(sorted(run))
    data = np.array([run[k] for k in ns])
    t = ns * 1e-9
    wave = FieldWaveform('triangle', amplitude=args.amplitude, frequency=args.frequency)
    offline = run_open_loop(offline_stage, [wave(k * step_ns * 1e-9) for k in range(ns.size - 1)])
    diff = float(np.max(np.abs(offline.measurement - data[:, 3])))
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    write_columns(str(out / 'open_loop.csv'), {'t': t, 'E': data[:, 0], 'P': data[:, 1],
                                               'u': data[:, 2], 'y': data[:, 3]}, overwrite=True)
    _plot(t, data, out / 'open_loop.png', args)
    print(f'open-loop triangle run: {ns.size - 1} lockstep steps ({args.duration} s simulated) '
          f'in {wall:.1f} s wall; stage travel {1e6 * np.ptp(data[:, 2]):.1f} um')
    print(f'ROS graph vs offline engine, max |y difference| = {diff:.3g} m')
    print(f'wrote {out / "open_loop.csv"} and {out / "open_loop.png"}')
    return 0 if diff <= 1e-12 * 40e-6 else 1


def _plot(t: np.ndarray, data: np.ndarray, path: Path, args: argparse.Namespace) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), dpi=100)
    ax = axes[0, 0]
    ax.plot(t, data[:, 0] / 1e6)
    ax.set_ylabel('field E (MV/m)')
    ax.set_xlabel('t (s)')
    ax = axes[0, 1]
    ax.plot(t, data[:, 1])
    ax.set_ylabel('polarization P (C/m$^2$)')
    ax.set_xlabel('t (s)')
    ax = axes[1, 0]
    ax.plot(t, data[:, 3] * 1e6, lw=0.5, label='measured y')
    ax.plot(t, data[:, 2] * 1e6, lw=1.2, label='true u')
    ax.set_ylabel('displacement (um)')
    ax.set_xlabel('t (s)')
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    ax.plot(data[:, 0] / 1e6, data[:, 2] * 1e6)
    ax.set_xlabel('field E (MV/m)')
    ax.set_ylabel('displacement u (um)')
    fig.suptitle(f'stage_sim + field_source, lockstep: triangle 0..{args.amplitude / 1e6:g} MV/m '
                 f'at {args.frequency:g} Hz')
    for a in axes.flat:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == '__main__':
    sys.exit(main())
