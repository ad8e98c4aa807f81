"""Compile (or load from numba's cache) every kernel the plant and the controllers run.

``python -m afm_controllers.warm`` is what ``make venv`` runs after installing, so the
numba cache is warm when the first node starts; see :mod:`afm_stage_sim.hysteresis.warm`.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ['warm_kernels', 'warm_controller']

_WARM = False          # once per process, as the plant's warm-up


def warm_controller() -> float:
    """Run the state-space step once (what a controller node needs); return the seconds."""
    global _WARM
    if _WARM:
        return 0.0
    _WARM = True
    from afm_controllers.statespace import StateSpaceController
    start = time.perf_counter()
    one = np.ones((1, 1))
    StateSpaceController(0.5 * one, one, one, one, dt=1e-4).step(0.0)
    return time.perf_counter() - start


def warm_kernels() -> float:
    """Run the hysteresis kernels and the state-space step once; return the seconds."""
    from afm_stage_sim.hysteresis.warm import warm_kernels as warm_plant
    return warm_plant() + warm_controller()


if __name__ == '__main__':
    print(f'numerical kernels ready in {warm_kernels():.1f} s')
