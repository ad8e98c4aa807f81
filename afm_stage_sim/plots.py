"""Plots of the hysteresis core (matplotlib, Agg backend, PNG files)."""

from __future__ import annotations

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

from afm_stage_sim.hem import RelayHysteresis  # noqa: E402
from afm_stage_sim.model import HysteresisModel  # noqa: E402
from afm_stage_sim.waveforms import loop_family  # noqa: E402

__all__ = ['plot_loop_family']

_LABELS = ['major loop', 'Rayleigh loop'] + [f'biased minor loop {i}' for i in range(1, 6)]


def plot_loop_family(model: HysteresisModel, path: str, E_max: float = 2.5e6) -> None:
    """Figure 4.1 style: the seven loops of :func:`loop_family` through ``model``."""
    _, E, loops = loop_family(E_max=E_max)
    if model.thermal is not None:
        from afm_stage_sim.thermal import ThermalHysteresis
        P = ThermalHysteresis(model).run(E, 1.0 / 200.0)
    else:
        P = RelayHysteresis(model).run(E)
    fig, ax = plt.subplots(figsize=(7, 5), dpi=110)
    for sl, label in zip(loops, _LABELS):
        ax.plot(E[sl] / 1e6, P[sl], lw=1.2, label=label)
    ax.set_xlabel('field E (MV/m)')
    ax.set_ylabel('polarization P (C/m$^2$)')
    ax.set_title(f'HEM loop family ({model.density}, N = {model.shape[0]}x{model.shape[1]})')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='upper left')
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
