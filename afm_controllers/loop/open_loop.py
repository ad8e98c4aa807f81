"""The thesis's open-loop inverse experiment (Chapter 7) on the virtual stage.

Section 7.1's design, step by step, on one truth stage whose drift (Figure
7.7's non-repeatability) carries over from run to run:

1. **Record** triangle-field runs ``0 -> E_max -> 0`` at 0.279, 2.79 and
   27.9 Hz (:data:`IDENTIFICATION_RUNS`).
2. **Identify** a model from the recorded field and measured displacement
   (:func:`identify_from_runs`): the lumped rod (3.63)-(3.68) turns
   displacement into polarization, quasi-statically ``P = y / (gamma_r / k)``
   or by inverting its ODE (``polarization_from_displacement`` of
  :mod:`afm_stage_sim.identification.estimators`),
   then general densities (3.15) are fitted -- as the thesis does in Chapter 4 --
   one model per rate (each fitted on its run, with the runs before it as
   history): the truth has thermal activation, and a rate-independent model
   fits one rate at a time.
3. **Track** the triangle displacements of Table 7.1 (:data:`CASES`: the
   thesis's amplitudes as fractions of its 48.02 um travel, applied to this
   stage's travel) open loop, once with the model inverse and once with linear
   scaling ``E = (u_d - u_0) E_max / travel`` (the travel measured in the
   first 0.279 Hz run, as a manufacturer's specification would state it).
   Before each run the stage is conditioned by one triangle ``0 -> E_max ->
   0`` -- which wipes out the history below ``E_max`` -- and held at 0 for
   :data:`SETTLE_STEPS` periods; the filter's model follows the same fields,
   so model and stage start from matching states; the desired displacement
   rises from the displacement ``u_0`` that conditioning leaves, and the model
   is asked for the same rise in polarization.
4. **Residual** of each run: ``R = [mean (y_k - u_d,k)^2]^(1/2)`` over the
   tracking samples (um), for the model and for linear scaling, and their
   ratio (the thesis: 0.14-0.36); optionally also with an ``adaptive``
   tracker (:func:`afm_controllers.loop.adaptive.track_adaptive`).
5. **Repeat** the 0.279 Hz and 27.9 Hz identification runs after the
   experiment and report how far they moved (Figure 7.7: R = 1.51 and 1.97).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from afm_controllers.filters.inverse_filter import InverseFilter
from afm_stage_sim.hysteresis.model import HysteresisModel
from afm_stage_sim.identification import estimators as identify
from afm_stage_sim.identification.thermal import fit_thermal
from afm_stage_sim.plant.stage import Stage, run_open_loop

__all__ = ['IDENTIFICATION_RUNS', 'CASES', 'THESIS_TABLE_71', 'THESIS_TRAVEL', 'triangle',
           'drive', 'condition', 'ahead', 'identify_from_runs', 'identify_thermal_from_runs',
           'track_model', 'track', 'Case', 'Experiment',
           'run_experiment']

#: Identification runs: (frequency Hz, periods).
IDENTIFICATION_RUNS: Tuple[Tuple[float, int], ...] = ((0.279, 2), (2.79, 4), (27.9, 10))

#: The thesis's actuator travel (um): its linear factor 0.686 um per unit of its 0..70 drive.
THESIS_TRAVEL = 48.02

#: Table 7.1: frequency (Hz), amplitude (um), model and linear residuals (um).
THESIS_TABLE_71: Tuple[Tuple[float, float, float, float], ...] = (
    (0.279, 40.56, 0.7934, 3.1425), (0.279, 27.04, 0.4836, 1.8070),
    (2.79, 33.80, 0.8145, 3.1123), (2.79, 27.04, 0.9283, 2.5665),
    (27.9, 27.04, 0.9083, 6.2826), (27.9, 20.28, 0.9954, 4.8981))

#: The six cases: (frequency Hz, amplitude as a fraction of the travel).
CASES: Tuple[Tuple[float, float], ...] = tuple((f, a / THESIS_TRAVEL)
                                               for f, a, _, _ in THESIS_TABLE_71)

#: Periods of each tracking run (after one conditioning triangle).
TRACKING_PERIODS = 2


def triangle(frequency: float, amplitude: float, periods: int, period: float) -> np.ndarray:
    """Return a triangle ``0 -> amplitude -> 0``, ``periods`` times, sampled every ``period`` s.

    Examples
    --------
    >>> triangle(1.0, 2.0, 1, 0.25)
    array([0., 1., 2., 1.])
    """
    t = np.arange(int(round(periods / (frequency * period)))) * period
    phase = (t * frequency) % 1.0
    return amplitude * np.where(phase < 0.5, 2.0 * phase, 2.0 - 2.0 * phase)


def drive(stage: Stage, fields: np.ndarray,
          reference: Optional[np.ndarray] = None) -> Dict[str, np.ndarray]:
    """Apply ``fields`` (V/m) to the stage; return the run in the bag's arrays.

    As in the closed loop: ``field[k]`` is held over ``[t_k, t_{k+1})`` and the
    state arrays are at ``t_k`` (:data:`afm_msgs_py.bag.runs.RUN_ARRAYS`).
    """
    run = run_open_loop(stage, fields)
    ref = np.full(fields.size, np.nan) if reference is None else reference
    return {'time': run.time[:-1], 'reference': ref, 'measurement': run.measurement[:-1],
            'displacement': run.displacement[:-1], 'velocity': run.velocity[:-1],
            'polarization': run.polarization[:-1], 'field': run.field[1:],
            'temperature': run.temperature[:-1], 'command': run.field[1:],
            'clamped': run.clamped[1:].astype(float)}


def identify_from_runs(runs: Sequence[Tuple[np.ndarray, np.ndarray, np.ndarray]],
                       gain: float, *, which: int, N: int = 64,
                       dynamic: Optional[Tuple[float, ...]] = None,
                       samples_per_period: int = 2000, Ec_max: float = 4.0e6,
                       Ee_max: float = 1.2e6, max_evaluations: int = 500,
                       progress: Optional[identify.Progress] = None) -> identify.FitResult:
    """Fit general densities to run ``which`` of recorded runs ``(t, field, measurement)``.

    The runs must follow each other on the stage from its depoled start: the
    runs up to ``which`` are the field history the model runs through, and run
    ``which`` alone enters the objective (``use``) -- a rate-independent model
    fits one rate of a rate-dependent stage.  ``field[k]`` pairs with
    ``measurement[k+1]`` (the displacement it produced).  Each run is thinned to
    about ``samples_per_period`` samples per triangle period.  ``dynamic`` =
    the lumped rod's ``(m, c, k, gamma_r)`` inverts the rod's ODE; otherwise
    ``P = y / gain``.  ``max_evaluations`` is above :func:`identify.fit_general`'s
    200: a 27.9 Hz run at N = 32 needed 351 (scipy 1.17) to meet ``ftol``.
    """
    fields, polarizations, used = [], [], []
    for index, (t, E, y) in enumerate(runs[:which + 1]):
        period = float(np.median(np.diff(t)))
        if dynamic is not None:
            P = identify.polarization_from_displacement(y, period, rod=dynamic)
        else:
            P = y / gain
        turns = max(1, int(np.sum(np.diff(np.sign(np.diff(E))) != 0)))
        step = max(1, int(E.size / max(turns / 2.0, 1.0) / samples_per_period))
        fields.append(E[:-1][::step])
        polarizations.append(P[1:][::step])
        used.append(np.full(fields[-1].size, index == which))
    return identify.fit_general(np.concatenate(fields), np.concatenate(polarizations), N=N,
                                Ec_max=Ec_max, Ee_max=Ee_max, use=np.concatenate(used),
                                max_evaluations=max_evaluations, progress=progress)


def identify_thermal_from_runs(runs: Sequence[Tuple[np.ndarray, np.ndarray, np.ndarray]],
                               gain: float, *, N: int = 24,
                               dynamic: Optional[Tuple[float, ...]] = None,
                               samples_per_period: int = 2000, Ec_max: float = 4.0e6,
                               Ee_max: float = 1.2e6,
                               progress: Optional[identify.Progress] = None) -> identify.FitResult:
    """Fit one thermally activated model (2.8)-(2.14) to all recorded runs at once.

    Unlike :func:`identify_from_runs` the runs keep their sampling rate (the
    relaxation ODE steps with it); about ``samples_per_period`` samples per
    triangle period of each run enter the objective, so every rate weighs alike.
    """
    fields, polarizations, periods, used = [], [], [], []
    for t, E, y in runs:
        period = float(np.median(np.diff(t)))
        P = identify.polarization_from_displacement(y, period, rod=dynamic) \
            if dynamic is not None else y / gain
        turns = max(1, int(np.sum(np.diff(np.sign(np.diff(E))) != 0)))
        step = max(1, int(E.size / max(turns / 2.0, 1.0) / samples_per_period))
        fields.append(E[:-1])
        polarizations.append(P[1:])
        periods.append(np.full(E.size - 1, period))
        mask = np.zeros(E.size - 1, dtype=bool)
        mask[::step] = True
        used.append(mask)
    return fit_thermal(np.concatenate(fields), np.concatenate(polarizations),
                       np.concatenate(periods), N=N, Ec_max=Ec_max, Ee_max=Ee_max,
                       use=np.concatenate(used), progress=progress)


@dataclass
class Case:
    """One tracking case of Table 7.1 on the virtual stage (SI units, residuals in m)."""

    frequency: float
    amplitude: float
    model_residual: float
    linear_residual: float
    runs: Dict[str, Dict[str, np.ndarray]] = field(default_factory=dict, repr=False)
    adaptive_residual: Optional[float] = None
    thermal_residual: Optional[float] = None

    @property
    def thermal_ratio(self) -> Optional[float]:
        """Return thermal model / linear residual, if the thermal model was tracked."""
        if self.thermal_residual is None:
            return None
        return self.thermal_residual / self.linear_residual

    @property
    def ratio(self) -> float:
        """Return model / linear residual (the thesis: 0.14-0.36; goal <= 0.10)."""
        return self.model_residual / self.linear_residual


#: Periods of zero field after conditioning: the rod's ringing (3.9 kHz, zeta 0.05) decays.
SETTLE_STEPS = 50


def condition(stage: Stage, frequency: float, E_max: float, inverse: Optional[Any]) -> float:
    """Drive one triangle 0 -> E_max -> 0, then 0; return the displacement left (m).

    ``inverse`` (anything with ``follow(fields)``) follows the same fields.
    """
    fields = np.r_[triangle(frequency, E_max, 1, stage.period), np.zeros(SETTLE_STEPS)]
    run_open_loop(stage, fields)
    if inverse is not None:
        inverse.follow(fields)
    return stage.measurement


def ahead(rise: np.ndarray) -> np.ndarray:
    """Return the desired rise shifted one step earlier, the last value repeated.

    ``field[k]``, held over ``[t_k, t_k+1)``, should produce the displacement
    desired at ``t_k+1``.
    """
    return np.r_[rise[1:], rise[-1]]


def track_model(stage: Stage, model: Optional[HysteresisModel], frequency: float,
                amplitude: float, *, E_max: float, travel: float,
                gain: float) -> Tuple[Dict[str, np.ndarray], float]:
    """Track a triangle of ``amplitude`` (m) with the model inverse, or linear scaling.

    ``model=None``: linear scaling.  A model with thermal parameters is inverted
    rate dependently (one step of the stage's period per sample).  Returns the
    run and its residual (m).
    """
    inverse = None if model is None else InverseFilter('model', model, E_min=0.0, E_max=E_max,
                                                       period=stage.period)
    u0 = condition(stage, frequency, E_max, inverse)
    rise = triangle(frequency, amplitude, TRACKING_PERIODS, stage.period)
    desired = u0 + rise
    if inverse is not None:
        target = ahead(rise) / gain + inverse.model_polarization
        fields = np.array([inverse.step(p) for p in target])
    else:
        fields = np.clip(ahead(rise) * E_max / travel, 0.0, E_max)
    run = drive(stage, fields, desired)
    return run, float(np.sqrt(np.mean((run['measurement'] - desired) ** 2)))


def track(stage: Stage, model, frequency: float, amplitude: float, *, E_max: float,
          travel: float, gain: float) -> Case:
    """Track a triangle displacement of ``amplitude`` (m) open loop, model then linear."""
    runs = {}
    residuals = {}
    for kind, which in (('model', model), ('linear', None)):
        runs[kind], residuals[kind] = track_model(stage, which, frequency, amplitude,
                                                  E_max=E_max, travel=travel, gain=gain)
    return Case(frequency, amplitude, residuals['model'], residuals['linear'], runs)


@dataclass
class Experiment:
    """Everything the experiment measured (SI units)."""

    fits: Dict[float, identify.FitResult]
    thermal_fit: Optional[identify.FitResult]
    travel: float
    E_max: float
    cases: List[Case]
    identification: List[Dict[str, np.ndarray]]
    repeats: List[Dict[str, np.ndarray]]
    repeat_residuals: List[float]


#: An extra tracking method run after each case: (stage, model, frequency, amplitude) -> R.
Tracker = Callable[[Stage, HysteresisModel, float, float], float]


def run_experiment(stage: Stage, *, E_max: float, N: int = 64, dynamic: bool = False,
                   Ee_max: float = 1.2e6, adaptive: Optional[Tracker] = None,
                   thermal_N: Optional[int] = None,
                   record: Optional[Callable[[str, Dict[str, np.ndarray]],
                                             Dict[str, np.ndarray]]] = None,
                   progress: Optional[Callable[[str], None]] = None) -> Experiment:
    """Run steps 1-5 of the module docstring on ``stage`` (which keeps its drift state).

    ``record(name, arrays)`` is called with every identification run and
    returns the ``time``, ``field`` and ``measurement`` arrays identification
    uses -- the command line writes the run as a bag and returns what it reads
    back from it.  ``thermal_N``: also fit one thermally activated model at that
    quadrature size to all runs (:func:`identify_thermal_from_runs`) and track
    every case with its rate-dependent inverse.
    """
    say = progress or (lambda text: None)
    gain = stage.actuator.static_gain
    ident: List[Dict[str, np.ndarray]] = []
    recorded: List[Dict[str, np.ndarray]] = []
    # The stage starts depoled, as the model's history does: the first ramp poles it.
    for frequency, periods in IDENTIFICATION_RUNS:
        say(f'recording the {frequency} Hz identification run')
        run = drive(stage, triangle(frequency, E_max, periods, stage.period))
        ident.append(run)
        recorded.append(record(f'identification_{frequency:g}Hz', run) if record else run)
    first = ident[0]
    one_period = int(round(1.0 / (IDENTIFICATION_RUNS[0][0] * stage.period)))
    travel = float(np.ptp(first['measurement'][one_period:]))
    rod = stage.actuator.design_plant() if dynamic else None
    runs = [(r['time'], r['field'], r['measurement']) for r in recorded]
    fits = {}
    for which, (frequency, _) in enumerate(IDENTIFICATION_RUNS):
        say(f'identifying general densities from the {frequency} Hz run')
        fits[frequency] = identify_from_runs(runs, gain, which=which, N=N, dynamic=rod,
                                             Ee_max=Ee_max)
    thermal_fit = None
    if thermal_N is not None:
        say(f'identifying one thermally activated model (N = {thermal_N}) from all runs')
        thermal_fit = identify_thermal_from_runs(runs, gain, N=thermal_N, dynamic=rod,
                                                 Ee_max=Ee_max)
    cases = []
    for frequency, fraction in CASES:
        say(f'tracking {fraction * travel * 1e6:.2f} um at {frequency} Hz')
        cases.append(track(stage, fits[frequency].model, frequency, fraction * travel,
                           E_max=E_max, travel=travel, gain=gain))
        if thermal_fit is not None:
            say('... and with the thermal model inverse')
            run, cases[-1].thermal_residual = track_model(
                stage, thermal_fit.model, frequency, fraction * travel, E_max=E_max,
                travel=travel, gain=gain)
            cases[-1].runs['thermal'] = run
        if adaptive is not None:
            say('... and with the adaptive inverse')
            cases[-1].adaptive_residual = adaptive(stage, fits[frequency].model, frequency,
                                                   fraction * travel)
    repeats, repeat_residuals = [], []
    for index in (0, 2):
        frequency, periods = IDENTIFICATION_RUNS[index]
        say(f'repeating the {frequency} Hz identification run')
        condition(stage, IDENTIFICATION_RUNS[0][0], E_max, None)
        run = drive(stage, triangle(frequency, E_max, periods, stage.period))
        repeats.append(run)
        # The last period of each: the first one of the first run poled the stage.
        last = int(round(1.0 / (frequency * stage.period)))
        before, after = ident[index]['measurement'][-last:], run['measurement'][-last:]
        repeat_residuals.append(float(np.sqrt(np.mean((after - before) ** 2))))
    return Experiment(fits, thermal_fit, travel, E_max, cases, ident, repeats, repeat_residuals)
