"""Ask a running ``stage_sim`` (or ``inverse_filter``) for its parameters, through its service.

The controller (``plant.source: stage``) designs for the stage's actuator and the
``scanner`` drives an open-loop axis through its static gain: both read the stage's
``actuator``, ``rod.*``, ``shell.*`` and ``control_period`` parameters and build the same
model the stage runs (:func:`afm_stage_sim.plant.schema.actuator_from`).  The
controller (``design.delay_steps: -1``) also reads the stage's ``mode``: the loop's
transport delay follows it; and (``design.verdict: describing_function``) the stage's
and the inverse filter's parameters, to judge a redesign with the hysteresis the loop
really has (:func:`loop_hysteresis`).
"""

from __future__ import annotations

import time
from typing import Any, Callable, Dict, List, Tuple

from rcl_interfaces.srv import GetParameters
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python

from afm_controllers.errors import ControllerError
from afm_controllers.schema import FILTER_PARAMETERS, make_filter
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.paths import resolve_path
from afm_stage_sim.hysteresis.schema import model_from_parameters
from afm_stage_sim.plant.schema import ALL_STAGE_PARAMETERS, actuator_from, period_ns

__all__ = ['ACTUATOR_NAMES', 'stage_actuator', 'stage_parameters', 'loop_hysteresis']

#: Seconds one parameter request may take before it is sent again.
_ATTEMPT = 2.0

#: The stage parameters that define its actuator.
ACTUATOR_NAMES = [s.name for s in ALL_STAGE_PARAMETERS
                  if s.name in ('actuator', 'control_period') or
                  s.name.startswith(('rod.', 'shell.'))]


def stage_actuator(node: Node, stage: str, wait: float, *, why: str,
                   on_wait: Callable[[], None] = lambda: None, spin: bool = False) -> Any:
    """Return the actuator model of the stage node ``stage`` (a name relative to ``node``).

    Waits as :func:`stage_parameters` does.
    """
    params = stage_parameters(node, stage, ACTUATOR_NAMES, wait, why=why, on_wait=on_wait,
                              spin=spin)
    try:
        return actuator_from(params, period_ns(params) * 1e-9)
    except AfmStageError as err:
        raise ControllerError(f'the actuator of stage {stage!r}: {err}') from err


def loop_hysteresis(node: Node, stage: str, filter_node: str, wait: float, *,
                    why: str, on_wait: Callable[[], None] = lambda: None) -> Tuple[Any, Any]:
    """Return ``(truth, inverse_filter)`` built from the two nodes' parameters.

    The stage's truth (its :class:`~afm_stage_sim.hysteresis.model.HysteresisModel`,
    from ``hysteresis.*``) and the filter (:func:`afm_controllers.schema.make_filter`) as
    the running nodes have them; each node waited for as :func:`stage_parameters` does.
    Only the truth is built: the verdict needs no actuator.
    """
    names = [s.name for s in ALL_STAGE_PARAMETERS
             if s.name.startswith('hysteresis.') or s.name == 'control_period']
    values = stage_parameters(node, stage, names, wait, why=why, on_wait=on_wait)
    try:
        truth = model_from_parameters(values, strict=False)
        period = period_ns(values) * 1e-9
    except AfmStageError as err:
        raise ControllerError(f'the parameters of stage {stage!r}: {err}') from err
    names = [s.name for s in FILTER_PARAMETERS if s.name != 'control_period']
    params = stage_parameters(node, filter_node, names, wait, why=why, kind='inverse_filter',
                              on_wait=on_wait)
    if params.get('filter.model_params'):
        # Stored portable by the filter node (package:// or absolute).
        params['filter.model_params'] = resolve_path(str(params['filter.model_params']))
    try:
        inverse = make_filter(dict(params, control_period=period))
    except (ControllerError, AfmStageError) as err:
        raise ControllerError(f'the filter of node {filter_node!r}: {err}') from err
    return truth, (None if params.get('filter.type') == 'none' else inverse)


def stage_parameters(node: Node, stage: str, names: List[str], wait: float, *, why: str,
                     on_wait: Callable[[], None] = lambda: None,
                     spin: bool = False, kind: str = 'stage_sim') -> Dict[str, Any]:
    """Return ``{name: value}`` of the stage node ``stage``'s parameters ``names``.

    Waits up to ``wait`` wall seconds for its parameter service, calling ``on_wait``
    about once a second; ``why`` ends the error raised when none answers.  ``spin``:
    the node is not spinning yet (its ``__init__``), so this call spins it for the answer.
    A node without one of ``names`` is not a ``kind`` (a stage): refused, naming what it
    lacks.
    """
    client = node.create_client(GetParameters, f'{stage}/get_parameters')
    try:
        deadline = time.monotonic() + wait
        while not client.wait_for_service(timeout_sec=min(1.0, wait)):
            if time.monotonic() >= deadline:
                raise ControllerError(f'no parameter service of node {stage!r} answered within '
                                      f'{wait:g} s; {why}')
            on_wait()
        request = GetParameters.Request(names=list(names))
        # The service can be found before its reply can reach us (the reply's reader not
        # yet matched on the server's side): a request lost so is sent again.
        response = None
        end = max(deadline, time.monotonic() + 1.0)
        while response is None and time.monotonic() < end:
            attempt = min(_ATTEMPT, max(0.1, end - time.monotonic()))
            if spin:
                import rclpy
                future = client.call_async(request)
                rclpy.spin_until_future_complete(node, future, timeout_sec=attempt)
                response = future.result() if future.done() else None
                if response is None:
                    client.remove_pending_request(future)
            else:
                response = client.call(request, timeout_sec=attempt)
    finally:
        node.destroy_client(client)
    if response is None:
        raise ControllerError(f'stage {stage!r} did not answer its parameter request')
    params = {name: parameter_value_to_python(value)
              for name, value in zip(names, response.values)}
    missing = [name for name, value in params.items() if value is None]
    if missing:
        raise ControllerError(f'node {stage!r} has no parameter(s) {", ".join(missing[:3])}: '
                              f'it must be a {kind}')
    return params
