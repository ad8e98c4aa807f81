"""``reference``: the reference trajectory ``r(t)`` (m), stamped with sim time.

For each ``stage/measurement`` stamped ``t_k`` it publishes
``controller/reference`` ``r(t_{k+1})`` stamped ``t_{k+1}`` -- one step ahead,
so the reference is already waiting when the next measurement reaches the
controller and is off the loop's critical path -- and ``r(t_k)`` whenever that
has not gone out yet (the first steps, before the period is known).  It follows the stage
in lockstep and in real time alike.  Kinds: constant-ramp-constant-sine,
triangle, sine, step, CSV.  Live changes are validated and refused with a reason.

Run: ``ros2 run afm_stage reference --ros-args --params-file config/closed_loop.yaml``.
"""

from __future__ import annotations

import sys
from typing import Dict, List, Optional

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from afm_controllers.errors import ControllerError
from afm_controllers.schema import (REFERENCE_PARAMETERS, WATCH_PARAMETER, check_control_value,
                                    make_reference)
from afm_msgs_py import convert, topics
from afm_msgs_py.errors import MessageError
from afm_msgs_py.ros.hotpath import StepGroup, locked
from afm_msgs_py.ros.input_watch import ERROR, InputWatch
from afm_msgs_py.ros.node import (ConfigurationError, declare_schema, lean_events, schema_values,
                                  spin_node, step_qos)
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.nodes.path_parameters import (adopt_portable_paths, keep_paths_portable,
                                                 resolved_paths)

__all__ = ['ReferenceNode', 'main']


class ReferenceNode(Node):
    """Publishes ``r(t_k)`` for each measurement stamped ``t_k``."""

    def __init__(self, **kwargs) -> None:
        super().__init__('reference', **kwargs)
        self.step_group = StepGroup()   # per-step subscriptions: a HotPath's when run alone
        declare_schema(self, REFERENCE_PARAMETERS)
        try:
            values = adopt_portable_paths(self, schema_values(self, REFERENCE_PARAMETERS))
            self.reference = make_reference(values)
        except (ControllerError, AfmStageError) as err:
            raise ConfigurationError(str(err)) from err
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(lambda params: keep_paths_portable(self, params))
        self._period_ns: Optional[int] = None
        self._last_seen: Optional[int] = None
        self._published = -1                    # last stamp a reference went out for
        step_pub, qos = step_qos()
        pub_events, sub_events = lean_events()
        self._pub = self.create_publisher(topics.REFERENCE.message_class(),
                                          topics.REFERENCE.name, step_pub,
                                          event_callbacks=pub_events)
        self.create_subscription(topics.MEASUREMENT.message_class(), topics.MEASUREMENT.name,
                                 self._on_measurement, qos, event_callbacks=sub_events,
                                 callback_group=self.step_group)
        # Its diagnostics say whether the stage still steps (watch.timeout).
        self._watch = InputWatch(self, topics.MEASUREMENT.name,
                                 float(self.get_parameter(WATCH_PARAMETER.name).value))
        self._pub_diag = self.create_publisher(topics.DIAGNOSTICS.message_class(),
                                               topics.DIAGNOSTICS.name, qos)
        self.create_timer(1.0, self._diagnostics)
        self.get_logger().info('reference ready')

    def _diagnostics(self) -> None:
        stalled = self._watch.check()
        self._pub_diag.publish(convert.diagnostics(
            0, f'{self.get_fully_qualified_name()}: counters', 'afm_stage',
            ERROR if stalled else 0, stalled or 'ok', {'published_to': self._published},
            node=self.get_fully_qualified_name()))

    @locked
    def _on_set(self, params: List[Parameter]) -> SetParametersResult:
        if all(p.name == WATCH_PARAMETER.name for p in params):
            self._watch.timeout = float(params[-1].value)
            return SetParametersResult(successful=True)
        values: Dict[str, object] = schema_values(self, REFERENCE_PARAMETERS)
        for p in params:
            reason = check_control_value(p.name, p.value) \
                if p.name.startswith('reference.') else None
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            values[p.name] = p.value
        try:
            self.reference = make_reference(resolved_paths(self, values))
        except (ControllerError, AfmStageError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _on_measurement(self, msg) -> None:
        try:
            ns, _ = convert.read_measurement(msg)
        except MessageError:
            return
        self._watch.heard()
        if self._last_seen is not None and topics.starts_a_new_run(ns, self._last_seen):
            # The stage restarted: start as a fresh reference node would.
            self._period_ns, self._last_seen, self._published = None, None, -1
            self._watch.restart()
            self._watch.heard()
            self.get_logger().warn('the stage began a new run at t = 0 (it restarted): '
                                   'the reference starts over')
        # The step is learnt from consecutive stamps (no second copy of the
        # stage's period to fall out of step with it).  A re-published
        # measurement means a peer may have missed the answer (a controller
        # that started late): answer it again.
        resend = ns == self._last_seen
        if self._last_seen is not None and ns > self._last_seen:
            self._period_ns = ns - self._last_seen
        self._last_seen = ns
        self._publish(ns, force=resend)
        if self._period_ns is not None:
            self._publish(ns + self._period_ns, force=resend)

    def _publish(self, ns: int, force: bool = False) -> None:
        if ns <= self._published and not force:
            return
        self._published = max(self._published, ns)
        self._pub.publish(convert.measurement(ns, self.reference(ns * 1e-9),
                                              frame_id='reference'))


def main(args=None) -> int:
    """Run until SIGINT; exit 2 on unusable parameters."""
    return spin_node(ReferenceNode, 'reference', args)


if __name__ == '__main__':
    sys.exit(main())
