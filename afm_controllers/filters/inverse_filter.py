"""The inverse filter between controller and stage (thesis Figure 5.3).

The controller's command ``u`` is in polarization units (C/m^2); the filter
turns it into the field ``E`` (V/m) for the stage:

* ``model``: the HEM inverse (Algorithms 5-7, :class:`RelayHysteresis.inverse`)
  of an *identified* model -- ``P(E) ~ u`` and what it gets wrong is the
  disturbance ``d`` of Figure 5.3(b).  A model with thermal activation
  (2.8)-(2.14) is inverted with it, one step of the loop period per command
  (:meth:`afm_stage_sim.hysteresis.thermal.ThermalHysteresis.inverse_step`): the filter then
  follows the stage's relaxation and rate dependence too;
* ``linear``: linear scaling ``E = E_offset + u * E_max / P_max`` -- the hysteresis and
  constitutive nonlinearity pass through as ``d`` (Figure 5.3(a)).  ``E_offset`` is 0 but
  for a calibrated open-loop scanner (``filter.sensitivity``), whose drive is affine;
* ``none``: ``E = u`` as given (for plants driven in field units).

Output fields are clamped to ``[E_min, E_max]`` and clamps are counted.

Jumps of the relay model (beyond the thesis).  A quadrature model's ``P(E)`` jumps
where kernels switch; a command inside a jump has no field, and Algorithm 7
answers with the switching field ``E*`` -- after which the model sits on the far
side of the jump, so the next command a little *below* asks for a reversal
through the whole jump (``eta`` times the jump: 0.9 MV/m for the N = 24 model,
measured), which made the closed loop chatter across ``E*``.  The filter
therefore holds ``E*`` while the command stays inside that jump, and when it
leaves on the side it came from, takes the jump's kernels as not switched (the
model state just short of ``E*``), so a small change of command stays a small
change of field.  Leaving on the far side continues normally.  Measured
(H-infinity, 0.25 Hz reference, N = 24 filter): maximum error 4.5 -> 0.9 um.
"""

from __future__ import annotations

import math
from typing import Optional, Tuple

import numpy as np

from afm_controllers.errors import ControllerError
from afm_stage_sim.hysteresis.hem import HysteresisState, InverseStatus, RelayHysteresis
from afm_stage_sim.hysteresis.model import HysteresisModel
from afm_stage_sim.hysteresis.thermal import ThermalHysteresis, ThermalKernelView, ThermalState

__all__ = ['FILTER_KINDS', 'InverseFilter']

FILTER_KINDS = ('model', 'linear', 'none')


class InverseFilter:
    """Polarization command in, field out.

    Parameters
    ----------
    kind : {'model', 'linear', 'none'}
    model : HysteresisModel, optional
        The identified model (``kind='model'``); with thermal parameters it is
        inverted rate dependently, one step of ``period`` per command.
    E_min, E_max : float
        Output field limits (V/m).
    P_max : float
        ``linear``: the polarization reached at ``E_max`` (C/m^2), i.e. the
        nominal travel divided by the rod's static gain.
    E_offset : float
        ``linear``: the field at ``u = 0`` (V/m).
    period : float
        The loop period (s): the time step of a thermal model.

    Examples
    --------
    >>> f = InverseFilter('linear', E_min=-3e6, E_max=3e6, P_max=0.375)
    >>> f.step(0.1875)
    1500000.0
    """

    def __init__(self, kind: str, model: Optional[HysteresisModel] = None, *,
                 E_min: float = -3.0e6, E_max: float = 3.0e6, P_max: float = 0.375,
                 E_offset: float = 0.0, period: float = 1.0e-4) -> None:
        if kind not in FILTER_KINDS:
            raise ControllerError(f'unknown filter.type {kind!r}; choose one of '
                                  f'{", ".join(FILTER_KINDS)}')
        if not (math.isfinite(E_min) and math.isfinite(E_max) and E_min < E_max):
            raise ControllerError(f'filter field limits need E_min < E_max, got {E_min}, {E_max}')
        if not (math.isfinite(P_max) and P_max > 0):
            raise ControllerError(f'filter.P_max must be > 0 C/m^2, got {P_max!r}')
        if not math.isfinite(E_offset):
            raise ControllerError(f'filter field offset must be finite, got {E_offset!r}')
        if not (math.isfinite(period) and period > 0):
            raise ControllerError(f'filter period must be > 0 s, got {period!r}')
        self.kind = kind
        self.E_min, self.E_max = float(E_min), float(E_max)
        self.P_max = float(P_max)
        self.E_offset = float(E_offset)
        self.period = float(period)
        self.clamp_count = 0
        self._hem: Optional[RelayHysteresis] = None
        self._thermal: Optional[ThermalHysteresis] = None
        if kind == 'model':
            if model is None:
                raise ControllerError("filter.type 'model' needs an identified model "
                                      '(filter.model_params)')
            if model.thermal is not None:
                self._thermal = ThermalHysteresis(model, field_limits=(self.E_min, self.E_max))
            else:
                self._hem = RelayHysteresis(model, field_limits=(self.E_min, self.E_max))
        self._hold: Optional[Tuple[float, float, float, int]] = None
        self.hold_steps = 0

    def _model_step(self, u: float) -> float:
        hem = self._hem
        assert hem is not None
        if self._hold is not None:
            e_star, before, after, direction = self._hold
            if min(before, after) <= u <= max(before, after):
                self.hold_steps += 1
                return e_star
            self._hold = None
            if (u - before) * (after - before) < 0.0:
                # Back out on the side it came from: the jump's kernels are taken
                # as not switched (the state just short of E*), so a small change
                # of u is a small change of field, not a reversal through the jump.
                hem.undo_switching(direction)
        e_prev = hem.field
        field, status = hem.inverse_step(u)
        if status in (InverseStatus.CLAMPED_LOW, InverseStatus.CLAMPED_HIGH):
            self.clamp_count += 1
        elif status == InverseStatus.SWITCHING_FIELD:
            # u lies inside the jump at the switching field E*: the model has no
            # field for it.  Hold E* while u stays inside that jump.
            direction = 1 if field > e_prev else -1
            after = hem.polarization
            before = after - direction * hem.switching_jump(direction)
            self._hold = (field, before, after, direction)
        return field

    @property
    def rate_dependent(self) -> bool:
        """Return whether the filter inverts a thermal (rate-dependent) model."""
        return self._thermal is not None

    @property
    def model(self) -> Optional[HysteresisModel]:
        """Return the model being inverted (``None`` for ``linear`` and ``none``)."""
        hem = self._thermal if self._thermal is not None else self._hem
        return hem.model if hem is not None else None

    def kernel_state(self):
        """Return a copy of the model's kernel state (``HysteresisState`` or ``ThermalState``).

        The orientations ``delta_ij`` (relay) or fractions ``x_+`` (thermal) and the
        last field: what a field history leaves behind, whatever the weights.
        """
        if self._thermal is not None:
            state = self._thermal.get_state()
            return ThermalState(state.positive_fraction, state.field)
        if self._hem is None:
            raise ControllerError(f'a {self.kind!r} filter has no kernel state')
        return self._hem.get_state()

    def set_kernel_weights(self, weights) -> None:
        """Replace the model's kernel weights ``W_ij`` (3.1), keeping every kernel's state.

        The kernel states depend on the field history only, not on the weights,
        so the new model is in exactly the state it would have after the whole
        history: no replay.  Same grid, ``eta``, ``P_R`` and thermal parameters.
        """
        old = self.model
        if old is None:
            raise ControllerError(f'a {self.kind!r} filter has no kernel weights')
        model = HysteresisModel(eta=old.eta, P_R=old.P_R, coercive_fields=old.coercive_fields,
                                effective_fields=old.effective_fields, kernel_weights=weights,
                                density='joint', thermal=old.thermal, extra=dict(old.extra))
        limits = (self.E_min, self.E_max)
        if self._thermal is not None:
            self._thermal = ThermalHysteresis(model, self.kernel_state(), field_limits=limits)
            return
        assert self._hem is not None
        state = self._hem.get_state()
        switched = float(np.sum(model.kernel_weights * state.delta))
        self._hem = RelayHysteresis(model, HysteresisState(state.delta, state.field, switched),
                                    field_limits=limits)
        self._hold = None

    def thermal_kernel_view(self) -> ThermalKernelView:
        """Return the thermal model's packed state, stepped in place by a compiled loop."""
        if self._thermal is None:
            raise ControllerError(f'a {self.kind!r} filter without a thermal model has no '
                                  'thermal kernel')
        return self._thermal.kernel_view()

    @property
    def model_polarization(self) -> float:
        """Return the model's polarization in its current state (C/m^2; 0 without a model)."""
        if self._thermal is not None:
            return self._thermal.polarization
        return self._hem.polarization if self._hem is not None else 0.0

    def follow(self, fields) -> None:
        """Advance the model through fields the stage got without the filter (V/m).

        For an open-loop experiment that conditions the stage with a known field
        history first: the model's kernel states then match the stage's.
        """
        if self._thermal is not None:
            self._thermal.run(fields, self.period)
        elif self._hem is not None:
            self._hem.run(fields)
            self._hold = None

    def linear_fields(self, u: np.ndarray) -> np.ndarray:
        """Return the ``linear`` law's fields (V/m) for commands ``u`` (C/m^2), clamped.

        What :meth:`step` gives each command, at once, without counting the clamps.
        """
        return np.clip(self.E_offset + np.asarray(u, dtype=float) * self.E_max / self.P_max,
                       self.E_min, self.E_max)

    def step(self, u: float) -> float:
        """Return the field (V/m) for the command ``u`` (C/m^2)."""
        if not math.isfinite(u):
            raise ControllerError(f'filter input must be finite, got {u!r}')
        if self._thermal is not None:
            field, status = self._thermal.inverse_step(u, self.period)
            if status in (InverseStatus.CLAMPED_LOW, InverseStatus.CLAMPED_HIGH):
                self.clamp_count += 1
            return field
        if self._hem is not None:
            return self._model_step(u)
        field = self.E_offset + u * self.E_max / self.P_max if self.kind == 'linear' else u
        if field > self.E_max:
            self.clamp_count += 1
            return self.E_max
        if field < self.E_min:
            self.clamp_count += 1
            return self.E_min
        return field
