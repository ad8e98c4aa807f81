"""Compile (or load from numba's cache) every kernel the plant and the controllers run.

``python -m afm_controllers.warm`` is what ``make venv`` runs after installing, so the
numba cache is warm when the first node starts; see :mod:`afm_stage_sim.hysteresis.warm`.
"""

from __future__ import annotations

import functools
import time
from typing import Callable, List, TypeVar, cast

import numpy as np

__all__ = ['warm_kernels', 'warm_controller', 'warm_loop']

_Warm = TypeVar('_Warm', bound=Callable[[], float])


def _once(warm: _Warm) -> _Warm:
    # Once per process, as the plant's warm-up: later calls cost nothing and return 0 s.
    done: List[bool] = []

    @functools.wraps(warm)
    def run() -> float:
        if done:
            return 0.0
        done.append(True)
        return warm()
    return cast(_Warm, run)


@_once
def warm_controller() -> float:
    """Run the state-space step once (what a controller node needs); return the seconds."""
    from afm_controllers.statespace import StateSpaceController
    start = time.perf_counter()
    one = np.ones((1, 1))
    StateSpaceController(0.5 * one, one, one, one, dt=1e-4).step(0.0)
    return time.perf_counter() - start


@_once
def warm_loop() -> float:
    """Run the compiled closed loop a few periods (what ``afm-sim`` and ``afm-scan`` need)."""
    from afm_controllers.inverse_filter import InverseFilter
    from afm_controllers.loop import run_closed_loop
    from afm_controllers.pi import PIController, PIGains
    from afm_controllers.reference import Reference
    from afm_stage_sim.plant.schema import stage_from_parameters
    start = time.perf_counter()
    stage = stage_from_parameters({'hysteresis.N_i': 4, 'hysteresis.N_j': 4,
                                   'hysteresis.thermal.enabled': True})
    run_closed_loop(stage, PIController(PIGains(), 1e-4), InverseFilter('linear'),
                    Reference(), 5)
    return time.perf_counter() - start


def warm_kernels() -> float:
    """Run the hysteresis kernels, the state-space step and the compiled loop once.

    Returns the seconds it took.
    """
    from afm_stage_sim.hysteresis.warm import warm_kernels as warm_plant
    return warm_plant() + warm_controller() + warm_loop()


if __name__ == '__main__':
    print(f'numerical kernels ready in {warm_kernels():.1f} s')
