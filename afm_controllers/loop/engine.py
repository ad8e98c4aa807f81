"""Build and run the offline closed loop from a parameter file's node sections.

The one place that turns the four sections of a closed-loop file (``stage_sim``,
``controller``, ``inverse_filter``, ``reference``) into the parts of Figure 6.1
and runs them: ``afm-sim`` and every ``afm-sweep`` task call it, so a sweep's
row is ``afm-sim`` with those parameters, exactly.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Dict, NamedTuple, Optional, Tuple

from afm_controllers.errors import ControllerError
from afm_controllers.loop.loop import ClosedLoopRun, run_closed_loop
from afm_controllers.loop.metrics import command_limits
from afm_controllers.design.describing import DescribingVerdict, describe_controller
from afm_controllers.design.margins import filter_gain_span
from afm_controllers.schema import (STAGE_MODES, gain_span_from, make_controller, make_filter,
                                    make_reference, plant_from, report_with_verdict,
                                    stage_plant)
from afm_stage_sim.io.parameter_file import load_parameter_file
from afm_stage_sim.plant.schema import stage_from_parameters
from afm_stage_sim.plant.stage import Stage

__all__ = ['LoopParts', 'load_closed_loop', 'build_loop', 'judged', 'describe_hysteresis',
           'law_matrices', 'linear_law', 'loop_steps', 'simulate']

Sections = Dict[str, Dict[str, Any]]

#: The node sections of a closed-loop parameter file.
LOOP_NODES = ('stage_sim', 'controller', 'inverse_filter', 'reference')


def load_closed_loop(path: str) -> Sections:
    """Return the four node sections of a closed-loop parameter file (missing: empty)."""
    sections = load_parameter_file(path)
    return {name: dict(sections.get(f'/{name}', {})) for name in LOOP_NODES}


class LoopParts(NamedTuple):
    """The closed loop's parts and the effective parameters they were built from."""

    stage: Stage
    controller: Any
    inverse_filter: Any
    reference: Any
    report: str
    controller_params: Dict[str, Any]
    filter_params: Dict[str, Any]
    delay_steps: int = 0
    verdict: Optional[DescribingVerdict] = None


def build_loop(sections: Sections, *, controller: Optional[str] = None,
               filter_kind: Optional[str] = None, describe: bool = False) -> LoopParts:
    """Build stage, controller, inverse filter and reference from the node sections.

    ``controller`` and ``filter_kind`` override ``controller.type`` and
    ``filter.type`` (``none``: no filter, no hysteresis).  The robustness
    verdict is made against this stage's hysteresis through this filter
    (``design.gain_span`` from :func:`afm_controllers.design.margins.filter_gain_span`).

    The loop runs as the stage's ``mode`` runs it on the graph: lockstep with no
    transport delay, realtime one period late (``LoopParts.delay_steps``); the
    design assumes ``design.delay_steps``, -1 taking the same from the mode.
    ``describe``: also judge the loop with its hysteresis by the describing function
    (:func:`describe_hysteresis`, seconds to a minute), ``LoopParts.verdict``, and
    give that verdict in the report.
    """
    stage = stage_from_parameters(sections['stage_sim'])
    mode = str(sections['stage_sim'].get('mode', 'lockstep'))   # checked by the stage
    filt_params = dict(sections['inverse_filter'], control_period=stage.period)
    if filter_kind:
        filt_params['filter.type'] = filter_kind
    inverse = None if filt_params.get('filter.type') == 'none' else make_filter(filt_params)
    ctl_params = dict(sections['controller'], control_period=stage.period)
    if controller:
        ctl_params['controller.type'] = controller
    ctl_params['design.gain_span'] = list(filter_gain_span(stage, inverse))
    law, report = make_controller(ctl_params, actuator=stage.actuator, stage_mode=mode)
    parts = LoopParts(stage, law, inverse, make_reference(sections['reference']), report,
                      ctl_params, filt_params, STAGE_MODES[mode])
    return judged(parts) if describe else parts


def judged(parts: LoopParts) -> LoopParts:
    """Return ``parts`` with the describing-function verdict, in ``verdict`` and the report."""
    verdict = describe_hysteresis(parts)
    return parts._replace(verdict=verdict, report=report_with_verdict(
        parts.report, getattr(parts.controller, 'margins', None),
        gain_span_from(parts.controller_params), verdict))


def describe_hysteresis(parts: LoopParts, *,
                        workers: Optional[int] = None) -> Optional[DescribingVerdict]:
    """Return the describing-function verdict of the loop with its hysteresis.

    The truth's hysteresis seen through the loop's filter
    (:func:`~afm_controllers.design.describing.hysteresis_through_filter`) against the
    sampled loop the margins use, with the delay the loop runs with, over the
    controller's command range.  ``None`` where there is nothing to describe: no
    filter (no hysteresis) or a law with no linear part (on/off).  The table of the
    stage through the filter is shared with every other design on them
    (:func:`~afm_controllers.design.describing_cache.cached_table`; ``workers``: the
    threads that compute it when it is not cached).
    """
    ctl = parts.controller
    if parts.inverse_filter is None:
        return None
    law = law_matrices(ctl)
    if law is None:
        return None
    from afm_controllers.design.describing_cache import cached_table
    plant = plant_from(stage_plant(parts.controller_params, parts.stage.actuator))
    limits = command_limits(ctl)
    table = cached_table(parts.stage.model, parts.inverse_filter, limits, parts.stage.period,
                         workers=workers)
    return describe_controller(law, plant, parts.stage.period, parts.delay_steps, None,
                               limits, table=table)


def law_matrices(controller: Any) -> Optional[Tuple[Any, ...]]:
    """Return a controller's discrete linear law as ``(A, B, C, D)``, ``None`` for on/off.

    :func:`linear_law`'s matrices, without python-control (what a verdict needs).
    """
    if hasattr(controller, 'law_matrices'):
        return controller.law_matrices()
    if hasattr(controller, 'linear_law'):
        law = controller.linear_law()
        return None if law is None else (law.A, law.B, law.C, law.D)
    return controller.A, controller.B, controller.C, controller.D


def linear_law(controller: Any, dt: float) -> Any:
    """Return a controller's discrete linear law (``control.StateSpace``), ``None`` for on/off."""
    if hasattr(controller, 'linear_law'):
        return controller.linear_law()
    import control
    return control.ss(controller.A, controller.B, controller.C, controller.D, dt)


#: Steps an offline run may hold: every step's arrays stay in memory (about 100 bytes a
#: step with the recording), so 5e7 steps is some 5 GB, over an hour at 10 kHz.
MAX_LOOP_STEPS = 50_000_000


def loop_steps(duration: float, after: float, period: float) -> int:
    """Return the steps of ``duration`` s; refuse an ``after`` outside ``[0, duration)``.

    ``duration`` must be finite, positive and at most :data:`MAX_LOOP_STEPS` periods.
    """
    if not math.isfinite(duration) or duration <= 0.0:
        raise ControllerError(f'--duration = {duration} s: expected a finite number of '
                              'seconds above 0')
    if duration / period > MAX_LOOP_STEPS:
        raise ControllerError(
            f'--duration = {duration:g} s is {duration / period:.3g} steps of {period:g} s; an '
            f'offline run keeps every step in memory, at most {MAX_LOOP_STEPS:.0e} steps '
            f'({MAX_LOOP_STEPS * period:g} s at this period): split it into shorter runs')
    if not math.isfinite(after) or not 0.0 <= after < duration:
        raise ControllerError(f'--after = {after} s must lie in [0, --duration = '
                              f'{duration} s): errors are measured from then on')
    steps = int(round(duration / period))
    if steps < 1:
        raise ControllerError(f'--duration must be at least one control period ({period} s)')
    return steps


def simulate(parts: LoopParts, steps: int, *,
             on_progress: Optional[Callable[[int], None]] = None) -> ClosedLoopRun:
    """Run the loop of ``parts`` for ``steps`` periods."""
    return run_closed_loop(parts.stage, parts.controller, parts.inverse_filter, parts.reference,
                           steps, on_progress=on_progress, delay_steps=parts.delay_steps)
