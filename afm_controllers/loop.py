"""The offline closed-loop engine: the loop of Figure 6.1 in one process, no DDS.

One step ``k`` (ARCHITECTURE "Data flow"): ``r_k`` from the reference, ``y_k``
from the stage's sensor, ``e_k = r_k - y_k``, ``u_k`` from the controller (PI
family or a discretized H2/H-infinity design, C/m^2), ``E_k`` from the inverse
filter (V/m), then the stage holds ``E_k`` over ``[t_k, t_{k+1})``.
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Protocol

import numpy as np

from afm_controllers.reference import Reference
from afm_stage_sim.stage import Stage

__all__ = ['Controller', 'FieldFilter', 'ClosedLoopRun', 'run_closed_loop', 'tracking_errors']


class Controller(Protocol):
    """Anything with ``step(error) -> command``."""

    def step(self, error: float) -> float:
        """Return the command (C/m^2) for an error (m)."""


class FieldFilter(Protocol):
    """Anything with ``step(command) -> field``: an :class:`InverseFilter`, or an adaptive one.

    A filter that also has ``observe(measurement)`` is given each measurement
    its field produced (the adaptive inverse learns from them).
    """

    def step(self, u: float) -> float:
        """Return the field (V/m) for a command (C/m^2)."""


class ClosedLoopRun(NamedTuple):
    """Per-step arrays of a closed-loop run (SI units)."""

    time: np.ndarray
    reference: np.ndarray
    measurement: np.ndarray
    displacement: np.ndarray
    command: np.ndarray
    field: np.ndarray
    velocity: np.ndarray
    polarization: np.ndarray
    temperature: np.ndarray
    clamped: np.ndarray


def run_closed_loop(stage: Stage, controller: Controller,
                    inverse_filter: Optional[FieldFilter], reference: Reference,
                    steps: int) -> ClosedLoopRun:
    """Run ``steps`` control periods; arrays hold the values at ``t_k``, k = 0..steps-1.

    ``field[k]`` (and ``clamped[k]``: it was outside the amplifier limits) is
    the command held over ``[t_k, t_{k+1})``; the state arrays are at ``t_k``.

    ``inverse_filter=None`` is the thesis's no-disturbance case: the command
    drives the rod as a polarization, with no filter and no hysteresis.
    """
    out = {name: np.empty(steps) for name in ClosedLoopRun._fields}
    # Time from integer nanoseconds, as the nodes compute it from their stamps.
    period_ns = int(round(stage.period * 1e9))
    observe = getattr(inverse_filter, 'observe', None)
    for k in range(steps):
        t = stage.step_index * period_ns * 1e-9
        r = reference(t)
        y = stage.measurement
        u = controller.step(r - y)
        field = inverse_filter.step(u) if inverse_filter is not None else float('nan')
        out['time'][k] = t
        out['reference'][k] = r
        out['measurement'][k] = y
        out['displacement'][k] = stage.rod.displacement
        out['command'][k] = u
        out['field'][k] = field
        out['velocity'][k] = stage.rod.velocity
        out['polarization'][k] = stage.polarization
        out['temperature'][k] = stage.temperature
        if inverse_filter is None:
            stage.advance_polarization(u)
            out['clamped'][k] = 0.0
        else:
            sample = stage.advance(field)
            out['clamped'][k] = sample.clamped
            if observe is not None:
                observe(sample.measurement)
    return ClosedLoopRun(**out)


def tracking_errors(run: ClosedLoopRun, after: float = 0.0):
    """Return ``(rms, max)`` of ``r - u`` (true displacement, m) for ``t >= after``."""
    sel = run.time >= after
    err = run.reference[sel] - run.displacement[sel]
    return float(np.sqrt(np.mean(err ** 2))), float(np.max(np.abs(err)))
