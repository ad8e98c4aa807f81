"""``afm-startup-bench``: how long each node takes from ``ros2 run`` to ready, side by side.

For every node of the closed loop (``stage_sim``, ``field_source``, ``reference``,
``inverse_filter``, ``controller``), started from the shipped
``config/closed_loop.yaml`` as a user starts it, in its own process on a private
``ROS_DOMAIN_ID``:

* wall seconds from the process's start to its ``<name> ready`` log line (for
  ``stage_sim`` also to the first ``stage/measurement`` this bench receives,
  which DDS discovery bounds): **new design** -- numba's cache as the install
  left it (``make venv`` and ``colcon build`` both fill it) but no design of
  these parameters cached yet (:mod:`afm_controllers.design_cache`, a fresh
  folder): a user's new parameter file; **warm** -- the starts after it (median
  of ``--repeat``), and the first start of a shipped file after an install, which
  caches their designs; **no cache** -- neither numba's cache
  (``NUMBA_CACHE_DIR`` a fresh folder) nor a design;
* **imports**: the seconds ``python -X importtime`` gives the node's module and
  the packages that dominate them;
* the host's CPU steal over the run.

The controller runs with ``design.delay_steps:=0`` and ``design.verdict:=frozen_gain``
so that its figure is its own, not the stage's and filter's (with the describing
function it judges its first design against them: ``afm-describe-bench``).
Processes are stopped by PID.
"""

from __future__ import annotations

import argparse
import os
import random
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from afm_msgs_py.ros.node import stop_processes
from afm_stage_sim.bench.stage import StealMeter

__all__ = ['NODES', 'import_profile', 'main', 'time_to_ready']

_ROOT = Path(__file__).resolve().parents[2]

#: (executable, module, extra arguments) of each node measured.
NODES: Tuple[Tuple[str, str, Tuple[str, ...]], ...] = (
    ('stage_sim', 'afm_stage_sim.nodes.stage_sim', ()),
    ('field_source', 'afm_stage_sim.nodes.field_source', ()),
    ('reference', 'afm_controllers.nodes.reference', ()),
    ('inverse_filter', 'afm_controllers.nodes.inverse_filter', ()),
    ('controller', 'afm_controllers.nodes.controller', ('-p', 'design.delay_steps:=0',
                                                        '-p', 'design.verdict:=frozen_gain')),
)

#: Packages whose import share the profile reports (first-party ones include what they
#: import: the largest is the node's own module tree).
_PACKAGES = ('rclpy', 'numpy', 'scipy', 'numba', 'control', 'yaml', 'afm_stage_sim',
             'afm_controllers', 'afm_msgs_py')


def _executable(bindir: Path, name: str) -> List[str]:
    exe = bindir / name
    if not exe.is_file():
        raise SystemExit(f'error: no executable {exe}; give --bin the folder holding the '
                         f'nodes (a venv\'s bin/ or colcon\'s install/afm_stage/lib/afm_stage)')
    return [str(exe)]


def time_to_ready(argv: List[str], name: str, env: Dict[str, str],
                  timeout: float = 120.0) -> Tuple[float, Optional[float]]:
    """Return ``(ready, first_measurement)``: wall seconds from start to each, for one node.

    ``first_measurement`` is ``None`` for nodes other than ``stage_sim``.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from afm_msgs_py import topics
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
    node = Node('startup_bench', context=context)
    first: List[float] = []

    def on_measurement(msg: Any) -> None:
        if not first:
            first.append(time.monotonic())

    if name == 'stage_sim':
        node.create_subscription(
            topics.MEASUREMENT.message_class(), topics.MEASUREMENT.name, on_measurement,
            QoSProfile(depth=topics.CONTROL_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    ready: List[float] = []
    pattern = re.compile(rf'\b{re.escape(name)} ready')
    start = time.monotonic()
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            if not ready and pattern.search(line):
                ready.append(time.monotonic())

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        deadline = start + timeout
        while time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.01)
            if ready and (name != 'stage_sim' or first):
                break
        if not ready:
            raise RuntimeError(f'{name} did not say ready within {timeout:g} s (exit '
                               f'{proc.poll()})')
        return ready[0] - start, (first[0] - start if first else None)
    finally:
        stop_processes([proc])
        reader.join(timeout=5.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def import_profile(module: str, python: str = sys.executable,
                   env: Optional[Dict[str, str]] = None) -> Tuple[float, Dict[str, float]]:
    """Return ``(total, {package: seconds})`` of importing ``module`` in a fresh interpreter.

    From ``python -X importtime``: the cumulative time of each top-level package
    the first time it is imported (nested imports counted once, where they happen).
    """
    proc = subprocess.run([python, '-X', 'importtime', '-c', f'import {module}'],
                          capture_output=True, text=True, check=True, env=env,
                          cwd=tempfile.gettempdir())
    shares: Dict[str, float] = {}
    total = 0.0
    for line in proc.stderr.splitlines():
        match = re.match(r'import time:\s+\d+ \|\s+(\d+) \| *(\S+)', line)
        if not match:
            continue
        cumulative, name = int(match.group(1)) * 1e-6, match.group(2)
        if name == module:
            total = cumulative
        parts = name.split('.')
        if parts[0] not in _PACKAGES:
            continue
        # scipy by subpackage (signal, special, ...: each a separate cost).
        key = '.'.join(parts[:2]) if parts[0] == 'scipy' and len(parts) > 1 else parts[0]
        # A package's outermost import carries what it imports: keep the largest.
        shares[key] = max(shares.get(key, 0.0), cumulative)
    return total, shares


def main(argv: Optional[List[str]] = None) -> int:
    """Print the start-up table: ready (warm, cold), first measurement, import profile."""
    parser = argparse.ArgumentParser(prog='afm-startup-bench', description=__doc__.split('\n')[0])
    parser.add_argument('--bin', type=Path, default=Path(sys.executable).parent,
                        help='folder of the node executables (default: this Python\'s bin/; '
                             'colcon: install/afm_stage/lib/afm_stage)')
    parser.add_argument('--params', type=Path, default=_ROOT / 'config' / 'closed_loop.yaml',
                        help='parameter file the nodes start from (default: the shipped '
                             'config/closed_loop.yaml)')
    parser.add_argument('--repeat', type=int, default=3,
                        help='warm and no-cache starts per node; the median is shown (default 3)')
    parser.add_argument('--source', type=Path,
                        help='run the nodes of this checkout instead (first on their '
                             'PYTHONPATH): a before/after comparison on one machine')
    parser.add_argument('--nodes', default=','.join(n for n, _, _ in NODES),
                        help='comma-separated nodes to measure (default: all)')
    parser.add_argument('--no-cold', action='store_true',
                        help='skip the starts with an empty numba cache (each compiles, ~15 s)')
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f'--repeat must be at least 1, got {args.repeat}')
    chosen = args.nodes.split(',')
    unknown = sorted(set(chosen) - {n for n, _, _ in NODES})
    if unknown:
        parser.error(f'--nodes: no node {", ".join(unknown)}; choose from '
                     f'{", ".join(n for n, _, _ in NODES)}')
    if not args.params.is_file():
        parser.error(f'--params {args.params}: no such file')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'    # this process's node too
    base = dict(os.environ)
    if args.source is not None:
        base['PYTHONPATH'] = os.pathsep.join(
            p for p in (str(args.source.resolve()), base.get('PYTHONPATH', '')) if p)
    print(f'afm-startup-bench: {args.params.name}, executables in {args.bin}'
          f'{f", code of {args.source}" if args.source else ""}, median of {args.repeat}; '
          f'CPU: {_cpu()}')
    print(f'{"node":<15} {"new design s":>14} {"warm s":>7} {"no cache s":>11} '
          f'{"1st meas. s":>12} {"import s":>9}  import profile (s)')
    steal = StealMeter()
    with tempfile.TemporaryDirectory(prefix='afm-startup-') as scratch, steal:
        for name, module, extra in [n for n in NODES if n[0] in chosen]:
            argv_node = [*_executable(args.bin, name), '--ros-args', '--params-file',
                         str(args.params), *extra]
            # numba's cache as the install left it, no design of these parameters yet;
            # then warm starts with both caches filled.
            designs = Path(scratch) / f'{name}-designs'
            env = dict(base, AFM_STAGE_CACHE=str(designs))
            first, meas = time_to_ready(argv_node, name, dict(env, ROS_DOMAIN_ID=_domain()))
            warm, measured = [], [meas]
            for _ in range(args.repeat):
                ready, meas = time_to_ready(argv_node, name, dict(env, ROS_DOMAIN_ID=_domain()))
                warm.append(ready)
                measured.append(meas)
            cold = []
            for k in range(0 if args.no_cold else args.repeat):
                # Neither cache: every kernel compiles, the controller designs.
                empty = Path(scratch) / f'{name}-cold-{k}'
                cold.append(time_to_ready(argv_node, name, dict(
                    base, ROS_DOMAIN_ID=_domain(), NUMBA_CACHE_DIR=str(empty / 'numba'),
                    AFM_STAGE_CACHE=str(empty / 'designs')))[0])
            total, shares = import_profile(module, _python_of(args.bin), base)
            profile = ', '.join(f'{p} {s:.2f}' for p, s in
                                sorted(shares.items(), key=lambda kv: -kv[1])[:5])
            times = [m for m in measured[1:] if m is not None]
            print(f'{name:<15} {first:>14.2f} {_median(warm):>7.2f} {_median(cold):>11.2f} '
                  f'{_median(times):>12.2f} {total:>9.2f}  {profile}', flush=True)
    if steal.percent is not None:
        print(f'CPU steal over the run: {steal.percent:.1f}% (starts are slower when the '
              'hypervisor runs others on these cores)')
    return 0


def _domain() -> str:
    return str(random.randint(100, 200))        # a private DDS domain for each start


def _median(values: List[float]) -> float:
    return sorted(values)[len(values) // 2] if values else float('nan')


def _python_of(bindir: Path) -> str:
    # The interpreter the executables run (their shebang), for the import profile.
    first = (bindir / 'stage_sim').read_text().splitlines()[0]
    return first[2:].strip().split()[0] if first.startswith('#!') else sys.executable


def _cpu() -> str:
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return f'{line.split(":", 1)[1].strip()}, {os.cpu_count()} cores'
    except OSError:
        pass
    return f'{os.cpu_count()} cores'


if __name__ == '__main__':
    sys.exit(main())
