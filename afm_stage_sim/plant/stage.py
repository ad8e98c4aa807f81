"""The truth stage: HEM + actuator (rod or shell) + sensor + amplifier limits + drift.

One control step (thesis Figure 6.1, docs/architecture.md, "Data flow"): the field
command ``E_k`` is clamped to the amplifier limits ``[E_min, E_max]`` and held
over ``[t_k, t_{k+1})``; the hysteresis gives ``P_k = HEM(E_k)`` (relay model,
or thermal activation advanced by the period); the actuator integrates
``m u'' + c u' + k u = gamma_r P`` (the lumped rod; or the complete rod, or the
cylindrical shell) over the period in ``substeps`` steps; the sensor adds
``s + n`` to the tip displacement for the measurement ``y_{k+1}``.  Noise never
enters the plant state.

Drift (off by default) makes runs non-repeatable the way the thesis's
Figure 7.7 shows: a temperature rise ``theta`` (K) of the stack, driven by the
electrical power density ``|E dP/dt|`` (W/m^3),
``d theta/dt = (h |E dP/dt| - theta) / tau_theta`` (backward Euler), scales the
polarization that drives the actuator by ``1 + kappa theta`` -- the same as scaling
the density amplitude ``C`` and ``1/eta`` of the model.  The temperature
carries over between runs on the same stage, so a repeated run differs.

:func:`run_open_loop` is the offline engine of an open-loop experiment: the
same :class:`Stage` the ``stage_sim`` node steps, so a lockstep run of the node
and the offline run of the same field sequence give the same samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import List, NamedTuple, Optional

import numpy as np
import numpy.typing as npt

from afm_stage_sim._validation import as_float_array
from afm_stage_sim.errors import ModelError
from afm_stage_sim.hysteresis.hem import RelayHysteresis
from afm_stage_sim.hysteresis.model import HysteresisModel
from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
from afm_stage_sim.plant.rod import LinearActuator, Rod, RodParameters
from afm_stage_sim.plant.sensor import Sensor, SensorParameters

__all__ = ['poling_history', 'AmplifierLimits', 'DriftParameters', 'StageSample', 'Stage',
           'OpenLoopRun', 'run_open_loop']


#: Periods of a poling history the actuator follows (its end: the rod settles in them).
POLING_SETTLE = 2000


def poling_history(field: float, rest: float, period: float) -> np.ndarray:
    """Return the fields of a poling: ``0 -> field -> 0`` in 1 s, then ``rest`` s at 0 (V/m).

    Sampled every ``period`` s: what :meth:`Stage.pole` drives a stack through, and what
    an inverse filter's model follows to start in the stack's state.
    """
    if not (math.isfinite(field) and math.isfinite(rest) and rest >= 0.0):
        raise ModelError(f'poling needs a finite field and rest >= 0 s, got {field!r} V/m, '
                         f'{rest!r} s')
    half = max(int(round(0.5 / period)), 1)
    return np.concatenate([np.linspace(0.0, field, half), np.linspace(field, 0.0, half),
                           np.zeros(int(round(rest / period)))])


@dataclass(frozen=True)
class AmplifierLimits:
    """Field limits of the amplifier (V/m); commands outside are clamped and counted."""

    E_min: float = -3.0e6
    E_max: float = 3.0e6

    def __post_init__(self) -> None:
        """Validate ``E_min < E_max``, both finite."""
        if not (np.isfinite(self.E_min) and np.isfinite(self.E_max)) or \
                not self.E_min < self.E_max:
            raise ModelError(f'amplifier limits need finite E_min < E_max, got '
                             f'E_min = {self.E_min!r}, E_max = {self.E_max!r} V/m')


@dataclass(frozen=True)
class DriftParameters:
    """Slow thermal drift of the stage (off by default).

    Attributes
    ----------
    enabled : bool
    heating : float
        ``h``: steady temperature rise per power density (K m^3 / W).
    time_constant : float
        ``tau_theta`` (s).
    coefficient : float
        ``kappa``: relative change of the polarization drive per kelvin (1/K).
    initial_temperature : float
        ``theta`` at start (K above ambient).
    """

    enabled: bool = False
    heating: float = 1.0e-6
    time_constant: float = 30.0
    coefficient: float = 5.0e-3
    initial_temperature: float = 0.0

    def __post_init__(self) -> None:
        """Validate ranges."""
        for name in ('heating', 'time_constant', 'coefficient', 'initial_temperature'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not np.isfinite(value):
                raise ModelError(f'drift.{name} must be a finite number, got {value!r}')
        if self.time_constant <= 0 or self.heating < 0:
            raise ModelError('drift.time_constant must be > 0 s and drift.heating >= 0')

    def with_values(self, **changes) -> 'DriftParameters':
        """Return a copy with some fields changed (validated)."""
        return replace(self, **changes)


class StageSample(NamedTuple):
    """One step's outcome, at time ``t_{k+1} = step * period``."""

    step: int
    measurement: float          # y = u + s + n (m)
    displacement: float         # u, tip displacement (m)
    velocity: float             # du/dt (m/s)
    polarization: float         # P = HEM(E) (C/m^2)
    field: float                # E applied after clamping (V/m)
    temperature: float          # drift theta (K)
    clamped: bool               # the command was outside the amplifier limits


_make_sample = StageSample._make


class Stage:
    """The simulated truth stage, stepped one control period at a time.

    Parameters
    ----------
    model : HysteresisModel
        The truth hysteresis (with ``thermal`` for rate dependence).
    period : float
        Control period (s).
    rod : RodParameters
        Of the default actuator, a rod.
    sensor : SensorParameters
    limits : AmplifierLimits
    drift : DriftParameters
    rod_model, elements, substeps, integrator
        Passed to :class:`afm_stage_sim.plant.rod.Rod`.
    actuator : LinearActuator, optional
        A built actuator instead (:class:`afm_stage_sim.plant.shell.Shell`),
        stepped at ``period``.

    Examples
    --------
    >>> from afm_stage_sim.hysteresis.schema import model_from_parameters
    >>> stage = Stage(model_from_parameters({'hysteresis.N_i': 24, 'hysteresis.N_j': 24}),
    ...               period=1e-4)
    >>> sample = stage.advance(2.5e6)
    >>> sample.step, sample.field
    (1, 2500000.0)
    """

    def __init__(self, model: HysteresisModel, period: float, *,
                 rod: Optional[RodParameters] = None, sensor: Optional[SensorParameters] = None,
                 limits: Optional[AmplifierLimits] = None,
                 drift: Optional[DriftParameters] = None, rod_model: str = 'lumped',
                 elements: int = 8, substeps: int = 10, integrator: str = 'trapezoid',
                 actuator: Optional[LinearActuator] = None) -> None:
        self.model = model
        self.period = float(period)
        if actuator is None:
            actuator = Rod(rod or RodParameters(), self.period, substeps, model=rod_model,
                           elements=elements, integrator=integrator)
        elif rod is not None:
            raise ModelError('give either an actuator or rod parameters, not both')
        elif abs(actuator.period - self.period) > 1e-12 * self.period:
            raise ModelError(f'the actuator steps {actuator.period!r} s, the stage '
                             f'{self.period!r} s: build it with the stage\'s period')
        #: The rod or the shell (:class:`afm_stage_sim.plant.rod.LinearActuator`).
        self.actuator = actuator
        self.sensor = Sensor(sensor or SensorParameters(), self.period)
        self.limits = limits or AmplifierLimits()
        self.drift = drift or DriftParameters()
        self._thermal = model.thermal is not None
        self.hysteresis = ThermalHysteresis(model) if self._thermal else RelayHysteresis(model)
        self.step_index = 0
        self.clamp_count = 0
        self.temperature = self.drift.initial_temperature
        self._P = self._initial_polarization()
        self._field = 0.0
        self._measurement = self.sensor.measure(self.actuator.displacement, 0)

    def _initial_polarization(self) -> float:
        return self.hysteresis.polarization

    @property
    def time(self) -> float:
        """Return the simulation time ``t_k = k * period`` (s)."""
        return self.step_index * self.period

    @property
    def polarization(self) -> float:
        """Return the polarization ``P`` of the last step (C/m^2)."""
        return self._P

    @property
    def field(self) -> float:
        """Return the field applied over the last step (V/m; NaN when driven by P)."""
        return self._field

    @property
    def measurement(self) -> float:
        """Return the current measurement ``y_k`` (m)."""
        return self._measurement

    def pole(self, field: float, rest: float = 10.0) -> None:
        """Pole the stack before ``t = 0``: ``0 -> field -> 0`` in 1 s, then ``rest`` s at 0.

        A stack leaves its maker poled: at rest it sits at its remanent polarization, not
        the virgin state the model starts in.  The hysteresis (with its thermal
        relaxation) and the actuator follow this history; the time, the sensor's stream,
        the drift and the counters do not: the run starts at ``t = 0`` from there.
        """
        E = poling_history(field, rest, self.period)
        if self._thermal:
            P = self.hysteresis.run(E, self.period)  # type: ignore[call-arg]
        else:
            P = self.hysteresis.run(E)  # type: ignore[call-arg]
        step = self.actuator.step
        # The rod settles within milliseconds: it follows only the history's end.
        for p in P[-POLING_SETTLE:].tolist():
            step(p)
        self._P = float(P[-1]) if P.size else self._P
        self._measurement = self.sensor.measure(self.actuator.displacement, 0)

    def set_limits(self, limits: AmplifierLimits) -> None:
        """Change the amplifier limits (live)."""
        self.limits = limits

    def set_drift(self, drift: DriftParameters) -> None:
        """Change the drift parameters (live); the temperature state is kept."""
        self.drift = drift

    def advance(self, field: float) -> StageSample:
        """Hold ``field`` (V/m) over one period; return the sample at ``t_{k+1}``.

        Raises :class:`ModelError` for a non-finite field (the state is untouched).
        """
        e = float(field)
        if not math.isfinite(e):
            raise ModelError(f'field command must be finite, got {field!r}')
        clamped = False
        if e < self.limits.E_min:
            e, clamped = self.limits.E_min, True
        elif e > self.limits.E_max:
            e, clamped = self.limits.E_max, True
        if clamped:
            self.clamp_count += 1
        if self._thermal:
            P = self.hysteresis.step(e, self.period)  # type: ignore[call-arg]
        else:
            P = self.hysteresis.step(e)  # type: ignore[call-arg]
        return self._drive(P, e, clamped)

    def advance_block(self, fields: npt.ArrayLike) -> List[StageSample]:
        """Hold each field (V/m) for one period in turn; return the samples.

        The same samples, bit for bit, as :meth:`advance` called for each field
        (tested), and faster: the hysteresis runs the whole block in one
        compiled call instead of one call path per period (``afm-stage-bench``
        prints both side by side).  The fields are checked
        before the first period: a non-finite one raises :class:`ModelError` with
        the state untouched.
        """
        E = np.asarray(fields, dtype=float)
        if E.ndim != 1:
            raise ModelError(f'fields must be one-dimensional, got shape {E.shape}')
        if E.size == 0:
            return []
        bad = np.flatnonzero(~np.isfinite(E))
        if bad.size:
            raise ModelError(f'field command must be finite, got {float(E[bad[0]])!r} at '
                             f'index {int(bad[0])}')
        low, high = self.limits.E_min, self.limits.E_max
        below, above = E < low, E > high
        e = np.where(below, low, np.where(above, high, E))
        clamped = below | above
        self.clamp_count += int(np.count_nonzero(clamped))
        if self._thermal:
            P = self.hysteresis.run(e, self.period)  # type: ignore[call-arg]
        else:
            P = self.hysteresis.run(e)  # type: ignore[call-arg]
        drive = self._drive
        return [drive(p, f, c) for p, f, c in zip(P.tolist(), e.tolist(), clamped.tolist())]

    def advance_polarization(self, polarization: float) -> StageSample:
        """Drive the actuator with ``P`` (C/m^2) directly for one period, no hysteresis.

        The thesis's "no disturbance d" case (Section 5.2): the inverse filter
        and the forward polarization model are both removed.  ``field`` in the
        sample is NaN.
        """
        P = float(polarization)
        if not math.isfinite(P):
            raise ModelError(f'polarization command must be finite, got {polarization!r}')
        return self._drive(P, math.nan, False)

    def commit_steps(self, steps: int, *, polarization: float, field: float,
                     measurement: float, clamped: int) -> None:
        """Account for ``steps`` periods a compiled loop ran on this stage's parts.

        The loop stepped the hysteresis, the actuator and the sensor's stream in
        place (:mod:`afm_controllers.loop.loop_kernel`); this sets what the stage
        itself keeps: the step count, the last ``P`` (C/m^2), field (V/m) and
        measurement (m), and the clamped periods.
        """
        self.step_index += int(steps)
        self._P = float(polarization)
        self._field = float(field)
        self._measurement = float(measurement)
        self.clamp_count += int(clamped)

    def _drive(self, P: float, e: float, clamped: bool) -> StageSample:
        drive = P
        if self.drift.enabled:
            d = self.drift
            power = abs(e * (P - self._P) / self.period) if math.isfinite(e) else 0.0
            a = self.period / d.time_constant
            self.temperature = (self.temperature + a * d.heating * power) / (1.0 + a)
            drive = P * (1.0 + d.coefficient * self.temperature)
        self._P = P
        self._field = e
        u = self.actuator.step(drive)
        self.step_index += 1
        self._measurement = self.sensor.measure(u, self.step_index)
        # _make skips the generated __new__'s frame, a third of building a sample.
        return _make_sample((self.step_index, self._measurement, u, self.actuator.velocity, P, e,
                             self.temperature, clamped))


class OpenLoopRun(NamedTuple):
    """Arrays of an open-loop run: index 0 is the state before the first command."""

    time: np.ndarray
    measurement: np.ndarray
    displacement: np.ndarray
    velocity: np.ndarray
    polarization: np.ndarray
    field: np.ndarray
    temperature: np.ndarray
    clamped: np.ndarray


def run_open_loop(stage: Stage, fields: npt.ArrayLike) -> OpenLoopRun:
    """Apply a field sequence (V/m), one per period; return all samples.

    ``field[k]`` is the (clamped) field applied over ``[t_{k-1}, t_k)``
    (``field[0]`` is the field before the run, 0).
    """
    E = as_float_array('fields', fields, error=ModelError)
    n = E.size + 1
    out = {name: np.empty(n) for name in OpenLoopRun._fields}
    out['clamped'] = np.zeros(n, dtype=bool)
    out['time'][0] = stage.time
    out['measurement'][0] = stage.measurement
    out['displacement'][0] = stage.actuator.displacement
    out['velocity'][0] = stage.actuator.velocity
    out['polarization'][0] = stage.polarization
    out['field'][0] = stage.field
    out['temperature'][0] = stage.temperature
    samples = stage.advance_block(E)
    steps = np.fromiter((s.step for s in samples), dtype=float, count=E.size)
    out['time'][1:] = steps * stage.period
    for index, name in enumerate(StageSample._fields):
        if name != 'step':
            out[name][1:] = np.fromiter((s[index] for s in samples), dtype=out[name].dtype,
                                        count=E.size)
    return OpenLoopRun(**out)
