"""The offline closed-loop engine: the loop of Figure 6.1 in one process, no DDS.

One step ``k`` (docs/architecture.md, "Data flow"): ``r_k`` from the reference, ``y_k``
from the stage's sensor, ``e_k = r_k - y_k``, ``u_k`` from the controller (PI
family or a discretized H2/H-infinity design, C/m^2), ``E_k`` from the inverse
filter (V/m), then the stage holds ``E_k`` over ``[t_k, t_{k+1})`` -- or, with a
transport delay of ``d`` periods (the realtime graph's round trip), ``E_{k-d}``.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Callable, Deque, NamedTuple, Optional, Protocol

import numpy as np

from afm_controllers.design.margins import check_delay_steps
from afm_controllers.filters.reference import Reference
from afm_controllers.loop.loop_kernel import ROWS, compiled_plan, run_compiled
from afm_stage_sim.plant.stage import Stage

__all__ = ['Controller', 'FieldFilter', 'ClosedLoopRun', 'ENGINES', 'check_engine',
           'run_closed_loop']

#: Steps buffered in lists before they are copied into the run's arrays.
_CHUNK = 4096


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


#: What ``engine`` of :func:`run_closed_loop` accepts.
ENGINES = ('auto', 'python')


def check_engine(engine: str) -> None:
    """Refuse an ``engine`` other than :data:`ENGINES`, saying which are accepted."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be 'auto' or 'python', got {engine!r}")


def run_closed_loop(stage: Stage, controller: Controller,
                    inverse_filter: Optional[FieldFilter], reference: Reference,
                    steps: int, *,
                    on_progress: Optional[Callable[[int], None]] = None,
                    engine: str = 'auto', delay_steps: int = 0) -> ClosedLoopRun:
    """Run ``steps`` control periods; arrays hold the values at ``t_k``, k = 0..steps-1.

    ``on_progress(n)``, if given, is called with the number of steps just done
    after every chunk of them (a progress bar's ``update``).

    ``field[k]`` (and ``clamped[k]``: it was outside the amplifier limits) is
    the command held over ``[t_k, t_{k+1})``; the state arrays are at ``t_k``.

    ``inverse_filter=None`` is the thesis's no-disturbance case: the command
    drives the rod as a polarization, with no filter and no hysteresis.

    ``engine``: ``auto`` runs the loop compiled whole where
    :mod:`afm_controllers.loop.loop_kernel` covers its parts (the same numbers, bit for
    bit), in Python otherwise; ``python`` always steps it in Python.

    ``delay_steps`` ``d``: the stage holds the field (or, with no filter, the
    polarization) computed ``d`` periods before, zero before the first; ``field[k]``
    is then the one held.  The realtime graph's loop is this with ``d = 1``
    (:func:`afm_controllers.design.margins.sampled_loop`); a delayed loop runs in Python.
    """
    check_engine(engine)
    delay = check_delay_steps(delay_steps)
    plan = compiled_plan(stage, controller, inverse_filter) \
        if engine == 'auto' and not delay else None
    held: Deque[float] = deque([0.0] * delay)
    out = {name: np.empty(steps) for name in ClosedLoopRun._fields}
    chunk = max(1, min(steps, _CHUNK))
    # Time from integer nanoseconds, as the nodes compute it from their stamps.
    block = np.empty((len(ROWS), chunk))
    period_ns = int(round(stage.period * 1e9))
    for start in range(0, steps, chunk):
        n = min(chunk, steps - start)
        done = 0
        values = _reference_block(reference, stage.step_index, n, period_ns) \
            if plan is not None else None
        if plan is not None and values is not None:
            done = run_compiled(plan, stage, controller, inverse_filter, values, block)
            for row, name in enumerate(ROWS):
                out[name][start:start + done] = block[row, :done]
            out['temperature'][start:start + done] = stage.temperature
        if done < n:
            _python_steps(stage, controller, inverse_filter, reference, n - done, out,
                          start + done, period_ns, held)
        if on_progress is not None:
            on_progress(n)
    return ClosedLoopRun(**out)


def _reference_block(reference: Reference, step: int, n: int,
                     period_ns: int) -> Optional[np.ndarray]:
    # r_k of the next n periods at the Python loop's t_k; None when one of them raises,
    # so the Python loop runs the chunk and raises at that period, as it always did.
    t = (step + np.arange(n, dtype=np.int64)) * period_ns * 1e-9
    try:
        if hasattr(reference, 'block'):
            return reference.block(t)
        return np.array([reference(v) for v in t.tolist()], dtype=float)
    except Exception:       # noqa: BLE001 -- re-raised by the Python loop at its period
        return None


def _python_steps(stage: Stage, controller: Controller, inverse_filter: Optional[FieldFilter],
                  reference: Reference, n: int, out: dict, start: int,
                  period_ns: int, held: Deque[float]) -> None:
    observe = getattr(inverse_filter, 'observe', None)
    # Local names and list buffers copied out at the end: a list item is set ~4x
    # faster than an array item, and this loop is the engine's per-step overhead.
    rod = stage.actuator
    control = controller.step
    invert = inverse_filter.step if inverse_filter is not None else None
    buffers = [[0.0] * n for _ in ClosedLoopRun._fields]
    t_b, r_b, y_b, x_b, u_b, e_b, v_b, p_b, temp_b, clamp_b = buffers
    for k in range(n):
        t = stage.step_index * period_ns * 1e-9
        r = reference(t)
        y = stage.measurement
        u = control(r - y)
        t_b[k] = t
        r_b[k] = r
        y_b[k] = y
        x_b[k] = rod.displacement
        u_b[k] = u
        v_b[k] = rod.velocity
        p_b[k] = stage.polarization
        temp_b[k] = stage.temperature
        if invert is None:
            e_b[k] = math.nan
            clamp_b[k] = 0.0
            if held:                # the polarization computed d periods before
                held.append(u)
                u = held.popleft()
            stage.advance_polarization(u)
        else:
            field = invert(u)
            if held:                # the field computed d periods before
                held.append(field)
                field = held.popleft()
            e_b[k] = field
            sample = stage.advance(field)
            clamp_b[k] = sample.clamped
            if observe is not None:
                observe(sample.measurement)
    for name, buf in zip(ClosedLoopRun._fields, buffers):
        out[name][start:start + n] = buf
