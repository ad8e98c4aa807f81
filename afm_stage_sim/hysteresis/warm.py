"""Compile (or load from numba's cache) every kernel the nodes and tools run.

The kernels of :mod:`afm_stage_sim.hysteresis._kernels` (and the sensor's
high-pass, :mod:`afm_stage_sim.plant.highpass`) are compiled on their
first call and cached next to the source (``cache=True``).  After an install
the cache is empty, so a node's first steps would pay 10-20 s of compilation
while the graph already runs; :func:`warm_hysteresis_kernels` makes those calls on a tiny
model first.  ``make venv`` runs it once (``python -m
afm_stage_sim.hysteresis.warm``), so the cache is warm after an install, and the
nodes call it before they report ready, so a cold cache is paid before the
first step, not during the run.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ['warm_hysteresis_kernels']


_WARM = False          # once per process: the composed loop builds several nodes


def warm_hysteresis_kernels() -> float:
    """Run every compiled kernel once on a small model; return the seconds it took.

    A second call in the same process does nothing and returns 0.
    """
    global _WARM
    if _WARM:
        return 0.0
    _WARM = True
    from afm_stage_sim.hysteresis.hem import RelayHysteresis
    from afm_stage_sim.hysteresis.model import HysteresisModel, ThermalParameters
    from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
    start = time.perf_counter()
    model = HysteresisModel.lognormal_normal(eta=1.03e7, Ec_bar=7.58e5, c=0.239, b=2.98e10,
                                             C=1.42e-12, N_i=8, N_j=8)
    field = np.linspace(0.0, 2.0e6, 16)
    relay = RelayHysteresis(model, field_limits=(-3e6, 3e6))
    P = relay.run(field)
    relay.step(1.0e6)
    relay.inverse(P[::-1])
    relay.inverse_step(float(P[3]))
    thermal = ThermalHysteresis(model.with_thermal(ThermalParameters(0.005, 1e-3, 0.1)),
                                field_limits=(-3e6, 3e6))
    Pt = thermal.run(field, 1e-4)
    thermal.step(1.0e6, 1e-4)
    thermal.inverse(Pt[::-1], 1e-4)
    thermal.inverse_step(float(Pt[3]), 1e-4)
    thermal.run_dense(field, 1e-4)
    from afm_stage_sim.plant.highpass import butterworth_highpass_sos, sosfilt
    sos = butterworth_highpass_sos(2, 150.0, 1e4)
    sosfilt(sos, field, np.zeros((sos.shape[0], 2)))
    from afm_stage_sim.plant.rod import lifted_product
    lifted_product(np.eye(2, 3), np.zeros(2), 1.0, np.zeros(2))
    return time.perf_counter() - start


if __name__ == '__main__':
    print(f'numerical kernels ready in {warm_hysteresis_kernels():.1f} s')
