"""``afm-stage-bench``: speed of the virtual stage, measured side by side in one run.

* lockstep round trips per second between ``stage_sim`` and ``field_source``
  (a minimal responder), each in its own process, read from the stage's own
  ``/diagnostics`` step counter (the listener adds no per-step traffic);
* the offline open-loop engine's steps per second (same :class:`Stage`), and
  beside it the same stage stepped one :meth:`Stage.advance` per period (what
  the node does; before the engine ran the hysteresis as one block);

both at N = 80 with thermal activation off and on, on the rod and on the
cylindrical shell (the shell's lockstep rate beside the rod's), each lockstep
figure with the host's CPU steal over its run (:class:`StealMeter`).  DDS runs on a private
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

__all__ = ['StealMeter', 'main', 'measure_graph', 'measure_realtime', 'measure_ring',
           'realtime_cases', 'realtime_table', 'spin_up']

_CONFIG = '''stage_sim:
  ros__parameters:
    control_period: 1.0e-4
    actuator: {actuator}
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


def _offline(thermal: bool, steps: int, rounds: int = 3,
             actuator: str = 'rod') -> Tuple[float, float]:
    """Return steps/s of run_open_loop (the hysteresis as one block) and of advance().

    Interleaved, best of ``rounds`` each: the first run in a process is up to 2x
    slower for both (measured), whichever goes first.
    """
    params = select_node(parse_parameters(_CONFIG.format(thermal=str(thermal).lower(),
                                                         actuator=actuator)))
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
                if status.name.split(':')[0].rsplit('/', 1)[-1] == 'stage_sim':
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


_REALTIME_STAGE = """stage_sim:
  ros__parameters:
    mode: realtime
    control_period: {period}
    diagnostics:
      period: 0.5
"""
_REALTIME_KEYS = ('steps', 'overruns', 'ticks_lost', 'late_commands', 'tick_late_median_us',
                  'tick_late_p99_us', 'tick_late_max_us')


def measure_realtime(commands: List[List[str]], seconds: float, env: Dict[str, str],
                     cwd: Optional[str] = None) -> Dict[str, float]:
    """Run a realtime graph for ``seconds`` of wall time; return the stage's figures.

    The stage's own diagnostics give its counters and tick lateness (median,
    99th percentile, max, us) since its first tick; ``speed`` is simulated
    seconds per wall second of the stage's own monotonic clock between the first
    and the last diagnostics seen.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from afm_msgs_py import topics
    procs: List[subprocess.Popen] = []
    samples: List[tuple] = []
    context = rclpy.Context()
    try:
        for argv in commands:
            procs.append(subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, cwd=cwd))
        rclpy.init(context=context)
        node = Node('realtime_bench', context=context)

        def on_diag(msg) -> None:
            for status in msg.status:
                if status.name.split(':')[0].rsplit('/', 1)[-1] == 'stage_sim':
                    values = {kv.key: kv.value for kv in status.values}
                    # The stage's own wall clock: receive times here jitter by the delivery.
                    samples.append((float(values['wall_elapsed']), float(values['sim_time']),
                                    values))

        node.create_subscription(topics.DIAGNOSTICS.message_class(), topics.DIAGNOSTICS.name,
                                 on_diag, QoSProfile(depth=10,
                                                     reliability=ReliabilityPolicy.RELIABLE))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 120.0 + seconds
        first: Optional[tuple] = None
        first_seen = 0.0
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
            if first is None and samples and samples[-1][1] > 0:
                first, first_seen = samples[-1], time.monotonic()
            if first is not None and time.monotonic() - first_seen >= seconds and \
                    samples[-1] is not first:
                break
        if first is None or samples[-1] is first:
            raise RuntimeError('the realtime graph did not run: '
                               + ' '.join(Path(c[0]).name for c in commands))
        last = samples[-1]
        executor.shutdown()
        node.destroy_node()
        out = {k: float(last[2][k]) for k in _REALTIME_KEYS}
        out['speed'] = (last[1] - first[1]) / (last[0] - first[0])
        return out
    finally:
        stop_processes(procs)
        rclpy.try_shutdown(context=context)


def _closed_loop_config() -> str:
    here = Path(__file__).resolve().parents[2] / 'config' / 'closed_loop.yaml'
    if here.exists():
        return str(here)
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('afm_stage'), 'config', 'closed_loop.yaml')


REALTIME_CASES = ('1khz', '2khz', 'loop')


def realtime_cases(seconds: float, env: Dict[str, str], folder: str,
                   priorities: Tuple[int, ...] = (0, 50),
                   which: Tuple[str, ...] = REALTIME_CASES) -> List[tuple]:
    """Return ``(name, priority, figures)`` of the realtime cases (:func:`measure_realtime`).

    ``which`` picks among :data:`REALTIME_CASES` (stage + ``field_source`` at 1 and 2
    kHz, the four-process loop at 1 kHz); each runs once per ``realtime_priority``
    of the stage, side by side.
    """
    bindir = Path(sys.executable).parent
    loop = _closed_loop_config()
    at_1khz = ['-p', 'control_period:=0.001']
    cases = []
    for hz in [hz for hz, key in ((1000, '1khz'), (2000, '2khz')) if key in which]:
        config = os.path.join(folder, f'realtime_{hz}.yaml')
        with open(config, 'w', encoding='utf-8') as fh:
            fh.write(_REALTIME_STAGE.format(period=1.0 / hz))
        cases.append((f'stage_sim + field_source, {hz} Hz',
                      [[str(bindir / 'stage_sim'), '--ros-args', '--params-file', config],
                       [str(bindir / 'field_source')]]))
    cases.append(('4-process H-infinity loop, 1000 Hz', [
        [str(bindir / 'controller'), '--ros-args', '--params-file', loop] + at_1khz,
        [str(bindir / 'inverse_filter'), '--ros-args', '--params-file', loop] + at_1khz,
        [str(bindir / 'reference'), '--ros-args', '--params-file', loop],
        [str(bindir / 'stage_sim'), '--ros-args', '--params-file', loop, '-p', 'mode:=realtime',
         '-p', 'start.measurement_subscribers:=2'] + at_1khz]))
    if 'loop' not in which:
        cases.pop()
    rows = []
    for name, commands in cases:
        for priority in priorities:
            # The stage is the first command of the first two cases and the last of the loop.
            stage = next(c for c in commands if c[0].endswith('stage_sim'))
            argv = [c + ['-p', f'realtime_priority:={priority}'] if c is stage else c
                    for c in commands]
            rows.append((name, priority, measure_realtime(argv, seconds, env, cwd=folder)))
    return rows


def realtime_table(rows: List[tuple], seconds: float) -> str:
    """Return the realtime figures as a Markdown table with the goals' verdicts."""
    lines = [f'| realtime, {seconds:g} s per case | stage priority | sim s / wall s | ticks | '
             'more than half a period late | lost ticks | late commands | lateness median / '
             'p99 / max (us) | goal |', '|---|---|---|---|---|---|---|---|---|']
    for name, priority, r in rows:
        ticks = max(r['steps'], 1.0)
        late_share = r['overruns'] / ticks
        if name.startswith('4-process'):
            ok: Optional[bool] = r['speed'] >= 0.99 and late_share < 0.05
            goal = '>= 0.99x, < 5% late'
        elif '1000 Hz' in name:
            ok = late_share < 0.01 and r['ticks_lost'] == 0
            goal = '< 1% late, none lost'
        else:
            ok, goal = None, 'measured'
        verdict = goal if ok is None else f"{'PASS' if ok else 'FAIL'} {goal}"
        lines.append(f"| {name} | {'SCHED_FIFO ' + str(priority) if priority else 'normal'} | "
                     f"{r['speed']:.3f} | {r['steps']:,.0f} | "
                     f"{100 * late_share:.2f}% | {r['ticks_lost']:,.0f} | "
                     f"{100 * r['late_commands'] / ticks:.2f}% | "
                     f"{r['tick_late_median_us']:.0f} / {r['tick_late_p99_us']:.0f} / "
                     f"{r['tick_late_max_us']:,.0f} | {verdict} |")
    return '\n'.join(lines)


def _lockstep(thermal: bool, seconds: float, env: Dict[str, str],
              actuator: str = 'rod') -> float:
    bindir = Path(sys.executable).parent
    return measure_graph([[str(bindir / 'stage_sim'), '--ros-args', '--params-file', '{config}'],
                          [str(bindir / 'field_source')]],
                         _CONFIG.format(thermal=str(thermal).lower(), actuator=actuator),
                         seconds, env)


def main(argv: Optional[List[str]] = None) -> int:
    """Print the table; exit 1 if the stage could not be run."""
    parser = argparse.ArgumentParser(prog='afm-stage-bench', description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=5.0, help='lockstep measuring time')
    parser.add_argument('--steps', type=int, default=20000, help='offline steps per case')
    parser.add_argument('--realtime', type=float, metavar='SECONDS', help='instead: the '
                        'realtime mode for SECONDS of wall time per case (1 and 2 kHz with '
                        'field_source, the four-process loop at 1 kHz); a soak is '
                        '--realtime 3600')
    parser.add_argument('--case', action='append', choices=REALTIME_CASES, help='with '
                        '--realtime: run only this case (repeatable; default all; a soak: '
                        '--realtime 3600 --case 1khz)')
    parser.add_argument('--priority', type=int, default=50, help="with --realtime: the stage's "
                        'realtime_priority run beside normal scheduling (SCHED_FIFO 1-99, '
                        'default 50)')
    add_progress_options(parser)
    args = parser.parse_args(argv)
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    if args.realtime is not None:
        if not args.realtime > 0:
            parser.error(f'--realtime must be > 0 s, got {args.realtime}')
        try:
            with tempfile.TemporaryDirectory() as folder, StealMeter() as steal:
                if not 1 <= args.priority <= 99:
                    parser.error(f'--priority must be 1..99, got {args.priority}')
                rows = realtime_cases(args.realtime, env, folder, (0, args.priority),
                                      tuple(args.case or REALTIME_CASES))
        except RuntimeError as err:
            print(f'afm-stage-bench: error: {err}', file=sys.stderr)
            return 1
        print(realtime_table(rows, args.realtime))
        print(f'host steal over the runs: {steal}')
        return 0
    rows = []
    cases = [(thermal, actuator) for thermal in (False, True) for actuator in ('rod', 'shell')]
    bar = progress(len(cases), 'afm-stage-bench', enabled=progress_enabled(args), unit='case')
    for thermal, actuator in cases:
        spin_up()
        rates = _offline(thermal, args.steps, actuator=actuator)
        try:
            with StealMeter() as steal:
                lockstep = _lockstep(thermal, args.seconds, env, actuator)
        except RuntimeError as err:
            print(f'afm-stage-bench: error: {err}', file=sys.stderr)
            return 1
        rows.append((thermal, actuator, lockstep, steal, rates))
        bar.update(1)
    bar.close()
    print('| N = 80 | actuator | lockstep steps/s (2 processes) | host steal | goal | '
          'offline steps/s | goal | offline, advance() per period | block / per period |')
    print('|---|---|---|---|---|---|---|---|---|')
    rod_rate = {}
    for thermal, actuator, lockstep, steal, (offline, stepped) in rows:
        if actuator == 'rod':
            rod_rate[thermal] = lockstep
            goal = f"{'PASS' if lockstep >= 1000 else 'FAIL'} >= 1000"
        else:
            ratio = lockstep / rod_rate[thermal]
            goal = f"{ratio:.2f}x the rod's: {'PASS' if ratio >= 0.8 else 'FAIL'} >= 0.80x"
        offline_goal = ('measured' if thermal and actuator == 'shell' else
                        f"{'PASS' if offline >= 50000 else 'FAIL'} >= 50,000")
        print(f"| thermal {'on' if thermal else 'off'} | {actuator} | {lockstep:,.0f} | {steal} | "
              f"{goal} | {offline:,.0f} | {offline_goal} | {stepped:,.0f} | "
              f"{offline / stepped:.2f}x |")
    return 0


if __name__ == '__main__':
    sys.exit(main())
