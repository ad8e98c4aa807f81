"""Cylindrical z-shell actuator of thesis Sections 2.5.2 and 3.5 (tube scanner).

The shell has length ``l``, wall thickness ``h``, neutral-surface radius ``R``,
density ``rho``, Young's modulus ``Y^P`` and Poisson ratio ``nu``; it is clamped
at ``x = 0`` (2.60) and carries the combined mass ``m`` of the x-y shell and the
sample at its free end ``x = l``.  A polarization ``P`` drives it through the
``d31`` mechanism: the 2-D constitutive relations (2.48), integrated through
the wall, give the force and moment resultants (2.61)-(2.66)

    N_x     = Y h/(1-nu^2) (e_x + nu e_th) - Y h beta/(1-nu) P
    N_th    = Y h/(1-nu^2) (e_th + nu e_x) - Y h beta/(1-nu) P
    N_xth   = Y h/(2(1+nu)) e_xth
    M_x     = D (k_x + nu k_th),  M_th = D (k_th + nu k_x),  M_xth = D (1-nu)/2 tau

with ``D = Y h^3 / (12 (1-nu^2))`` and the Donnell-Mushtari midsurface strains
and curvature changes of the displacements ``u, v, w`` (longitudinal,
circumferential, transverse) on the neutral surface

    e_x = u_x,  e_th = (v_th + w)/R,  e_xth = v_x + u_th/R,
    k_x = -w_xx,  k_th = -w_thth/R^2,  tau = -2 w_xth/R.

The equations of motion (2.59) with the tip condition ``N_x = -m u_tt`` at
``x = l`` are used in their weak form (2.67)-(2.71): the kinetic energy
``1/2 int rho h (u_t^2 + v_t^2 + w_t^2) dgamma + 1/2 m u_t(l)^2`` (the inner
product (2.68)) and the strain energy ``1/2 int (N e + M k) dgamma`` (the
``V`` inner product (2.70)).  The polarization enters as the work of its
resultant ``Y h beta/(1-nu) P`` on ``e_x + e_th``.

**Galerkin approximation (3.69)-(3.72).**  Each displacement is a cubic
B-spline in ``x`` (open uniform knots on ``splines`` intervals) times one
Fourier mode in ``theta``: ``u = U(x) cos n th``, ``v = V(x) sin n th``,
``w = W(x) cos n th`` -- the real form of the ``e^{i n th}`` basis.  The
splines are "modified to satisfy the boundary conditions" by dropping the
ones that do not vanish at the clamp: the first for ``U`` and ``V``
(``H^1_l``), the first two for ``W`` (``H^2_l``, value and slope).  This gives
``Q q'' + C q' + K q = F P`` with Kelvin-Voigt damping ``C = (c^P / Y^P) K``
(stress a combination of strain, strain rate and polarization, as for the rod)
and, as the rod, the first-order system ``y' = A y + B P`` stepped by
:class:`afm_stage_sim.plant.rod.LinearActuator`.

The Fourier modes decouple.  A uniform polarization does work only on
``n = 0`` (``int cos n th dth = 0`` otherwise), and the measured displacement,
the axial motion of the top carrying ``m``, is the ``n = 0`` part of
``u(l, th)``; at ``n = 0`` the torsion ``V`` decouples from ``U, W`` as well.
So the stepped model is the ``n = 0`` block of ``U`` and ``W``, which is exact
for the output; every mode in ``fourier_modes`` is assembled for its natural
frequencies (:func:`shell_frequencies`).  The rigid tip mass enters the
``n = 0`` block only (its rotary inertia, which would load ``n = 1``, is not
modelled).

Examples
--------
>>> shell = Shell(ShellParameters(), period=1e-4, substeps=10)
>>> for _ in range(3000):
...     u = shell.step(0.37)
>>> round(u * 1e6, 1)        # settles at the static travel, um
40.3
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import List, Sequence, Tuple

import numpy as np
from scipy import linalg
from scipy.interpolate import BSpline

from afm_stage_sim._validation import as_nonnegative_float, as_positive_float
from afm_stage_sim.errors import ModelError
from afm_stage_sim.plant.rod import LinearActuator, first_order_system

__all__ = ['ShellParameters', 'ShellMatrices', 'shell_matrices', 'shell_frequencies',
           'static_tip_displacement', 'Shell']

#: Gauss-Legendre points per spline interval: exact for the mass integrand (degree 6).
_GAUSS_POINTS = 4
#: Exponent of the knot grading toward the clamp.
_GRADING = 2.0


@dataclass(frozen=True)
class ShellParameters:
    """Cylindrical z-shell parameters (SI).

    Defaults are a plausible PZT-5H tube (not from the thesis; docs/model.md,
    "The cylindrical shell"): 40 mm long, 3 mm neutral radius, 0.5 mm wall,
    20 g on top; 40 um of travel at ``P = 0.37 C/m^2``, first axial resonance
    4.1 kHz with a damping ratio of about 0.05.

    Attributes
    ----------
    length : float
        ``l`` (m).
    thickness : float
        Wall thickness ``h`` (m).
    radius : float
        Radius ``R`` of the neutral surface (m).
    youngs_modulus : float
        ``Y^P`` (Pa).
    density : float
        ``rho`` (kg/m^3).
    poisson_ratio : float
        ``nu``, in [0, 0.5).
    coupling : float
        Electromechanical coupling ``beta`` of (2.48) (m^2/C): the free
        in-plane strain per polarization (the ``d31`` mechanism).
    kelvin_voigt_damping : float
        ``c^P`` (Pa s): the stress's strain-rate coefficient.
    tip_mass : float
        ``m`` (kg): the x-y shell and the sample on the free end.
    """

    length: float = 0.04
    thickness: float = 5.0e-4
    radius: float = 3.0e-3
    youngs_modulus: float = 6.0e10
    density: float = 7500.0
    poisson_ratio: float = 0.31
    coupling: float = 2.7e-3
    kelvin_voigt_damping: float = 2.3e5
    tip_mass: float = 0.02

    def __post_init__(self) -> None:
        """Validate: dimensions and moduli > 0, ``h < R``, ``0 <= nu < 0.5``, rest >= 0."""
        for name in ('length', 'thickness', 'radius', 'youngs_modulus', 'density', 'coupling'):
            as_positive_float(f'shell.{name}', getattr(self, name), ModelError)
        for name in ('kelvin_voigt_damping', 'tip_mass', 'poisson_ratio'):
            as_nonnegative_float(f'shell.{name}', getattr(self, name), ModelError)
        if self.poisson_ratio >= 0.5:
            raise ModelError(f'shell.poisson_ratio must be below 0.5, got {self.poisson_ratio!r}')
        if self.thickness >= self.radius:
            raise ModelError(f'shell.thickness ({self.thickness!r} m) must be below '
                             f'shell.radius ({self.radius!r} m): a thin shell')

    @property
    def area(self) -> float:
        """Return the wall's cross-section ``2 pi R h`` (m^2)."""
        return 2.0 * math.pi * self.radius * self.thickness

    @property
    def bending_stiffness(self) -> float:
        """Return ``D = Y h^3 / (12 (1 - nu^2))`` (N m)."""
        return self.youngs_modulus * self.thickness ** 3 / (12.0 * (1.0 - self.poisson_ratio ** 2))

    @property
    def ring_frequency(self) -> float:
        """Return the ring frequency ``sqrt(Y / (rho (1 - nu^2))) / (2 pi R)`` (Hz)."""
        c_p = math.sqrt(self.youngs_modulus / (self.density * (1.0 - self.poisson_ratio ** 2)))
        return c_p / (2.0 * math.pi * self.radius)

    @property
    def decay_rate(self) -> float:
        """Return the clamp's boundary-layer decay ``(3 (1 - nu^2))^(1/4) / sqrt(R h)`` (1/m)."""
        return (3.0 * (1.0 - self.poisson_ratio ** 2)) ** 0.25 / \
            math.sqrt(self.radius * self.thickness)

    def with_values(self, **changes: float) -> 'ShellParameters':
        """Return a copy with some fields changed (validated)."""
        return replace(self, **changes)


def static_tip_displacement(p: ShellParameters, polarization: float = 1.0) -> float:
    """Return the closed-form static tip displacement (m) under a uniform ``P`` (C/m^2).

    With no load on the top, ``N_x = 0`` along the shell; far from the clamp the
    wall strains freely, ``e_x = e_th = beta P``.  The clamp holds ``w = w_x = 0``,
    and the membrane-on-foundation solution ``w = R beta P (1 - e^{-lambda x}
    (cos lambda x + sin lambda x))`` of ``D w'''' + (Y h / R^2)(w - R beta P) = 0``
    makes ``u(l) = int (1+nu) beta P - nu w / R dx = beta P (l + nu / lambda)``,
    exact up to ``e^{-lambda l}``.
    """
    return p.coupling * polarization * (p.length + p.poisson_ratio / p.decay_rate)


@dataclass(frozen=True)
class ShellMatrices:
    """Galerkin matrices of one Fourier mode: ``Q q'' + C q' + K q = F P``.

    ``q`` holds the ``U`` spline coefficients, then ``V`` (modes ``n >= 1``
    only), then ``W``; ``tip`` is the row that reads ``U(l)``.
    """

    mode: int
    mass: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    force: np.ndarray
    tip: np.ndarray


def _basis(length: float, splines: int) -> Tuple[np.ndarray, np.ndarray, List[np.ndarray]]:
    """Return Gauss points, weights and ``[B, B', B'']`` of the open cubic B-splines there."""
    # Knots graded as (i / N)^2 toward the clamp, where the bending boundary layer
    # of width 1 / lambda ~ sqrt(R h) lies; doubling N refines the mesh (nested spaces).
    breaks = length * (np.arange(splines + 1) / splines) ** _GRADING
    knots = np.concatenate([np.zeros(3), breaks, np.full(3, length)])
    count = splines + 3
    spline = BSpline(knots, np.eye(count), 3)
    g, gw = np.polynomial.legendre.leggauss(_GAUSS_POINTS)
    left, h = breaks[:-1], np.diff(breaks)
    x = (left[:, None] + 0.5 * h[:, None] * (g[None, :] + 1.0)).ravel()
    w = (0.5 * h[:, None] * gw[None, :]).ravel()
    return x, w, [spline(x), spline.derivative(1)(x), spline.derivative(2)(x)]


def shell_matrices(p: ShellParameters, splines: int = 8, mode: int = 0) -> ShellMatrices:
    """Assemble the spline-Fourier Galerkin matrices (3.69)-(3.72) of Fourier mode ``n``.

    Parameters
    ----------
    p : ShellParameters
        The shell.
    splines : int
        Intervals of the cubic B-splines in ``x`` (``splines + 3`` splines
        per displacement before the clamp removes one or two).
    mode : int
        Circumferential wave number ``n >= 0``.  ``n = 0`` (axisymmetric) is
        the ``U, W`` block only: its torsion ``V`` decouples and is not driven.

    Examples
    --------
    >>> m = shell_matrices(ShellParameters(), splines=8)
    >>> m.mass.shape                    # 10 U + 9 W coefficients
    (19, 19)
    """
    if isinstance(splines, bool) or not isinstance(splines, (int, np.integer)) or splines < 1:
        raise ModelError(f'shell.splines must be an integer >= 1, got {splines!r}')
    if isinstance(mode, bool) or not isinstance(mode, (int, np.integer)) or mode < 0:
        raise ModelError(f'shell.fourier_modes must hold integers >= 0, got {mode!r}')
    return _assemble(p, int(splines), int(mode))


@lru_cache(maxsize=32)
def _assemble(p: ShellParameters, splines: int, n: int) -> ShellMatrices:
    x, wq, (b0, b1, b2) = _basis(p.length, splines)
    R, h, nu = p.radius, p.thickness, p.poisson_ratio
    # Ring integral of cos^2 / sin^2: 2 pi for the axisymmetric mode, pi otherwise.
    ring = 2.0 * math.pi if n == 0 else math.pi
    weight = wq * ring * R                          # d gamma = R d theta dx
    fu, fw = b0[:, 1:], b0[:, 2:]                   # clamp: U(0) = 0; W(0) = W'(0) = 0
    du, ddw = b1[:, 1:], b2[:, 2:]
    nu_, nw = fu.shape[1], fw.shape[1]
    with_v = n > 0
    nv = nu_ if with_v else 0
    ndof = nu_ + nv + nw
    su, sv, sw = slice(0, nu_), slice(nu_, nu_ + nv), slice(nu_ + nv, ndof)
    npts = x.size
    # Strain rows at each point: e_x, e_th, e_xth, k_x, k_th, tau (amplitudes of the mode).
    S = np.zeros((6, npts, ndof))
    S[0][:, su] = du
    S[1][:, sw] = fw / R
    S[3][:, sw] = -ddw
    S[4][:, sw] = (n / R) ** 2 * fw
    S[5][:, sw] = (2.0 * n / R) * b1[:, 2:]
    S[2][:, su] = -(n / R) * fu
    if with_v:
        S[1][:, sv] = (n / R) * fu
        S[2][:, sv] = du
    membrane = p.youngs_modulus * h / (1.0 - nu ** 2)
    law = np.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, 0.5 * (1.0 - nu)]])
    elastic = np.zeros((6, 6))
    elastic[:3, :3] = membrane * law
    elastic[3:, 3:] = p.bending_stiffness * law
    # K = int S^T D S dgamma, one einsum over points.
    K = np.einsum('ip,ipa,ij,jpb->ab', np.broadcast_to(weight, (6, npts)), S, elastic, S,
                  optimize=True)
    K = 0.5 * (K + K.T)
    Nmat = np.zeros((3, npts, ndof))
    Nmat[0][:, su] = fu
    if with_v:
        Nmat[1][:, sv] = fu
    Nmat[2][:, sw] = fw
    Q = p.density * h * np.einsum('p,ipa,ipb->ab', weight, Nmat, Nmat, optimize=True)
    tip = np.zeros(ndof)
    tip[nu_ - 1] = 1.0                              # open knots: only the last spline is 1 at l
    if n == 0:
        Q[nu_ - 1, nu_ - 1] += p.tip_mass
    F = np.zeros(ndof)
    if n == 0:
        drive = p.youngs_modulus * h * p.coupling / (1.0 - nu)
        F = drive * np.einsum('p,pa->a', weight, S[0] + S[1])
    C = (p.kelvin_voigt_damping / p.youngs_modulus) * K
    for arr in (Q, K, C, F, tip):
        arr.setflags(write=False)
    return ShellMatrices(n, Q, K, C, F, tip)


def shell_frequencies(p: ShellParameters, splines: int = 8,
                      modes: Sequence[int] = (0,), count: int = 6) -> List[Tuple[int, float]]:
    """Return the lowest ``count`` undamped natural frequencies as ``(n, f in Hz)``, sorted.

    From the generalized eigenproblem ``K phi = omega^2 Q phi`` of each Fourier
    mode in ``modes``.
    """
    found: List[Tuple[int, float]] = []
    for n in modes:
        m = shell_matrices(p, splines, n)
        omega2 = linalg.eigh(m.stiffness, m.mass, eigvals_only=True)
        found += [(int(n), math.sqrt(max(w2, 0.0)) / (2.0 * math.pi)) for w2 in omega2[:count]]
    return sorted(found, key=lambda item: item[1])[:count]


class Shell(LinearActuator):
    """The axisymmetric shell advanced one control period at a time.

    Parameters
    ----------
    params : ShellParameters
    period : float
        Control period (s); the polarization is held over it.
    substeps : int
        Integration steps per period.
    splines : int
        Spline intervals in ``x``.
    integrator : {'trapezoid', 'backward_euler'}
    """

    kind = 'shell'

    def __init__(self, params: ShellParameters, period: float, substeps: int = 10, *,
                 splines: int = 8, integrator: str = 'trapezoid') -> None:
        matrices = shell_matrices(params, splines, 0)
        A, B, out = first_order_system(matrices.mass, matrices.damping, matrices.stiffness,
                                       matrices.force, matrices.tip)
        super().__init__(A, B, out, period, substeps, integrator=integrator,
                         tip=int(np.argmax(matrices.tip)), name='shell')
        self.params = params
        self.model = 'shell'
        self.splines = int(splines)
        self.matrices = matrices

    def describe(self) -> str:
        """Return a short description: ``shell, 8 splines, 4139 Hz``."""
        return f'shell, {self.splines} splines, {self.natural_frequencies(1)[0]:.0f} Hz'

    @property
    def static_gain(self) -> float:
        """Return tip displacement per polarization at rest, ``u(l) / P`` (m per C/m^2)."""
        m = self.matrices
        return float(m.tip @ np.linalg.solve(m.stiffness, m.force))

    @property
    def tip_stiffness(self) -> float:
        """Return the static force per tip displacement of an axial load on the top (N/m)."""
        m = self.matrices
        return float(1.0 / (m.tip @ np.linalg.solve(m.stiffness, m.tip)))
