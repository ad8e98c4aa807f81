"""``afm-loop-bench``: closed-loop speed, measured side by side in one run.

* lockstep steps/s with stage, reference, controller and inverse filter as four
  processes -- per-step subscriptions on a HotPath thread (the default) and on
  the executor (``AFM_HOT_PATH=0``) -- and with all four composed in one
  process (``afm-closed-loop``);
* laps/s of a ring of three relay processes (:mod:`afm_stage_sim.bench.relay_ring`):
  the loop's three hops with no work in them, the floor under a lockstep step;
* the host's CPU steal over the four-process and ring runs
  (:class:`~afm_stage_sim.bench.stage.StealMeter`): their slow runs are
  the ones where the hypervisor ran others on this machine's cores;
* the offline engine's steps/s (``run_closed_loop``);
* H-infinity synthesis time with the thesis's weights (``design``, beside
  ``control.hinfsyn`` called in this process);

for the PI and H-infinity controllers with the model-inverse filter, on the
truth stage at N = 80 (thermal activation off, so the loop, not the plant, is
what is measured).  The filter is the rate-independent N = 48 model; the
offline engine is also measured with the identified thermal N = 24 model of
``config/closed_loop.yaml`` (its rate-dependent inverse costs more per step).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import List, Optional

from afm_controllers.loop.loop import run_closed_loop
from afm_controllers.design.robust import PlantParameters, Weights, design, generalized_plant
from afm_controllers.schema import make_controller, make_filter, make_reference
from afm_stage_sim.bench.stage import StealMeter, measure_graph, measure_ring, spin_up
from afm_stage_sim.io.parameter_file import parse_parameters
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled
from afm_stage_sim.plant.schema import stage_from_parameters

__all__ = ['main']

_ROOT = Path(__file__).resolve().parents[2]
_CONFIG = '''stage_sim:
  ros__parameters:
    diagnostics:
      period: 0.5
    sensor:
      line_amplitude: 2.0e-8
      noise_rms: 1.0e-8
    watchdog:
      timeout: 30.0
controller:
  ros__parameters:
    controller:
      type: {kind}
inverse_filter:
  ros__parameters:
    filter:
      type: model
      model_params: {root}/config/{filter}
'''
_RELAY_FILTER = 'filter_lognormal_n48.yaml'
_THERMAL_FILTER = 'filter_thermal_n24.yaml'


def _offline(kind: str, steps: int, filter_file: str = _RELAY_FILTER, rounds: int = 3) -> float:
    # Best of ``rounds`` after spin_up: this machine's clock follows the load.
    sec = {k.lstrip('/'): v for k, v in parse_parameters(
        _CONFIG.format(kind=kind, root=_ROOT, filter=filter_file)).items()}
    spin_up()
    best = 0.0
    for _ in range(rounds):
        stage = stage_from_parameters(sec['stage_sim'])
        ctl, _ = make_controller(dict(sec['controller'], control_period=stage.period),
                                 actuator=stage.actuator)
        filt = make_filter(dict(sec['inverse_filter'], control_period=stage.period))
        ref = make_reference({})
        run_closed_loop(stage, ctl, filt, ref, 100)
        t0 = time.perf_counter()
        run_closed_loop(stage, ctl, filt, ref, steps)
        best = max(best, steps / (time.perf_counter() - t0))
    return best


def main(argv: Optional[List[str]] = None) -> int:
    """Print the table; exit 1 if a graph could not be run."""
    parser = argparse.ArgumentParser(prog='afm-loop-bench', description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=5.0)
    parser.add_argument('--steps', type=int, default=20000)
    add_progress_options(parser)
    args = parser.parse_args(argv)
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    bindir = Path(sys.executable).parent
    design.cache_clear()
    t0 = time.perf_counter()
    design('hinf')
    synthesis = time.perf_counter() - t0
    # Side by side: python-control's own call, in this process (no child start).
    import control
    G = generalized_plant(PlantParameters(), Weights())
    t0 = time.perf_counter()
    control.hinfsyn(G, 1, 1)
    hinfsyn = time.perf_counter() - t0
    try:
        with StealMeter() as ring_steal:
            ring = measure_ring(3, args.seconds, env)
    except RuntimeError as err:
        print(f'afm-loop-bench: error: {err}', file=sys.stderr)
        return 1
    rows = []
    bar = progress(2, 'afm-loop-bench', enabled=progress_enabled(args), unit='controller')
    for kind in ('pi', 'hinf'):
        config = _CONFIG.format(kind=kind, root=_ROOT, filter=_RELAY_FILTER)
        four = [[str(bindir / exe), '--ros-args', '--params-file', '{config}']
                for exe in ('inverse_filter', 'controller', 'reference', 'stage_sim')]
        try:
            with StealMeter() as steal:
                separate = measure_graph(four, config, args.seconds, env)
            executor_only = measure_graph(four, config, args.seconds,
                                          dict(env, AFM_HOT_PATH='0'))
        except RuntimeError as err:
            print(f'afm-loop-bench: error: {kind}, four processes: {err}', file=sys.stderr)
            return 1
        composed = []
        for flag in ('--local-bus', '--no-local-bus'):
            try:
                composed.append(measure_graph(
                    [[str(bindir / 'afm-closed-loop'), flag, '--ros-args', '--params-file',
                      '{config}']], config, args.seconds, env))
            except RuntimeError as err:
                print(f'afm-loop-bench: error: {kind}, composed {flag}: {err}', file=sys.stderr)
                return 1
        rows.append((kind, separate, steal, executor_only, composed[0], composed[1],
                     _offline(kind, args.steps), _offline(kind, args.steps, _THERMAL_FILTER)))
        bar.update(1)
    bar.close()
    print('| controller (model filter, N = 80) | 4 processes steps/s (goal >= 1000) | '
          'host steal | 4 processes, executor only | ratio | composed, local bus '
          '(goal >= 3000) | composed, DDS only | offline engine (goal >= 50,000) | '
          'offline, thermal filter |')
    print('|---|---|---|---|---|---|---|---|---|')
    for kind, separate, steal, executor_only, local, dds, offline, thermal in rows:
        print(f'| {kind} | {separate:,.0f} | {steal} | {executor_only:,.0f} | '
              f'{separate / executor_only:.2f} | {local:,.0f} | {dds:,.0f} | {offline:,.0f} | '
              f'{thermal:,.0f} |')
    print(f'\nThree relay processes in a ring, no work (the floor under a four-process step): '
          f'{ring:,.0f} laps/s (host steal {ring_steal})')
    print(f'H-infinity synthesis with the thesis weights: {synthesis:.2f} s (goal < 5 s), '
          f'in its own interpreter with the back-off; control.hinfsyn in this process: '
          f'{hinfsyn:.2f} s (ratio {hinfsyn / synthesis:.1f})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
