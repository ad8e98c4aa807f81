"""``field_source``: an open-loop field waveform played into the stage.

Answers every ``stage/measurement`` stamped ``t_k`` with the field command
``E(t_k)`` stamped ``t_k`` (so it drives a lockstep stage step by step and a
realtime stage as it runs).  The waveform is
:class:`afm_stage_sim.plant.waveforms.FieldWaveform`: the Chapter 7 triangles, a sine,
the Figure 4.1 loop family or a CSV.  This is what identification runs are
recorded from.

Run: ``ros2 run afm_stage field_source --ros-args -p waveform.type:=triangle
-p waveform.amplitude:=2.5e6 -p waveform.frequency:=2.79``.
"""

from __future__ import annotations

import sys
from typing import List

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from afm_msgs_py import convert, topics
from afm_msgs_py.errors import MessageError
from afm_msgs_py.ros.hotpath import StepGroup
from afm_msgs_py.ros.node import (ConfigurationError, declare_schema, lean_events,
                                  schema_values, spin_node, step_qos)
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.nodes.path_parameters import (adopt_portable_paths, keep_paths_portable,
                                                 resolved_paths)
from afm_stage_sim.plant.schema import WAVEFORM_PARAMETERS, waveform_from

__all__ = ['FieldSourceNode', 'main']


class FieldSourceNode(Node):
    """Publishes ``E(t_k)`` for each measurement stamped ``t_k``."""

    def __init__(self, **kwargs) -> None:
        super().__init__('field_source', **kwargs)
        self.step_group = StepGroup()   # per-step subscriptions: a HotPath's when run alone
        declare_schema(self, WAVEFORM_PARAMETERS)
        try:
            self.waveform = waveform_from(adopt_portable_paths(self, schema_values(
                self, WAVEFORM_PARAMETERS)))
        except (ValueError, AfmStageError) as err:
            raise ConfigurationError(str(err)) from err
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(lambda params: keep_paths_portable(self, params))
        step_pub, qos = step_qos()
        # No QoS-event handlers on the per-step topics (polled on every wake-up).
        pub_events, sub_events = lean_events()
        self._pub = self.create_publisher(
            topics.FIELD_COMMAND.message_class(), topics.FIELD_COMMAND.name, step_pub,
            event_callbacks=pub_events)
        self.create_subscription(
            topics.MEASUREMENT.message_class(), topics.MEASUREMENT.name, self._on_measurement,
            qos, event_callbacks=sub_events, callback_group=self.step_group)
        self.get_logger().info('field_source ready')

    def _on_set(self, params: List[Parameter]) -> SetParametersResult:
        values = schema_values(self, WAVEFORM_PARAMETERS)
        values.update({p.name: p.value for p in params})
        try:
            waveform = waveform_from(resolved_paths(self, values))
        except (ValueError, AfmStageError, TypeError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        self.waveform = waveform
        return SetParametersResult(successful=True)

    def _on_measurement(self, msg) -> None:
        try:
            ns, _ = convert.read_measurement(msg)
        except MessageError as err:
            self.get_logger().warn(f'measurement ignored: {err}', throttle_duration_sec=1.0)
            return
        self._pub.publish(convert.field_command(ns, self.waveform(ns * 1e-9)))


def main(args=None) -> int:
    """Run the node until SIGINT; exit 2 with a message on unusable parameters."""
    return spin_node(FieldSourceNode, 'field_source', args)


if __name__ == '__main__':
    sys.exit(main())
