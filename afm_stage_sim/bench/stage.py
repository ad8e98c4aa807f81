"""``afm-stage-bench``: speed of the virtual stage, measured side by side in one run.

* lockstep round trips per second between ``stage_sim`` and ``field_source``
  (a minimal responder), each in its own process, read from the stage's own
  ``/diagnostics`` step counter (the listener adds no per-step traffic);
* the offline open-loop engine's steps per second (same :class:`Stage`), and
  beside it the same stage stepped one :meth:`Stage.advance` per period (what
  the node does; before the engine ran the hysteresis as one block);

both at N = 80 with thermal activation off and on, each lockstep figure with the
host's CPU steal over its run (:class:`StealMeter`).  DDS runs on a private
``ROS_DOMAIN_ID`` on localhost; the processes started here are stopped by PID.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from afm_msgs_py.ros.node import stop_processes
from afm_stage_sim.io.parameter_file import parse_parameters, select_node
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled
from afm_stage_sim.plant.schema import stage_from_parameters
from afm_stage_sim.plant.stage import run_open_loop

__all__ = ['StealMeter', 'main', 'measure_graph', 'measure_ring', 'spin_up']

_CONFIG = '''stage_sim:
  ros__parameters:
    control_period: 1.0e-4
    diagnostics:
      period: 0.5
    sensor:
      line_amplitude: 2.0e-8
      noise_rms: 1.0e-8
    watchdog:
      timeout: 30.0
    hysteresis:
      N_i: 80
      N_j: 80
      thermal:
        enabled: {thermal}
'''


class StealMeter:
    """Share of CPU time the hypervisor gave to others (steal) over a ``with`` block.

    From the ``steal`` column of ``/proc/stat`` (all CPUs); :attr:`percent` is
    ``None`` where that is not available.  Measured here: lockstep graphs are
    latency bound, and their slow runs are the ones with steal (four processes:
    513-557 steps/s at <= 0.3% steal, 222-318 at 5.8-13.1%).
    """

    def __init__(self) -> None:
        self.percent: Optional[float] = None
        self._start: Optional[Tuple[int, int]] = None

    @staticmethod
    def _read() -> Optional[Tuple[int, int]]:
        try:
            with open('/proc/stat') as fh:
                fields = [int(v) for v in fh.readline().split()[1:]]
        except (OSError, ValueError):
            return None
        return (sum(fields), fields[7]) if len(fields) > 7 else None

    def __enter__(self) -> 'StealMeter':
        self._start = self._read()
        return self

    def __exit__(self, *exc: object) -> None:
        end = self._read()
        if self._start is not None and end is not None and end[0] > self._start[0]:
            self.percent = 100.0 * (end[1] - self._start[1]) / (end[0] - self._start[0])

    def __str__(self) -> str:
        return 'n/a' if self.percent is None else f'{self.percent:.1f}%'


def spin_up(seconds: float = 3.0) -> None:
    """Keep one core busy for ``seconds`` (s) before an offline measurement.

    Measured on this machine: without it the first offline measurement in a
    process ran 1.3-2x slower than the later ones (best of three included);
    three busy seconds first took most of that away.  The clock follows the load.
    """
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        sum(range(10_000))


def _offline(thermal: bool, steps: int, rounds: int = 3) -> Tuple[float, float]:
    """Return steps/s of run_open_loop (the hysteresis as one block) and of advance().

    Interleaved, best of ``rounds`` each: the first run in a process is up to 2x
    slower for both (measured), whichever goes first.
    """
    params = select_node(parse_parameters(_CONFIG.format(thermal=str(thermal).lower())))
    t = np.arange(steps) * stage_from_parameters(params).period
    fields = 2.5e6 * (1.0 - np.abs(2.0 * ((2.79 * t) % 1.0) - 1.0))
    rates: Dict[bool, float] = {True: 0.0, False: 0.0}
    for _ in range(rounds):
        for blocked in (True, False):
            stage = stage_from_parameters(params)
            run_open_loop(stage, fields[:100])          # warm up (JIT, caches)
            t0 = time.perf_counter()
            if blocked:
                run_open_loop(stage, fields)
            else:
                for e in fields.tolist():
                    stage.advance(e)
            rates[blocked] = max(rates[blocked], steps / (time.perf_counter() - t0))
    return rates[True], rates[False]


def measure_graph(commands: List[List[str]], config: str, seconds: float,
                  env: Dict[str, str]) -> float:
    """Return the stage's lockstep steps per second with ``commands`` running.

    ``commands`` are argv lists; ``{config}`` in them is replaced by a file
    holding ``config``.  Measured over ``seconds`` of wall time.

    The rate comes from the stage's own ``/diagnostics`` step counter, so the
    listener adds no per-step traffic.  Processes are stopped by PID.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from afm_msgs_py import topics
    with tempfile.NamedTemporaryFile('w', suffix='.yaml', delete=False) as fh:
        fh.write(config)
        path = fh.name
    procs: List[subprocess.Popen] = []
    samples: List[tuple] = []
    context = rclpy.Context()
    try:
        for argv in commands:
            procs.append(subprocess.Popen([a.replace('{config}', path) for a in argv], env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
        rclpy.init(context=context)
        node = Node('stage_bench', context=context)

        def on_diag(msg) -> None:
            for status in msg.status:
                if status.name.startswith('stage_sim'):
                    steps = int({kv.key: kv.value for kv in status.values}['steps'])
                    samples.append((time.monotonic(), steps))

        node.create_subscription(topics.DIAGNOSTICS.message_class(), topics.DIAGNOSTICS.name,
                                 on_diag, QoSProfile(depth=10,
                                                     reliability=ReliabilityPolicy.RELIABLE))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 90.0
        first: Optional[tuple] = None
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
            if first is None and samples and samples[-1][1] > 500:
                first = samples[-1]
            if first is not None and samples[-1][0] - first[0] >= seconds:
                break
        if first is None or samples[-1] is first:
            raise RuntimeError('the graph did not run; is ROS 2 installed (make venv)?')
        last = samples[-1]
        executor.shutdown()
        node.destroy_node()
        return (last[1] - first[1]) / (last[0] - first[0])
    finally:
        stop_processes(procs)
        rclpy.try_shutdown(context=context)
        os.unlink(path)


def measure_ring(size: int, seconds: float, env: Dict[str, str]) -> float:
    """Return laps per second of a ring of ``size`` relay processes.

    :mod:`afm_stage_sim.bench.relay_ring`: the control path's message, QoS and
    hot path with no work, so a lap costs what ``size`` hops alone cost.
    """
    ring = [sys.executable, '-m', 'afm_stage_sim.bench.relay_ring', '--size', str(size)]
    # Followers' output is not read: a pipe nobody drains could block them.
    procs = [subprocess.Popen(ring + ['--index', str(i)], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL) for i in range(1, size)]
    try:
        first = subprocess.run(ring + ['--index', '0', '--seconds', str(seconds)], env=env,
                               capture_output=True, text=True, timeout=90.0 + seconds,
                               check=False)
    except subprocess.TimeoutExpired as err:
        raise RuntimeError(f'the {size}-process relay ring did not finish') from err
    finally:
        stop_processes(procs)
    for line in first.stdout.splitlines():
        if line.startswith('laps_per_second '):
            return float(line.split()[1])
    raise RuntimeError(f'the {size}-process relay ring failed (exit {first.returncode}): '
                       f'{first.stderr.strip()[-300:]}')


def _lockstep(thermal: bool, seconds: float, env: Dict[str, str]) -> float:
    bindir = Path(sys.executable).parent
    return measure_graph([[str(bindir / 'stage_sim'), '--ros-args', '--params-file', '{config}'],
                          [str(bindir / 'field_source')]],
                         _CONFIG.format(thermal=str(thermal).lower()), seconds, env)


def main(argv: Optional[List[str]] = None) -> int:
    """Print the table; exit 1 if the stage could not be run."""
    parser = argparse.ArgumentParser(prog='afm-stage-bench', description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=5.0, help='lockstep measuring time')
    parser.add_argument('--steps', type=int, default=20000, help='offline steps per case')
    add_progress_options(parser)
    args = parser.parse_args(argv)
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    rows = []
    bar = progress(2, 'afm-stage-bench', enabled=progress_enabled(args), unit='case')
    for thermal in (False, True):
        spin_up()
        rates = _offline(thermal, args.steps)
        try:
            with StealMeter() as steal:
                lockstep = _lockstep(thermal, args.seconds, env)
        except RuntimeError as err:
            print(f'afm-stage-bench: error: {err}', file=sys.stderr)
            return 1
        rows.append((thermal, lockstep, steal, rates))
        bar.update(1)
    bar.close()
    print('| N = 80 | lockstep steps/s (2 processes) | host steal | goal | offline steps/s | '
          'goal | offline, advance() per period | block / per period |')
    print('|---|---|---|---|---|---|---|---|')
    for thermal, lockstep, steal, (offline, stepped) in rows:
        print(f"| thermal {'on' if thermal else 'off'} | {lockstep:,.0f} | {steal} | "
              f"{'PASS' if lockstep >= 1000 else 'FAIL'} >= 1000 | {offline:,.0f} | "
              f"{'PASS' if offline >= 50000 else 'FAIL'} >= 50,000 | {stepped:,.0f} | "
              f"{offline / stepped:.2f}x |")
    return 0


if __name__ == '__main__':
    sys.exit(main())
