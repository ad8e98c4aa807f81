"""How well a run tracked: the figures of the thesis's Chapters 5-7, per run.

The one module of the figures of merit: ``afm-sim`` and ``afm-fidelity``
(:func:`tracking_errors`), every ``afm-sweep`` row (:func:`loop_figures`) and
``afm-compare`` on recorded runs (:func:`run_metrics`) take them from here.

* tracking error ``e_k = r_k - u_k`` (reference minus true displacement):
  RMS and max over the window ``[after, until]`` (after the transient);
* the residual (4.1), ``R = [1/N_d sum_k |u_k - r_k|^2]^(1/2)``, over the
  whole run, as Table 7.1 reports it for tracking;
* the error the controller saw, ``r_k - y_k`` (measured, with sensor noise);
* control effort: RMS and max of the field ``E_k`` (V/m) and RMS of the
  controller output (C/m^2);
* time in saturation (:func:`saturated`, the one definition): the steps at
  which the loop could not do what its law asked -- the stage clamped the field
  at the amplifier's limits ``[E_min, E_max]``, or the controller's output sat at
  its own limit ``[u_min, u_max]`` -- times the period;
* the stage's counters (clamps, late and rejected commands, watchdog trips) when
  recorded;
* for a sweep's row, the design's sampled margins and performance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Dict, Mapping, Optional, Tuple

import numpy as np

from afm_controllers.errors import ControllerError

if TYPE_CHECKING:
    from afm_controllers.loop.loop import ClosedLoopRun

__all__ = ['RunMetrics', 'run_metrics', 'as_row', 'tracking_errors', 'oscillation_rms',
           'saturated', 'command_limits', 'loop_figures']

_ALL = (-np.inf, np.inf)


def tracking_errors(run: 'ClosedLoopRun', after: float = 0.0) -> Tuple[float, float]:
    """Return ``(rms, max)`` of ``r - u`` (true displacement, m) for ``t >= after``."""
    sel = run.time >= after
    err = run.reference[sel] - run.displacement[sel]
    return float(np.sqrt(np.mean(err ** 2))), float(np.max(np.abs(err)))


def oscillation_rms(run: 'ClosedLoopRun', after: float, above: float) -> float:
    """Return the RMS (m) of the error ``r - u`` above ``above`` Hz for ``t >= after``.

    A limit cycle's share of the error, apart from a tracking lag: the lag lives at
    the reference's harmonics, so ``above`` is chosen past the ones that matter (the
    Hann-windowed spectrum, its power scaled back to the signal's).

    Examples
    --------
    An 80 Hz oscillation of amplitude 1 on a 1 Hz lag: the RMS above 20 Hz is 1/sqrt(2).

    >>> from types import SimpleNamespace
    >>> t = np.arange(0.0, 2.0, 1e-4)
    >>> run = SimpleNamespace(time=t, reference=np.sin(2 * np.pi * t) +
    ...                       np.sin(2 * np.pi * 80 * t), displacement=np.zeros_like(t))
    >>> round(oscillation_rms(run, 0.0, 20.0), 3)
    0.707
    """
    sel = run.time >= after
    err = run.reference[sel] - run.displacement[sel]
    if err.size < 8:
        return 0.0
    window = np.hanning(err.size)
    spectrum = np.fft.rfft((err - err.mean()) * window)
    freq = np.fft.rfftfreq(err.size, float(np.median(np.diff(run.time))))
    power = np.abs(spectrum[freq > above]) ** 2
    # Parseval, one-sided, corrected for the window's energy.
    return float(np.sqrt(2.0 * np.sum(power) / (err.size * np.sum(window ** 2))))


def saturated(clamped: np.ndarray, command: np.ndarray,
              limits: Tuple[float, float] = _ALL) -> np.ndarray:
    """Return, per step, whether the loop could not do what its law asked (module docstring).

    ``clamped``: the stage clamped the field at the amplifier's limits;
    ``command`` (C/m^2) with the controller's output ``limits`` ``(u_min, u_max)``:
    a command within 1e-9 of the larger limit's size of a limit sat at it.

    Examples
    --------
    >>> saturated(np.array([0, 1, 0, 0]), np.array([0.0, 0.0, 0.2, -0.1]), (-0.2, 0.2))
    array([False,  True,  True, False])
    """
    u_min, u_max = limits
    finite = [abs(v) for v in limits if math.isfinite(v)]
    span = 1e-9 * max(finite + [1.0])
    command = np.asarray(command, dtype=float)
    return np.asarray(clamped).astype(bool) | (command >= u_max - span) | \
        (command <= u_min + span)


def command_limits(controller: Any) -> Tuple[float, float]:
    """Return a controller's output limits ``(u_min, u_max)`` (C/m^2); none: infinite."""
    gains = getattr(controller, 'gains', None)
    return (float(getattr(controller, 'u_min', getattr(gains, 'u_min', -np.inf))),
            float(getattr(controller, 'u_max', getattr(gains, 'u_max', np.inf))))


def loop_figures(run: 'ClosedLoopRun', controller: Any, period: float,
                 after: float) -> Dict[str, float]:
    """Return a sweep row's figures of one run: tracking errors, saturation, design margins.

    ``saturated_s`` is :func:`saturated`'s steps times ``period`` (s).  The margins
    are the sampled loop's (:class:`afm_controllers.design.margins.LoopMargins`; NaN for
    on/off, which is not a linear law); ``performance`` is gamma (H-infinity) or
    the closed-loop H2 norm, NaN for the PI family.
    """
    rms, worst = tracking_errors(run, after)
    steps = saturated(run.clamped, run.command, command_limits(controller))
    margins = getattr(controller, 'margins', None)
    nan = float('nan')
    return {
        'rms_error_m': rms, 'max_error_m': worst,
        'saturated_s': float(np.count_nonzero(steps)) * period,
        'stable_gain_low': margins.gain_interval[0] if margins else nan,
        'stable_gain_high': margins.gain_interval[1] if margins else nan,
        'phase_margin_deg': margins.phase_margin if margins else nan,
        'disk_margin': margins.disk_margin if margins else nan,
        'performance': float(getattr(controller, 'performance', nan)),
    }


@dataclass(frozen=True)
class RunMetrics:
    """Figures of one run (SI units)."""

    steps: int
    duration: float
    rms_error: float
    max_error: float
    residual: float
    rms_measured_error: float
    rms_field: float
    max_field: float
    rms_command: float
    saturation_time: float
    clamps: int
    late_commands: int
    rejected_commands: int
    watchdog_trips: int


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if x.size else float('nan')


def _max_abs(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.max(np.abs(x))) if x.size else float('nan')


def _counter(counters: Mapping[str, Mapping[str, str]], *keys: str) -> int:
    stage = counters.get('stage_sim', {})
    return int(sum(int(float(stage.get(k, 0))) for k in keys))


def run_metrics(time: np.ndarray, reference: np.ndarray, displacement: np.ndarray,
                measurement: np.ndarray, field: np.ndarray, command: np.ndarray, *,
                after: float = 0.0, until: Optional[float] = None,
                limits: tuple = (-3.0e6, 3.0e6), controller_limits: tuple = _ALL,
                counters: Optional[Mapping[str, Mapping[str, str]]] = None) -> RunMetrics:
    """Return the figures of a run; arrays are per step ``t_k`` (see module docstring).

    ``limits`` are the amplifier's ``(E_min, E_max)`` (V/m): a field outside them
    is one the stage clamped; ``controller_limits`` the controller's ``(u_min,
    u_max)`` (C/m^2), when known.

    Examples
    --------
    >>> t = np.arange(5) * 1e-4
    >>> m = run_metrics(t, np.ones(5), np.ones(5) - 1e-6, np.ones(5), np.zeros(5), np.zeros(5))
    >>> round(m.max_error * 1e6, 9), m.clamps
    (1.0, 0)
    """
    arrays = dict(time=time, reference=reference, displacement=displacement,
                  measurement=measurement, field=field, command=command)
    n = len(time)
    for name, value in arrays.items():
        if np.ndim(value) != 1 or len(value) != n:
            raise ControllerError(f'run_metrics: {name} must be a 1-D array of {n} samples '
                                  f'(one per step), got shape {np.shape(value)}')
    if n < 2:
        raise ControllerError(f'run_metrics needs at least 2 samples, got {n}')
    end = float(time[-1]) if until is None else float(until)
    if not after < end:
        raise ControllerError(f'window after = {after} s .. until = {end} s is empty; the run '
                              f'covers {float(time[0]):g} .. {float(time[-1]):g} s')
    window = (time >= after) & (time <= end)
    if not np.any(window):
        raise ControllerError(f'no samples in the window {after} .. {end} s')
    error = reference - displacement
    whole = time <= end
    period = float(np.median(np.diff(time)))
    e_min, e_max = limits
    finite = np.isfinite(field)
    outside = finite & ((field < e_min) | (field > e_max))
    counters = counters or {}
    clamps = _counter(counters, 'clamped') if 'clamped' in counters.get('stage_sim', {}) \
        else int(np.sum(outside))
    return RunMetrics(
        steps=n, duration=float(time[-1] - time[0]),
        rms_error=_rms(error[window]), max_error=_max_abs(error[window]),
        residual=_rms(error[whole]),
        rms_measured_error=_rms((reference - measurement)[window]),
        rms_field=_rms(field[window]), max_field=_max_abs(field[window]),
        rms_command=_rms(command[window]),
        saturation_time=float(np.count_nonzero(
            saturated(outside, command, controller_limits)[whole])) * period,
        clamps=clamps,
        late_commands=_counter(counters, 'late_commands'),
        rejected_commands=_counter(counters, 'rejected_nonfinite', 'rejected_invalid',
                                   'rejected_stale', 'rejected_future'),
        watchdog_trips=_counter(counters, 'watchdog_trips'))


def as_row(label: str, m: RunMetrics) -> Dict[str, str]:
    """Return the table row of a run (display units: um, MV/m, ms)."""
    return {'run': label, 'steps': f'{m.steps}', 'RMS e (um)': f'{m.rms_error * 1e6:.3f}',
            'max |e| (um)': f'{m.max_error * 1e6:.3f}', 'R (4.1) (um)': f'{m.residual * 1e6:.3f}',
            'RMS r-y (um)': f'{m.rms_measured_error * 1e6:.3f}',
            'RMS E (MV/m)': f'{m.rms_field / 1e6:.3f}',
            'max |E| (MV/m)': f'{m.max_field / 1e6:.3f}',
            'saturated (ms)': f'{m.saturation_time * 1e3:.1f}', 'clamps': f'{m.clamps}',
            'late': f'{m.late_commands}', 'rejected': f'{m.rejected_commands}',
            'watchdog': f'{m.watchdog_trips}'}
