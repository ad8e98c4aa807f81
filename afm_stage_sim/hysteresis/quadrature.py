"""Composite 4-point Gauss-Legendre quadrature of thesis Section 3.1.

The model integral (2.15) is truncated to ``Ec in [0, K]`` and
``Ee in [-L, L]`` and evaluated with the composite four-point rule whose nodes
and weights the thesis writes out below (3.1): on each subinterval of width
``h`` the nodes are ``h_{q-1} + h (1/2 -+ sqrt(15 +- 2 sqrt 30) / (2 sqrt 35))``
with weights ``49 h / (12 (18 +- sqrt 30))``.  ``N = 4 * subintervals``.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np

from afm_stage_sim.errors import QuadratureError

__all__ = ['composite_gauss_legendre_4']

_S30 = np.sqrt(30.0)
# Offsets in [0, 1] and weights per unit width, in increasing node order.
_UNIT_NODES = np.array([
    0.5 - np.sqrt(15.0 + 2.0 * _S30) / (2.0 * np.sqrt(35.0)),
    0.5 - np.sqrt(15.0 - 2.0 * _S30) / (2.0 * np.sqrt(35.0)),
    0.5 + np.sqrt(15.0 - 2.0 * _S30) / (2.0 * np.sqrt(35.0)),
    0.5 + np.sqrt(15.0 + 2.0 * _S30) / (2.0 * np.sqrt(35.0)),
])
_UNIT_WEIGHTS = np.array([
    49.0 / (12.0 * (18.0 + _S30)),
    49.0 / (12.0 * (18.0 - _S30)),
    49.0 / (12.0 * (18.0 - _S30)),
    49.0 / (12.0 * (18.0 + _S30)),
])


def composite_gauss_legendre_4(lower: float, upper: float,
                               n: int) -> Tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of the composite 4-point Gauss-Legendre rule.

    Parameters
    ----------
    lower, upper : float
        Interval ends, ``lower < upper`` (units of the integration variable).
    n : int
        Number of nodes, a positive multiple of 4 (``n / 4`` subintervals).

    Returns
    -------
    nodes, weights : ndarray
        Increasing nodes and their weights; ``weights.sum() == upper - lower``.

    Examples
    --------
    >>> x, w = composite_gauss_legendre_4(0.0, 1.0, 8)
    >>> round(float(w @ x**7), 12)  # exact for degree <= 7 per subinterval
    0.125
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise QuadratureError(f'node count must be an integer multiple of 4, got {n!r}')
    if n <= 0 or n % 4:
        raise QuadratureError(f'node count must be a positive multiple of 4, got {n}')
    if not (np.isfinite(lower) and np.isfinite(upper)) or not upper > lower:
        raise QuadratureError(f'quadrature interval must be finite with lower < upper, '
                              f'got [{lower}, {upper}]')
    sub = n // 4
    h = (upper - lower) / sub
    starts = lower + h * np.arange(sub)
    nodes = (starts[:, None] + h * _UNIT_NODES[None, :]).ravel()
    weights = np.tile(h * _UNIT_WEIGHTS, sub)
    return nodes, weights
