"""Identification of the thermally activated (rate-dependent) model from data.

The model is (2.8)-(2.14) of the thesis with general densities (2.18)-(2.20)
and the quadrature (3.5)-(3.6), in the form of docs/model.md section 3 and
:mod:`afm_stage_sim.hysteresis.thermal`::

    P_k = sum_ij W_ij a_ij,k(eta, beta, tau),   W_ij = v_i nu_1(Ec_i) w_j nu_2(Ee_j)

where ``a_ij,k = x_+ <P_+> + (1 - x_+) <P_->`` is kernel ``ij``'s output (2.14)
after step ``k``.  As for the relay model (:mod:`afm_stage_sim.identification.estimators`), the
kernel outputs of a field history do not depend on the densities -- but now on
``eta``, ``beta`` (the thermal well width, C/m^2) and ``tau`` (the relaxation
time of (2.10), s), and they are real numbers rather than two states, so there
is no exact compression.  The fit is the least-squares problem (3.15) by
variable projection (Golub and Pereyra): an outer
:func:`scipy.optimize.least_squares` (trust region reflective, bounded) over
``log(eta beta)`` (the thermal field width, V/m), ``log tau`` and optionally
``log eta``; for each, the densities ``nu_1 >= 0`` and symmetric ``nu_2 >= 0``
by an inner bounded least squares, warm-started from the last, with its exact
Jacobian ``dP/dnu_1,i = v_i sum_j w_j nu_2,j a_ij`` from one run recording the
kernel outputs (:meth:`afm_stage_sim.hysteresis.thermal.ThermalHysteresis.kernel_outputs`);
it runs on those outputs compressed exactly by one QR (:func:`compress`).
The outer Jacobian is Kaufman's: forward differences of the prediction at fixed
densities (one weighted forward run per parameter), projected off the span of
the free density columns.

The data must be sampled at the rate the stage ran (the ODE (2.11) steps with
the sample period); a ``use`` mask selects the samples that enter the
objective (thinning), the whole history runs.  Records at several rates fit
one model -- the point of a rate-dependent model.  The start is a
rate-independent general fit to the same samples
(:func:`afm_stage_sim.identification.estimators.fit_general`) with the given ``beta`` and
``tau``.
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np
import numpy.typing as npt

from afm_stage_sim.errors import InputDataError
from afm_stage_sim.hysteresis.model import HysteresisModel, ThermalParameters
from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
from afm_stage_sim.identification.estimators import (FitResult, IdentificationError, Progress,
                                                     _quadrature_weights, _samples_used,
                                                     check_data, fit_general)

__all__ = ['fit_thermal', 'compress', 'THERMAL_BOUNDS', 'COMPRESS_MAX_N']

#: Search bounds of the nonlinear parameters: eta (V m/C), beta (C/m^2), tau (s).
THERMAL_BOUNDS = {'eta': (1.0e5, 1.0e10), 'beta': (1.0e-5, 0.2), 'tau': (1.0e-7, 10.0)}

#: Largest ``N`` whose inner fits run on compressed data (:func:`compress`): its QR costs
#: 0.35-0.6 of the uncompressed inner fit's SVDs at N = 16-32, 1.3 at N = 48 (measured).
COMPRESS_MAX_N = 40

#: Forward-difference step of the three log parameters (rounding ~1e-16, tables 2e-7 beta).
LOG_STEP = 1.0e-4


def compress(rows: np.ndarray, target: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return ``(R, r)`` with ``||R x - r|| = ||rows x - target||`` for every ``x``.

    The triangular factor of ``[rows, target]`` (one QR; Golub and Van Loan's
    least-squares compression): at most ``n + 1`` rows for ``n`` columns, so a
    solver's SVDs of the inner density fit shrink from the samples (22,000 in
    the Chapter 7 runs) to ``N^2 + 1``.  Rows are returned as they are when
    there are not more of them.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> A, b, x = rng.random((500, 6)), rng.random(500), rng.random(6)
    >>> R, r = compress(A, b)
    >>> R.shape, bool(np.isclose(np.linalg.norm(R @ x - r), np.linalg.norm(A @ x - b)))
    ((7, 6), True)
    """
    from scipy.linalg import qr
    if rows.shape[0] <= rows.shape[1] + 1:
        return rows, target
    R = qr(np.column_stack([rows, target]), mode='r', overwrite_a=True)[0]
    R = R[:R.shape[1]]                               # mode 'r' pads with zero rows
    return np.ascontiguousarray(R[:, :-1]), R[:, -1].copy()


def _time_steps(dt: npt.ArrayLike, size: int) -> np.ndarray:
    steps = np.asarray(dt, dtype=float)
    if steps.ndim == 0:
        steps = np.full(size, float(steps))
    if steps.shape != (size,) or not np.all(np.isfinite(steps)) or np.any(steps <= 0.0):
        raise InputDataError(f'dt must be one sample period > 0 s or {size} of them, got '
                             f'shape {steps.shape}')
    return steps


def fit_thermal(field: npt.ArrayLike, polarization: npt.ArrayLike, dt: npt.ArrayLike, *,
                N: int = 32, Ec_max: float = 4.0e6, Ee_max: float = 6.0e5, P_R: float = 1.0,
                beta: float = 5.0e-3, tau: float = 1.0e-3, eps: float = 0.1,
                tau_starts: Sequence[float] = (1.0, 3.0),
                free_eta: bool = False, use: Optional[npt.ArrayLike] = None,
                max_evaluations: int = 40, compressed: Optional[bool] = None,
                progress: Optional[Progress] = None) -> FitResult:
    """Fit general densities, ``eta``, ``beta`` and ``tau`` of the thermal model (3.15).

    Parameters
    ----------
    field, polarization : array_like
        ``E_k`` (V/m) applied over step ``k`` and the polarization ``P_k``
        (C/m^2) at its end, at the sampling rate of the experiment.
    dt : float or array_like
        The sample period(s) (s): one value, or one per sample for records at
        several rates joined end to end.
    N : int
        Quadrature points per axis (``N_i = N_j = N``).
    Ec_max, Ee_max : float
        Coercive- and effective-field ranges of the grid (V/m).
    P_R : float
        Remanence ``P_R`` of (2.1) (C/m^2), held.
    beta, tau : float
        Start values (C/m^2, s).
    free_eta : bool
        Fit ``eta`` too.  By default it is held at the rate-independent start's
        value: the data determine the thermal field width ``eta beta`` (V/m)
        and ``tau`` well, ``eta`` apart hardly (measured on the Chapter 7 runs:
        free, it ended at 1.0e7, 3.7e7 and its 1e10 bound for N = 24, 32, 16,
        with equally good fits).
    tau_starts : sequence of float
        The search starts at ``tau`` times each of these; the lowest residual wins
        (the residual is flat along ``tau``: one start can stop in the valley far
        from another's end, measured).
    eps : float
        The switching window of (2.9) in units of ``beta``, held.
    use : array_like of bool, optional
        The samples that enter the objective; the whole history runs.
    max_evaluations : int
        Outer evaluations (each an inner density fit) before giving up.
    compressed : bool, optional
        Run the inner fits on the data compressed by :func:`compress` (the same
        fit, faster while ``N <= COMPRESS_MAX_N``); default: exactly then.
    progress : callable, optional
        ``progress(done, total, what)`` after each outer evaluation.

    Returns
    -------
    FitResult
        A general-density model with ``thermal`` parameters; ``parameters``
        holds ``eta, beta, tau`` and ``start_residual`` (the rate-independent
        start's residual (4.1) on the same samples).

    Examples
    --------
    >>> import numpy as np
    >>> from afm_stage_sim.hysteresis.model import HysteresisModel, ThermalParameters
    >>> truth = HysteresisModel.lognormal_normal(
    ...     eta=1.03e7, Ec_bar=7.58e5, c=0.239, b=2.98e10, C=1.42e-12, N_i=12, N_j=12,
    ...     thermal=ThermalParameters(beta=0.01, tau=2e-3))
    >>> t = np.arange(6000) * 1e-3
    >>> E = 3e6 * np.sin(2 * np.pi * 0.5 * t) * np.exp(-t / 8)
    >>> P = ThermalHysteresis(truth).run(E, 1e-3)
    >>> fit = fit_thermal(E, P, 1e-3, N=12, beta=0.02, tau=5e-3)
    >>> bool(fit.residual < 1e-3)
    True
    """
    E, P = check_data(field, polarization)
    steps = _time_steps(dt, E.size)
    mask = _samples_used(use, E.size)
    _check_starts(tau_starts, beta, tau, compressed)
    use_compression = N <= COMPRESS_MAX_N if compressed is None else compressed
    say = progress or (lambda done, total, what: None)
    say(0, max_evaluations * len(tau_starts), f'thermal N={N}: rate-independent start')
    start = fit_general(E, P, N=N, Ec_max=Ec_max, Ee_max=Ee_max, P_R=P_R, use=mask)
    problem = _ThermalProblem(E, P, steps, mask, start, N=N, Ec_max=Ec_max, Ee_max=Ee_max,
                              P_R=P_R, eps=eps, beta=beta, tau=tau, free_eta=free_eta,
                              compressed=use_compression, say=say,
                              total=max_evaluations * len(tau_starts))
    sol = problem.search(tau_starts, max_evaluations)
    return problem.result(sol, start)


def _check_starts(tau_starts: Sequence[float], beta: float, tau: float,
                  compressed: Optional[bool]) -> None:
    """Refuse start values and options :func:`fit_thermal` cannot use, naming them."""
    if not tau_starts or any(not (isinstance(f, (int, float)) and f > 0) for f in tau_starts):
        raise IdentificationError(f'tau_starts must be positive factors, got {tau_starts!r}')
    for name, value in (('beta', beta), ('tau', tau)):
        lo, hi = THERMAL_BOUNDS[name]
        if not lo < value < hi:
            raise IdentificationError(f'start {name} = {value!r} lies outside ({lo}, {hi})')
    if compressed is not None and not isinstance(compressed, bool):
        raise IdentificationError(f'compressed must be True, False or None, got {compressed!r}')


class _ThermalProblem:
    """:func:`fit_thermal`'s separable least squares: densities inside, ``theta`` outside.

    ``theta`` is ``log(eta beta, tau)`` (with ``log eta`` first when ``free_eta``);
    each outer evaluation fits the densities for it (:meth:`inner`), and the outer
    Jacobian is Kaufman's variable projection (:meth:`jac`).
    """

    def __init__(self, E: np.ndarray, P: np.ndarray, steps: np.ndarray,
                 mask: Optional[np.ndarray], start: FitResult, *, N: int, Ec_max: float,
                 Ee_max: float, P_R: float, eps: float, beta: float, tau: float,
                 free_eta: bool, compressed: bool, say: Progress, total: int) -> None:
        self.E, self.steps = E, steps
        self.keep = np.arange(E.size) if mask is None else np.flatnonzero(mask)
        self.target = P[self.keep]
        self.N, self.half = N, N // 2
        self.Ec_max, self.Ee_max, self.P_R, self.eps = Ec_max, Ee_max, P_R, eps
        self.compressed, self.say, self.total = compressed, say, total
        self.v, self.w = _quadrature_weights(start.model)
        self.scale_d = np.concatenate([
            np.full(N, max(float(np.max(start.parameters['nu_1'])), 1e-300)),
            np.ones(self.half)])
        self.d = np.concatenate([start.parameters['nu_1'],
                                 np.asarray(start.parameters['nu_2'])[:self.half]])
        self.calls = 0
        self.memo: dict = {}
        self.full0 = np.log([start.parameters['eta'], start.parameters['eta'] * beta, tau])
        self.outer = slice(0, 3) if free_eta else slice(1, 3)
        eta_lo, eta_hi = THERMAL_BOUNDS['eta']
        self.lower = np.log([eta_lo, eta_lo * THERMAL_BOUNDS['beta'][0],
                             THERMAL_BOUNDS['tau'][0]])
        self.upper = np.log([eta_hi, eta_hi * THERMAL_BOUNDS['beta'][1],
                             THERMAL_BOUNDS['tau'][1]])

    # -- the model of a parameter vector -------------------------------------------------
    def unpack(self, x: np.ndarray) -> Tuple[float, float, float, np.ndarray, np.ndarray]:
        """Return ``eta, beta, tau, nu_1, nu_2`` of ``x = [log theta (3), densities]``."""
        # x[:3] = log(eta, eta beta, tau): the data fix the thermal field width
        # eta beta (V/m) far better than eta and beta apart (measured).
        N = self.N
        eta_, width, tau_ = np.exp(x[:3])
        beta_ = width / eta_
        nu2h = x[3 + N:]
        return float(eta_), float(beta_), float(tau_), x[3:3 + N], \
            np.concatenate([nu2h, nu2h[::-1]])

    def model_of(self, x: np.ndarray) -> HysteresisModel:
        """Return the thermal general-density model of ``x``."""
        eta_, beta_, tau_, nu1, nu2 = self.unpack(x)
        return HysteresisModel.general(
            eta=eta_, nu_1=nu1, nu_2=nu2, P_R=self.P_R, N_i=self.N, N_j=self.N,
            Ec_max=self.Ec_max, Ee_max=self.Ee_max,
            thermal=ThermalParameters(beta=beta_, tau=tau_, eps=self.eps))

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Return the model's polarization on the samples used."""
        return ThermalHysteresis(self.model_of(x)).run(self.E, self.steps)[self.keep]

    def rows_of(self, log_theta: np.ndarray) -> np.ndarray:
        """Return the kernel outputs of ``log_theta`` (the densities do not enter)."""
        unit = self.model_of(np.concatenate([log_theta, np.ones(self.N), np.ones(self.half)]))
        return ThermalHysteresis(unit).kernel_outputs(self.E, self.steps, self.keep)

    def both_ways(self, flat: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return the rows as (sample, i, j) and (sample, j, i)."""
        # Each contraction in density_jacobian is then one matrix-vector product,
        # faster than einsum over the (sample, i, j) array (docs/benchmarks.md).
        rows = flat.reshape(-1, self.N, self.N)
        return rows, np.ascontiguousarray(rows.transpose(0, 2, 1))

    def density_jacobian(self, rows: Tuple[np.ndarray, Optional[np.ndarray]],
                         nu1: np.ndarray, nu2: np.ndarray) -> np.ndarray:
        """Return the Jacobian of the prediction in the free densities."""
        N, half, v, w = self.N, self.half, self.v, self.w
        by_i, by_j = rows
        d_nu1 = v[None, :] * (by_i.reshape(-1, N) @ (w * nu2)).reshape(-1, N)
        if by_j is None:                             # once per inner fit: no (j, i) copy
            j2 = w[None, :] * ((v * nu1) @ by_i)
        else:
            j2 = w[None, :] * (by_j.reshape(-1, N) @ (v * nu1)).reshape(-1, N)
        return np.column_stack([d_nu1, j2[:, :half] + j2[:, ::-1][:, :half]])

    # -- inner and outer fits -------------------------------------------------------------
    def inner(self, log_theta: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fit the densities for fixed ``(eta, beta, tau)``: bounded, warm-started."""
        from scipy.optimize import least_squares
        N, v, w, target = self.N, self.v, self.w, self.target
        flat = self.rows_of(log_theta)
        small_rows, small_target = compress(flat, target) if self.compressed else \
            (flat, target)
        small = self.both_ways(small_rows)

        def split(d: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
            return d[:N], np.concatenate([d[N:], d[N:][::-1]])

        def fun_d(d: np.ndarray) -> np.ndarray:
            nu1, nu2 = split(d)
            return small_rows @ np.outer(v * nu1, w * nu2).ravel() - small_target

        sol_d = least_squares(fun_d, self.d,
                              jac=lambda d: self.density_jacobian(small, *split(d)),
                              bounds=(0.0, np.inf), method='trf', x_scale=self.scale_d,
                              max_nfev=20, tr_solver='exact')
        self.d = sol_d.x
        nu1, nu2 = split(sol_d.x)
        residual = flat @ np.outer(v * nu1, w * nu2).ravel() - target
        return residual, self.density_jacobian((flat.reshape(-1, N, N), None), nu1, nu2), \
            sol_d.x

    def full(self, theta: np.ndarray) -> np.ndarray:
        """Return all three log parameters, the held ones from the start."""
        out = self.full0.copy()
        out[self.outer] = theta
        return out

    def fun(self, theta: np.ndarray) -> np.ndarray:
        """Return the residual at ``theta`` (the inner fit's), remembering its Jacobian."""
        self.calls += 1
        self.say(self.calls, self.total, f'thermal N={self.N}')
        r, J_d, d = self.inner(self.full(theta))
        self.memo.update(key=tuple(theta), r=r, J_d=J_d, d=d)
        return r

    def jac(self, theta: np.ndarray) -> np.ndarray:
        """Return Kaufman's variable-projection Jacobian at ``theta``."""
        # The derivative of the prediction at fixed densities, projected off the span
        # of the density columns (the inner optimum absorbs that part).  Free densities
        # only: bounds hold the rest.
        if self.memo.get('key') != tuple(theta):
            self.fun(theta)
        r, J_d, d = self.memo['r'], self.memo['J_d'], self.memo['d']
        x = np.concatenate([self.full(theta), d])
        base = r + self.target
        cols = []
        for q in range(3)[self.outer]:
            shifted = x.copy()
            shifted[q] += LOG_STEP
            cols.append((self.predict(shifted) - base) / LOG_STEP)
        J = np.column_stack(cols)
        free = J_d[:, d > 0.0]
        if free.shape[1]:
            Q, _ = np.linalg.qr(free)
            J = J - Q @ (Q.T @ J)
        return J

    def search(self, tau_starts: Sequence[float], max_evaluations: int):
        """Run the outer fit from each ``tau`` start; return the lowest residual's solution.

        Its ``x`` is the whole parameter vector, densities included.
        """
        from scipy.optimize import least_squares
        lower, upper, outer = self.lower, self.upper, self.outer
        # The residual has a flat valley along tau (measured on the Chapter 7 runs: R
        # 1.08e-3 C/m^2 for tau from 0.04 to 1.1 ms, 1.2e-3 where a start at tau ended):
        # the search runs from each start and the lowest residual wins.
        d0 = self.d.copy()
        best = None
        for factor in tau_starts:
            self.d = d0.copy()
            start_full = self.full0.copy()
            start_full[2] += np.log(factor)
            theta0 = np.clip(start_full, lower + 1e-9, upper - 1e-9)[outer]
            # Tolerances 1e-6: the log parameters to 1e-6 relative, the cost to 1e-6 of itself.
            sol = least_squares(self.fun, theta0, jac=self.jac,
                                bounds=(lower[outer], upper[outer]), method='trf',
                                max_nfev=max_evaluations, x_scale=np.ones(theta0.size),
                                ftol=1e-6, xtol=1e-6)
            if self.memo.get('key') != tuple(sol.x):
                self.fun(sol.x)
            cost = float(np.sum(self.memo['r'] ** 2))
            if best is None or cost < best[0]:
                best = (cost, sol, np.concatenate([self.full(sol.x), self.memo['d']]))
        assert best is not None
        _, sol, x_best = best
        sol.x = x_best
        return sol

    def result(self, sol, start: FitResult) -> FitResult:
        """Return the fit of ``sol`` (a :meth:`search` solution), its residual and verdict."""
        model = self.model_of(sol.x)
        eta_, beta_, tau_, nu1, nu2 = self.unpack(sol.x)
        pred = ThermalHysteresis(model).run(self.E, self.steps)[self.keep]
        R = float(np.sqrt(np.mean((pred - self.target) ** 2)))
        at_bound = [n for q, n in list(enumerate(('eta', 'beta', 'tau')))[self.outer]
                    if min(sol.x[q] - self.lower[q], self.upper[q] - sol.x[q]) < 1e-6]
        message = str(sol.message)
        if at_bound:
            message += (f'; {", ".join(at_bound)} at the search bound: the data do not '
                        'determine it')
        return FitResult(model, R, bool(sol.success) and not at_bound, message, int(sol.nfev),
                         {'eta': eta_, 'beta': beta_, 'tau': tau_, 'nu_1': nu1, 'nu_2': nu2,
                          'start_residual': start.residual})
