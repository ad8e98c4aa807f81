"""Whether a closed-loop run can mean what its figures say: checked before and after it.

A tracking error is a statement about the loop of Figure 6.1 following ``r(t)``.  It says
nothing when:

* the reference is above the loop's Nyquist frequency ``1 / (2 T)`` (``T`` the control
  period): sampled every ``T`` it aliases to another frequency, or to a constant (a
  100 kHz sine sampled at 10 kHz is one constant value), and "tracked" is about a
  signal that was never there -- refused before the run (:func:`check_reference`);
* the reference leaves the stage's travel, ``[u_min, u_max]`` times the actuator's static
  gain (``controller.u_min``/``u_max`` in C/m^2, the gain in m per C/m^2): the loop
  cannot reach it whatever the law -- refused (:func:`check_reference`);
* the loop sat at its limits most of the run (:func:`~afm_controllers.loop.metrics.saturated`:
  the command at ``u_min``/``u_max`` or the field clamped): the figures are the
  amplifier's, not the law's -- warned (:func:`run_warnings`);
* the reference's variation is not followed: the error's RMS is at least
  :data:`UNTRACKED` of the reference's own RMS variation about its mean, i.e. the
  reference is far above the loop's bandwidth and the run shows the loop's roll-off,
  not tracking -- warned (:func:`run_warnings`).

The last two are measured on the run itself (the truth the simulator knows), not
predicted, so they hold for any law, filter and reference.

Examples
--------
>>> from afm_controllers.filters.reference import Reference
>>> check_reference(Reference('sine', amplitude=1e-6, frequency=8e3, offset=5e-6), 1e-4,
...                 0.1, (0.0, 30e-6))  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
afm_controllers.errors.ControllerError: reference.frequency = 8000 Hz is above the loop's ...
"""

from __future__ import annotations

import math
from typing import Any, List, Tuple

import numpy as np

from afm_controllers.errors import ControllerError
from afm_controllers.loop.metrics import command_limits, saturated

__all__ = ['UNTRACKED', 'SATURATED', 'stage_travel', 'check_reference', 'run_warnings']

#: Error RMS over the reference's RMS variation at which the reference is not tracked.
UNTRACKED = 0.7

#: Fraction of the measured run at the loop's limits above which the figures are the limits'.
SATURATED = 0.5


def stage_travel(stage: Any, controller_params: Any) -> Tuple[float, float]:
    """Return the ``(low, high)`` displacement (m) the loop can command of ``stage``.

    ``controller.u_min``/``u_max`` (C/m^2) times the actuator's static gain (m per C/m^2).
    """
    from afm_controllers.schema import CONTROLLER_PARAMETERS
    p = dict({s.name: s.default for s in CONTROLLER_PARAMETERS}, **dict(controller_params))
    gain = float(stage.actuator.static_gain)
    ends = sorted((gain * float(p['controller.u_min']), gain * float(p['controller.u_max'])))
    return ends[0], ends[1]


def _alias(frequency: float, period: float) -> float:
    fs = 1.0 / period
    return abs(frequency - fs * round(frequency / fs))


def check_reference(reference: Any, period: float, duration: float,
                    travel: Tuple[float, float]) -> None:
    """Refuse a reference above the Nyquist frequency or beyond the travel (m) in the run.

    Raises
    ------
    ControllerError
        Naming the frequency and what it aliases to, or the reference's range and the
        travel.
    """
    nyquist = 0.5 / period
    if reference.kind in ('sine', 'triangle', 'crcs') and reference.frequency >= nyquist:
        raise ControllerError(
            f'reference.frequency = {reference.frequency:g} Hz is above the loop\'s Nyquist '
            f'frequency, {nyquist:g} Hz (control_period {period:g} s): sampled, it is a '
            f'{_alias(reference.frequency, period):g} Hz signal, and no figure of the run '
            f'would be about the reference; choose a frequency below {nyquist:g} Hz (well '
            'below: the loop\'s bandwidth)')
    times = np.arange(int(round(duration / period)) + 1) * period
    r = reference.sample(times)
    low, high = float(np.min(r)), float(np.max(r))
    if low < travel[0] or high > travel[1]:
        raise ControllerError(
            f'the reference spans {low * 1e6:.3f} to {high * 1e6:.3f} um, beyond the stage\'s '
            f'travel, {travel[0] * 1e6:.3f} to {travel[1] * 1e6:.3f} um (controller.u_min/'
            'u_max times the actuator\'s static gain): the loop cannot reach it; keep '
            'the reference within the travel')


def run_warnings(run: Any, controller: Any, after: float) -> List[str]:
    """Return one line for each reason the run's figures after ``after`` s mean little."""
    keep = np.asarray(run.time) >= after
    if not np.any(keep):
        return []
    out = []
    at_limit = saturated(np.asarray(run.clamped)[keep], np.asarray(run.command)[keep],
                         command_limits(controller))
    share = float(np.mean(at_limit))
    if share > SATURATED:
        out.append(f'the loop sat at its limits (command at controller.u_min/u_max or the '
                   f'field clamped) {share:.0%} of the run after {after:g} s: its figures are '
                   'the limits\', not the law\'s (lower the gains or the reference)')
    r = np.asarray(run.reference)[keep]
    error = r - np.asarray(run.displacement)[keep]
    variation = float(np.sqrt(np.mean((r - r.mean()) ** 2)))
    rms = float(np.sqrt(np.mean(error ** 2)))
    if variation > 0 and math.isfinite(rms) and rms >= UNTRACKED * variation:
        out.append(f'the reference is not tracked: the error\'s RMS, {rms * 1e6:.3f} um, is '
                   f'{rms / variation:.0%} of the reference\'s own variation '
                   f'({variation * 1e6:.3f} um RMS) after {after:g} s; the reference is beyond '
                   'the loop\'s bandwidth, and the run shows its roll-off, not tracking')
    return out
