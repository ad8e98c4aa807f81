"""Data the fits have not seen: truths outside the fitted family, and held-out loops.

A user's stage has densities of no family of the model.  To test the estimators
(Section 3.3) as such a user meets them, this module makes records of two
truths at a quadrature finer than every fit (N = 120), each with Gaussian
measurement noise:

- :func:`general_truth`: general densities (2.18)-(2.19) of irregular shape.
  ``nu_1(Ec)`` has two lognormal populations (soft grains at the thesis's PZT5H
  ``Ec_bar = 7.58e5 V/m``, ``c = 0.239``; hard ones at ``1.6e6 V/m``, ``c = 0.12``, at
  0.6 of the peak) and a 15% ripple in ``log Ec``; ``nu_2(Ee)`` is a normal core
  (``b = 2.98e10 V^2/m^2``) with Laplace tails (scale ``2e5 V/m``, 0.3 of the peak):
  neither is lognormal or normal, and the fit's N = 48 grid does not hold it.
- the two-population joint density of :mod:`afm_stage_sim.identification.table41`,
  which no product of densities represents (:func:`joint_truth`).

The training record (:func:`training_record`) is Figure 4.1's loop family
(:func:`afm_stage_sim.plant.waveforms.loop_family`, 0.2 Hz, ``E_max = 2.5 MV/m``) at
1,454 samples a period: 17,078 samples.  The held-out record
(:func:`held_out_record`) is another family: a sine about a +0.4 MV/m bias whose
amplitude decays from 2.0 MV/m by 0.8 a period over eight periods, from the
depoled state (biased, concentric loops the training record does not contain).
:func:`held_out_residual` is the residual (4.1) of a model over it, the model run
from its own initial state over the whole held-out field.

Examples
--------
>>> record = training_record(general_truth())
>>> record['E'].size
17078
"""

from __future__ import annotations

from typing import Dict

import numpy as np

from afm_stage_sim.hysteresis.hem import RelayHysteresis
from afm_stage_sim.hysteresis.model import HysteresisModel
from afm_stage_sim.identification import table41
from afm_stage_sim.plant.waveforms import loop_family

__all__ = ['GENERAL_TRUTH', 'general_truth', 'joint_truth', 'training_record',
           'held_out_record', 'held_out_residual']

#: The documented general truth (module docstring), SI units.
GENERAL_TRUTH: Dict[str, float] = {
    'eta': 1.03e7, 'C': 1.0e-12, 'Ec_1': 7.58e5, 'c_1': 0.239, 'Ec_2': 1.6e6, 'c_2': 0.12,
    'ratio': 0.6, 'ripple': 0.15, 'b': 2.98e10, 'tail': 0.3, 'tail_scale': 2.0e5, 'N': 120,
    'Ec_max': 4.0e6, 'Ee_max': 6.0e5, 'noise': 1.0e-3, 'seed': 11,
}

#: Samples a period of the training record's loop family.
TRAINING_SAMPLES_PER_PERIOD = 1454


def general_truth() -> HysteresisModel:
    """Return the irregular general-density truth (module docstring) at N = 120."""
    t = GENERAL_TRUTH
    n = int(t['N'])
    ec, _, ee, _ = HysteresisModel.grid(n, n, t['Ec_max'], t['Ee_max'])
    nu_1 = t['C'] * (np.exp(-(np.log(ec / t['Ec_1']) / (2.0 * t['c_1'])) ** 2)
                     + t['ratio'] * np.exp(-(np.log(ec / t['Ec_2']) / (2.0 * t['c_2'])) ** 2))
    nu_1 = nu_1 * (1.0 + t['ripple'] * np.sin(6.0 * np.log(ec / 1.0e5)))
    nu_2 = (1.0 - t['tail']) * np.exp(-ee ** 2 / t['b']) + \
        t['tail'] * np.exp(-np.abs(ee) / t['tail_scale'])
    return HysteresisModel.general(eta=t['eta'], nu_1=nu_1, nu_2=nu_2, N_i=n, N_j=n,
                                   Ec_max=t['Ec_max'], Ee_max=t['Ee_max'])


def joint_truth() -> HysteresisModel:
    """Return the two-population joint truth of Table 4.1's data set (N = 120)."""
    return table41.truth_model()


def _record(truth: HysteresisModel, E: np.ndarray, noise: float,
            seed: int) -> Dict[str, np.ndarray]:
    P = RelayHysteresis(truth).run(E)
    return {'E': E, 'P': P + noise * np.random.default_rng(seed).standard_normal(E.size)}


def training_record(truth: HysteresisModel, noise: float = GENERAL_TRUTH['noise'],
                    seed: int = int(GENERAL_TRUTH['seed']),
                    samples_per_period: int = TRAINING_SAMPLES_PER_PERIOD
                    ) -> Dict[str, np.ndarray]:
    """Return the training record of ``truth``: ``E`` (V/m), ``P`` (C/m^2).

    17,078 samples at the default ``samples_per_period``; 5,876 at 500 (Table 4.1's).
    """
    _, E, _ = loop_family(samples_per_period=samples_per_period)
    return _record(truth, E, noise, seed)


def held_out_record(truth: HysteresisModel, noise: float = GENERAL_TRUTH['noise'],
                    seed: int = int(GENERAL_TRUTH['seed']) + 1) -> Dict[str, np.ndarray]:
    """Return the held-out record of ``truth`` (module docstring): ``E``, ``P``."""
    per_period, periods = 400, 8
    k = np.arange(per_period * periods + 1)
    phase = k / per_period
    E = 0.4e6 + 2.0e6 * 0.8 ** np.floor(phase) * np.sin(2.0 * np.pi * phase)
    return _record(truth, E, noise, seed)


def held_out_residual(model: HysteresisModel, record: Dict[str, np.ndarray]) -> float:
    """Return the residual (4.1) of ``model`` over a held-out record (C/m^2)."""
    predicted = RelayHysteresis(model).run(record['E'])
    return float(np.sqrt(np.mean((predicted - record['P']) ** 2)))
