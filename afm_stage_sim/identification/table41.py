"""Table 4.1 of the thesis on a documented PZT5H-like data set (Section 4.1).

The data set (Figure 4.1's shape): the field of
:func:`afm_stage_sim.plant.waveforms.loop_family` -- a first cycle from the depoled
state, the symmetric major loop, the Rayleigh loop and five biased minor loops
at 0.2 Hz, 500 samples a period, ``E_max = 2.5 MV/m`` -- through the truth
:func:`truth_model`, plus Gaussian measurement noise (1e-3 C/m^2, seed 7).

The truth is a joint density (2.21) of two grain populations, each
lognormal in ``Ec`` and normal in ``Ee`` (2.16)-(2.17)::

    nu(Ec, Ee) = C [exp(-(ln(Ec/Ec_1)/(2 c_1))^2 - Ee^2/b_1)
                    + r exp(-(ln(Ec/Ec_2)/(2 c_2))^2 - Ee^2/b_2)]

soft grains at the thesis's PZT5H values (``Ec_1 = 7.58e5 V/m``, ``c_1 =
0.239``, ``b_1 = 2.98e10 V^2/m^2``), hard grains with a wider interaction
field (``Ec_2 = 1.5e6 V/m``, ``c_2 = 0.15``, ``b_2 = 8e10 V^2/m^2``) at half
the peak (``r = 0.5``), ``C = 0.85e-12``, ``eta = 1.03e7 V m/C``, ``P_R = 1``,
quadrature N = 120 (finer than every fit).  Since ``b`` differs between the
populations, no product ``nu_1(Ec) nu_2(Ee)`` represents it: the separable
densities cannot fit it to the noise, the joint density can.

The residual (4.1) is evaluated over loop samples only (the model runs over
the whole history): columns (a) and (c) over the major and Rayleigh loops,
(b) and (d) over all seven; (a) and (b) identify from the history up to the
end of the Rayleigh loop, (c) and (d) from all of it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from afm_stage_sim.errors import InputDataError
from afm_stage_sim.hysteresis.hem import RelayHysteresis
from afm_stage_sim.hysteresis.model import HysteresisModel
from afm_stage_sim.identification import estimators as identify
from afm_stage_sim.plant.waveforms import loop_family

__all__ = ['TRUTH', 'THESIS', 'ROWS', 'truth_model', 'seven_loop_data', 'Row', 'fit_table',
           'format_table']

#: The documented truth of the data set (see the module docstring), SI units.
TRUTH: Dict[str, float] = {
    'eta': 1.03e7, 'C': 0.85e-12, 'Ec_1': 7.58e5, 'c_1': 0.239, 'b_1': 2.98e10,
    'Ec_2': 1.5e6, 'c_2': 0.15, 'b_2': 8.0e10, 'ratio': 0.5, 'N': 120,
    'Ec_max': 4.0e6, 'Ee_max': 6.0e5, 'noise': 1.0e-3, 'seed': 7,
}

#: The thesis's Table 4.1 (C/m^2); None where the thesis has no entry.
THESIS: Dict[str, Tuple[Optional[float], ...]] = {
    'lognormal/normal, N = 80': (0.0094, 0.0136, 0.0098, 0.0132),
    'general nu_1, nu_2, N = 80': (0.0050, 0.0115, 0.0065, 0.0057),
    'joint nu, N = 24': (None, None, None, 0.0028),
    'joint nu, N = 48': (None, None, None, 0.0106),
    'joint nu regularized, N = 24': (None, None, None, 0.0037),
    'joint nu regularized, N = 48': (None, None, None, 0.0024),
    'joint nu regularized, N = 80': (None, None, None, None),
}

Fit = Callable[[np.ndarray, np.ndarray], identify.FitResult]

#: The rows: label and fit (the last row is beyond the thesis's memory limit).
ROWS: Dict[str, Fit] = {
    'lognormal/normal, N = 80': lambda E, P: identify.fit_lognormal_normal(E, P, N=80),
    'general nu_1, nu_2, N = 80': lambda E, P: identify.fit_general(E, P, N=80),
    'joint nu, N = 24': lambda E, P: identify.fit_joint(E, P, N=24),
    'joint nu, N = 48': lambda E, P: identify.fit_joint(E, P, N=48),
    'joint nu regularized, N = 24': lambda E, P: identify.fit_joint(E, P, N=24,
                                                                    regularize=True),
    'joint nu regularized, N = 48': lambda E, P: identify.fit_joint(E, P, N=48,
                                                                    regularize=True),
    'joint nu regularized, N = 80': lambda E, P: identify.fit_joint(E, P, N=80,
                                                                    regularize=True),
}


def truth_model() -> HysteresisModel:
    """Return the truth of the data set (module docstring), a joint density at N = 120."""
    t = TRUTH
    n = int(t['N'])
    ec, _, ee, _ = HysteresisModel.grid(n, n, t['Ec_max'], t['Ee_max'])
    EC, EE = np.meshgrid(ec, ee, indexing='ij')
    nu = t['C'] * (np.exp(-(np.log(EC / t['Ec_1']) / (2 * t['c_1'])) ** 2 - EE ** 2 / t['b_1'])
                   + t['ratio'] * np.exp(-(np.log(EC / t['Ec_2']) / (2 * t['c_2'])) ** 2
                                         - EE ** 2 / t['b_2']))
    return HysteresisModel.joint(eta=t['eta'], nu=nu.ravel(), N_i=n, N_j=n,
                                 Ec_max=t['Ec_max'], Ee_max=t['Ee_max'])


def seven_loop_data(noise: float = TRUTH['noise'],
                    seed: int = int(TRUTH['seed'])) -> Dict[str, np.ndarray]:
    """Return the data set: columns ``t`` (s), ``E`` (V/m), ``P`` (C/m^2) and ``loop``.

    ``loop`` is 0 on history samples, 1 on the major loop, 2 on the Rayleigh
    loop and 3-7 on the biased minor loops.

    Examples
    --------
    >>> data = seven_loop_data()
    >>> data['E'].size, sorted(int(n) for n in set(data['loop']))
    (5876, [0, 1, 2, 3, 4, 5, 6, 7])
    """
    t, E, loops = loop_family(samples_per_period=500)
    P = RelayHysteresis(truth_model()).run(E)
    P = P + noise * np.random.default_rng(seed).standard_normal(E.size)
    loop = np.zeros(E.size)
    for number, sl in enumerate(loops, start=1):
        loop[sl] = number
    return {'t': t, 'E': E, 'P': P, 'loop': loop}


@dataclass
class Row:
    """One row of the table: residuals (a)-(d) (C/m^2), fits and the time they took."""

    label: str
    residuals: Tuple[float, float, float, float]
    converged: bool
    seconds: float
    model: HysteresisModel
    message: str = ''


def _loop_residual(model: HysteresisModel, E: np.ndarray, P: np.ndarray,
                   mask: np.ndarray) -> float:
    pred = RelayHysteresis(model).run(E)
    return float(np.sqrt(np.mean((pred[mask] - P[mask]) ** 2)))


def fit_table(E: np.ndarray, P: np.ndarray, loop: np.ndarray,
              labels: Optional[Sequence[str]] = None,
              progress: Optional[Callable[[str], None]] = None) -> List[Row]:
    """Fit the rows ``labels`` (default all of :data:`ROWS`) in columns (a)-(d)."""
    E, P = identify.check_data(E, P)
    loop = np.asarray(loop, dtype=float)
    if loop.shape != E.shape or not set(np.unique(loop)) >= {1.0, 2.0}:
        raise InputDataError(
            'the loop column must number every sample (0 history, 1 major, 2 Rayleigh, '
            '3-7 minor loops) and contain at least loops 1 and 2')
    unknown = [label for label in labels or () if label not in ROWS]
    if unknown:
        raise identify.IdentificationError(
            f'unknown row {", ".join(unknown)}; the rows are: {"; ".join(ROWS)}')
    major_rayleigh = (loop == 1) | (loop == 2)
    seven = loop > 0
    end = int(np.flatnonzero(loop == 2)[-1]) + 1       # history up to the Rayleigh loop's end
    rows = []
    for label in labels or list(ROWS):
        if progress:
            progress(label)
        t0 = time.perf_counter()
        part, whole = ROWS[label](E[:end], P[:end]), ROWS[label](E, P)
        res = (_loop_residual(part.model, E, P, major_rayleigh),
               _loop_residual(part.model, E, P, seven),
               _loop_residual(whole.model, E, P, major_rayleigh),
               _loop_residual(whole.model, E, P, seven))
        failed = [f'{which}: {fit.message}'
                  for which, fit in (('(a)/(b)', part), ('(c)/(d)', whole)) if not fit.converged]
        rows.append(Row(label, res, not failed, time.perf_counter() - t0, whole.model,
                        '; '.join(failed)))
    return rows


def format_table(rows: Sequence[Row]) -> str:
    """Return the markdown table: ours beside the thesis's in each column (a)-(d)."""
    def cell(ours: float, theirs: Optional[float]) -> str:
        return f'{ours:.4f} ({theirs:.4f})' if theirs is not None else f'{ours:.4f} (-)'

    lines = ['| density | (a) | (b) | (c) | (d) | converged | time (s) |',
             '|---|---|---|---|---|---|---|']
    for row in rows:
        thesis = THESIS.get(row.label, (None,) * 4)
        cells = ' | '.join(cell(o, t) for o, t in zip(row.residuals, thesis))
        lines.append(f'| {row.label} | {cells} | '
                     f'{"yes" if row.converged else "NO -- " + row.message} | '
                     f'{row.seconds:.1f} |')
    return '\n'.join(lines)
