"""The discretized homogenized energy model (HEM) of PZT hysteresis.

A :class:`HysteresisModel` is the quadrature form (3.1)/(3.2) of the
macroscopic model (2.15)/(2.21): a grid of ``N_i x N_j`` hysteresis kernels,
kernel ``(i, j)`` with coercive field ``Ec_i`` and effective field ``Ee_j``,
weighted by ``v_i w_j nu(Ec_i, Ee_j)``.  Without thermal activation each kernel
is the piecewise linear hysteron (2.4)-(2.7), ``P_bar = (E + Ee_j) / eta +
P_R delta_ij``, which switches up at ``E >= Ec_i - Ee_j`` and down at
``E <= -Ec_i - Ee_j`` (docs/model.md section 1).  The model object is immutable;
the evolving kernel state lives in the operators of :mod:`afm_stage_sim.hysteresis.hem`
and :mod:`afm_stage_sim.hysteresis.thermal`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import numpy.typing as npt

from afm_stage_sim._validation import as_float_array, as_positive_float
from afm_stage_sim.errors import DensityError, ModelError
from afm_stage_sim.hysteresis import densities, quadrature

__all__ = ['ThermalParameters', 'HysteresisModel']


@dataclass(frozen=True)
class ThermalParameters:
    """Thermal activation (2.8)-(2.14) in the form of docs/model.md section 3.

    Attributes
    ----------
    beta : float
        Thermal width of each energy well, ``beta = sqrt(2 k T / (eta V))``
        (C/m^2).  ``beta -> 0`` recovers the relay kernel.
    tau : float
        Relaxation time ``tau`` of (2.10) (s).
    eps : float
        Half-width of the switching window around the inflection cut, in units
        of ``beta`` (dimensionless; the thesis's ``sigma`` of (2.9)).
    """

    beta: float
    tau: float
    eps: float = 0.1

    def __post_init__(self) -> None:
        """Validate: every value finite and > 0."""
        for name in ('beta', 'tau', 'eps'):
            as_positive_float(f'hysteresis.thermal.{name}', getattr(self, name), ModelError)


@dataclass(frozen=True)
class HysteresisModel:
    """Quadrature form of the HEM: kernel grid, weights and constants.

    Use the constructors :meth:`lognormal_normal`, :meth:`general` and
    :meth:`joint`; the fields are read-only arrays.

    Attributes
    ----------
    eta : float
        Reciprocal slope ``eta`` of the reversible E-P branch (V m / C).
    P_R : float
        Remanent polarization ``P_R`` of a kernel (C/m^2).
    coercive_fields : ndarray, shape (N_i,)
        Quadrature nodes ``Ec_i`` on ``[0, Ec_max]`` (V/m).
    effective_fields : ndarray, shape (N_j,)
        Quadrature nodes ``Ee_j`` on ``[-Ee_max, Ee_max]`` (V/m).
    kernel_weights : ndarray, shape (N_i, N_j)
        ``v_i w_j nu(Ec_i, Ee_j)``: weights (3.5)-(3.6) times the density.
    density : str
        The family the weights came from (one of ``DENSITY_KINDS``).
    thermal : ThermalParameters or None
        Thermal activation, or ``None`` for the relay (rate-independent) model.

    Examples
    --------
    >>> m = HysteresisModel.lognormal_normal(
    ...     eta=1.03e7, Ec_bar=7.58e5, c=0.239, b=2.98e10, C=1.42e-12, N_i=8, N_j=8)
    >>> m.kernel_weights.shape
    (8, 8)
    """

    eta: float
    P_R: float
    coercive_fields: np.ndarray
    effective_fields: np.ndarray
    kernel_weights: np.ndarray
    density: str = 'joint'
    thermal: Optional[ThermalParameters] = None
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        """Validate shapes and values, then freeze the arrays."""
        as_positive_float('hysteresis.eta', self.eta, ModelError)
        as_positive_float('hysteresis.P_R', self.P_R, ModelError)
        ec = as_float_array('coercive_fields', self.coercive_fields, error=ModelError)
        ee = as_float_array('effective_fields', self.effective_fields, error=ModelError)
        w = as_float_array('kernel_weights', self.kernel_weights, ndim=2,
                           nonnegative=True, error=DensityError)
        if w.shape != (ec.size, ee.size):
            raise ModelError(f'kernel_weights must have shape (N_i, N_j) = '
                             f'({ec.size}, {ee.size}), '
                             f'got {w.shape}')
        if np.any(ec <= 0):
            raise ModelError('coercive fields must be > 0 (2.18)')
        arrays = (('coercive_fields', ec), ('effective_fields', ee), ('kernel_weights', w))
        for name, arr in arrays:
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, 'eta', float(self.eta))
        object.__setattr__(self, 'P_R', float(self.P_R))

    # -- constructors -------------------------------------------------------------------------
    @staticmethod
    def grid(N_i: int, N_j: int, Ec_max: float, Ee_max: float):
        """Quadrature nodes and weights ``(Ec, v, Ee, w)`` of (3.1)."""
        Ec_max = as_positive_float('hysteresis.Ec_max', Ec_max, ModelError)
        Ee_max = as_positive_float('hysteresis.Ee_max', Ee_max, ModelError)
        ec, v = quadrature.composite_gauss_legendre_4(0.0, Ec_max, N_i)
        ee, w = quadrature.composite_gauss_legendre_4(-Ee_max, Ee_max, N_j)
        return ec, v, ee, w

    @classmethod
    def lognormal_normal(cls, *, eta: float, Ec_bar: float, c: float, b: float, C: float,
                         P_R: float = 1.0, N_i: int = 80, N_j: int = 80,
                         Ec_max: float = 4.0e6, Ee_max: float = 6.0e5,
                         thermal: Optional[ThermalParameters] = None) -> 'HysteresisModel':
        """Model with the lognormal/normal densities (2.16)-(2.17).

        Defaults of ``Ec_max`` and ``Ee_max`` (V/m) truncate the thesis's PZT5H
        densities where they are below 1e-5 of their peak.
        """
        ec, v, ee, w = cls.grid(N_i, N_j, Ec_max, Ee_max)
        nu = densities.lognormal_normal(ec, ee, Ec_bar=Ec_bar, c=c, b=b, C=C)
        return cls(eta=eta, P_R=P_R, coercive_fields=ec, effective_fields=ee,
                   kernel_weights=np.outer(v, w) * nu, density='lognormal_normal',
                   thermal=thermal, extra={'Ec_bar': Ec_bar, 'c': c, 'b': b, 'C': C,
                                           'Ec_max': Ec_max, 'Ee_max': Ee_max})

    @classmethod
    def general(cls, *, eta: float, nu_1: npt.ArrayLike, nu_2: npt.ArrayLike, P_R: float = 1.0,
                N_i: int = 80, N_j: int = 80, Ec_max: float = 4.0e6, Ee_max: float = 6.0e5,
                thermal: Optional[ThermalParameters] = None) -> 'HysteresisModel':
        """Model with general densities ``nu_1``, ``nu_2`` at the nodes (2.18)-(2.20)."""
        ec, v, ee, w = cls.grid(N_i, N_j, Ec_max, Ee_max)
        nu = densities.general(nu_1, nu_2, N_i, N_j)
        return cls(eta=eta, P_R=P_R, coercive_fields=ec, effective_fields=ee,
                   kernel_weights=np.outer(v, w) * nu, density='general', thermal=thermal,
                   extra={'Ec_max': Ec_max, 'Ee_max': Ee_max})

    @classmethod
    def joint(cls, *, eta: float, nu: npt.ArrayLike, P_R: float = 1.0, N_i: int = 80,
              N_j: int = 80, Ec_max: float = 4.0e6, Ee_max: float = 6.0e5,
              thermal: Optional[ThermalParameters] = None) -> 'HysteresisModel':
        """Model with a joint density ``nu(Ec_i, Ee_j)`` (2.21)/(3.2)."""
        ec, v, ee, w = cls.grid(N_i, N_j, Ec_max, Ee_max)
        dens = densities.joint(nu, N_i, N_j)
        return cls(eta=eta, P_R=P_R, coercive_fields=ec, effective_fields=ee,
                   kernel_weights=np.outer(v, w) * dens, density='joint', thermal=thermal,
                   extra={'Ec_max': Ec_max, 'Ee_max': Ee_max})

    # -- derived quantities -------------------------------------------------------------------
    @property
    def shape(self):
        """``(N_i, N_j)``."""
        return self.kernel_weights.shape

    @property
    def up_thresholds(self) -> np.ndarray:
        """Field at which kernel (i, j) switches up, ``Ec_i - Ee_j`` (V/m)."""
        return self.coercive_fields[:, None] - self.effective_fields[None, :]

    @property
    def down_thresholds(self) -> np.ndarray:
        """Field at which kernel (i, j) switches down, ``-Ec_i - Ee_j`` (V/m)."""
        return -self.coercive_fields[:, None] - self.effective_fields[None, :]

    @property
    def slope(self) -> float:
        """``phi`` of (3.14): dP/dE between switching events (C/(V m))."""
        return float(self.kernel_weights.sum()) / self.eta

    @property
    def offset(self) -> float:
        """``sum_ij W_ij Ee_j / eta``: the effective-field part of the linear term (C/m^2)."""
        return float((self.kernel_weights * self.effective_fields[None, :]).sum()) / self.eta

    def depoled_state(self) -> np.ndarray:
        """Return the depoled kernel state (3.4): -1 where ``Ee_j < 0``, else +1."""
        row = np.where(self.effective_fields < 0.0, -1, 1).astype(np.int8)
        return np.repeat(row[None, :], self.coercive_fields.size, axis=0)

    def with_thermal(self, thermal: Optional[ThermalParameters]) -> 'HysteresisModel':
        """Return the same kernel grid and weights with other thermal parameters."""
        return HysteresisModel(eta=self.eta, P_R=self.P_R, coercive_fields=self.coercive_fields,
                               effective_fields=self.effective_fields,
                               kernel_weights=self.kernel_weights, density=self.density,
                               thermal=thermal, extra=dict(self.extra))
