"""Algorithm 1 of the thesis: the matrix-multiplication forward model.

The reference oracle and benchmark baseline.  Each sample updates the whole
``N_i x N_j`` orientation matrix ``Delta`` (3.3)-(3.4) and evaluates
``P_k = V^T P_bar W`` with ``P_bar = eps_k / eta + P_R Delta``.

Two deliberate readings of the printed algorithm, both per docs/model.md
section 1: (a) the down-switch test uses ``sgn(eps_k + eps_c)`` (the printed
``sgn(eps_k - eps_c)`` in the ``dE < 0`` branch would flip down kernels up);
(b) both updates are applied at every sample, including the first, so a
history starting away from ``E = 0`` is handled; for ``E_1 = 0`` this is the
thesis's algorithm exactly.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import numpy.typing as npt

from afm_stage_sim._validation import as_float_array
from afm_stage_sim.errors import ModelError
from afm_stage_sim.hysteresis.model import HysteresisModel

__all__ = ['forward_matrix']


def forward_matrix(model: HysteresisModel, field: npt.ArrayLike,
                   delta: Optional[np.ndarray] = None) -> np.ndarray:
    """Polarizations (C/m^2) for a field history (V/m) by Algorithm 1.

    ``delta`` is the initial orientation matrix (default: depoled (3.4)); it
    is not modified.

    Examples
    --------
    >>> from afm_stage_sim.hysteresis.model import HysteresisModel
    >>> m = HysteresisModel.lognormal_normal(eta=1.03e7, Ec_bar=7.58e5, c=0.239,
    ...                                      b=2.98e10, C=1.42e-12, N_i=8, N_j=8)
    >>> forward_matrix(m, [0.0, 2.5e6, 0.0]).shape
    (3,)
    """
    E = as_float_array('field', field, error=ModelError)
    Delta = (model.depoled_state() if delta is None else np.asarray(delta)).astype(np.float64)
    eps_c = model.coercive_fields[:, None] * np.ones((1, model.shape[1]))
    eps_e = np.ones((model.shape[0], 1)) * model.effective_fields[None, :]
    nu = model.kernel_weights
    out = np.empty_like(E)
    for k, e in enumerate(E):
        eps_k = e + eps_e
        # The thesis's sgn with the tie resolved as "switch" (E >= threshold):
        sgn_up = np.where(eps_k - eps_c >= 0.0, 1.0, -1.0)
        sgn_down = np.where(eps_k + eps_c <= 0.0, -1.0, 1.0)
        # dE > 0 update, then the dE < 0 update; for a state consistent with
        # the previous field the branch that does not match dE is a no-op.
        Delta = (Delta + 1.0) / 2.0 - (Delta - 1.0) / 2.0 * sgn_up
        Delta = (Delta + 1.0) / 2.0 * sgn_down + (Delta - 1.0) / 2.0
        P_bar = eps_k / model.eta + model.P_R * Delta
        out[k] = np.sum(nu * P_bar)
    return out
