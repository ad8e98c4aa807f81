"""An adaptive model inverse: online re-identification (the thesis's Chapter 8 future work).

"The use of adaptive control algorithms is one possible option to account for
the non-repeatability of data in the open loop experiment" (Chapter 8).
:class:`AdaptiveInverse` is the open-loop model inverse of
:mod:`afm_controllers.loop.open_loop` whose model is re-identified from the stream it
drives: after each run the fields it applied and the displacements measured
(``P = y / gain``, the quasi-static rod) are fitted again -- general densities,
bounded least squares (3.15), a windowed update over the last run -- in a
worker thread, off the control path, and the new model is swapped in at the
next conditioning.

Why the swap is bumpless: the conditioning drives the field to ``E_max``, and
by the wiping-out property every kernel's state after that peak depends only
on the fields since it (kernels with ``alpha > E_max`` never switch and stay
as depoled).  A new model run from its depoled state through the conditioning
fields is therefore in exactly the state it would have after the whole
history: no transient, and the fit itself uses that same history (``use``
masks the conditioning out of the objective).

:func:`run_adaptive` compares the fixed and the adaptive inverse on two copies
of the same drifting stage (the same drift law, run for run).
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, List, Optional, Tuple

import numpy as np

from afm_controllers.filters.inverse_filter import InverseFilter
from afm_controllers.loop.open_loop import (TRACKING_PERIODS, ahead, condition, drive,
                                            identify_from_runs, triangle)
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.hysteresis.hem import RelayHysteresis
from afm_stage_sim.hysteresis.model import HysteresisModel
from afm_stage_sim.identification import estimators as identify
from afm_stage_sim.plant.stage import Stage

__all__ = ['AdaptiveInverse', 'AdaptiveRun', 'run_adaptive', 'track_adaptive']


class AdaptiveInverse:
    """Model inverse (polarization in, field out) that re-identifies its model between runs.

    Parameters
    ----------
    model : HysteresisModel
        The starting model (identified once, as for the fixed inverse).
    gain : float
        The rod's static gain ``gamma_r / k`` (m per C/m^2).
    E_max : float
        Field limit (V/m); the filter clamps to ``[0, E_max]``.
    N, Ee_max
        Grid of the re-identified general densities.
    """

    def __init__(self, model: HysteresisModel, *, gain: float, E_max: float, N: int = 32,
                 Ee_max: float = 1.2e6) -> None:
        self.gain, self.E_max, self.N, self.Ee_max = float(gain), float(E_max), int(N), Ee_max
        self.model = model
        self.filter = InverseFilter('model', model, E_min=0.0, E_max=self.E_max)
        self._fields: List[float] = []        # since the last conditioning: applied fields
        self._conditioning = 0                # how many of them were conditioning
        self._measured: List[float] = []      # y after each applied field (tracking only)
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix='afm-adaptive')
        self._pending: Optional[Future] = None
        self.update_seconds: List[float] = []
        self.fits: List[identify.FitResult] = []      # the accepted ones
        self.refusals: List[str] = []

    def follow(self, fields: np.ndarray) -> None:
        """Follow the conditioning fields the stage got (through ``E_max``); swap if ready."""
        if self._pending is not None and self._pending.done():
            self._swap(self._pending.result())
        self._fields = [float(e) for e in fields]
        self._conditioning = len(self._fields)
        self._measured = []
        self.filter.follow(fields)

    def step(self, polarization: float) -> float:
        """Return the field (V/m) for the target polarization (C/m^2)."""
        field = self.filter.step(polarization)
        self._fields.append(field)
        return field

    def observe(self, measurement: float) -> None:
        """Record the displacement (m) the last field produced."""
        self._measured.append(float(measurement))

    @property
    def model_polarization(self) -> float:
        """Return the model's polarization in its current state (C/m^2)."""
        return self.filter.model_polarization

    def start_update(self) -> None:
        """Fit the last run in the worker thread (no-op while a fit is running)."""
        if self._pending is not None and not self._pending.done():
            return
        n = len(self._measured)
        fields = np.asarray(self._fields[:self._conditioning + n])
        measured = np.r_[np.zeros(self._conditioning), self._measured]
        self._pending = self._worker.submit(self._fit, fields, measured, self._conditioning)

    def _fit(self, fields: np.ndarray, measured: np.ndarray,
             skip: int) -> Tuple[Optional[identify.FitResult], str]:
        """Return the new fit and '' if it is accepted, else (fit or None, the reason)."""
        t0 = time.perf_counter()
        use = np.zeros(fields.size, dtype=bool)
        use[skip:] = True
        try:
            fit = identify.fit_general(fields, measured / self.gain, N=self.N,
                                       Ee_max=self.Ee_max, use=use)
        except (AfmStageError, ValueError) as err:     # an update never stops the inverse
            return None, f'update failed: {err}'
        finally:
            self.update_seconds.append(time.perf_counter() - t0)
        # Acceptance: the new model must explain the window better than the running one
        # (a solver that stopped at its evaluation limit has usually still improved it).
        running = RelayHysteresis(self.model).run(fields)[use] - measured[use] / self.gain
        old = float(np.sqrt(np.mean(running ** 2)))
        if not fit.residual < old:
            return fit, f'refused: residual {fit.residual:.4g} >= running model {old:.4g} C/m^2'
        return fit, ''

    def wait(self) -> None:
        """Block until the running fit (if any) has finished."""
        if self._pending is not None:
            self._pending.result()

    def _swap(self, outcome: Tuple[Optional[identify.FitResult], str]) -> None:
        fit, refusal = outcome
        self._pending = None
        if fit is None or refusal:
            self.refusals.append(refusal)     # keep the running model
            return
        self.fits.append(fit)
        self.model = fit.model
        self.filter = InverseFilter('model', fit.model, E_min=0.0, E_max=self.E_max)

    def close(self) -> None:
        """Stop the worker thread."""
        self._worker.shutdown(wait=True)


@dataclass
class AdaptiveRun:
    """Residuals (m) of the fixed and the adaptive inverse, run by run, and their stages' heat."""

    fixed: List[float]
    adaptive: List[float]
    temperature: List[float]
    update_seconds: List[float]
    initial_fit: identify.FitResult


def _track(stage: Stage, inverse, frequency: float, amplitude: float, gain: float,
           E_max: float) -> float:
    u0 = condition(stage, frequency, E_max, inverse)
    rise = triangle(frequency, amplitude, TRACKING_PERIODS, stage.period)
    measured = np.empty(rise.size)
    for k, target in enumerate(ahead(rise) / gain + inverse.model_polarization):
        measured[k] = stage.measurement
        sample = stage.advance(inverse.step(target))
        if isinstance(inverse, AdaptiveInverse):
            inverse.observe(sample.measurement)
    return float(np.sqrt(np.mean((measured - (u0 + rise)) ** 2)))


def track_adaptive(stage: Stage, model: HysteresisModel, frequency: float, amplitude: float,
                   *, learning_runs: int = 1, N: int = 32, Ee_max: float = 1.2e6) -> float:
    """Track as :func:`afm_controllers.loop.open_loop.track` does, after ``learning_runs`` updates.

    The adaptive inverse starts from ``model``, tracks ``learning_runs`` times
    (re-identifying after each), then once more; returns that run's residual (m).
    """
    gain, E_max = stage.actuator.static_gain, stage.limits.E_max
    inverse = AdaptiveInverse(model, gain=gain, E_max=E_max, N=N, Ee_max=Ee_max)
    try:
        for _ in range(learning_runs):
            _track(stage, inverse, frequency, amplitude, gain, E_max)
            inverse.start_update()
            inverse.wait()
        return _track(stage, inverse, frequency, amplitude, gain, E_max)
    finally:
        inverse.close()


def run_adaptive(make_stage: Callable[[], Stage], *, frequency: float = 2.79,
                 amplitude_fraction: float = 0.6, runs: int = 8, N: int = 32,
                 Ee_max: float = 1.2e6, wait: bool = True,
                 on_run: Optional[Callable[[], None]] = None) -> AdaptiveRun:
    """Compare the fixed and the adaptive inverse over ``runs`` tracking runs.

    ``make_stage`` builds the (drifting) truth stage; it is called twice, so
    both inverses see the same stage and drift law.  Both start from one model
    identified on a triangle-field run at ``frequency`` (from the depoled
    stage).  With ``wait`` each update finishes before the next run (a
    reproducible comparison); without it a run uses whatever model is ready.
    ``on_run()`` is called after each pair of runs.
    """
    stages = [make_stage(), make_stage()]
    gain = stages[0].actuator.static_gain
    E_max = stages[0].limits.E_max
    ident = [drive(s, triangle(frequency, E_max, 4, s.period)) for s in stages]
    one_period = int(round(1.0 / (frequency * stages[0].period)))
    travel = float(np.ptp(ident[0]['measurement'][one_period:]))
    fit = identify_from_runs([(ident[0]['time'], ident[0]['field'], ident[0]['measurement'])],
                             gain, which=0, N=N, Ee_max=Ee_max)
    fixed = InverseFilter('model', fit.model, E_min=0.0, E_max=E_max)
    adaptive = AdaptiveInverse(fit.model, gain=gain, E_max=E_max, N=N, Ee_max=Ee_max)
    fixed.follow(ident[0]['field'])
    adaptive.filter.follow(ident[1]['field'])
    out = AdaptiveRun([], [], [], adaptive.update_seconds, fit)
    try:
        for _ in range(runs):
            amplitude = amplitude_fraction * travel
            out.fixed.append(_track(stages[0], fixed, frequency, amplitude, gain, E_max))
            out.adaptive.append(_track(stages[1], adaptive, frequency, amplitude, gain, E_max))
            out.temperature.append(stages[1].temperature)
            adaptive.start_update()
            if wait:
                adaptive.wait()
            if on_run is not None:
                on_run()
    finally:
        adaptive.close()
    return out
