"""Parameter estimation of the homogenized energy model from data (thesis Section 3.3).

The model output at sample ``k`` is (2.4)/(3.3) with the quadrature (3.5)-(3.6)::

    P_k = sum_ij W_ij a_ij,k,    a_ij,k = (E_k + Ee_j) / eta + P_R delta_ij,k

with kernel weights ``W_ij = v_i w_j nu(Ec_i, Ee_j)``.  The kernel states
``delta_ij,k`` of a field history depend on the field and the grid only -- not
on the densities -- so :func:`kernel_states` computes them once and every fit
reuses them: a prediction is one product with the state matrix, and so is each
column of the Jacobian (``dP/dtheta = sum_ij dW_ij/dtheta a_ij``).

Three estimators, all with scipy's solvers:

* lognormal/normal densities (2.16)-(2.17), five parameters ``eta, Ec_bar, c,
  b, C``: nonlinear least squares (3.15) in log parameters
  (:func:`scipy.optimize.least_squares`, analytic Jacobian);
* general densities (2.18)-(2.20), ``nu_1`` (N_i), symmetric ``nu_2`` (N_j/2
  free values) and ``eta``: bounded nonlinear least squares (3.15), ``nu >= 0``,
  analytic Jacobian;
* joint density (2.21): for fixed ``eta`` a nonnegative linear least-squares
  problem (3.24) (:func:`scipy.optimize.nnls`), optionally with Tikhonov
  regularization (3.31) ``+ alpha ||nu||^2`` where ``alpha`` is chosen by
  generalized cross-validation (GCV, reported); ``eta`` by a bounded scalar
  search (:func:`scipy.optimize.minimize_scalar`) around the outer problem.

Each fit returns a :class:`FitResult` with the model and the residual (4.1)
``R = [1/N_d sum_k |P(E_k) - P_k|^2]^(1/2)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, Optional, Tuple

import numpy as np
import numpy.typing as npt
from numba import njit

from afm_stage_sim._validation import as_float_array
from afm_stage_sim.errors import InputDataError, ModelError
from afm_stage_sim.hysteresis.model import HysteresisModel

__all__ = ['FitResult', 'IdentificationError', 'kernel_states', 'check_data', 'residual',
           'fit_lognormal_normal', 'fit_general', 'fit_joint', 'gcv_alpha',
           'polarization_from_displacement',
           'JOINT_MAX_ELEMENTS']

#: Trust-region sub-solver of the general fit: 'exact' spends most of a fit in SVDs, but
#: 'lsmr' stopped short of the optimum (docs/benchmarks.md, choices in the code).
TR_SOLVER = 'exact'

#: Largest compressed state matrix (distinct states x kernels) the joint fit forms (~0.5 GB).
JOINT_MAX_ELEMENTS = 60_000_000

#: Progress callback of the fits: ``(done, total or 0 if unknown, what is being done)``.
Progress = Callable[[int, int, str], None]


class IdentificationError(ModelError):
    """A fit could not be done or did not converge; the message says which and why."""


@dataclass
class FitResult:
    """Outcome of one fit: the model, its residual (4.1) and how the solver ended."""

    model: HysteresisModel
    residual: float
    converged: bool
    message: str
    evaluations: int
    parameters: Dict[str, Any] = field(default_factory=dict)


@njit(cache=True, nogil=True)
def _states(E, alpha, beta, delta0, out):
    n = alpha.size
    d = delta0.copy()
    for k in range(E.size):
        e = E[k]
        for r in range(n):
            if e >= alpha[r]:
                d[r] = 1
            elif e <= beta[r]:
                d[r] = -1
            out[k, r] = d[r]


def kernel_states(model: HysteresisModel, field: npt.ArrayLike,
                  initial: Optional[np.ndarray] = None) -> np.ndarray:
    """Return ``delta[k, r]`` (int8, samples x kernels, row-major ``r = i * N_j + j``).

    The relay rule of the fast algorithm: a kernel is up once ``E >= alpha =
    Ec - Ee`` and down once ``E <= beta = -Ec - Ee``, else it keeps its state;
    ``initial`` defaults to the depoled state (3.4).

    Examples
    --------
    >>> m = HysteresisModel.lognormal_normal(eta=1.03e7, Ec_bar=7.58e5, c=0.239,
    ...                                      b=2.98e10, C=1.42e-12, N_i=8, N_j=8)
    >>> kernel_states(m, [0.0, 4e6, -4e6]).shape
    (3, 64)
    """
    E = as_float_array('field', field, error=InputDataError)
    delta0 = (model.depoled_state() if initial is None else np.asarray(initial)).ravel()
    out = np.empty((E.size, delta0.size), dtype=np.int8)
    _states(E, model.up_thresholds.ravel(), model.down_thresholds.ravel(),
            delta0.astype(np.int8), out)
    return out


def check_data(field: npt.ArrayLike, polarization: npt.ArrayLike,
               min_samples: int = 20) -> Tuple[np.ndarray, np.ndarray]:
    """Validate a field/polarization record; return both as float arrays.

    Refuses mismatched lengths, too few samples, non-finite values and a field
    without reversals (a monotone field cannot identify hysteresis).
    """
    E = as_float_array('field E', field, error=InputDataError)
    P = as_float_array('polarization P', polarization, error=InputDataError)
    if E.size != P.size:
        raise InputDataError(f'field E has {E.size} samples but polarization P has {P.size}; '
                             'they must pair one to one')
    if E.size < min_samples:
        raise InputDataError(f'{E.size} samples are too few to identify a model; give at '
                             f'least {min_samples}')
    steps = np.diff(E)
    signs = np.sign(steps[steps != 0.0])
    if signs.size == 0 or np.all(signs == signs[0]):
        raise InputDataError('the field has no reversal; identification needs at least one '
                             'turning point (a loop, or part of one)')
    return E, P


def _samples_used(use: Optional[npt.ArrayLike], size: int) -> Optional[np.ndarray]:
    """Validate ``use``: a boolean mask over the samples, or None for all."""
    if use is None:
        return None
    mask = np.asarray(use)
    if mask.dtype != bool or mask.shape != (size,):
        raise InputDataError(f'use must be a boolean mask of the {size} samples, got dtype '
                             f'{mask.dtype} and shape {mask.shape}')
    if mask.sum() < 20:
        raise InputDataError(f'use selects {int(mask.sum())} samples; give at least 20')
    return mask


def polarization_from_displacement(displacement: npt.ArrayLike, period: float, *,
                                   rod: Tuple[float, ...], window: int = 31) -> np.ndarray:
    """Return ``P`` (C/m^2) that drove a lumped rod to the displacement record (m).

    Inverts (3.63): ``P = (m u'' + c u' + k u) / gamma_r`` with ``rod = (m, c,
    k, gamma_r)`` (:attr:`afm_stage_sim.plant.rod.RodParameters.lumped`) and the
    derivatives from a Savitzky-Golay filter (cubic, ``window`` samples,
    :func:`scipy.signal.savgol_filter`) -- the dynamic data path, for records
    where inertia and damping matter; far below the resonance it reduces to the
    quasi-static ``P = u k / gamma_r``.
    """
    from scipy.signal import savgol_filter
    u = as_float_array('displacement', displacement, error=InputDataError)
    if not (np.isfinite(period) and period > 0.0):
        raise InputDataError(f'the sample period must be > 0 s, got {period!r}')
    if len(rod) != 4 or not all(np.isfinite(rod)) or rod[2] <= 0.0 or rod[3] == 0.0:
        raise InputDataError(f'rod must be (m kg, c N s/m, k N/m > 0, gamma_r N m^2/C != 0), '
                             f'got {rod!r}')
    if u.size < window:
        raise InputDataError(f'{u.size} samples are fewer than the derivative window {window}')
    m, c, k, gamma_r = rod
    du = savgol_filter(u, window, 3, deriv=1, delta=period)
    ddu = savgol_filter(u, window, 3, deriv=2, delta=period)
    return (m * ddu + c * du + k * u) / gamma_r


def residual(model: HysteresisModel, field: npt.ArrayLike, polarization: npt.ArrayLike) -> float:
    """Return R of (4.1) for a model on field/polarization data, in C/m^2."""
    from afm_stage_sim.hysteresis.hem import RelayHysteresis
    E, P = check_data(field, polarization, min_samples=1)
    pred = RelayHysteresis(model).run(E)
    return float(np.sqrt(np.mean((pred - P) ** 2)))


class _Regressor:
    """The model of a fixed grid on one field history, with the data compressed exactly.

    Samples whose kernel states are equal (``delta_k = delta_g``) differ only in
    their field, ``P_k = (E_k sum W + Ee.W) / eta + P_R delta_g.W``, so the sum of
    squares over a group ``g`` of ``n_g`` samples splits into one term at the
    group's mean field and one in the within-group field variation::

        sum_k (P(E_k) - P_k)^2 = ||K W - h||^2 + c

    with one row per group (scaled by ``sqrt(n_g)``) plus one row for the
    variation -- an exact reduction (on the seven loops at N = 80: 5,876 samples
    to 2,211 rows) that every fit uses; ``c`` keeps the residual (4.1) exact.
    """

    def __init__(self, grid: HysteresisModel, E: np.ndarray,
                 P: Optional[np.ndarray] = None, use: Optional[np.ndarray] = None) -> None:
        self.grid = grid
        self.states = kernel_states(grid, E)                            # int8, samples x kernels
        if use is not None:                     # the history runs over all; the fit sees these
            E, self.states = E[use], self.states[use]
            P = None if P is None else P[use]
        self.E = E
        self.ee = np.tile(grid.effective_fields, grid.shape[0])         # Ee of each kernel
        self.quad = np.outer(*_quadrature_weights(grid)).ravel()        # v_i w_j
        self.P_R = grid.P_R
        rows = np.ascontiguousarray(self.states).view(
            np.dtype((np.void, self.states.shape[1]))).ravel()
        _, first, group, count = np.unique(rows, return_index=True, return_inverse=True,
                                           return_counts=True)
        group = group.ravel()
        root = np.sqrt(count)
        mean_E = np.bincount(group, E) / count
        spread = E - mean_E[group]
        spread_norm = float(np.linalg.norm(spread))
        unit = spread / spread_norm if spread_norm > 0.0 else spread
        self.D = np.zeros((first.size + 1, self.states.shape[1]))
        self.D[:-1] = self.P_R * root[:, None] * self.states[first]
        self.field_rows = np.append(root * mean_E, spread_norm)        # multiplies sum W / eta
        self.offset_rows = np.append(root, 0.0)                         # multiplies Ee.W / eta
        self.distinct, self.group = self.states[first], group
        self.P = P
        self.h = np.zeros(first.size + 1)
        self.const = 0.0
        if P is not None:
            self.h = np.append(root * np.bincount(group, P) / count, unit @ P)
            self.const = max(float(P @ P - self.h @ self.h), 0.0)

    @property
    def samples(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return the fitted samples ``(E, P)`` (those selected by ``use``)."""
        assert self.P is not None, 'built without data'
        return self.E, self.P

    def predict(self, weights: np.ndarray, eta: float) -> np.ndarray:
        """Return ``P_k`` of every sample for flat kernel weights ``W`` and ``eta``."""
        return (self.E * weights.sum() + weights @ self.ee) / eta + \
            self.P_R * (self.distinct @ weights)[self.group]

    def compressed(self, weights: np.ndarray, eta: float) -> np.ndarray:
        """Return ``K W`` (the compressed prediction; compare with ``h``)."""
        return (self.field_rows * weights.sum() + self.offset_rows * (weights @ self.ee)) / eta \
            + self.D @ weights

    def rows(self, eta: float) -> np.ndarray:
        """Return ``K`` for ``eta`` (groups + 1 rows x kernels; for the linear fits)."""
        return (self.field_rows[:, None] + self.offset_rows[:, None] * self.ee[None, :]) / eta \
            + self.D

    def misfit(self, weights: np.ndarray, eta: float) -> float:
        """Return the residual (4.1) over all samples.

        Computed from the samples, not as ``||K W - h||^2 + c``, which cancels
        to ~1e-8 C/m^2 on exact data.
        """
        assert self.P is not None
        return float(np.sqrt(np.mean((self.predict(weights, eta) - self.P) ** 2)))


def _quadrature_weights(grid: HysteresisModel) -> Tuple[np.ndarray, np.ndarray]:
    ec, v, ee, w = HysteresisModel.grid(grid.shape[0], grid.shape[1],
                                        float(grid.extra['Ec_max']), float(grid.extra['Ee_max']))
    return v, w


def _grid(N_i: int, N_j: int, Ec_max: float, Ee_max: float, P_R: float) -> HysteresisModel:
    return HysteresisModel.joint(eta=1.0, nu=np.ones(N_i * N_j), P_R=P_R, N_i=N_i, N_j=N_j,
                                 Ec_max=Ec_max, Ee_max=Ee_max)


def fit_lognormal_normal(field: npt.ArrayLike, polarization: npt.ArrayLike, *, N: int = 80,
                         Ec_max: float = 4.0e6, Ee_max: float = 6.0e5, P_R: float = 1.0,
                         guess: Optional[Dict[str, float]] = None,
                         max_evaluations: int = 200, use: Optional[npt.ArrayLike] = None,
                         progress: Optional[Progress] = None) -> FitResult:
    """Fit ``eta, Ec_bar, c, b, C`` of (2.16)-(2.17) by least squares (3.15).

    ``guess`` defaults to the thesis's PZT5H values; the search runs in log
    parameters (all five are positive) with the analytic Jacobian.
    """
    from scipy.optimize import least_squares
    E, P = check_data(field, polarization)
    start = dict(eta=1.0e7, Ec_bar=7.5e5, c=0.25, b=3.0e10, C=1.4e-12)
    unknown = set(guess or {}) - set(start)
    if unknown:
        raise IdentificationError(f'unknown guess {", ".join(sorted(unknown))}; the '
                                  'lognormal/normal parameters are eta, Ec_bar, c, b, C')
    start.update(guess or {})
    grid = _grid(N, N, Ec_max, Ee_max, P_R)
    reg = _Regressor(grid, E, P, _samples_used(use, E.size))
    E, P = reg.samples
    ec = np.repeat(grid.coercive_fields, N)
    ee = reg.ee
    names = ('eta', 'Ec_bar', 'c', 'b', 'C')

    def weights(x: np.ndarray) -> Tuple[np.ndarray, Dict[str, float]]:
        p = dict(zip(names, np.exp(x)))
        L = np.log(ec / p['Ec_bar'])
        W = reg.quad * p['C'] * np.exp(-(L / (2.0 * p['c'])) ** 2 - ee ** 2 / p['b'])
        return W, p

    calls = [0]

    def fun(x: np.ndarray) -> np.ndarray:
        W, p = weights(x)
        calls[0] += 1
        if progress:
            progress(calls[0], max_evaluations, f'lognormal/normal N={N}')
        return reg.compressed(W, p['eta']) - reg.h

    def jac(x: np.ndarray) -> np.ndarray:
        W, p = weights(x)
        L = np.log(ec / p['Ec_bar'])
        # dW/dlog(theta) = theta dW/dtheta
        dW = {'Ec_bar': W * L / (2.0 * p['c'] ** 2), 'c': W * L ** 2 / (2.0 * p['c'] ** 2),
              'b': W * ee ** 2 / p['b'], 'C': W}
        cols = [-(reg.field_rows * W.sum() + reg.offset_rows * (W @ ee)) / p['eta']]
        cols += [reg.compressed(dW[name], p['eta']) for name in names[1:]]
        return np.column_stack(cols)

    x0 = np.log([start[n] for n in names])
    # A trial step far out in log space overflows to a non-finite residual, which
    # 'trf' rejects by shrinking its trust region: expected, not worth a warning.
    with np.errstate(over='ignore', divide='ignore', invalid='ignore'):
        sol = least_squares(fun, x0, jac=jac, method='trf', x_scale='jac',
                            max_nfev=max_evaluations)
    W, p = weights(sol.x)
    model = HysteresisModel.lognormal_normal(eta=p['eta'], Ec_bar=p['Ec_bar'], c=p['c'],
                                             b=p['b'], C=p['C'], P_R=P_R, N_i=N, N_j=N,
                                             Ec_max=Ec_max, Ee_max=Ee_max)
    return FitResult(model, reg.misfit(W, p['eta']), bool(sol.success),
                     str(sol.message), int(sol.nfev), dict(p))


def fit_general(field: npt.ArrayLike, polarization: npt.ArrayLike, *, N: int = 80,
                Ec_max: float = 4.0e6, Ee_max: float = 6.0e5, P_R: float = 1.0,
                eta: float = 1.0e7, max_evaluations: int = 200,
                warm_sweeps: int = 20, use: Optional[npt.ArrayLike] = None,
                progress: Optional[Progress] = None) -> FitResult:
    """Fit general densities ``nu_1``, symmetric ``nu_2`` and ``eta`` (3.15), ``nu >= 0``.

    The product ``nu_1 nu_2`` fixes only their product; the result is scaled so
    that ``max nu_2 = 1``.
    """
    from scipy.optimize import least_squares, nnls
    E, P = check_data(field, polarization)
    grid = _grid(N, N, Ec_max, Ee_max, P_R)
    reg = _Regressor(grid, E, P, _samples_used(use, E.size))
    E, P = reg.samples
    v, w = _quadrature_weights(grid)
    half = N // 2
    D = reg.D.reshape(-1, N, N)                      # compressed rows, P_R included
    f_rows, o_rows, h = reg.field_rows, reg.offset_rows, reg.h
    ee = grid.effective_fields

    def unpack(x: np.ndarray) -> Tuple[float, np.ndarray, np.ndarray]:
        nu2h = x[1 + N:]
        return float(x[0]), x[1:1 + N], np.concatenate([nu2h, nu2h[::-1]])

    calls = [0]

    def fun(x: np.ndarray) -> np.ndarray:
        inv_eta, nu1, nu2 = unpack(x)
        W = np.outer(v * nu1, w * nu2).ravel()
        calls[0] += 1
        if progress:
            progress(calls[0], max_evaluations, f'general N={N}')
        return reg.compressed(W, 1.0 / inv_eta) - h

    def d_nu1(inv_eta: float, b: np.ndarray) -> np.ndarray:
        # dP/dnu1_i = v_i sum_j b_j a_ij  (P is linear in nu_1 for fixed nu_2)
        return v[None, :] * (inv_eta * (f_rows[:, None] * b.sum() + o_rows[:, None] * (b @ ee))
                             + np.einsum('kij,j->ki', D, b))

    def d_nu2_half(inv_eta: float, a: np.ndarray) -> np.ndarray:
        # dP/dnu2_j = w_j sum_i a_i a_ij, folded for the symmetric nu_2 (2.19)
        j2 = w[None, :] * (inv_eta * (f_rows[:, None] + o_rows[:, None] * ee[None, :]) * a.sum()
                           + np.einsum('kij,i->kj', D, a))
        return j2[:, :half] + j2[:, ::-1][:, :half]

    def jac(x: np.ndarray) -> np.ndarray:
        inv_eta, nu1, nu2 = unpack(x)
        a, b = v * nu1, w * nu2                      # W_ij = a_i b_j
        d_inv_eta = f_rows * (a.sum() * b.sum()) + o_rows * (a.sum() * (b @ ee))
        return np.column_stack([d_inv_eta, d_nu1(inv_eta, b), d_nu2_half(inv_eta, a)])

    # Start from a lognormal/normal fit (2.16)-(2.17) to the same data -- a product
    # density the general one contains, so the general fit can only improve on it;
    # from the thesis's fixed PZT5H shapes instead, a material with wider interaction
    # fields ended in a local minimum twice as far from its data (measured).  A few
    # sweeps of alternating nonnegative least squares (P is linear in nu_1 for fixed
    # nu_2 and the other way round) follow: the trust-region solver then needs far
    # fewer iterations, each of which costs an SVD of the Jacobian (most of a fit).
    start = fit_lognormal_normal(field, polarization, N=N, Ec_max=Ec_max, Ee_max=Ee_max,
                                 P_R=P_R, guess={'eta': eta}, use=use).parameters
    inv_eta = 1.0 / start['eta']
    nu1 = start['C'] * np.exp(-(np.log(grid.coercive_fields / start['Ec_bar']) /
                                (2.0 * start['c'])) ** 2)
    nu2h = np.exp(-ee ** 2 / start['b'])[:half]
    for _ in range(warm_sweeps):
        nu2 = np.concatenate([nu2h, nu2h[::-1]])
        nu1 = nnls(d_nu1(inv_eta, w * nu2), h, maxiter=50 * N)[0]
        nu2h = nnls(d_nu2_half(inv_eta, v * nu1), h, maxiter=50 * N)[0]
        W = np.outer(v * nu1, w * np.concatenate([nu2h, nu2h[::-1]])).ravel()
        lin = f_rows * W.sum() + o_rows * (W @ reg.ee)
        inv_eta = max(float(lin @ (h - reg.D @ W) / (lin @ lin)), 1e-12 / eta)
    # The solver works in units of each parameter's size: 'trf' moves a start on the
    # bound 0 (NNLS leaves zeros) to 1e-10 inside it, which in SI units is 70 times a
    # typical nu_1 (~1.4e-12) and undid the warm start (residual 0.005 -> 0.026 C/m^2;
    # 119 evaluations to recover it).
    scale = np.concatenate([[1.0 / eta], np.full(N, 1.4e-12), np.ones(half)])
    y0 = np.concatenate([[inv_eta], nu1, nu2h]) / scale
    sol = least_squares(lambda y: fun(y * scale), y0, jac=lambda y: jac(y * scale) * scale,
                        bounds=(0.0, np.inf), method='trf', max_nfev=max_evaluations,
                        tr_solver=TR_SOLVER)
    inv_eta, nu1, nu2 = unpack(sol.x * scale)
    W = np.outer(v * nu1, w * nu2).ravel()
    if not inv_eta > 0.0:
        raise IdentificationError('the fit drove 1/eta to 0: the data do not determine the '
                                  'reversible slope; give data with a wider field range')
    top = float(nu2.max()) or 1.0
    nu1, nu2 = nu1 * top, nu2 / top
    model = HysteresisModel.general(eta=1.0 / inv_eta, nu_1=nu1, nu_2=nu2, P_R=P_R, N_i=N,
                                    N_j=N, Ec_max=Ec_max, Ee_max=Ee_max)
    return FitResult(model, reg.misfit(W, 1.0 / inv_eta), bool(sol.success), str(sol.message),
                     int(sol.nfev), {'eta': 1.0 / inv_eta, 'nu_1': nu1, 'nu_2': nu2})


def _spectrum(K: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return ``s^2`` (descending) and the left singular vectors of ``K``.

    From ``eigh`` of the smaller Gram matrix: ``K K^T`` or ``K^T K``.
    """
    if K.shape[0] <= K.shape[1]:
        lam, U = np.linalg.eigh(K @ K.T)
        return lam[::-1].clip(min=0.0), U[:, ::-1]
    lam, V = np.linalg.eigh(K.T @ K)
    lam, V = lam[::-1].clip(min=0.0), V[:, ::-1]
    keep = lam > 0.0
    U = np.zeros((K.shape[0], lam.size))
    U[:, keep] = (K @ V[:, keep]) / np.sqrt(lam[keep])
    return lam, U


class _ReducedJoint:
    """The joint problem ``||K(eta) theta - h||`` after the SVD reduction (3.25)-(3.28).

    ``K(eta) = K_D + (f 1^T + o Ee^T) / eta`` (compressed rows, kernels scaled):
    its column space lies in that of ``K_D`` plus the two vectors ``f, o`` for
    every ``eta``, so one eigen-decomposition ``K_D K_D^T = U S U^T`` serves the
    whole eta search.  Singular values below ``rcond`` times the largest are
    removed ("rank(A) = q", and "small singular values ... if they are causing
    instability"); with the orthonormal basis ``Q`` (q + 2 columns)
    ``||K theta - h||^2 = ||Q^T K theta - Q^T h||^2 + (h's part outside Q)``.
    The thesis then solves for ``x = U_hat^T theta`` under ``U_hat x >= 0``
    (3.29)-(3.30); the same reduced quadratic is minimized here over ``theta >=
    0`` directly, which is what that constraint expresses.
    """

    def __init__(self, reg: _Regressor, scale: np.ndarray, rcond: float) -> None:
        KD = reg.D * scale[None, :]
        lam, U = _spectrum(KD)
        Q = U[:, lam > (rcond ** 2) * lam[0]]
        extra = np.column_stack([reg.field_rows, reg.offset_rows])
        extra -= Q @ (Q.T @ extra)
        Qe, Re = np.linalg.qr(extra)
        Q = np.column_stack([Q, Qe[:, np.abs(np.diag(Re)) > 1e-12 * np.abs(Re).max()]])
        self.rank = Q.shape[1]
        self.FD = Q.T @ KD
        self.f, self.o = Q.T @ reg.field_rows, Q.T @ reg.offset_rows
        self.c1, self.c2 = scale, reg.ee * scale
        self.g = Q.T @ reg.h

    def matrix(self, eta: float) -> np.ndarray:
        """Return ``F(eta) = Q^T K(eta)`` (q x kernels)."""
        return self.FD + (np.outer(self.f, self.c1) + np.outer(self.o, self.c2)) / eta


def gcv_alpha(K: np.ndarray, h: np.ndarray, const: float, samples: int) -> float:
    """Return the GCV-optimal Tikhonov ``alpha`` of ``min ||K x - h||^2 + alpha ||x||^2``.

    ``K, h`` may be compressed data (:class:`_Regressor`): ``const`` is the part
    of the data's sum of squares the compression set aside and ``samples`` the
    number of data points; GCV is then that of the full problem.
    """
    from scipy.optimize import minimize_scalar
    lam, U = _spectrum(K)
    keep = lam > lam[0] * 1e-28
    s2, beta = lam[keep], U[:, keep].T @ h
    rest = float(h @ h - beta @ beta + const)

    def gcv(log_alpha: float) -> float:
        alpha = np.exp(log_alpha)
        f = alpha / (s2 + alpha)                     # 1 - filter factors
        return float(samples * (np.sum((f * beta) ** 2) + rest) /
                     (np.sum(f) + samples - s2.size) ** 2)

    # Below the smallest s^2 every filter factor is ~1 and GCV is flat: search a
    # little beyond it, so that exact data can drive alpha to (almost) zero.
    lo, hi = np.log(max(s2[-1] * 1e-4, s2[0] * 1e-18)), np.log(s2[0])
    return float(np.exp(minimize_scalar(gcv, bounds=(lo, hi), method='bounded').x))


def _tikhonov_nonnegative(K: np.ndarray, h: np.ndarray, alpha: float,
                          z0: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Solve (3.31), ``min 1/2 ||K theta - h||^2 + alpha/2 ||theta||^2``, ``theta >= 0``.

    Through its dual, which is unconstrained, strongly convex and as small as
    ``K`` has rows: ``min_z 1/2 ||z||^2 - h.z + 1/(2 alpha) ||max(0, K^T z)||^2``
    with ``theta = max(0, K^T z) / alpha`` (and ``z = h - K theta`` the residual).
    scipy's ``trust-exact`` with the exact Hessian ``I + K_A K_A^T / alpha``
    (``A`` the positive kernels) solves it in a few dozen iterations where
    L-BFGS-B on the 6,400 primal variables needed 13,000 (measured at N = 80).
    The Hessian is updated by the kernels that changed sides, not rebuilt.
    Returns ``theta, z``.
    """
    from scipy.optimize import minimize
    cache: Dict[str, Any] = {'mask': np.zeros(K.shape[1], dtype=bool),
                             'H': np.zeros((K.shape[0], K.shape[0]))}

    def dual(z: np.ndarray) -> Tuple[float, np.ndarray]:
        up = np.maximum(K.T @ z, 0.0)
        return 0.5 * z @ z - h @ z + 0.5 * up @ up / alpha, z - h + K @ up / alpha

    def hess(z: np.ndarray) -> np.ndarray:
        mask = (K.T @ z) > 0.0
        added, removed = mask & ~cache['mask'], cache['mask'] & ~mask
        if added.sum() + removed.sum() < mask.sum():
            Ka, Kr = K[:, added], K[:, removed]
            cache['H'] += Ka @ Ka.T - Kr @ Kr.T
        else:
            Km = K[:, mask]
            cache['H'] = Km @ Km.T
        cache['mask'] = mask
        H = cache['H'] / alpha
        H[np.diag_indices_from(H)] += 1.0
        return H

    sol = minimize(dual, h.copy() if z0 is None else z0, jac=True, hess=hess,
                   method='trust-exact', options={'gtol': 1e-10 * max(1.0, float(abs(h).max())),
                                                  'maxiter': 400})
    if not sol.success and sol.status != 2:          # 2: precision loss at the optimum
        raise IdentificationError(f'the regularized joint fit did not converge: {sol.message}')
    return np.maximum(K.T @ sol.x, 0.0) / alpha, sol.x


def _refine_log_eta(value: Callable[[float], float], slope: Callable[[float], float],
                    centre: float, bounds: Tuple[float, ...],
                    width: float = 0.05) -> Tuple[float, bool, str]:
    """Return the ``log eta`` minimizing the value ``V`` near ``centre``, whether found, how.

    First a bracket of +-``width`` around the coarse grid's value, moved (up to three
    times) towards the falling side until the slope ``dV/dlog(eta)`` changes sign,
    then Brent's root finder on the slope (:func:`scipy.optimize.brentq`): about six
    solves where a derivative-free search on the value took thirteen.  The slope
    comes from NNLS through the envelope theorem and jumps where the active set
    changes, so it can fail to change sign where ``V`` still has its minimum; then
    a bounded search on the value itself (:func:`scipy.optimize.minimize_scalar`)
    over the range the bracket explored, widened by ``width``, decides.  The third
    element says what happened, in words a user can act on.
    """
    from scipy.optimize import brentq, minimize_scalar

    def eta_of(log_eta: float) -> str:
        return f'{np.exp(log_eta):.4g}'

    lo, hi = max(bounds[0], centre - width), min(bounds[1], centre + width)
    seen = [lo, hi]
    s_lo = s_hi = 0.0
    for _ in range(4):
        s_lo, s_hi = slope(lo), slope(hi)
        seen += [lo, hi]
        if s_lo <= 0.0 <= s_hi:
            how = (f'the slope dV/dlog(eta) changed sign between eta = {eta_of(lo)} and '
                   f'{eta_of(hi)} V m/C')
            if s_lo == 0.0 or s_hi == 0.0:
                return (lo if s_lo == 0.0 else hi), True, how
            return float(brentq(slope, lo, hi, xtol=4e-3)), True, how + ' (Brent root)'
        if s_hi < 0.0:                               # still falling at hi: move up
            if hi >= bounds[1]:
                return hi, False, (f'V still falls at the upper search bound eta = '
                                   f'{eta_of(hi)} V m/C (widen eta_bounds)')
            lo, hi = hi, min(bounds[1], hi + 2.0 * width)
        else:                                        # rising at lo: move down
            if lo <= bounds[0]:
                return lo, False, (f'V still falls at the lower search bound eta = '
                                   f'{eta_of(lo)} V m/C (widen eta_bounds)')
            lo, hi = max(bounds[0], lo - 2.0 * width), lo
    left, right = max(bounds[0], min(seen) - width), min(bounds[1], max(seen) + width)
    search = minimize_scalar(value, bounds=(left, right), method='bounded',
                             options={'xatol': 2e-3})
    x = float(search.x)
    edge = min(x - left, right - x) < 1e-2
    why = (f'the slope did not change sign in four brackets (last: {s_lo:.3g} at eta = '
           f'{eta_of(lo)}, {s_hi:.3g} at {eta_of(hi)} V m/C); a bounded search on V over '
           f'eta = {eta_of(left)}-{eta_of(right)} V m/C ')
    if search.success and not edge:
        return x, True, why + f'found its minimum at {eta_of(x)} in {search.nfev} solves'
    return x, False, why + (f'ended at the edge of that range, {eta_of(x)}' if edge else
                            f'stopped: {search.message}')


def fit_joint(field: npt.ArrayLike, polarization: npt.ArrayLike, *, N: int = 24,
              Ec_max: float = 4.0e6, Ee_max: float = 6.0e5, P_R: float = 1.0,
              regularize: bool = False, alpha: Optional[float] = None,
              eta: Optional[float] = None, eta_bounds: Tuple[float, float] = (1.0e6, 1.0e8),
              rcond: float = 1e-7, use: Optional[npt.ArrayLike] = None,
              progress: Optional[Progress] = None) -> FitResult:
    """Fit a joint density ``nu >= 0`` (3.24), optionally Tikhonov-regularized (3.31).

    ``use`` (all three fits): a boolean mask of the samples the objective
    sees; the model still runs over the whole field history (a record's
    conditioning, or earlier runs on the same stage).  The data are compressed
    exactly (:class:`_Regressor`).  Without
    regularization the problem is reduced by the SVD (3.25)-(3.30) (singular
    values below ``rcond`` times the largest dropped; ``parameters['rank']``)
    and solved by :func:`scipy.optimize.nnls`; with it, by the dual of (3.31)
    (:func:`_tikhonov_nonnegative`).  ``alpha`` is chosen by GCV on the ridge
    problem unless given (``parameters['alpha']``).  ``eta`` is fixed if given
    (the thesis takes it from the density fit); otherwise it is searched in
    ``eta_bounds``, first on a coarse N = 24 grid (on the value, bounded
    scalar search), then on the requested grid from the coarse value (on the
    value's derivative, :func:`_refine_log_eta`).

    Examples
    --------
    >>> from afm_stage_sim.plant.waveforms import loop_family
    >>> from afm_stage_sim.hysteresis.hem import RelayHysteresis
    >>> _, E, _ = loop_family(samples_per_period=200)
    >>> truth = HysteresisModel.lognormal_normal(eta=1.03e7, Ec_bar=7.58e5, c=0.239,
    ...                                          b=2.98e10, C=1.42e-12, N_i=24, N_j=24)
    >>> fit = fit_joint(E, RelayHysteresis(truth).run(E), N=16)
    >>> fit.residual < 0.01
    True
    """
    from scipy.optimize import minimize_scalar, nnls
    E, P = check_data(field, polarization)
    if alpha is not None and not (np.isfinite(alpha) and alpha >= 0.0):
        raise IdentificationError(f'alpha must be a finite number >= 0, got {alpha!r}')
    if eta is not None and not (np.isfinite(eta) and eta > 0.0):
        raise IdentificationError(f'eta must be a finite number > 0 (V m/C), got {eta!r}')
    if not 0.0 < rcond < 1.0:
        raise IdentificationError(f'rcond must lie in (0, 1), got {rcond!r}')
    grid = _grid(N, N, Ec_max, Ee_max, P_R)
    reg = _Regressor(grid, E, P, _samples_used(use, E.size))
    E, P = reg.samples
    if reg.D.size > JOINT_MAX_ELEMENTS:
        raise IdentificationError(
            f'{reg.D.shape[0] - 1} distinct kernel states x {N * N} kernels exceed the joint '
            f'fit ({reg.D.size:,} > {JOINT_MAX_ELEMENTS:,} matrix entries); decimate the data '
            'or use a smaller N')
    scale = reg.quad * 1.0e-12                       # nu in units of 1e-12 (V/m)^-2
    report = progress or (lambda done, total, what: None)
    regularized = regularize or bool(alpha)

    reduced = _ReducedJoint(reg, scale, rcond)

    solved: Dict[float, Tuple[np.ndarray, float, float]] = {}

    def solve(log_eta: float, a: float) -> Tuple[np.ndarray, float, float]:
        """Return theta, the value V of (3.24)/(3.31) and dV/dlog(eta) (envelope theorem)."""
        if log_eta in solved:
            return solved[log_eta]
        inv_eta = float(np.exp(-log_eta))
        F = reduced.matrix(1.0 / inv_eta)
        if a > 0.0:
            # A cold start from the data: warm starts from a neighbouring eta took
            # trust-exact 3-70 iterations instead of 13 (measured at N = 80).
            x, _ = _tikhonov_nonnegative(F, reduced.g, a)
        else:
            x = nnls(F, reduced.g, maxiter=50 * F.shape[1])[0]
        r = F @ x - reduced.g
        value = 0.5 * (r @ r + a * x @ x)
        slope = -inv_eta * float(r @ (reduced.f * (reduced.c1 @ x) + reduced.o * (reduced.c2 @ x)))
        solved[log_eta] = (x, value, slope)
        report(len(solved), 0, f'joint N={N}: eta {1.0 / inv_eta:.4g} V m/C')
        return solved[log_eta]

    a_used = float(alpha or 0.0)
    bounds = tuple(np.log(eta_bounds))
    if eta is None:
        # The coarse grid places eta quickly; the fine grid only refines it.
        coarse = fit_joint(field, polarization, N=24, Ec_max=Ec_max, Ee_max=Ee_max, P_R=P_R,
                           regularize=regularize, alpha=alpha, eta_bounds=eta_bounds,
                           rcond=rcond, use=use, progress=progress) if N > 24 else None
        if regularize and alpha is None:
            eta0 = coarse.parameters['eta'] if coarse else float(np.sqrt(np.prod(eta_bounds)))
            a_used = gcv_alpha(reduced.matrix(eta0), reduced.g,
                               reg.const + float(reg.h @ reg.h - reduced.g @ reduced.g), E.size)
        if coarse is None:
            search = minimize_scalar(lambda le: solve(le, a_used)[1], bounds=bounds,
                                     method='bounded', options={'xatol': 2e-3})
            log_eta = float(search.x)
            at_bound = min(abs(log_eta - bounds[0]), abs(log_eta - bounds[1])) <= 1e-2
            converged = bool(search.success) and not at_bound
            how = (f'eta ended at a search bound {eta_bounds} V m/C (widen eta_bounds)'
                   if at_bound else f'bounded search on V: {search.message}')
        else:
            log_eta, converged, how = _refine_log_eta(
                lambda le: solve(le, a_used)[1], lambda le: solve(le, a_used)[2],
                float(np.log(coarse.parameters['eta'])), bounds)
        eta_fit = float(np.exp(log_eta))
        message = f'eta search {"converged" if converged else "NOT converged"}: {how}'
    else:
        log_eta, eta_fit, converged, message = float(np.log(eta)), float(eta), True, 'eta fixed'
        if regularize and alpha is None:
            a_used = gcv_alpha(reduced.matrix(eta_fit), reduced.g,
                               reg.const + float(reg.h @ reg.h - reduced.g @ reduced.g), E.size)
    x = solve(log_eta, a_used)[0]
    res = reg.misfit(scale * x, eta_fit)
    nu = x * 1.0e-12
    model = HysteresisModel.joint(eta=eta_fit, nu=nu, P_R=P_R, N_i=N, N_j=N, Ec_max=Ec_max,
                                  Ee_max=Ee_max)
    return FitResult(model, res, converged, message, len(solved),
                     {'eta': eta_fit, 'nu': nu, 'alpha': a_used if regularized else 0.0,
                      'rank': reduced.rank, 'rows': reg.D.shape[0]})
