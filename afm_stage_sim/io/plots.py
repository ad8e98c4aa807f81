"""Plots of the hysteresis core (matplotlib, Agg backend, PNG files)."""

from __future__ import annotations

from typing import Optional

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from afm_stage_sim.hysteresis.hem import RelayHysteresis  # noqa: E402
from afm_stage_sim.hysteresis.model import HysteresisModel  # noqa: E402
from afm_stage_sim.plant.waveforms import loop_family  # noqa: E402

__all__ = ['plot_loop_family', 'plot_fit']

_LABELS = ['major loop', 'Rayleigh loop'] + [f'biased minor loop {i}' for i in range(1, 6)]


def plot_loop_family(model: HysteresisModel, path: str, E_max: float = 2.5e6) -> None:
    """Figure 4.1 style: the seven loops of :func:`loop_family` through ``model``."""
    _, E, loops = loop_family(E_max=E_max)
    if model.thermal is not None:
        from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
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


def plot_fit(path: str, E: np.ndarray, P: np.ndarray, model: HysteresisModel,
             title: str = '', dt: Optional[np.ndarray] = None) -> None:
    """Figures 4.2-4.13 style: data vs model (left) and the identified density (right).

    The density is ``nu(Ec_i, Ee_j) = W_ij / (v_i w_j)`` at the quadrature nodes.
    A model with thermal activation runs with the time steps ``dt`` (s).
    """
    if model.thermal is not None:
        from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
        if dt is None:
            raise ValueError('plot_fit: a model with thermal activation needs the time steps dt')
        pred = ThermalHysteresis(model).run(E, dt)
    else:
        pred = RelayHysteresis(model).run(E)
    n_i, n_j = model.shape
    _, v, _, w = HysteresisModel.grid(n_i, n_j, float(model.extra.get('Ec_max', 4.0e6)),
                                      float(model.extra.get('Ee_max', 6.0e5)))
    nu = model.kernel_weights / np.outer(v, w)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4), dpi=90)
    ax[0].plot(E / 1e6, P, '.', ms=1.5, color='0.55', label='data')
    ax[0].plot(E / 1e6, pred, lw=0.8, color='C3', label='model')
    ax[0].set_xlabel('field E (MV/m)')
    ax[0].set_ylabel('polarization P (C/m$^2$)')
    ax[0].legend(fontsize=8)
    ax[0].grid(alpha=0.3)
    im = ax[1].pcolormesh(model.coercive_fields / 1e6, model.effective_fields / 1e6,
                          nu.T * 1e12, shading='nearest')
    ax[1].set_xlabel('coercive field Ec (MV/m)')
    ax[1].set_ylabel('effective field Ee (MV/m)')
    ax[1].set_title(f'density nu ({model.density}, N = {n_i}), 1e-12 m$^2$/V$^2$',
                    fontsize=9)
    fig.colorbar(im, ax=ax[1])
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
