"""Coercive- and effective-field densities of the homogenized energy model.

Implements the densities of thesis Section 2.1 on the quadrature grid of (3.1):

* lognormal / normal (2.16)-(2.17):
  ``nu_1(Ec) = C1 exp(-(ln(Ec / Ec_bar) / (2 c))^2)``,
  ``nu_2(Ee) = C2 exp(-Ee^2 / b)``, with only ``C = C1 C2`` identifiable;
* general densities (2.18)-(2.20): the values of ``nu_1`` at the ``Ec`` nodes
  and of ``nu_2`` at the ``Ee`` nodes, nonnegative, ``nu_2`` symmetric (2.19);
* the joint density ``nu(Ec, Ee)`` of (2.21)/(3.2), one value per node pair.

Each returns the density matrix ``nu[i, j]`` (1/(V/m)^2, scaled so that the
double integral times ``P_R`` is a polarization in C/m^2); the kernel weights
of (3.5)-(3.6) are ``v_i w_j nu[i, j]``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from afm_stage_sim._validation import as_float_array, as_positive_float
from afm_stage_sim.errors import DensityError

__all__ = ['DENSITY_KINDS', 'lognormal_normal', 'general', 'joint']

#: The density families accepted by ``hysteresis.density``.
DENSITY_KINDS = ('lognormal_normal', 'general', 'joint')

# Relative tolerance of the symmetry check (2.19) on nu_2.
_SYMMETRY_RTOL = 1e-9


def lognormal_normal(coercive_fields: np.ndarray, effective_fields: np.ndarray, *,
                     Ec_bar: float, c: float, b: float, C: float) -> np.ndarray:
    """Density matrix of the lognormal/normal pair (2.16)-(2.17).

    Parameters
    ----------
    coercive_fields : ndarray
        Coercive-field nodes ``Ec_i > 0`` (V/m).
    effective_fields : ndarray
        Effective-field nodes ``Ee_j`` (V/m).
    Ec_bar : float
        Median coercive field (V/m).
    c : float
        Lognormal width (dimensionless).
    b : float
        Normal variance parameter ((V/m)^2).
    C : float
        Amplitude ``C1 C2``.

    Examples
    --------
    >>> import numpy as np
    >>> nu = lognormal_normal(np.array([7.58e5]), np.array([0.0]),
    ...                       Ec_bar=7.58e5, c=0.239, b=2.98e10, C=1.42e-12)
    >>> float(nu[0, 0])
    1.42e-12
    """
    Ec_bar = as_positive_float('hysteresis.Ec_bar', Ec_bar, DensityError)
    c = as_positive_float('hysteresis.c', c, DensityError)
    b = as_positive_float('hysteresis.b', b, DensityError)
    C = as_positive_float('hysteresis.C', C, DensityError)
    nu_1 = np.exp(-(np.log(coercive_fields / Ec_bar) / (2.0 * c)) ** 2)
    nu_2 = np.exp(-effective_fields ** 2 / b)
    return C * np.outer(nu_1, nu_2)


def general(nu_1: npt.ArrayLike, nu_2: npt.ArrayLike, n_i: int, n_j: int) -> np.ndarray:
    """Density matrix ``nu_1[i] nu_2[j]`` of general densities (2.18)-(2.20).

    ``nu_1`` holds one nonnegative value per coercive-field node, ``nu_2`` one
    per effective-field node; ``nu_2`` must be symmetric, ``nu_2[j] ==
    nu_2[N_j - 1 - j]`` (2.19), since the effective-field nodes are symmetric.
    """
    nu_1 = as_float_array('hysteresis.nu_1', nu_1, size=n_i, nonnegative=True, error=DensityError)
    nu_2 = as_float_array('hysteresis.nu_2', nu_2, size=n_j, nonnegative=True, error=DensityError)
    if not np.allclose(nu_2, nu_2[::-1], rtol=_SYMMETRY_RTOL, atol=0.0):
        j = int(np.argmax(np.abs(nu_2 - nu_2[::-1])))
        raise DensityError(
            f'hysteresis.nu_2 must be symmetric (2.19): nu_2[{j}] = {nu_2[j]!r} but '
            f'nu_2[{n_j - 1 - j}] = {nu_2[n_j - 1 - j]!r}')
    return np.outer(nu_1, nu_2)


def joint(nu: npt.ArrayLike, n_i: int, n_j: int) -> np.ndarray:
    """Joint density matrix (2.21) from ``N_i * N_j`` nonnegative values.

    ``nu`` is either an ``(N_i, N_j)`` array or its row-major flattening (ROS
    parameters hold flat arrays): ``nu[i * N_j + j] = nu(Ec_i, Ee_j)``.
    """
    flat = as_float_array('hysteresis.nu', np.ravel(nu), size=n_i * n_j,
                          nonnegative=True, error=DensityError)
    return flat.reshape(n_i, n_j)
