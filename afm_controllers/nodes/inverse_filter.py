"""``inverse_filter``: controller command (C/m^2) in, field command (V/m) out.

``filter.type`` = ``model`` (the HEM inverse of the identified model in
``filter.model_params``), ``linear`` (scaling) or ``none`` -- Figure 5.3.  Each
``controller/command`` stamped ``t_k`` becomes ``stage/field_command`` stamped
``t_k``.  Live changes rebuild the filter (its state restarts); a change that
cannot be built is refused with the reason.

With ``filter.adaptive`` the model's kernel weights are re-identified online
(:class:`afm_controllers.loop.adaptive_loop.OnlineInverse`): the node also listens to
``stage/measurement`` and gives the filter each ``y_{k+1}`` that follows the
field it published for ``t_k``; each window's fit runs in a worker thread and is
swapped in bumplessly.  Updates, refusals and skipped windows are logged and
counted in ``/diagnostics`` (``/inverse_filter: counters``, the node's full name).  The
swap instants depend on the worker's wall time, so an adaptive run is not
bit-reproducible.

Run: ``ros2 run afm_stage inverse_filter --ros-args --params-file config/closed_loop.yaml``.
"""

from __future__ import annotations

import sys
from collections import deque
from typing import Deque, Dict, List, Optional

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.subscription import Subscription

from afm_controllers.errors import ControllerError
from afm_controllers.schema import (FILTER_PARAMETERS, WATCH_PARAMETER, check_control_value,
                                    make_filter)
from afm_msgs_py import convert, topics
from afm_msgs_py.errors import MessageError
from afm_msgs_py.ros.hotpath import StepGroup, locked
from afm_msgs_py.ros.input_watch import ERROR, InputWatch
from afm_msgs_py.ros.node import (ConfigurationError, declare_schema, lean_events, schema_values,
                                  spin_node, step_qos)
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.hysteresis.warm import warm_hysteresis_kernels
from afm_stage_sim.nodes.path_parameters import (adopt_portable_paths, keep_paths_portable,
                                                 resolved_paths)

__all__ = ['InverseFilterNode', 'main']


class InverseFilterNode(Node):
    """Maps polarization commands to fields through the model inverse."""

    def __init__(self, **kwargs) -> None:
        super().__init__('inverse_filter', **kwargs)
        self.step_group = StepGroup()   # per-step subscriptions: a HotPath's when run alone
        declare_schema(self, FILTER_PARAMETERS)
        try:
            self.filter = make_filter(adopt_portable_paths(self, schema_values(
                self, FILTER_PARAMETERS)))
        except (ControllerError, AfmStageError) as err:
            raise ConfigurationError(str(err)) from err
        self.rejected = 0
        self._done = -1
        self._observed = -1
        self._recent: Deque[int] = deque(maxlen=8)      # stamps of the last fields
        self._last_field = 0.0
        self._last_command = 0.0                # u of the last command stepped, C/m^2
        self._reported = 0
        self._period_ns = int(round(float(self.get_parameter('control_period').value) * 1e9))
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(lambda params: keep_paths_portable(self, params))
        step_pub, qos = step_qos()
        pub_events, sub_events = lean_events()
        self._pub = self.create_publisher(topics.FIELD_COMMAND.message_class(),
                                          topics.FIELD_COMMAND.name, step_pub,
                                          event_callbacks=pub_events)
        self.create_subscription(topics.COMMAND.message_class(), topics.COMMAND.name,
                                 self._on_command, qos, event_callbacks=sub_events,
                                 callback_group=self.step_group)
        self._qos, self._sub_events = qos, sub_events
        self._measurement_sub: Optional[Subscription] = None
        self._listen_if_adaptive()
        self._pub_diag = self.create_publisher(topics.DIAGNOSTICS.message_class(),
                                               topics.DIAGNOSTICS.name, qos)
        self._watch = InputWatch(self, topics.COMMAND.name,
                                 float(self.get_parameter(WATCH_PARAMETER.name).value))
        self.create_timer(1.0, self._diagnostics)
        # Compiled (or loaded from the cache) now, not during the first steps of the run.
        self.get_logger().info(f'numerical kernels ready in {warm_hysteresis_kernels():.1f} s')
        self.get_logger().info(f'inverse_filter ready: {self.filter.kind}, field limits '
                               f'[{self.filter.E_min:g}, {self.filter.E_max:g}] V/m')

    @locked
    def _on_set(self, params: List[Parameter]) -> SetParametersResult:
        if all(p.name == WATCH_PARAMETER.name for p in params):
            self._watch.timeout = float(params[-1].value)    # the filter's state stays
            return SetParametersResult(successful=True)
        values: Dict[str, object] = schema_values(self, FILTER_PARAMETERS)
        for p in params:
            reason = check_control_value(p.name, p.value) if p.name.startswith('filter.') else None
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            values[p.name] = p.value
        try:
            new = make_filter(resolved_paths(self, values))
        except (ControllerError, AfmStageError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        self._swap_filter(new)
        return SetParametersResult(successful=True)

    def _swap_filter(self, new) -> None:
        """Run ``new`` from the next step on; close the old one (an adaptive one's worker)."""
        old, self.filter = self.filter, new
        self._reported = 0
        self._recent.clear()                    # those fields were the old filter's
        self._listen_if_adaptive()
        if old is not new and hasattr(old, 'close'):
            old.close(wait=False)

    def _start_over(self) -> None:
        """Start as a fresh filter would: the stage restarted and runs from t = 0.

        The truth of a new stage starts from its initial (virgin) state, so the model
        inverse is built again from the running parameters to start from its own.
        """
        try:
            self._swap_filter(make_filter(resolved_paths(self, schema_values(
                self, FILTER_PARAMETERS))))
        except (ControllerError, AfmStageError) as err:     # the files changed meanwhile
            self.get_logger().error(f'the stage began a new run, but the filter cannot be '
                                    f'built again ({err}): it goes on from its state')
        self._done, self._observed = -1, -1
        self._last_field, self._last_command = 0.0, 0.0
        self._watch.restart()
        self.get_logger().warn('the stage began a new run at t = 0 (it restarted): the '
                               'filter starts over from its initial state')

    def _listen_if_adaptive(self) -> None:
        # Only an adaptive filter needs the measurements: every other filter stays
        # off that topic (one more wake-up per step on the loop's critical path).
        if self._measurement_sub is None and hasattr(self.filter, 'observe'):
            self._measurement_sub = self.create_subscription(
                topics.MEASUREMENT.message_class(), topics.MEASUREMENT.name,
                self._on_measurement, self._qos, event_callbacks=self._sub_events,
                callback_group=self.step_group)

    def _on_measurement(self, msg) -> None:
        observe = getattr(self.filter, 'observe', None)
        if observe is None:
            return
        try:
            ns, y = convert.read_measurement(msg)
        except MessageError as err:
            self.rejected += 1
            self.get_logger().warn(f'measurement rejected: {err}', throttle_duration_sec=1.0)
            return
        # y_{k+1} is what the field published for t_k produced.  The command for
        # t_{k+1} may be taken first (both ready in one wake-up: seen under load,
        # where pairing only the last field lost every measurement), so the field
        # is found among the recent ones; the stage's first sample, a duplicate
        # or a field too long ago is not paired.
        stamp = ns - self._period_ns
        if ns <= self._observed or stamp not in self._recent:
            return
        self._observed = ns
        observe(y, lag=len(self._recent) - 1 - self._recent.index(stamp))
        self._report()

    def _report(self) -> None:
        updates = self.filter.updates  # type: ignore[union-attr]
        for update in updates[self._reported:]:
            if update.reason:
                self.get_logger().warn(f'adaptive inverse: update {update.reason}')
            if update.weights is not None:
                self.get_logger().info(
                    f'adaptive inverse: weights updated, held-out window misfit '
                    f'{update.old_residual:.3g} -> {update.new_residual:.3g} C/m^2 '
                    f'({update.seconds:.3f} s in the worker)')
        self._reported = len(updates)

    @locked
    def _diagnostics(self) -> None:
        values: Dict[str, object] = {'rejected': self.rejected,
                                     'clamped': self.filter.clamp_count,
                                     'node': self.get_fully_qualified_name()}
        # What a controller that restarts continues from (bumpless re-join); stamp -1:
        # no command stepped yet, the stage has not been driven through this filter.
        values['last_command'] = repr(self._last_command)
        values['last_command_stamp'] = self._done
        updates = getattr(self.filter, 'updates', None)
        if updates is not None:
            values['adaptive_updates'] = sum(1 for u in updates if u.weights is not None)
            values['adaptive_refused'] = sum(1 for u in updates if u.reason)
            values['adaptive_skipped'] = self.filter.skipped  # type: ignore[union-attr]
        stalled = self._watch.check()
        self._pub_diag.publish(convert.diagnostics(
            0, f'{self.get_fully_qualified_name()}: counters', 'afm_stage',
            ERROR if stalled else 0, stalled or 'ok', values,
            node=self.get_fully_qualified_name()))

    def destroy_node(self) -> None:
        """Stop an adaptive filter's worker, then the node."""
        if hasattr(self.filter, 'close'):
            self.filter.close(wait=False)
        super().destroy_node()

    def _on_command(self, msg) -> None:
        try:
            ns, u = convert.read_vector_x(msg, 'controller command')
        except MessageError as err:
            self.rejected += 1
            self.get_logger().warn(f'command rejected: {err}', throttle_duration_sec=1.0)
            return
        if topics.starts_a_new_run(ns, self._done):
            self._start_over()
        self._watch.heard()
        if ns <= self._done:
            # The model inverse has state: a duplicate must not advance it again.
            self._pub.publish(convert.field_command(ns, self._last_field))
            return
        self._done = ns
        self._last_command = u
        self._last_field = self.filter.step(u)
        self._recent.append(ns)
        self._pub.publish(convert.field_command(ns, self._last_field))


def main(args=None) -> int:
    """Run until SIGINT; exit 2 on unusable parameters."""
    return spin_node(InverseFilterNode, 'inverse_filter', args)


if __name__ == '__main__':
    sys.exit(main())
