"""How well a run tracked: the figures of the thesis's Chapters 5-7, per run.

* tracking error ``e_k = r_k - u_k`` (reference minus true displacement):
  RMS and max over the window ``[after, until]`` (after the transient);
* the residual (4.1), ``R = [1/N_d sum_k |u_k - r_k|^2]^(1/2)``, over the
  whole run, as Table 7.1 reports it for tracking;
* the error the controller saw, ``r_k - y_k`` (measured, with sensor noise);
* control effort: RMS and max of the field ``E_k`` (V/m) and RMS of the
  controller output (C/m^2);
* time in saturation: the time the field command lay outside the amplifier
  limits ``[E_min, E_max]`` (the stage clamped it), and the stage's counters
  (clamps, late and rejected commands, watchdog trips) when recorded.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Mapping, Optional

import numpy as np

from afm_controllers.errors import ControllerError

__all__ = ['RunMetrics', 'run_metrics', 'as_row']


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
                limits: tuple = (-3.0e6, 3.0e6),
                counters: Optional[Mapping[str, Mapping[str, str]]] = None) -> RunMetrics:
    """Return the figures of a run; arrays are per step ``t_k`` (see module docstring).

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
        saturation_time=float(np.sum(outside[whole])) * period,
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
