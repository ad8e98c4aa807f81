"""Build and run the offline closed loop from a parameter file's node sections.

The one place that turns the four sections of a closed-loop file (``stage_sim``,
``controller``, ``inverse_filter``, ``reference``) into the parts of Figure 6.1
and runs them: ``afm-sim`` and every ``afm-sweep`` task call it, so a sweep's
row is ``afm-sim`` with those parameters, exactly.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Dict, NamedTuple, Optional

from afm_controllers.errors import ControllerError
from afm_controllers.loop.loop import ClosedLoopRun, run_closed_loop
from afm_controllers.design.margins import filter_gain_span
from afm_controllers.schema import STAGE_MODES, make_controller, make_filter, make_reference
from afm_stage_sim.io.parameter_file import load_parameter_file
from afm_stage_sim.plant.schema import stage_from_parameters
from afm_stage_sim.plant.stage import Stage

__all__ = ['LoopParts', 'load_closed_loop', 'build_loop', 'loop_steps', 'simulate']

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


def build_loop(sections: Sections, *, controller: Optional[str] = None,
               filter_kind: Optional[str] = None) -> LoopParts:
    """Build stage, controller, inverse filter and reference from the node sections.

    ``controller`` and ``filter_kind`` override ``controller.type`` and
    ``filter.type`` (``none``: no filter, no hysteresis).  The robustness
    verdict is made against this stage's hysteresis through this filter
    (``design.gain_span`` from :func:`afm_controllers.design.margins.filter_gain_span`).

    The loop runs as the stage's ``mode`` runs it on the graph: lockstep with no
    transport delay, realtime one period late (``LoopParts.delay_steps``); the
    design assumes ``design.delay_steps``, -1 taking the same from the mode.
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
    return LoopParts(stage, law, inverse, make_reference(sections['reference']), report,
                     ctl_params, filt_params, STAGE_MODES[mode])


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
