"""Fast forward and inverse HEM without thermal activation (Algorithms 2-7).

The kernel grid of a :class:`~afm_stage_sim.hysteresis.model.HysteresisModel` is a set
of relays (docs/model.md section 1): kernel ``(i, j)`` switches up when the field
reaches ``alpha_ij = Ec_i - Ee_j`` and down when it falls to
``beta_ij = -Ec_i - Ee_j``.  Following the sorted-threshold idea of the thesis's
Algorithms 2-4 (``epsilon_n``/``epsilon_p`` of (3.11)-(3.12)), both threshold
sets are sorted once; a field change then visits only the thresholds it
crosses, so one step costs ``O(log N + flips)`` instead of the ``O(N_i N_j)``
of Algorithm 1.  Between switching events ``P`` is affine in ``E`` with slope
``phi`` (3.14), which makes the inverse (Algorithms 5-7) exact: each piece is
solved in closed form, no step size.  Where a target lies inside a jump the
thesis's rule applies and the switching field is returned.

The streaming :meth:`RelayHysteresis.step`, the batch :meth:`RelayHysteresis.run`
and Algorithm 1 (:func:`afm_stage_sim.hysteresis.algorithm1.forward_matrix`) give the same
polarizations; the first two bit for bit.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple, Optional, Tuple

import numpy as np
import numpy.typing as npt

from afm_stage_sim._validation import as_float_array
from afm_stage_sim.errors import ModelError, OutOfRangeError, StateError
from afm_stage_sim.hysteresis import _kernels, _records
from afm_stage_sim.hysteresis.model import HysteresisModel

__all__ = ['InverseStatus', 'InverseResult', 'HysteresisState', 'RelayHysteresis']

_STATE_VERSION = 1


class InverseStatus(enum.IntEnum):
    """How the inverse reached a target polarization."""

    #: ``forward(E) == P`` up to rounding.
    EXACT = _kernels.STATUS_EXACT
    #: The target lies inside a switching jump: the switching field is returned.
    SWITCHING_FIELD = _kernels.STATUS_SWITCHING_FIELD
    #: Unreachable below the lower field limit: the limit is returned.
    CLAMPED_LOW = _kernels.STATUS_CLAMPED_LOW
    #: Unreachable above the upper field limit: the limit is returned.
    CLAMPED_HIGH = _kernels.STATUS_CLAMPED_HIGH


class InverseResult(NamedTuple):
    """Fields (V/m) and a per-sample :class:`InverseStatus` code array."""

    field: np.ndarray
    status: np.ndarray


@dataclass(frozen=True)
class HysteresisState:
    """A saved kernel state of the relay model; restores a run bit for bit.

    Attributes
    ----------
    delta : ndarray of int8, shape (N_i, N_j)
        Kernel orientations ``delta_ij = +-1`` of (2.7).
    field : float
        The last applied field ``E`` (V/m).
    switched_sum : float
        ``sum_ij W_ij delta_ij`` accumulated as the run went (kept, not
        recomputed, so a resumed run is identical bit for bit).
    """

    delta: np.ndarray
    field: float
    switched_sum: float

    def to_dict(self) -> dict:
        """Return the JSON-serializable form (floats as exact hex strings)."""
        return _records.encode('relay', _STATE_VERSION,
                               {'delta': np.asarray(self.delta, dtype=np.int8)},
                               {'field': self.field, 'switched_sum': self.switched_sum})

    @classmethod
    def from_dict(cls, data: dict) -> 'HysteresisState':
        """Inverse of :meth:`to_dict`; raises :class:`StateError` on a bad record."""
        return _records.decode(data, 'relay', _STATE_VERSION, {'delta': 'i1'},
                               ('field', 'switched_sum'), cls)


class FieldLimited:
    """The field limits ``(E_min, E_max)`` (V/m) of an inverse, validated once."""

    _limits: Tuple[float, float]

    @staticmethod
    def default_limits(model: HysteresisModel) -> Tuple[float, float]:
        """Return ``+-(Ec_max + Ee_max)`` of the grid, where every kernel is switched."""
        reach = float(model.coercive_fields.max() + np.abs(model.effective_fields).max())
        return (-reach, reach)

    @property
    def field_limits(self) -> Tuple[float, float]:
        """Return ``(E_min, E_max)``, the inverse's field limits in V/m."""
        return self._limits

    @field_limits.setter
    def field_limits(self, limits: Tuple[float, float]) -> None:
        arr = as_float_array('field_limits', limits, size=2, error=ModelError)
        lo, hi = float(arr[0]), float(arr[1])
        if not lo < hi:
            raise ModelError(f'field_limits must satisfy E_min < E_max, got ({lo}, {hi})')
        self._limits = (lo, hi)


class RelayHysteresis(FieldLimited):
    """Streaming and batch forward/inverse of a relay-kernel HEM.

    Parameters
    ----------
    model : HysteresisModel
        The model (its ``thermal`` part, if any, is ignored here: use
        :class:`afm_stage_sim.hysteresis.thermal.ThermalHysteresis` for it).
    state : HysteresisState, optional
        Start state; default the depoled state (3.4) at ``E = 0``.
    field_limits : (float, float), optional
        ``(E_min, E_max)`` for the inverse (V/m); default ``+-(Ec_max + Ee_max)``
        of the grid, where every kernel is switched.

    Examples
    --------
    >>> from afm_stage_sim.hysteresis.model import HysteresisModel
    >>> m = HysteresisModel.lognormal_normal(eta=1.03e7, Ec_bar=7.58e5, c=0.239,
    ...                                      b=2.98e10, C=1.42e-12, N_i=24, N_j=24)
    >>> hem = RelayHysteresis(m)
    >>> P = hem.run([0.0, 1e6, 2.5e6, 0.0])
    >>> back = RelayHysteresis(m).inverse(P)
    >>> bool(abs(back.field[2] - 2.5e6) < 1e-3)
    True
    """

    def __init__(self, model: HysteresisModel, state: Optional[HysteresisState] = None, *,
                 field_limits: Optional[Tuple[float, float]] = None) -> None:
        if not isinstance(model, HysteresisModel):
            raise TypeError(f'model must be a HysteresisModel, got {type(model).__name__}')
        self.model = model
        alpha = model.up_thresholds.ravel()
        beta = model.down_thresholds.ravel()
        pa = np.argsort(alpha, kind='stable')
        pb = np.argsort(beta, kind='stable')
        self._thr = np.concatenate([alpha[pa], beta[pb]])
        self._perm = np.concatenate([pa, pb]).astype(np.int64)
        self._weight = np.ascontiguousarray(model.kernel_weights.ravel())
        self._lin = np.array([model.slope, model.offset, model.P_R])
        self._n = alpha.size
        self.field_limits = self.default_limits(model) if field_limits is None else field_limits
        self._delta = np.empty(self._n, dtype=np.int8)
        self._fs = np.zeros(2)
        self._ist = np.zeros(2, dtype=np.int64)
        if state is None:
            self.reset()
        else:
            self.set_state(state)

    # -- state ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Return to the depoled state (3.4) at ``E = 0``."""
        self.set_state(self.depoled_state(self.model))

    @staticmethod
    def depoled_state(model: HysteresisModel) -> HysteresisState:
        """Return the depoled state (3.4) at ``E = 0``."""
        delta = model.depoled_state()
        return HysteresisState(delta=delta, field=0.0,
                               switched_sum=float((model.kernel_weights * delta).sum()))

    def get_state(self) -> HysteresisState:
        """Return a copy of the current state."""
        return HysteresisState(delta=self._delta.reshape(self.model.shape).copy(),
                               field=float(self._fs[0]), switched_sum=float(self._fs[1]))

    def set_state(self, state: HysteresisState) -> None:
        """Restore a state; it must fit the grid and agree with its field.

        Agreement means every kernel with ``alpha <= E`` is up and every kernel
        with ``beta >= E`` is down (a relay cannot be otherwise at that field).
        """
        delta = np.asarray(state.delta)
        if delta.shape != self.model.shape:
            raise StateError(f'state has shape {delta.shape}, the model needs {self.model.shape}')
        if not np.all(np.abs(delta) == 1):
            raise StateError('state delta entries must be +1 or -1')
        e = float(state.field)
        if not np.isfinite(e) or not np.isfinite(state.switched_sum):
            raise StateError('state field and switched_sum must be finite')
        flat = delta.ravel()
        if np.any(flat[self.model.up_thresholds.ravel() <= e] < 0) or \
                np.any(flat[self.model.down_thresholds.ravel() >= e] > 0):
            raise StateError(f'state contradicts its field E = {e!r} V/m: kernels past a '
                             'switching threshold have the wrong orientation')
        self._delta[:] = flat
        self._fs[0] = e
        self._fs[1] = float(state.switched_sum)
        n = self._n
        self._ist[0] = np.searchsorted(self._thr[:n], e, side='right')
        self._ist[1] = np.searchsorted(self._thr[n:], e, side='left')

    @property
    def field(self) -> float:
        """Return the last applied field ``E``, in V/m."""
        return float(self._fs[0])

    @property
    def polarization(self) -> float:
        """Return the polarization ``P`` of the current state, in C/m^2."""
        lin = self._lin
        return float(lin[0] * self._fs[0] + lin[1] + lin[2] * self._fs[1])

    def _at_threshold(self, direction: int) -> np.ndarray:
        """Flat indices of the kernels whose up (``direction`` > 0) or down threshold is E."""
        n, e = self._n, self._fs[0]
        thr = self._thr[:n] if direction > 0 else self._thr[n:]
        lo, hi = np.searchsorted(thr, e, side='left'), np.searchsorted(thr, e, side='right')
        return self._perm[:n][lo:hi] if direction > 0 else self._perm[n:][lo:hi]

    def switching_jump(self, direction: int) -> float:
        """Return the polarization jump (C/m^2, >= 0) of the kernels switching at E itself.

        ``direction`` > 0: the kernels whose up threshold ``alpha`` is the current
        field (switched up on arriving there from below); < 0: the down ones.
        """
        idx = self._at_threshold(direction)
        return float(2.0 * self._lin[2] * self._weight[idx].sum())

    def undo_switching(self, direction: int) -> float:
        """Take back the switching at the current field; return the polarization then.

        After an inverse step answered with the switching field ``E*``
        (``InverseStatus.SWITCHING_FIELD``), the kernels at ``E*`` have switched.
        This flips them back and leaves the state just short of ``E*`` (one ulp
        back towards where the field came from), as if the field had stopped
        there.  ``direction`` is the sign of the motion that reached ``E*``.
        """
        idx = self._at_threshold(direction)
        sign = 1 if direction > 0 else -1
        flipped = idx[self._delta[idx] == sign]
        self._delta[flipped] = -sign
        self._fs[1] -= 2.0 * sign * float(self._weight[flipped].sum())
        e = math.nextafter(float(self._fs[0]), -math.inf if sign > 0 else math.inf)
        self._fs[0] = e
        n = self._n
        self._ist[0] = np.searchsorted(self._thr[:n], e, side='right')
        self._ist[1] = np.searchsorted(self._thr[n:], e, side='left')
        return self.polarization

    # -- forward ----------------------------------------------------------------------------
    def step(self, field: float) -> float:
        """Apply one field sample ``E`` (V/m); return the polarization (C/m^2)."""
        e = float(field)
        if not math.isfinite(e):
            raise ModelError(f'field must be finite, got {field!r}')
        return _kernels.relay_forward_one(e, self._thr, self._perm, self._weight, self._delta,
                                          self._fs, self._ist, self._lin)

    def run(self, field: npt.ArrayLike) -> np.ndarray:
        """Apply a whole field history (V/m); return the polarizations (C/m^2)."""
        E = as_float_array('field', field, error=ModelError)
        out = np.empty_like(E)
        _kernels.relay_forward(E, out, self._thr, self._perm, self._weight, self._delta,
                               self._fs, self._ist, self._lin)
        return out

    # -- inverse ----------------------------------------------------------------------------
    def inverse(self, polarization: npt.ArrayLike, *,
                out_of_range: str = 'clamp') -> InverseResult:
        """Fields that produce the target polarizations from the current state.

        The state advances as the forward model would under the returned fields.

        Parameters
        ----------
        polarization : array_like
            Target polarizations (C/m^2).
        out_of_range : {'clamp', 'raise'}
            ``'clamp'``: an unreachable target gets the field limit and status
            ``CLAMPED_LOW``/``CLAMPED_HIGH``.  ``'raise'``: raise
            :class:`OutOfRangeError` naming the first such sample; the state is
            then left as it was before the call.
        """
        if out_of_range not in ('clamp', 'raise'):
            raise ModelError(f"out_of_range must be 'clamp' or 'raise', got {out_of_range!r}")
        P = as_float_array('polarization', polarization, error=ModelError)
        E = np.empty_like(P)
        status = np.zeros(P.size, dtype=np.int8)
        clamp = out_of_range == 'clamp'
        saved = None if clamp else (self._delta.copy(), self._fs.copy(), self._ist.copy())
        lo, hi = self._limits
        bad = _kernels.relay_inverse(P, E, status, self._thr, self._perm, self._weight,
                                     self._delta, self._fs, self._ist, self._lin, lo, hi, clamp)
        if bad >= 0:
            assert saved is not None        # refusals happen only in 'raise' mode
            self._delta[:], self._fs[:], self._ist[:] = saved
            raise OutOfRangeError(
                f'polarization[{bad}] = {float(P[bad])!r} C/m^2 is not reachable with fields in '
                f'[{lo}, {hi}] V/m from the state there; use out_of_range="clamp" to get the '
                'limit instead')
        return InverseResult(E, status)

    def inverse_step(self, polarization: float, *,
                     out_of_range: str = 'clamp') -> Tuple[float, InverseStatus]:
        """One target polarization (C/m^2) in; ``(field, status)`` out.

        The streaming form of :meth:`inverse`, with the same results and rules.
        """
        p = float(polarization)
        if not math.isfinite(p):
            raise ModelError(f'polarization must be finite, got {polarization!r}')
        if out_of_range != 'clamp':
            field, status = self.inverse([p], out_of_range=out_of_range)
            return float(field[0]), _STATUSES[status[0]]
        lo, hi = self._limits
        field, status = _kernels.relay_inverse_one(p, self._thr, self._perm, self._weight,
                                                   self._delta, self._fs, self._ist, self._lin,
                                                   lo, hi)
        return field, _STATUSES[status]


_STATUSES = tuple(InverseStatus)
