"""Thermally activated (rate-dependent) HEM kernels, thesis (2.8)-(2.14).

Implements docs/model.md section 3.  With the piecewise quadratic energy (2.1)
each well of ``exp(-G V / k T)`` is a Gaussian in ``P`` of width
``beta = sqrt(2 k T / (eta V))``: the positive well centred at
``P_R + E_loc/eta`` and cut at ``P_I = P_R - Ec/eta``, the negative at
``-P_R + E_loc/eta`` cut at ``-P_I`` (the inflection-point simplification the
thesis cites below (2.14)).  With ``mu_+ = (E_loc + Ec)/(eta beta)`` and
``mu_- = (E_loc - Ec)/(eta beta)``:

* expected polarizations (2.13), truncated Gaussian means:
  ``<P_+> = P_R + E_loc/eta + beta g(mu_+)``,
  ``<P_-> = -P_R + E_loc/eta - beta g(-mu_-)``,
  ``g(mu) = exp(-mu^2) / (sqrt(pi) erfc(-mu)) = 1 / (sqrt(pi) erfcx(-mu))``;
* switching rates (2.9)-(2.10):
  ``p_+- = r(mu_+)/tau``, ``p_-+ = r(-mu_-)/tau`` with
  ``r(mu) = 1 - erfc(-mu + eps)/erfc(-mu - eps)`` for ``mu >= 0`` and
  ``r = 1`` past the coercive field;
* orientation fractions (2.11) by backward Euler (unconditionally stable):
  ``x_+ <- (x_+ + dt p_-+) / (1 + dt (p_-+ + p_+-))``, set to 1 (to 0) once
  within :data:`X_SNAP` of it while it moves only towards it -- the floating-point
  recursion stalls just short of the bound, and only an exact bound freezes;
* kernel output (2.14) ``x_+ <P_+> + (1 - x_+) <P_->``, summed with the
  kernel weights as in (3.1).

``g`` and ``r`` are tabulated once on a fine uniform ``mu`` grid (the
precomputation of Braun and Smith, SPIE 2005) from ``scipy.special.erfcx`` and
``erfc`` -- never a ratio of underflowed numbers -- with the asymptotic series
of ``erfcx`` beyond the table and an exact zero past ``|mu| = 6``, where the
rate fraction is 0 in double precision and the mean shift below 1e-16 beta.
Only kernels that can change are visited each step (the sparse loop of
:func:`afm_stage_sim.hysteresis._kernels.thermal_forward_sparse`): a kernel whose barriers
are both high, or that is fully switched with the barrier behind it high, is
frozen into three running sums until the field crosses its wake-up field.
As ``beta -> 0`` and ``tau -> 0`` the kernels become the relays of
:mod:`afm_stage_sim.hysteresis.hem`.

Inverse (beyond the thesis, whose Algorithms 5-7 invert the relay model): for
one backward-Euler step of ``dt`` from a given state, ``P`` is strictly
increasing in ``E``, so each target polarization has at most one field;
:meth:`ThermalHysteresis.inverse` finds it by secant steps from a first guess
(the last step's slope and creep), kept inside a bracket once one is found, on
trial steps that leave the state untouched
(:func:`afm_stage_sim.hysteresis._kernels.thermal_inverse_sparse`), then takes the step.
The guess only shortens the search: :meth:`ThermalHysteresis.set_state` starts it
over, and the answer is the same to the inverse's tolerance either way.
``P`` is continuous but where a kernel's switching rate jumps from
``r(0)/tau`` to ``1/tau`` at its coercive field (2.9): a step jumps there by
at most ``2 P_R W_ij min(1, dt/tau)``, and a target inside that jump gets the
nearer side with status ``SWITCHING_FIELD``, as in the relay inverse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple, Optional, Tuple

import numpy as np
import numpy.typing as npt
from scipy import special

from afm_stage_sim._validation import as_float_array
from afm_stage_sim.errors import ModelError, OutOfRangeError, StateError
from afm_stage_sim.hysteresis import _kernels, _records
from afm_stage_sim.hysteresis.hem import FieldLimited, InverseResult, InverseStatus
from afm_stage_sim.hysteresis.model import HysteresisModel

__all__ = ['well_mean_correction', 'rate_fraction', 'ThermalState', 'ThermalHysteresis',
           'ThermalKernelView', 'forward_kernel', 'inverse_kernel', 'forward_reference']

#: |mu| beyond which a barrier counts as high: there r(mu) is exactly 0 in double
#: precision and g(mu) < 1e-16 (checked in the tests).
MU_QUIET = 6.0
#: Lower end of the g table; below it the asymptotic series of erfcx is used.
MU_TABLE_MIN = -30.0
#: Table spacing in mu; linear-interpolation error < 2e-7 beta.
MU_STEP = 1e-3
#: A fraction ``x_+`` within this of 1 (of 0) that moves only towards it
#: (``p_-+ > 0`` and ``p_+- = 0``, or the reverse) is set to 1 (to 0).  Backward
#: Euler in floating point stalls short of the bound, at ``1 - x_+`` of about
#: ``1e-16 tau / dt`` (1.7e-15 at ``dt = tau/10``), so without it a switched kernel
#: never freezes.  It moves a kernel's output by at most ``X_SNAP |<P_+> - <P_->|``,
#: i.e. ``P`` by about 1e-12 of its range.
X_SNAP = 1e-12


def well_mean_correction(mu: npt.ArrayLike) -> np.ndarray:
    """``g(mu) = 1 / (sqrt(pi) erfcx(-mu))``: truncated-Gaussian mean shift / beta."""
    with np.errstate(over='ignore'):  # erfcx(-mu) -> inf for large mu: g -> 0, as it should
        return 1.0 / (np.sqrt(np.pi) * special.erfcx(-np.asarray(mu, dtype=float)))


def rate_fraction(mu: npt.ArrayLike, eps: float) -> np.ndarray:
    """``r(mu)`` of (2.9) at the cut: ``1 - erfc(-mu+eps)/erfc(-mu-eps)``, 1 for mu < 0."""
    mu = np.asarray(mu, dtype=float)
    # For mu >= 0 both erfc arguments are <= eps, so neither underflows.
    safe = np.maximum(mu, 0.0)
    r = 1.0 - special.erfc(-safe + eps) / special.erfc(-safe - eps)
    return np.where(mu < 0.0, 1.0, r)


@lru_cache(maxsize=8)
def _tables(eps: float):
    g_mu = np.arange(MU_TABLE_MIN, MU_QUIET + MU_STEP, MU_STEP)
    g_tab = well_mean_correction(g_mu) - np.maximum(-g_mu, 0.0)
    r_mu = np.arange(0.0, MU_QUIET + MU_STEP, MU_STEP)
    r_tab = rate_fraction(r_mu, eps)
    return (g_tab, np.array([MU_TABLE_MIN, 1.0 / MU_STEP]),
            r_tab, np.array([0.0, 1.0 / MU_STEP]))


@dataclass(frozen=True)
class ThermalState:
    """Saved state of thermally activated kernels.

    Attributes
    ----------
    positive_fraction : ndarray, shape (N_i, N_j)
        ``x_+`` of (2.11) per kernel, in [0, 1].
    field : float
        The last applied field (V/m).
    """

    positive_fraction: np.ndarray
    field: float
    frozen_sums: Optional[Tuple[float, float, float]] = None
    active: Optional[np.ndarray] = None

    def to_dict(self) -> dict:
        """Return the JSON-serializable form (exact)."""
        arrays = {'positive_fraction': np.asarray(self.positive_fraction, dtype='<f8')}
        floats = {'field': self.field}
        if self.frozen_sums is not None and self.active is not None:
            arrays['active'] = np.asarray(self.active, dtype='<i8')
            floats.update(zip(('sum_w', 'sum_w_ee', 'sum_w_x'), self.frozen_sums))
        return _records.encode('thermal', 1, arrays, floats)

    @classmethod
    def from_dict(cls, data: dict) -> 'ThermalState':
        """Inverse of :meth:`to_dict`; raises :class:`StateError` on a bad record."""
        if 'active' not in data:
            return _records.decode(data, 'thermal', 1, {'positive_fraction': '<f8'},
                                   ('field',), cls)

        def build(positive_fraction, active, field, sum_w, sum_w_ee, sum_w_x):
            return cls(positive_fraction, field, (sum_w, sum_w_ee, sum_w_x), active)
        return _records.decode(data, 'thermal', 1, {'positive_fraction': '<f8',
                                                    'active': '<i8'},
                               ('field', 'sum_w', 'sum_w_ee', 'sum_w_x'), build)


#: The compiled forward and inverse of the packed state (:class:`ThermalKernelView`), for
#: a compiled loop that steps a model inside its own kernel: ``forward_kernel(E, dt,
#: out, fb, ib, g_tab, r_tab, keep, rows)`` and ``inverse_kernel(P, dt, E, status,
#: trials, fb, ib, g_tab, r_tab, e_lo, e_hi, p_tol, e_tol)``.
forward_kernel = _kernels.thermal_forward_packed
inverse_kernel = _kernels.thermal_inverse_packed


class ThermalKernelView(NamedTuple):
    """The packed state of a :class:`ThermalHysteresis` and what its kernels take with it."""

    fb: np.ndarray          # float state (layout: _kernels._unpack)
    ib: np.ndarray          # integer state
    g_tab: np.ndarray       # well-mean correction table
    r_tab: np.ndarray       # switching-rate table
    e_lo: float             # inverse's field limits (V/m)
    e_hi: float
    p_tol: float            # inverse's tolerance on P (C/m^2)
    e_tol: float            # inverse's bracket width inside a rate jump (V/m)


class ThermalHysteresis(FieldLimited):
    """Streaming and batch forward model with thermal activation.

    Parameters
    ----------
    model : HysteresisModel
        Must carry ``thermal`` parameters.
    state : ThermalState, optional
        Default: the depoled orientation (3.4), ``x_+ = 1`` where ``Ee_j > 0``.
    field_limits : (float, float), optional
        ``(E_min, E_max)`` for the inverse (V/m); default ``+-(Ec_max + Ee_max)``
        of the grid.

    Examples
    --------
    >>> from afm_stage_sim.hysteresis.model import HysteresisModel, ThermalParameters
    >>> m = HysteresisModel.lognormal_normal(
    ...     eta=1.03e7, Ec_bar=7.58e5, c=0.239, b=2.98e10, C=1.42e-12, N_i=8, N_j=8,
    ...     thermal=ThermalParameters(beta=0.005, tau=1e-3))
    >>> th = ThermalHysteresis(m)
    >>> P = th.run([0.0, 1e6, 2e6], dt=1e-3)
    >>> back = ThermalHysteresis(m).inverse(P, dt=1e-3)
    >>> bool(abs(back.field[2] - 2e6) < 1.0)
    True
    """

    def __init__(self, model: HysteresisModel, state: Optional[ThermalState] = None, *,
                 field_limits: Optional[Tuple[float, float]] = None) -> None:
        if not isinstance(model, HysteresisModel):
            raise TypeError(f'model must be a HysteresisModel, got {type(model).__name__}')
        if model.thermal is None:
            raise ModelError('ThermalHysteresis needs a model with thermal parameters '
                             '(hysteresis.thermal.enabled: true); use RelayHysteresis otherwise')
        self.model = model
        th = model.thermal
        n_i, n_j = model.shape
        n = n_i * n_j
        # All state in two arrays, the attributes views into them (the layout is
        # _kernels._unpack's, used here too): one compiled call unboxes 9 arrays
        # instead of 22.
        self._fb = np.zeros(8 * n + _kernels.PACKED_FLOAT_EXTRA)
        self._ib = np.zeros(4 * n + _kernels.PACKED_INT_EXTRA, dtype=np.int64)
        (self._ec, self._ee, self._weight, self._x, self._up_k, self._dn_k, self._thr,
         self._agg, self._prm, g_meta, r_meta, self._perm, self._pos, self._active,
         self._ist, self._hint) = _kernels._unpack(self._fb, self._ib)
        # ist = [ia, jb, n_active]; agg = [sum w, sum w Ee, sum w (2x - 1), E]
        self._ec[:] = np.repeat(model.coercive_fields, n_j)
        self._ee[:] = np.tile(model.effective_fields, n_i)
        self._weight[:] = model.kernel_weights.ravel()
        self._prm[:] = [model.eta, model.P_R, th.beta, th.tau, MU_QUIET, X_SNAP]
        self._tables = _tables(float(th.eps))
        g_meta[:] = self._tables[1]
        r_meta[:] = self._tables[3]
        # Wake-up fields of the sparse kernel: a kernel's barriers are high
        # (|mu| > MU_QUIET) inside (dn_k, up_k); the margin covers rounding.
        reach = MU_QUIET * model.eta * th.beta
        margin = 1e-9 * reach + 1e-12 * (np.abs(self._ec) + np.abs(self._ee))
        self._up_k[:] = self._ec - self._ee - reach - margin
        self._dn_k[:] = -self._ec - self._ee + reach + margin
        pu = np.argsort(self._up_k, kind='stable')
        pd = np.argsort(self._dn_k, kind='stable')
        self._thr[:] = np.concatenate([self._up_k[pu], self._dn_k[pd]])
        self._perm[:] = np.concatenate([pu, pd])
        self._pos[:] = -1
        self._one_e = np.zeros(1)
        self._one_dt = np.zeros(1)
        self._one_out = np.zeros(1)
        self._one_status = np.zeros(1, dtype=np.int8)
        self._one_trials = np.zeros(1, dtype=np.int64)
        self._no_keep = np.empty(0, dtype=np.int64)
        self._no_rows = np.empty((0, 0))
        self.field_limits = self.default_limits(model) if field_limits is None else field_limits
        #: Trial steps of the last inverse call, per sample (for the benchmark).
        self.trials = np.zeros(0, dtype=np.int64)
        if state is None:
            self.reset()
        else:
            self.set_state(state)

    def reset(self) -> None:
        """Depoled state (3.4) at ``E = 0``."""
        x = ((self.model.depoled_state() + 1) // 2).astype(float)
        self.set_state(ThermalState(x, 0.0))

    @property
    def _field(self) -> float:
        return float(self._agg[3])

    def get_state(self) -> ThermalState:
        """Return a copy of the current state (with the sparse bookkeeping, for exact resume)."""
        return ThermalState(self._x.reshape(self.model.shape).copy(), self._field,
                            (float(self._agg[0]), float(self._agg[1]), float(self._agg[2])),
                            self._pos.reshape(self.model.shape).copy())

    def set_state(self, state: ThermalState) -> None:
        """Restore a saved state."""
        x = np.asarray(state.positive_fraction, dtype=float)
        if x.shape != self.model.shape:
            raise StateError(f'state has shape {x.shape}, the model needs {self.model.shape}')
        if not np.all((x >= 0.0) & (x <= 1.0)):
            raise StateError('positive_fraction entries must lie in [0, 1]')
        e = float(state.field)
        if not np.isfinite(e):
            raise StateError('state field must be finite')
        self._x[:] = x.ravel()
        n = self._x.size
        if state.active is not None and state.frozen_sums is not None:
            pos = np.asarray(state.active, dtype=np.int64).ravel()
            n_active = int(np.sum(pos >= 0))
            if pos.size != n or sorted(pos[pos >= 0].tolist()) != list(range(n_active)):
                raise StateError('state active positions are not a permutation prefix')
            self._pos[:] = pos
            self._active[:n_active] = np.argsort(np.where(pos >= 0, pos, n))[:n_active]
            self._agg[:3] = state.frozen_sums
        else:
            frozen = self._frozen_at(e, self._x)
            self._pos[:] = -1
            idx = np.flatnonzero(~frozen)
            n_active = idx.size
            self._active[:n_active] = idx
            self._pos[idx] = np.arange(n_active)
            w = self._weight[frozen]
            self._agg[0] = w.sum()
            self._agg[1] = (w * self._ee[frozen]).sum()
            self._agg[2] = (w * (2.0 * self._x[frozen] - 1.0)).sum()
        self._agg[3] = e
        # The inverse's first guess starts over from this state (_kernels' layout).
        self._hint[:3] = (math.nan, 0.0, 0.0)
        self._ist[0] = np.searchsorted(self._thr[:n], e, side='right')
        self._ist[1] = np.searchsorted(self._thr[n:], e, side='left')
        self._ist[2] = n_active

    def _frozen_at(self, e: float, x: np.ndarray) -> np.ndarray:
        above = e > self._dn_k
        below = e < self._up_k
        return (above & (below | (x == 1.0))) | (below & (x == 0.0))

    @property
    def polarization(self) -> float:
        """Return ``P`` (C/m^2) of the current state at the last field, (2.14) summed as (3.1).

        Evaluated directly (scipy, no tables) without advancing the state; for
        reporting, e.g. before the first step.
        """
        model, th = self.model, self.model.thermal
        assert th is not None
        eloc = self._field + self._ee
        mu_p = (eloc + self._ec) / (model.eta * th.beta)
        mu_n = (eloc - self._ec) / (model.eta * th.beta)
        p_pos = model.P_R + eloc / model.eta + th.beta * well_mean_correction(mu_p)
        p_neg = -model.P_R + eloc / model.eta - th.beta * well_mean_correction(-mu_n)
        return float(np.sum(self._weight * (self._x * p_pos + (1.0 - self._x) * p_neg)))

    @property
    def active_kernels(self) -> int:
        """Return how many kernels the last step had to evaluate (the rest were frozen)."""
        return int(self._ist[2])

    @property
    def field(self) -> float:
        """Return the last applied field, in V/m."""
        return self._field

    def _check_dt(self, dt: float) -> float:
        dt = float(dt)
        if not math.isfinite(dt) or dt <= 0.0:
            raise ModelError(f'time step dt must be a finite number > 0 s, got {dt!r}')
        return dt

    def step(self, field: float, dt: float) -> float:
        """Advance by ``dt`` (s) at field ``E`` (V/m); return ``P`` (C/m^2)."""
        e = float(field)
        if not math.isfinite(e):
            raise ModelError(f'field must be finite, got {field!r}')
        self._one_e[0] = e
        self._one_dt[0] = self._check_dt(dt)
        # The compiled call directly, not through _forward: a step is the hot path.
        _kernels.thermal_forward_packed(self._one_e, self._one_dt, self._one_out, self._fb,
                                        self._ib, self._tables[0], self._tables[2],
                                        self._no_keep, self._no_rows)
        return float(self._one_out[0])

    def _forward(self, E: np.ndarray, steps: np.ndarray, out: np.ndarray,
                 keep: Optional[np.ndarray] = None, rows: Optional[np.ndarray] = None) -> None:
        _kernels.thermal_forward_packed(E, steps, out, self._fb, self._ib, self._tables[0],
                                        self._tables[2], self._no_keep if keep is None else keep,
                                        self._no_rows if rows is None else rows)

    def _steps(self, dt, size: int) -> np.ndarray:
        if np.ndim(dt) == 0:
            return np.full(size, self._check_dt(dt))
        steps = as_float_array('dt', dt, size=size, error=ModelError)
        if np.any(steps <= 0):
            raise ModelError('every time step dt must be > 0 s')
        return steps

    def run(self, field: npt.ArrayLike, dt) -> np.ndarray:
        """Apply a field history (V/m) with a time step ``dt`` (s, scalar or per sample)."""
        E = as_float_array('field', field, error=ModelError)
        out = np.empty_like(E)
        self._forward(E, self._steps(dt, E.size), out)
        return out

    def kernel_outputs(self, field: npt.ArrayLike, dt, keep: npt.ArrayLike) -> np.ndarray:
        """Apply a field history; return each kernel's output (2.14) at samples ``keep``.

        Row ``q`` holds, for sample ``keep[q]``, the unweighted outputs
        ``x_+ <P_+> + (1 - x_+) <P_->`` of every kernel (flat, ``r = i N_j + j``),
        so ``rows @ kernel_weights.ravel()`` is the model's ``P`` there: for fixed
        ``eta, beta, tau`` the model is linear in its weights (what
        :mod:`afm_stage_sim.identification.thermal` fits).
        """
        E = as_float_array('field', field, error=ModelError)
        idx = np.asarray(keep, dtype=np.int64)
        if idx.ndim != 1 or (idx.size and (idx[0] < 0 or idx[-1] >= E.size
                                           or np.any(np.diff(idx) <= 0))):
            raise ModelError(f'keep must be ascending sample indices in [0, {E.size}), '
                             f'got {idx.size} entries')
        rows = np.empty((idx.size, self._x.size))
        self._forward(E, self._steps(dt, E.size), np.empty_like(E), idx, rows)
        return rows

    def inverse(self, polarization: npt.ArrayLike, dt, *,
                out_of_range: str = 'clamp') -> InverseResult:
        """Fields that produce the target polarizations, one step of ``dt`` (s) each.

        The state advances as the forward model would under the returned
        fields.  ``out_of_range``: ``'clamp'`` gives an unreachable target the
        field limit and status ``CLAMPED_LOW``/``CLAMPED_HIGH``; ``'raise'``
        raises :class:`OutOfRangeError` naming the first one and leaves the state
        as it was.  A reachable target is met to 1e-12 C/m^2 (status ``EXACT``)
        unless it lies inside a rate jump (module docstring; ``SWITCHING_FIELD``).
        """
        if out_of_range not in ('clamp', 'raise'):
            raise ModelError(f"out_of_range must be 'clamp' or 'raise', got {out_of_range!r}")
        P = as_float_array('polarization', polarization, error=ModelError)
        steps = self._steps(dt, P.size)
        saved = self.get_state() if out_of_range == 'raise' else None
        E = np.empty_like(P)
        status = np.zeros(P.size, dtype=np.int8)
        self.trials = np.zeros(P.size, dtype=np.int64)
        self._inverse(P, steps, E, status, self.trials)
        if saved is not None and np.any(status >= InverseStatus.CLAMPED_LOW):
            bad = int(np.flatnonzero(status >= InverseStatus.CLAMPED_LOW)[0])
            self.set_state(saved)
            raise OutOfRangeError(
                f'polarization[{bad}] = {float(P[bad])!r} C/m^2 is not reachable in one step '
                f'with fields in [{self._limits[0]}, {self._limits[1]}] V/m')
        return InverseResult(E, status)

    def inverse_step(self, polarization: float, dt: float) -> Tuple[float, InverseStatus]:
        """One target polarization (C/m^2) in, one step of ``dt`` (s); ``(field, status)`` out."""
        p = float(polarization)
        if not math.isfinite(p):
            raise ModelError(f'polarization must be finite, got {polarization!r}')
        self._one_e[0] = p
        self._one_dt[0] = self._check_dt(dt)
        self._inverse(self._one_e, self._one_dt, self._one_out, self._one_status,
                      self._one_trials)
        return float(self._one_out[0]), InverseStatus(int(self._one_status[0]))

    def _inverse(self, P: np.ndarray, steps: np.ndarray, E: np.ndarray, status: np.ndarray,
                 trials: np.ndarray) -> None:
        k = self.kernel_view()
        _kernels.thermal_inverse_packed(P, steps, E, status, trials, k.fb, k.ib, k.g_tab,
                                        k.r_tab, k.e_lo, k.e_hi, k.p_tol, k.e_tol)

    def kernel_view(self) -> ThermalKernelView:
        """Return the packed state and tables the compiled kernels step in place.

        For a compiled loop that steps this model inside its own kernel
        (:mod:`afm_controllers.loop.loop_kernel`): the arrays are this object's state,
        not copies, so the model is where the kernel left it.
        """
        lo, hi = self._limits
        # Tolerances: the target met to 1e-12 C/m^2, or (inside a rate jump) a
        # bracket of 1e-12 of the field range -- both far below sensor resolution.
        return ThermalKernelView(self._fb, self._ib, self._tables[0], self._tables[2], lo, hi,
                                 1e-12, 1e-12 * (hi - lo))

    def run_dense(self, field: npt.ArrayLike, dt: float) -> np.ndarray:
        """Apply a field history evaluating every kernel every step (the reference loop).

        Same model as :meth:`run`; kept to check the sparse bookkeeping and to
        measure what it saves.  The sparse bookkeeping is rebuilt afterwards.
        """
        E = as_float_array('field', field, error=ModelError)
        steps = self._steps(float(dt), E.size)
        out = np.empty_like(E)
        _kernels.thermal_forward(E, steps, out, self._ec, self._ee, self._weight, self._x,
                                 self._prm, *self._tables)
        self.set_state(ThermalState(self._x.reshape(self.model.shape).copy(), float(E[-1])))
        return out


def forward_reference(model: HysteresisModel, field: npt.ArrayLike, dt: float,
                      x0: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Direct evaluation of the thermal model with scipy (no tables); a test oracle.

    Returns the polarizations and the final ``x_+`` matrix.
    """
    th = model.thermal
    if th is None:
        raise ModelError('forward_reference needs a model with thermal parameters')
    E = as_float_array('field', field, error=ModelError)
    ec = model.coercive_fields[:, None]
    ee = model.effective_fields[None, :]
    x = ((model.depoled_state() + 1) // 2).astype(float) if x0 is None else np.array(x0, float)
    out = np.empty_like(E)
    for k, e in enumerate(E):
        eloc = e + ee
        mu_p = (eloc + ec) / (model.eta * th.beta)
        mu_n = (eloc - ec) / (model.eta * th.beta)
        p_pm = rate_fraction(mu_p, th.eps) / th.tau
        p_mp = rate_fraction(-mu_n, th.eps) / th.tau
        x = (x + dt * p_mp) / (1.0 + dt * (p_mp + p_pm))
        P_pos = model.P_R + eloc / model.eta + th.beta * well_mean_correction(mu_p)
        P_neg = -model.P_R + eloc / model.eta - th.beta * well_mean_correction(-mu_n)
        out[k] = np.sum(model.kernel_weights * (x * P_pos + (1.0 - x) * P_neg))
    return out, x
