"""The adaptive model inverse inside the closed loop (the thesis's Chapter 8 future work).

:mod:`afm_controllers.loop.adaptive` re-identifies between open-loop runs, each of
which starts by driving the field to ``E_max``.  Inside a feedback loop there is
no such reset and no pause, so :class:`OnlineInverse` updates the running
model from the loop's own stream instead, window by window, off the control
path, without changing the kernel grid:

* For a fixed grid, ``eta``, ``P_R`` (and thermal ``beta, tau``) the model's
  polarization (3.1) is linear in its kernel weights, ``P_k = sum_r W_r
  phi_r(k)``, where ``phi_r(k)`` is kernel ``r``'s output after the fields up to
  ``E_k`` -- the relay kernel ``P_R delta_r + (E_k + Ee_r) / eta`` (2.7), or
  with thermal activation ``x_+ <P_+> + (1 - x_+) <P_->`` (2.14).  The kernel
  states do not depend on the weights (why (3.15)'s Jacobian reuses them), so
  a window's rows ``phi`` follow from the state at its start and its fields.
* Each window (fields ``E_k`` the filter applied, displacements ``y_{k+1}``
  they produced, ``P = y / gain`` with the quasi-static rod) gives the
  Tikhonov problem (3.31) *relative to the running weights* ``W_0``, with
  ``W = W_0 (1 + s + delta)``: ``min ||Phi diag(W_0) (s 1 + delta) - (P - Phi
  W_0)||^2 + alpha ||delta||^2``, ``|s| <= 1/2``, ``delta >= -1/2``.  The common
  factor ``s`` is what a slow drift of the drive, ``P (1 + kappa theta)``, does
  to every weight, so it is not regularized; ``delta`` is the local change of
  the density.  ``alpha`` is chosen by GCV
  (:func:`afm_stage_sim.identification.estimators.gcv_alpha`, ``s`` projected out), the bounded
  problem is solved by scipy's ``lsq_linear``.  Kernels the window did not
  excite keep their relative weight, and weights stay nonnegative.
* The fit of one window is a *candidate*: it goes in only if it explains the
  next window, which it has not seen, better than the running weights (a
  held-out check: with short windows and correlated sensor noise -- the 60 Hz
  line -- GCV alone let updates follow their own window's noise and the loop
  diverge, measured).  The next candidate is fitted relative to the winner.
* The swap is bumpless: the new weights go in with the kernel states as they
  are (:meth:`InverseFilter.set_kernel_weights`, no replay), and the step of
  model polarization ``P_new - P_old`` at that instant is added to the
  command and ramped to zero over ``blend`` seconds, so the field is
  continuous and the controller sees a ramp instead of a step disturbance.

:func:`run_adaptive_loop` runs one controller on two copies of a drifting
stage, one with the fixed inverse filter and one with :class:`OnlineInverse`,
and reports the tracking error window by window.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, List, NamedTuple, Optional, Tuple

import numpy as np

from afm_controllers.errors import ControllerError
from afm_controllers.filters.inverse_filter import InverseFilter
from afm_controllers.loop.loop import ClosedLoopRun, Controller, run_closed_loop
from afm_controllers.filters.reference import Reference
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.hysteresis.model import HysteresisModel
from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
from afm_stage_sim.identification import estimators as identify
from afm_stage_sim.plant.stage import Stage

#: Kernels below this fraction of the largest weight get the common factor only.
LIVE_FRACTION = 1.0e-4

#: Bound on the common factor ``|s|`` and on each ``-delta`` (weights stay >= 0);
#: ``delta <= 2 COMMON_LIMIT``: one update changes a weight by at most 3x.
COMMON_LIMIT = 0.5

__all__ = ['COMMON_LIMIT', 'LIVE_FRACTION', 'kernel_rows', 'WeightUpdate', 'update_weights',
           'OnlineInverse', 'AdaptiveLoopRun', 'run_adaptive_loop']


def kernel_rows(model: HysteresisModel, state, field: np.ndarray, keep: np.ndarray,
                period: float) -> np.ndarray:
    """Return ``phi[q, r]``: kernel ``r``'s output after ``field[:keep[q] + 1]`` from ``state``.

    ``state`` is a :class:`HysteresisState` (relay model) or a
    :class:`ThermalState` (thermal model, stepped with ``period`` s); rows are
    such that ``phi @ model.kernel_weights.ravel()`` is the model's ``P`` (C/m^2).
    """
    if model.thermal is not None:
        return ThermalHysteresis(model, state).kernel_outputs(field, period, keep)
    delta = identify.kernel_states(model, field, initial=state.delta)[keep]
    ee = np.tile(model.effective_fields, model.shape[0])
    return model.P_R * delta + (field[keep, None] + ee[None, :]) / model.eta


class WeightUpdate(NamedTuple):
    """One window's work: the held-out check of the last candidate, and the next candidate."""

    weights: Optional[np.ndarray]   # (N_i, N_j) to swap in now: the validated candidate, or None
    candidate: Optional[np.ndarray]  # (N_i, N_j) fitted on this window, to be validated next
    old_residual: float             # RMS P misfit of the running model on the window (C/m^2)
    new_residual: float             # ... of the last candidate on it, held out (NaN: none)
    fit_residual: float             # ... of the new candidate on it, in sample
    alpha: float                    # Tikhonov parameter chosen by GCV
    seconds: float                  # wall time of the update
    reason: str                     # why the last candidate or the new one was refused, or ''


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x ** 2)))


def update_weights(model: HysteresisModel, state, field: np.ndarray,
                   polarization: np.ndarray, period: float, *,
                   candidate: Optional[np.ndarray] = None,
                   decimate: int = 5) -> WeightUpdate:
    """Check the last candidate on one window, then fit the next one from it (module docstring).

    ``state`` is the kernel state before ``field[0]``; ``polarization[k]`` is
    the measured ``P`` after ``field[k]``, NaN where none was measured (those
    samples only advance the kernel states).  Every ``decimate``-th measured
    sample enters.  ``candidate`` (weights fitted on the previous window) is
    accepted -- returned as ``weights`` -- only if it explains this window,
    which it has not seen, better than ``model``'s weights: the guard against a
    fit that follows its own window's noise.  The next candidate is fitted
    relative to whichever won.  Refused (``None``) when the window has
    non-finite fields or fewer than two usable samples.
    """
    t0 = time.perf_counter()
    E = np.asarray(field, dtype=float)
    P = np.asarray(polarization, dtype=float)
    if E.shape != P.shape or E.ndim != 1:
        raise ControllerError(f'field and polarization must be 1-D of one length, got shapes '
                              f'{E.shape} and {P.shape}')
    keep = np.flatnonzero(np.isfinite(P))[decimate - 1::decimate]
    if keep.size < 2 or not np.all(np.isfinite(E)):
        return WeightUpdate(None, None, math.nan, math.nan, math.nan, math.nan,
                            time.perf_counter() - t0,
                            f'refused: the window has non-finite fields or {keep.size} '
                            'usable samples (needs 2)')
    from scipy.optimize import lsq_linear
    phi = kernel_rows(model, state, E, keep, period)
    target = P[keep]
    running = model.kernel_weights.ravel()
    old = _rms(phi @ running - target)
    accepted, held, reason = None, math.nan, ''
    base = running
    if candidate is not None:
        held = _rms(phi @ candidate.ravel() - target)
        if held < old:
            accepted, base = candidate, candidate.ravel()
        else:
            reason = f'refused: held-out misfit {held:.4g} >= running model {old:.4g} C/m^2'
    # The common factor s scales every weight and is not regularized: a drift of
    # the drive does that, however few kernels the window excites.  The local
    # changes delta are fitted for the kernels that carry the model (1e-4 of the
    # largest weight and up: 212 of 576 kernels, 99.99 % of the weight, for the
    # closed loop's N = 24 filter), with alpha by GCV, s projected out.
    c = phi @ base
    live = np.flatnonzero(base > LIVE_FRACTION * base.max())
    K = phi[:, live] * base[live]
    h = target - c
    q = c / np.linalg.norm(c)
    alpha = identify.gcv_alpha(K - np.outer(q, q @ K), h - q * (q @ h), 0.0, keep.size - 1)
    A = np.block([[c[:, None], K],
                  [np.zeros((live.size, 1)), math.sqrt(alpha) * np.eye(live.size)]])
    lower = np.full(live.size + 1, -COMMON_LIMIT)
    upper = np.full(live.size + 1, 2.0 * COMMON_LIMIT)
    upper[0] = COMMON_LIMIT
    b = np.r_[h, np.zeros(live.size)]
    # The bounds are rarely active: one dense solve, and the bounded solver only
    # when its answer leaves them.
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    if np.any(x < lower) or np.any(x > upper):
        x = lsq_linear(A, b, bounds=(lower, upper), method='bvls').x
    w = base * (1.0 + x[0])
    w[live] = base[live] * np.maximum(1.0 + x[0] + x[1:], 0.0)    # (rounding at the bounds)
    fit = _rms(phi @ w - target)
    shape = model.shape
    return WeightUpdate(None if accepted is None else accepted.reshape(shape),
                        w.reshape(shape) if fit < _rms(h) else None, old, held, fit, alpha,
                        time.perf_counter() - t0, reason)


class OnlineInverse:
    """Inverse filter (command ``u`` in C/m^2, field out) that re-identifies its weights online.

    Parameters
    ----------
    model : HysteresisModel
        The starting (identified) model; relay or thermal.
    gain : float
        The rod's static gain ``gamma_r / k`` (m per C/m^2): ``P = y / gain``.
    E_min, E_max : float
        Output field limits (V/m).
    period : float
        Loop period (s).
    window : float
        Length of each re-identification window (s).
    blend : float
        Ramp time of the bumpless swap (s).
    decimate : int
        Every ``decimate``-th sample of a window enters its fit.
    synchronous : bool
        Wait for each window's update at the hand-over (offline runs: the
        result no longer depends on the worker's wall time, so it repeats).

    Call :meth:`step` with each command and :meth:`observe` with the
    measurement the field produced (a missing one only leaves that sample out
    of the fit); :func:`afm_controllers.loop.loop.run_closed_loop` does.  A window
    of ``window`` seconds of fields is handed to a worker thread when full; its
    result is swapped in at the first step after it is ready.  A window that arrives
    while a fit is still running is skipped (counted), never queued.
    """

    def __init__(self, model: HysteresisModel, *, gain: float, E_min: float, E_max: float,
                 period: float, window: float = 0.5, blend: float = 0.1,
                 decimate: int = 5, synchronous: bool = False) -> None:
        for name, value in (('gain', gain), ('period', period), ('window', window),
                            ('blend', blend)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ControllerError(f'adaptive inverse {name} must be a number > 0, '
                                      f'got {value!r}')
        if not (isinstance(decimate, int) and decimate >= 1):
            raise ControllerError(f'adaptive inverse decimate must be an integer >= 1, '
                                  f'got {decimate!r}')
        self.filter = InverseFilter('model', model, E_min=E_min, E_max=E_max, period=period)
        self.gain, self.period, self.decimate = float(gain), float(period), decimate
        self.synchronous = bool(synchronous)
        self.window_steps = max(2 * decimate, int(round(window / period)))
        self.blend_steps = max(1, int(round(blend / period)))
        self._start = self.filter.kernel_state()
        self._fields: List[float] = []
        self._measured: List[float] = []
        self._offset = 0.0                # bumpless: C/m^2 added to u, ramped to 0
        self._ramp = 0.0                  # offset removed per step
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix='afm-online')
        self._pending: Optional[Future] = None
        self._candidate: Optional[np.ndarray] = None
        self.updates: List[WeightUpdate] = []
        self.swap_steps: List[int] = []
        self.skipped = 0
        self._steps = 0

    @property
    def kind(self) -> str:
        """Return ``'model'`` (an adaptive filter always inverts a model)."""
        return self.filter.kind

    @property
    def E_min(self) -> float:
        """Return the lowest output field (V/m)."""
        return self.filter.E_min

    @property
    def E_max(self) -> float:
        """Return the highest output field (V/m)."""
        return self.filter.E_max

    @property
    def model(self) -> HysteresisModel:
        """Return the model being inverted now."""
        model = self.filter.model
        assert model is not None
        return model

    @property
    def model_polarization(self) -> float:
        """Return the running model's polarization (C/m^2)."""
        return self.filter.model_polarization

    @property
    def clamp_count(self) -> int:
        """Return how many fields were clamped to the limits."""
        return self.filter.clamp_count

    def step(self, u: float) -> float:
        """Return the field (V/m) for the command ``u`` (C/m^2); hand a full window over."""
        if self._pending is not None and self._pending.done():
            self._swap(self._pending.result())
        if self._offset != 0.0:
            self._offset = self._offset - self._ramp if abs(self._offset) > abs(self._ramp) \
                else 0.0
        field = self.filter.step(u + self._offset)
        self._fields.append(field)
        self._measured.append(math.nan)
        self._steps += 1
        if len(self._fields) >= self.window_steps:
            self._hand_over()
        return field

    def observe(self, measurement: float, lag: int = 0) -> None:
        """Record the displacement (m) a field produced (once; later calls are ignored).

        ``lag`` is how many fields have been returned since that one (0: the
        last).  On a ROS graph the next command can arrive before the
        measurement it follows; a field of a window already handed over is
        no longer paired.
        """
        index = len(self._measured) - 1 - int(lag)
        if 0 <= index and math.isnan(self._measured[index]):
            self._measured[index] = float(measurement) / self.gain

    def _hand_over(self) -> None:
        fields, measured = np.asarray(self._fields), np.asarray(self._measured)
        start = self._start
        self._start = self.filter.kernel_state()
        # The last field's measurement comes after the hand-over: it is not paired.
        self._fields, self._measured = [], []
        if self._pending is not None:
            self.skipped += 1                # the worker is behind: drop, do not queue
            return
        self._pending = self._worker.submit(update_weights, self.model, start, fields,
                                            measured, self.period, candidate=self._candidate,
                                            decimate=self.decimate)
        if self.synchronous:
            self.wait()

    def _swap(self, update: WeightUpdate) -> None:
        self._pending = None
        self.updates.append(update)
        self._candidate = update.candidate
        if update.weights is None:
            return
        before = self.filter.model_polarization
        try:
            self.filter.set_kernel_weights(update.weights)
        except (AfmStageError, ValueError) as err:      # a bad update never stops the loop
            self.updates[-1] = update._replace(weights=None, reason=f'refused: {err}')
            return
        self._offset += self.filter.model_polarization - before
        self._ramp = self._offset / self.blend_steps
        self.swap_steps.append(self._steps)

    def wait(self) -> None:
        """Block until the running fit (if any) has finished, and swap it in."""
        if self._pending is not None:
            self._swap(self._pending.result())

    def close(self, wait: bool = True) -> None:
        """Stop the worker thread (``wait``: until a running fit has finished)."""
        self._worker.shutdown(wait=wait)


@dataclass
class AdaptiveLoopRun:
    """Tracking errors (m) and inversion errors ``d`` (C/m^2) of both loops, window by window.

    ``d`` is what the stage's polarization did that the command did not ask
    for, ``P_{k+1} - u_k`` (Figure 5.3(b)): the model inverse's error.
    """

    window_end: List[float]         # s
    fixed_rms: List[float]
    adaptive_rms: List[float]
    fixed_max: List[float]
    adaptive_max: List[float]
    fixed_d_rms: List[float]
    adaptive_d_rms: List[float]
    temperature: List[float]        # K, the adaptive stage's, at each window's end
    updates: List[WeightUpdate]
    skipped: int
    runs: Tuple[ClosedLoopRun, ClosedLoopRun]


def run_adaptive_loop(make_stage: Callable[[], Stage],
                      make_controller: Callable[[], Controller], model: HysteresisModel,
                      reference: Reference, *, duration: float, window: float = 0.5,
                      blend: float = 0.1, after: float = 0.0,
                      E_min: float = -3.0e6, E_max: float = 3.0e6,
                      synchronous: bool = True,
                      on_progress: Optional[Callable[[int], None]] = None) -> AdaptiveLoopRun:
    """Run the same loop with the fixed and the online inverse on two copies of a stage.

    ``make_stage`` and ``make_controller`` are each called twice (one per
    loop).  The errors ``r - u`` (true displacement) are reported per
    ``window`` of the run from ``after`` s on.  ``synchronous`` (default): each
    update is swapped in at the end of its window, so the comparison repeats;
    otherwise whenever the worker is done, as on the ROS graph.  ``on_progress(n)``
    is called with the steps each loop has just run (``2 x duration / period`` in all).
    """
    stages = [make_stage(), make_stage()]
    period = stages[0].period
    gain = stages[0].actuator.static_gain
    steps = int(round(duration / period))
    fixed = InverseFilter('model', model, E_min=E_min, E_max=E_max, period=period)
    online = OnlineInverse(model, gain=gain, E_min=E_min, E_max=E_max, period=period,
                           window=window, blend=blend, synchronous=synchronous)
    try:
        runs = (run_closed_loop(stages[0], make_controller(), fixed, reference, steps,
                                on_progress=on_progress),
                run_closed_loop(stages[1], make_controller(), online, reference, steps,
                                on_progress=on_progress))
        online.wait()
    except (AfmStageError, ValueError) as err:
        raise ControllerError(f'adaptive loop run failed: {err}') from err
    finally:
        online.close()
    out = AdaptiveLoopRun([], [], [], [], [], [], [], [], online.updates, online.skipped, runs)
    kappa = stages[1].drift.coefficient if stages[1].drift.enabled else 0.0
    edges = np.arange(after, duration + 1e-12, window)
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (runs[0].time >= lo) & (runs[0].time < hi)
        if not np.any(sel):
            continue
        out.window_end.append(float(hi))
        inner = sel[:-1]
        for run, rms, worst, d_rms in ((runs[0], out.fixed_rms, out.fixed_max, out.fixed_d_rms),
                                       (runs[1], out.adaptive_rms, out.adaptive_max,
                                        out.adaptive_d_rms)):
            error = run.reference[sel] - run.displacement[sel]
            rms.append(float(np.sqrt(np.mean(error ** 2))))
            worst.append(float(np.max(np.abs(error))))
            drive = run.polarization[1:] * (1.0 + kappa * run.temperature[1:])
            d = drive[inner] - run.command[:-1][inner]
            d_rms.append(float(np.sqrt(np.mean(d ** 2))))
        out.temperature.append(float(runs[1].temperature[sel][-1]))
    return out
