"""Stacked-actuator rod models of thesis Sections 2.5.1 and 3.4.

* **Complete rod** (2.49)-(2.58), (3.32)-(3.55): linear finite elements on
  ``N`` subintervals give ``Q v'' + C v' + K v = F(t)`` (3.41) with the
  tridiagonal mass, stiffness and Kelvin-Voigt damping matrices and the tip
  mass ``M_l``, spring ``k_l`` and damper ``c_l`` added to the last diagonal
  entry (3.37)-(3.39) -- the printed matrices factor ``rho A``, ``Y A`` and
  ``c A`` out of those entries too, which (3.37)-(3.39) do not, so the tip terms
  are added unscaled here -- and ``F = Y A gamma P(E) e_N`` (3.40).
* **Lumped rod** (3.63)-(3.68): ``m u'' + c u' + k u = gamma_r P(E)``.  Its
  coefficients are those of the complete rod with one element, ``m = rho A l/3
  + M_l``, ``c = c_P A/l + c_l``, ``k = Y A/l + k_l``, ``gamma_r = Y A gamma``,
  so both have the same static gain and agree at low frequency.

Both are the first-order system ``y' = A y + B P`` (3.43)-(3.45)/(3.66),
advanced by the modified trapezoid rule (3.60)-(3.62) or by backward Euler
(3.68), with the polarization held over a step as the thesis does (``B(t_j)``).
:class:`Rod` applies ``substeps`` such steps per control period as one lifted
step ``y <- A_d y + B_d P`` with ``A_d = A_s^n`` and
``B_d = (A_s^{n-1} + ... + I) B_s`` -- the same recursion, computed once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional, Tuple

import numpy as np
from numba import njit

from afm_stage_sim._validation import as_nonnegative_float, as_positive_float
from afm_stage_sim.errors import ModelError

__all__ = ['RodParameters', 'complete_rod_matrices', 'lumped_rod_matrices', 'step_matrices',
           'first_order_system', 'LinearActuator', 'Rod', 'INTEGRATORS', 'lifted_product']


@njit(cache=True, nogil=True)
def lifted_product(lifted: np.ndarray, y: np.ndarray, P: float, out: np.ndarray) -> None:
    """Set ``out = [A_d B_d] [y; P]``, each row summed from ``B_d P`` on in index order.

    One summation order for every caller -- :meth:`LinearActuator.step` and the z loop
    compiled whole (:mod:`afm_controllers.scan.z_kernel`) -- so both give the same
    state bit for bit, as BLAS, whose order depends on the CPU, would not.
    """
    n = y.size
    for i in range(n):
        acc = lifted[i, n] * P
        for j in range(n):
            acc += lifted[i, j] * y[j]
        out[i] = acc


#: Time-stepping rules: (3.60)-(3.62) and (3.67)-(3.68).
INTEGRATORS = ('trapezoid', 'backward_euler')


@dataclass(frozen=True)
class RodParameters:
    """Stacked-actuator parameters (SI).

    Defaults are a plausible PZT stack (not from the thesis; docs/model.md section 4):
    ``k = Y A / l = 3e7 N/m``, first resonance ~3.9 kHz, 40 um travel at
    ``P = 0.37 C/m^2``, first-mode damping ratio ~0.05.

    Attributes
    ----------
    youngs_modulus : float
        ``Y^P`` (Pa).
    density : float
        ``rho`` (kg/m^3).
    area : float
        Cross-section ``A`` (m^2).
    length : float
        ``l`` (m).
    kelvin_voigt_damping : float
        ``c^P`` (Pa s).
    coupling : float
        Piezoelectric coupling ``gamma`` (m^2/C): strain per polarization.
    tip_mass, tip_stiffness, tip_damping : float
        ``M_l`` (kg), ``k_l`` (N/m), ``c_l`` (N s/m) of the stage attachment.
    """

    youngs_modulus: float = 6.0e10
    density: float = 7500.0
    area: float = 1.0e-5
    length: float = 0.02
    kelvin_voigt_damping: float = 4.6e4
    coupling: float = 5.405e-3
    tip_mass: float = 0.05
    tip_stiffness: float = 0.0
    tip_damping: float = 100.0

    def __post_init__(self) -> None:
        """Validate: all > 0, the tip spring and dampers >= 0."""
        for name in ('youngs_modulus', 'density', 'area', 'length', 'coupling'):
            as_positive_float(f'rod.{name}', getattr(self, name), ModelError)
        for name in ('kelvin_voigt_damping', 'tip_mass', 'tip_stiffness', 'tip_damping'):
            as_nonnegative_float(f'rod.{name}', getattr(self, name), ModelError)

    @property
    def lumped(self) -> Tuple[float, float, float, float]:
        """Return ``(m, c, k, gamma_r)`` of the lumped rod (3.64)."""
        p = self
        m = p.density * p.area * p.length / 3.0 + p.tip_mass
        c = p.kelvin_voigt_damping * p.area / p.length + p.tip_damping
        k = p.youngs_modulus * p.area / p.length + p.tip_stiffness
        return m, c, k, p.youngs_modulus * p.area * p.coupling

    @property
    def static_gain(self) -> float:
        """Return tip displacement per polarization at rest, ``gamma_r / k`` (m per C/m^2)."""
        _, _, k, gamma_r = self.lumped
        return gamma_r / k

    def with_values(self, **changes: float) -> 'RodParameters':
        """Return a copy with some fields changed (validated)."""
        return replace(self, **changes)


def lumped_rod_matrices(p: RodParameters) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``A``, ``B`` (per unit P) and output row of the lumped rod (3.66).

    The state is ``[u, u']``.
    """
    m, c, k, gamma_r = p.lumped
    A = np.array([[0.0, 1.0], [-k / m, -c / m]])
    B = np.array([0.0, gamma_r / m])
    return A, B, np.array([1.0, 0.0])


def complete_rod_matrices(p: RodParameters,
                          elements: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``A``, ``B`` (per unit P) and tip-output row of the complete rod (3.43)-(3.45).

    State ``[v, v']`` with ``v = [u_1, ..., u_N]`` the nodal displacements.
    """
    if isinstance(elements, bool) or not isinstance(elements, (int, np.integer)) or elements < 1:
        raise ModelError(f'rod.elements must be an integer >= 1, got {elements!r}')
    n = int(elements)
    h = p.length / n
    # Tridiagonal patterns of (3.47)-(3.53); the last node has one element.
    mass = np.diag(np.full(n, 2.0 * h / 3.0)) + np.diag(np.full(n - 1, h / 6.0), 1) + \
        np.diag(np.full(n - 1, h / 6.0), -1)
    mass[-1, -1] = h / 3.0
    stiff = np.diag(np.full(n, 2.0 / h)) + np.diag(np.full(n - 1, -1.0 / h), 1) + \
        np.diag(np.full(n - 1, -1.0 / h), -1)
    stiff[-1, -1] = 1.0 / h
    Q = p.density * p.area * mass
    K = p.youngs_modulus * p.area * stiff
    C = p.kelvin_voigt_damping * p.area * stiff
    Q[-1, -1] += p.tip_mass
    K[-1, -1] += p.tip_stiffness
    C[-1, -1] += p.tip_damping
    F = np.zeros(n)
    F[-1] = p.youngs_modulus * p.area * p.coupling
    tip = np.zeros(n)
    tip[-1] = 1.0
    return first_order_system(Q, C, K, F, tip)


def first_order_system(Q: np.ndarray, C: np.ndarray, K: np.ndarray, F: np.ndarray,
                       tip: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``A``, ``B``, output row of ``Q v'' + C v' + K v = F P`` as (3.43)-(3.45).

    State ``y = [v, v']``; ``tip`` is the row of ``v`` that is measured.
    """
    n = Q.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)],
                  [-np.linalg.solve(Q, K), -np.linalg.solve(Q, C)]])
    B = np.concatenate([np.zeros(n), np.linalg.solve(Q, F)])
    return A, B, np.concatenate([tip, np.zeros(n)])


def step_matrices(A: np.ndarray, B: np.ndarray, dt: float,
                  integrator: str = 'trapezoid', *,
                  name: str = 'rod') -> Tuple[np.ndarray, np.ndarray]:
    """One-step matrices ``(A_s, B_s)`` with ``y_{j+1} = A_s y_j + B_s P_j``.

    ``trapezoid``: (3.61)-(3.62); ``backward_euler``: (3.68).
    """
    dt = as_positive_float('time step', dt, ModelError)
    eye = np.eye(A.shape[0])
    if integrator == 'trapezoid':
        lhs = eye - 0.5 * dt * A
        return np.linalg.solve(lhs, eye + 0.5 * dt * A), dt * np.linalg.solve(lhs, B)
    if integrator == 'backward_euler':
        lhs = eye - dt * A
        return np.linalg.solve(lhs, eye), dt * np.linalg.solve(lhs, B)
    raise ModelError(f'unknown {name}.integrator {integrator!r}; choose one of '
                     f'{", ".join(INTEGRATORS)}')


class LinearActuator:
    """A linear actuator ``y' = A y + B P`` advanced one control period at a time.

    The state is ``[q, q']`` with ``q`` the generalized displacements; ``tip``
    is the index in ``q`` of the displacement the stage measures.  The period
    is ``substeps`` steps of the chosen integrator applied as one lifted step.
    :class:`Rod` and :class:`afm_stage_sim.plant.shell.Shell` are the two.
    """

    kind = 'linear'
    #: The model's name within its kind (``lumped``, ``complete``, ``shell``).
    model = 'linear'

    def __init__(self, A: np.ndarray, B: np.ndarray, out: np.ndarray, period: float,
                 substeps: int = 10, *, integrator: str = 'trapezoid', tip: int = 0,
                 name: str = 'rod') -> None:
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or \
                substeps < 1:
            raise ModelError(f'{name}.substeps must be an integer >= 1, got {substeps!r}')
        period = as_positive_float('control period', period, ModelError)
        A_s, B_s = step_matrices(A, B, period / substeps, integrator, name=name)
        A_d = np.eye(A.shape[0])
        B_d = np.zeros(A.shape[0])
        for _ in range(int(substeps)):
            B_d = A_s @ B_d + B_s
            A_d = A_s @ A_d
        self.period = period
        self.substeps = int(substeps)
        self.integrator = integrator
        self.continuous = (A, B, out)
        n = A.shape[0] // 2
        self._tip = int(tip)                      # tip displacement index
        self._tip_velocity = n + int(tip)
        # The two-state lumped rod steps in Python floats: a 2x2 numpy product
        # costs far more in call overhead than the arithmetic (docs/benchmarks.md).
        self._scalar = A.shape[0] == 2
        self._coeffs = (float(A_d[0, 0]), float(A_d[0, 1]), float(A_d[1, 0]), float(A_d[1, 1]),
                        float(B_d[0]), float(B_d[1]))
        # One product per period, y <- [A_d B_d] [y; P], into a buffer.
        self._lifted = np.ascontiguousarray(np.hstack([A_d, B_d[:, None]]))
        self._y = np.zeros(A.shape[0])
        self._next = np.zeros(A.shape[0])
        self._u = 0.0
        self._v = 0.0

    @property
    def scalar_coefficients(self) -> Optional[Tuple[float, float, float, float, float, float]]:
        """Return ``(a00, a01, a10, a11, b0, b1)`` of a two-state actuator's step, else None.

        ``u <- a00 u + a01 v + b0 P``, ``v <- a10 u + a11 v + b1 P``: what
        :meth:`step` computes, for a compiled loop that steps it itself.
        """
        return self._coeffs if self._scalar else None

    @property
    def lifted_step(self) -> np.ndarray:
        """Return ``[A_d B_d]``: one period's step ``y <- A_d y + B_d P`` (a copy)."""
        return self._lifted.copy()

    @property
    def tip_index(self) -> int:
        """Return the index in the state of the displacement the stage measures."""
        return self._tip

    @property
    def state(self) -> np.ndarray:
        """Return a copy of the state vector ``y = [q, q']``."""
        if self._scalar:
            return np.array([self._u, self._v])
        return self._y.copy()

    @state.setter
    def state(self, value: np.ndarray) -> None:
        y = np.array(value, dtype=float)
        if y.shape != self._y.shape:
            raise ModelError(f'actuator state must have shape {self._y.shape}, got {y.shape}')
        self._y[:] = y
        self._u, self._v = float(y[self._tip]), float(y[self._tip_velocity])

    def reset(self) -> None:
        """Return to rest (2.53)."""
        self.state = np.zeros(self._y.shape)

    def step(self, polarization: float) -> float:
        """Advance one period with ``P`` held (C/m^2); return the tip displacement (m)."""
        if self._scalar:
            a00, a01, a10, a11, b0, b1 = self._coeffs
            u, v = self._u, self._v
            self._u = a00 * u + a01 * v + b0 * polarization
            self._v = a10 * u + a11 * v + b1 * polarization
            return self._u
        y = self._next
        lifted_product(self._lifted, self._y, float(polarization), y)
        self._y[:] = y
        self._u = float(y[self._tip])
        self._v = float(y[self._tip_velocity])
        return self._u

    def describe(self) -> str:
        """Return a short description for logs: kind, model, first resonance."""
        return f'{self.kind} {self.model}, {self.natural_frequencies(1)[0]:.0f} Hz'

    @property
    def displacement(self) -> float:
        """Return the tip displacement, in m."""
        return self._u

    @property
    def velocity(self) -> float:
        """Return the tip velocity, in m/s."""
        return self._v

    @property
    def static_gain(self) -> float:
        """Return tip displacement per polarization at rest (m per C/m^2): ``-out A^-1 B``."""
        A, B, out = self.continuous
        return float(-out @ np.linalg.solve(A, B))

    def natural_frequencies(self, count: int = 6) -> np.ndarray:
        """Return the lowest ``count`` undamped natural frequencies (Hz), ``eig(Q^-1 K)``."""
        n = self.continuous[0].shape[0] // 2
        omega2 = np.sort(np.linalg.eigvals(-self.continuous[0][n:, :n]).real)
        return np.sqrt(np.maximum(omega2[:count], 0.0)) / (2.0 * np.pi)

    def first_resonance(self) -> float:
        """Return the first damped natural frequency (Hz) of the continuous model."""
        eig = np.linalg.eigvals(self.continuous[0])
        return float(np.min(np.abs(eig[np.abs(eig.imag) > 0])) / (2.0 * np.pi))

    def design_plant(self) -> Tuple[float, float, float, float]:
        """Return ``(m, c, k, gamma_r)`` of a one-mode plant ``m u'' + c u' + k u = gamma_r P``.

        The first mode of the continuous model (its undamped frequency
        ``omega_1`` and damping ratio ``zeta_1``) with the model's exact static
        gain ``g``: ``k`` the tip stiffness, ``gamma_r = g k``,
        ``m = k / omega_1^2``, ``c = 2 zeta_1 sqrt(k m)``.
        """
        eig = np.linalg.eigvals(self.continuous[0])
        osc = eig[np.abs(eig.imag) > 0]
        first = osc[np.argmin(np.abs(osc))]
        omega, zeta = float(abs(first)), float(-first.real / abs(first))
        k = self.tip_stiffness
        m = k / omega ** 2
        return m, 2.0 * zeta * math.sqrt(k * m), k, self.static_gain * k

    @property
    def tip_stiffness(self) -> float:
        """Return the static force per tip displacement of a load on the tip (N/m)."""
        raise NotImplementedError


class Rod(LinearActuator):
    """A rod model advanced one control period at a time.

    Parameters
    ----------
    params : RodParameters
    period : float
        Control period (s); the polarization is held over it.
    substeps : int
        Integration steps per period (resolve the resonance: the default
        parameters' 3.9 kHz mode wants a step of 1e-5 s or less).
    model : {'lumped', 'complete'}
    elements : int
        Finite elements of the complete rod.
    integrator : {'trapezoid', 'backward_euler'}

    Examples
    --------
    >>> rod = Rod(RodParameters(), period=1e-4, substeps=10)
    >>> for _ in range(2000):
    ...     u = rod.step(0.37)
    >>> round(u * 1e6, 1)        # settles at the static travel, um
    40.0
    """

    kind = 'rod'

    def __init__(self, params: RodParameters, period: float, substeps: int = 10, *,
                 model: str = 'lumped', elements: int = 8,
                 integrator: str = 'trapezoid') -> None:
        if model == 'lumped':
            A, B, out = lumped_rod_matrices(params)
        elif model == 'complete':
            A, B, out = complete_rod_matrices(params, elements)
        else:
            raise ModelError(f"unknown rod.model {model!r}; choose 'lumped' or 'complete'")
        super().__init__(A, B, out, period, substeps, integrator=integrator,
                         tip=A.shape[0] // 2 - 1, name='rod')
        self.params = params
        self.model = model

    @property
    def static_gain(self) -> float:
        """Return tip displacement per polarization at rest, ``gamma_r / k`` (m per C/m^2)."""
        return self.params.static_gain

    @property
    def tip_stiffness(self) -> float:
        """Return ``k = Y A / l + k_l`` (N/m)."""
        return self.params.lumped[2]

    def design_plant(self) -> Tuple[float, float, float, float]:
        """Return the lumped rod ``(m, c, k, gamma_r)`` (3.64), for either rod model."""
        return self.params.lumped
