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
from typing import Any, Dict, Optional, Tuple

import numpy as np
import numpy.typing as npt
from numba import njit

from afm_stage_sim._validation import as_float_array
from afm_stage_sim.errors import InputDataError, ModelError
from afm_stage_sim.model import HysteresisModel

__all__ = ['FitResult', 'IdentificationError', 'kernel_states', 'check_data', 'residual',
           'fit_lognormal_normal', 'fit_general', 'fit_joint', 'JOINT_MAX_ELEMENTS']

#: Trust-region sub-solver of the general fit: 'exact' spends 60% of an N = 80 fit in SVDs
#: (profiled), but 'lsmr' stopped short of the optimum after 200 evaluations (measured).
TR_SOLVER = 'exact'

#: Largest state matrix (samples x kernels) the joint fit forms densely (~0.5 GB float64).
JOINT_MAX_ELEMENTS = 60_000_000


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


def residual(model: HysteresisModel, field: npt.ArrayLike, polarization: npt.ArrayLike) -> float:
    """Return R of (4.1) for a model on field/polarization data, in C/m^2."""
    from afm_stage_sim.hem import RelayHysteresis
    E, P = check_data(field, polarization, min_samples=1)
    pred = RelayHysteresis(model).run(E)
    return float(np.sqrt(np.mean((pred - P) ** 2)))


class _Regressor:
    """``P = sum_r W_r a_r`` for a fixed grid and field history (the reused states)."""

    def __init__(self, grid: HysteresisModel, E: np.ndarray) -> None:
        self.grid = grid
        self.E = E
        self.states = kernel_states(grid, E).astype(np.float64)
        self.ee = np.tile(grid.effective_fields, grid.shape[0])         # Ee of each kernel
        self.quad = np.outer(*_quadrature_weights(grid)).ravel()        # v_i w_j
        self.P_R = grid.P_R

    def predict(self, weights: np.ndarray, eta: float) -> np.ndarray:
        """Return ``P_k`` for flat kernel weights ``W`` and ``eta``."""
        return (self.E * weights.sum() + weights @ self.ee) / eta + \
            self.P_R * (self.states @ weights)

    def columns(self, eta: float) -> np.ndarray:
        """Return ``a_r,k`` as a samples x kernels matrix (for linear fits)."""
        return (self.E[:, None] + self.ee[None, :]) / eta + self.P_R * self.states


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
                         max_evaluations: int = 200) -> FitResult:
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
    reg = _Regressor(grid, E)
    ec = np.repeat(grid.coercive_fields, N)
    ee = reg.ee
    names = ('eta', 'Ec_bar', 'c', 'b', 'C')

    def weights(x: np.ndarray) -> Tuple[np.ndarray, Dict[str, float]]:
        p = dict(zip(names, np.exp(x)))
        L = np.log(ec / p['Ec_bar'])
        W = reg.quad * p['C'] * np.exp(-(L / (2.0 * p['c'])) ** 2 - ee ** 2 / p['b'])
        return W, p

    def fun(x: np.ndarray) -> np.ndarray:
        W, p = weights(x)
        return reg.predict(W, p['eta']) - P

    def jac(x: np.ndarray) -> np.ndarray:
        W, p = weights(x)
        L = np.log(ec / p['Ec_bar'])
        # dW/dlog(theta) = theta dW/dtheta
        dW = {'Ec_bar': W * L / (2.0 * p['c'] ** 2), 'c': W * L ** 2 / (2.0 * p['c'] ** 2),
              'b': W * ee ** 2 / p['b'], 'C': W}
        cols = [-(reg.E * W.sum() + W @ ee) / p['eta']]
        cols += [reg.predict(dW[name], p['eta']) for name in names[1:]]
        return np.column_stack(cols)

    x0 = np.log([start[n] for n in names])
    sol = least_squares(fun, x0, jac=jac, method='trf', x_scale='jac',
                        max_nfev=max_evaluations)
    _, p = weights(sol.x)
    model = HysteresisModel.lognormal_normal(eta=p['eta'], Ec_bar=p['Ec_bar'], c=p['c'],
                                             b=p['b'], C=p['C'], P_R=P_R, N_i=N, N_j=N,
                                             Ec_max=Ec_max, Ee_max=Ee_max)
    return FitResult(model, float(np.sqrt(np.mean(sol.fun ** 2))), bool(sol.success),
                     str(sol.message), int(sol.nfev), dict(p))


def fit_general(field: npt.ArrayLike, polarization: npt.ArrayLike, *, N: int = 80,
                Ec_max: float = 4.0e6, Ee_max: float = 6.0e5, P_R: float = 1.0,
                eta: float = 1.0e7, max_evaluations: int = 200,
                warm_sweeps: int = 20) -> FitResult:
    """Fit general densities ``nu_1``, symmetric ``nu_2`` and ``eta`` (3.15), ``nu >= 0``.

    The product ``nu_1 nu_2`` fixes only their product; the result is scaled so
    that ``max nu_2 = 1``.
    """
    from scipy.optimize import least_squares, nnls
    E, P = check_data(field, polarization)
    grid = _grid(N, N, Ec_max, Ee_max, P_R)
    reg = _Regressor(grid, E)
    v, w = _quadrature_weights(grid)
    half = N // 2
    D = reg.states.reshape(E.size, N, N)
    ee = grid.effective_fields

    def unpack(x: np.ndarray) -> Tuple[float, np.ndarray, np.ndarray]:
        nu2h = x[1 + N:]
        return float(x[0]), x[1:1 + N], np.concatenate([nu2h, nu2h[::-1]])

    def fun(x: np.ndarray) -> np.ndarray:
        inv_eta, nu1, nu2 = unpack(x)
        W = np.outer(v * nu1, w * nu2).ravel()
        return reg.predict(W, 1.0 / inv_eta) - P

    def d_nu1(inv_eta: float, b: np.ndarray) -> np.ndarray:
        # dP/dnu1_i = v_i sum_j b_j a_ij,k  (P is linear in nu_1 for fixed nu_2)
        return v[None, :] * (inv_eta * (E[:, None] * b.sum() + b @ ee) +
                             P_R * np.einsum('kij,j->ki', D, b))

    def d_nu2_half(inv_eta: float, a: np.ndarray) -> np.ndarray:
        # dP/dnu2_j = w_j sum_i a_i a_ij,k, folded for the symmetric nu_2 (2.19)
        j2 = w[None, :] * (inv_eta * (E[:, None] + ee[None, :]) * a.sum() +
                           P_R * np.einsum('kij,i->kj', D, a))
        return j2[:, :half] + j2[:, ::-1][:, :half]

    def jac(x: np.ndarray) -> np.ndarray:
        inv_eta, nu1, nu2 = unpack(x)
        a, b = v * nu1, w * nu2                      # W_ij = a_i b_j
        d_inv_eta = E * (a.sum() * b.sum()) + a.sum() * (b @ ee)
        return np.column_stack([d_inv_eta, d_nu1(inv_eta, b), d_nu2_half(inv_eta, a)])

    # Start from the lognormal/normal shapes of the thesis's fit, improved by a few
    # sweeps of alternating nonnegative least squares (P is linear in nu_1 for fixed
    # nu_2 and the other way round): the trust-region solver then needs far fewer
    # iterations, each of which costs an SVD of the Jacobian (profiled: 60%).
    inv_eta = 1.0 / eta
    nu1 = np.exp(-(np.log(grid.coercive_fields / 7.5e5) / 0.5) ** 2) * 1.4e-12
    nu2h = np.exp(-ee ** 2 / 3.0e10)[:half]
    for _ in range(warm_sweeps):
        nu2 = np.concatenate([nu2h, nu2h[::-1]])
        nu1 = nnls(d_nu1(inv_eta, w * nu2), P, maxiter=50 * N)[0]
        nu2h = nnls(d_nu2_half(inv_eta, v * nu1), P, maxiter=50 * N)[0]
        W = np.outer(v * nu1, w * np.concatenate([nu2h, nu2h[::-1]])).ravel()
        lin = E * W.sum() + W @ reg.ee
        inv_eta = max(float(lin @ (P - P_R * (reg.states @ W)) / (lin @ lin)), 1e-12 / eta)
    x0 = np.concatenate([[inv_eta], nu1, nu2h])
    scale = np.concatenate([[1.0 / eta], np.full(N, 1.4e-12), np.ones(half)])
    sol = least_squares(fun, x0, jac=jac, bounds=(0.0, np.inf), method='trf',
                        x_scale=scale, max_nfev=max_evaluations, tr_solver=TR_SOLVER)
    inv_eta, nu1, nu2 = unpack(sol.x)
    if not inv_eta > 0.0:
        raise IdentificationError('the fit drove 1/eta to 0: the data do not determine the '
                                  'reversible slope; give data with a wider field range')
    top = float(nu2.max()) or 1.0
    nu1, nu2 = nu1 * top, nu2 / top
    model = HysteresisModel.general(eta=1.0 / inv_eta, nu_1=nu1, nu_2=nu2, P_R=P_R, N_i=N,
                                    N_j=N, Ec_max=Ec_max, Ee_max=Ee_max)
    return FitResult(model, float(np.sqrt(np.mean(sol.fun ** 2))), bool(sol.success),
                     str(sol.message), int(sol.nfev),
                     {'eta': 1.0 / inv_eta, 'nu_1': nu1, 'nu_2': nu2})


def _gcv_alpha(A: np.ndarray, P: np.ndarray) -> float:
    """Return the GCV-optimal Tikhonov ``alpha`` of ``min ||A x - P||^2 + alpha ||x||^2``."""
    from scipy.optimize import minimize_scalar
    U, s, _ = np.linalg.svd(A, full_matrices=False)
    beta = U.T @ P
    rest = float(P @ P - beta @ beta)
    m = A.shape[0]

    def gcv(log_alpha: float) -> float:
        alpha = np.exp(log_alpha)
        f = alpha / (s ** 2 + alpha)                 # 1 - filter factors
        return float(m * (np.sum((f * beta) ** 2) + rest) / (np.sum(f) + m - s.size) ** 2)

    lo, hi = np.log(max(s[-1] ** 2, s[0] ** 2 * 1e-16)), np.log(s[0] ** 2)
    return float(np.exp(minimize_scalar(gcv, bounds=(lo, hi), method='bounded').x))


def fit_joint(field: npt.ArrayLike, polarization: npt.ArrayLike, *, N: int = 24,
              Ec_max: float = 4.0e6, Ee_max: float = 6.0e5, P_R: float = 1.0,
              regularize: bool = False, alpha: Optional[float] = None,
              eta_bounds: Tuple[float, float] = (1.0e6, 1.0e8)) -> FitResult:
    """Fit a joint density ``nu >= 0`` (3.24), optionally Tikhonov-regularized (3.31).

    With ``regularize`` and no ``alpha``, ``alpha`` is chosen by GCV on the
    unconstrained ridge problem at the final ``eta`` (reported in
    ``parameters['alpha']``).  The dense state matrix limits the size:
    samples x N^2 must stay below :data:`JOINT_MAX_ELEMENTS`.
    """
    from scipy.optimize import minimize_scalar, nnls
    E, P = check_data(field, polarization)
    if E.size * N * N > JOINT_MAX_ELEMENTS:
        raise IdentificationError(
            f'{E.size} samples x {N * N} kernels exceed the dense joint fit ({E.size * N * N:,} '
            f'> {JOINT_MAX_ELEMENTS:,} matrix entries); decimate the data or use a smaller N')
    if alpha is not None and not (np.isfinite(alpha) and alpha >= 0.0):
        raise IdentificationError(f'alpha must be a finite number >= 0, got {alpha!r}')
    grid = _grid(N, N, Ec_max, Ee_max, P_R)
    reg = _Regressor(grid, E)
    scale = reg.quad * 1.0e-12                       # nu in units of 1e-12 (V/m)^-2

    def solve(eta: float, a: float) -> Tuple[np.ndarray, float]:
        A = reg.columns(eta) * scale[None, :]
        if a > 0.0:
            A = np.vstack([A, np.sqrt(a) * np.eye(A.shape[1])])
            rhs = np.concatenate([P, np.zeros(A.shape[1])])
        else:
            rhs = P
        x, _ = nnls(A, rhs, maxiter=50 * A.shape[1])
        return x, float(np.sqrt(np.mean((A[:E.size] @ x - P) ** 2)))

    a_used = 0.0
    if regularize and alpha is None:
        eta0 = float(np.sqrt(eta_bounds[0] * eta_bounds[1]))
        a_used = _gcv_alpha(reg.columns(eta0) * scale[None, :], P)
    elif alpha is not None:
        a_used = float(alpha)
    search = minimize_scalar(lambda le: solve(float(np.exp(le)), a_used)[1],
                             bounds=tuple(np.log(eta_bounds)), method='bounded',
                             options={'xatol': 1e-3})
    eta = float(np.exp(search.x))
    if regularize and alpha is None:
        a_used = _gcv_alpha(reg.columns(eta) * scale[None, :], P)
    x, res = solve(eta, a_used)
    nu = x * 1.0e-12
    model = HysteresisModel.joint(eta=eta, nu=nu, P_R=P_R, N_i=N, N_j=N, Ec_max=Ec_max,
                                  Ee_max=Ee_max)
    at_bound = min(abs(search.x - np.log(eta_bounds[0])), abs(search.x - np.log(eta_bounds[1])))
    converged = bool(search.success) and at_bound > 1e-2
    message = 'eta search converged' if converged else \
        f'eta ended at a search bound {eta_bounds} (widen eta_bounds)'
    return FitResult(model, res, converged, message, int(search.nfev),
                     {'eta': eta, 'nu': nu, 'alpha': a_used})
