"""The watchdog's way to the safe field: a ramp the actuator can follow, not a jump.

A field that jumps from 0.7 MV/m to 0 in one period is a step input at the
rod's 3.9 kHz resonance: the stage rings and the hysteresis takes a reversal
at full amplitude, which is what a safety stop should avoid.  Each watchdog
step moves the applied field ``E`` toward ``watchdog.safe_field`` by at most
``watchdog.ramp_rate * T`` (V/m per period ``T``).

Examples
--------
>>> ramp_toward(7.0e5, 0.0, rate=1.0e8, period=1.0e-4)
690000.0
>>> ramp_toward(5.0e3, 0.0, rate=1.0e8, period=1.0e-4)
0.0
"""

from __future__ import annotations

import math

__all__ = ['ramp_toward', 'ramp_seconds']


def ramp_toward(field: float, target: float, *, rate: float, period: float) -> float:
    """Return the field one period of ``rate`` (V/m/s) closer to ``target`` (V/m).

    ``field`` is the field applied over the last period (NaN: none yet, so the
    target at once).
    """
    if math.isnan(field):
        return target
    step = rate * period
    if abs(target - field) <= step:
        return target
    return field + math.copysign(step, target - field)


def ramp_seconds(field: float, target: float, rate: float) -> float:
    """Return the simulated seconds a ramp from ``field`` to ``target`` takes at ``rate``."""
    return 0.0 if math.isnan(field) else abs(target - field) / rate
