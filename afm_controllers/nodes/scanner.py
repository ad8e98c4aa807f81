"""``scanner``: the virtual AFM scan on the ROS graph -- both axes' references, the image.

A thin adapter over :mod:`afm_controllers.scan`.  The x and y axes are today's
executables (``stage_sim``, ``controller``, ``inverse_filter``) in the namespaces ``x``
and ``y`` relative to the scanner's (one ``/clock``: the y stage runs with
``clock.publish: false``).  For each ``x/stage/measurement`` (and ``y/...``) stamped
``t_k`` the scanner publishes ``x/controller/reference`` ``r_x(t_{k+1})`` one step
ahead, as the ``reference`` node does, and ``r_x(t_k)`` if it has not gone out; with
``scan.drive: open_loop`` it also commands ``x/controller/command`` ``u_k = r_k / g``
(``g`` read from the stage's actuator) in place of a controller.  It images each step
from the stages' ``stage/truth`` and measurements exactly as ``afm-scan`` does, and
after every line publishes the whole field so far (``32FC1``, m; lines not yet
scanned are NaN) on ``scan/image/trace`` and ``scan/image/retrace``, so
rqt_image_view or Foxglove show it growing.  Every parameter is read-only.

Run: ``scripts/launch_scan.sh`` (the whole graph, recorded), or
``ros2 run afm_stage scanner --ros-args --params-file config/scan.yaml``.
"""

from __future__ import annotations

import functools
import sys
from typing import Dict, List, Optional

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from afm_controllers.errors import ControllerError, ScanError
from afm_controllers.scan.schema import (AXES, SCANNER_PARAMETERS, accumulator_from,
                                         raster_from, sample_from, scan_offset)
from afm_msgs_py import convert, topics
from afm_msgs_py.errors import MessageError
from afm_msgs_py.ros.node import (ConfigurationError, declare_schema, lean_events, schema_values,
                                  spin_node, step_qos)
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.nodes.path_parameters import adopt_portable_paths

__all__ = ['ScannerNode', 'main']

#: How long the scanner waits for an open-loop axis's stage to say its actuator, s.
STAGE_WAIT = 60.0
#: Steps imaged at once (and at every line's end).
_BLOCK = 500


class _Axis:
    """One axis's per-step values, filled as its messages arrive."""

    def __init__(self, steps: int) -> None:
        self.measurement = np.full(steps, np.nan)
        self.displacement = np.full(steps, np.nan)
        self.have = np.zeros(steps, dtype=bool)       # truth and measurement both in
        self.published = -1                           # last reference stamp sent (ns)
        self.last_seen: Optional[int] = None
        self.gain: Optional[float] = None             # open loop: m per C/m^2


class ScannerNode(Node):
    """Sends both axes' raster references and images the scan; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('scanner', **kwargs)
        declare_schema(self, SCANNER_PARAMETERS)
        values = adopt_portable_paths(self, schema_values(self, SCANNER_PARAMETERS))
        try:
            self.raster = r = raster_from(values)
            sample = sample_from(values)
            sample.check_covers(*r.sample_span(scan_offset(values, sample)))
            self.images = accumulator_from(values, r, sample)
        except (ScanError, AfmStageError) as err:
            raise ConfigurationError(str(err)) from err
        self._period_ns = r.period_ns
        self._refs = dict(zip(AXES, r.references(np.arange(r.steps + 1))))
        self._axes = {axis: _Axis(r.steps) for axis in AXES}
        self._open_loop = values['scan.drive'] == 'open_loop'
        self._imaged = 0                       # steps fed to the images
        self._ready_to = 0                     # steps both axes have delivered
        self._lines_published = 0
        self._next_line_end = self._line_end(1)
        step_pub, qos = step_qos()
        pub_events, sub_events = lean_events()
        self._pub_ref, self._pub_cmd = {}, {}
        for axis in AXES:
            if self._open_loop:
                self._axes[axis].gain = self._stage_gain(axis)
                self._pub_cmd[axis] = self.create_publisher(
                    topics.COMMAND.message_class(), f'{axis}/{topics.COMMAND.name}', step_pub,
                    event_callbacks=pub_events)
            self._pub_ref[axis] = self.create_publisher(
                topics.REFERENCE.message_class(), f'{axis}/{topics.REFERENCE.name}', step_pub,
                event_callbacks=pub_events)
            self.create_subscription(
                topics.MEASUREMENT.message_class(), f'{axis}/{topics.MEASUREMENT.name}',
                functools.partial(self._on_measurement, axis), qos, event_callbacks=sub_events)
            self.create_subscription(
                topics.TRUTH.message_class(), f'{axis}/{topics.TRUTH.name}',
                functools.partial(self._on_truth, axis), qos, event_callbacks=sub_events)
        image_qos = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
        self._pub_trace = self.create_publisher(topics.SCAN_IMAGE_TRACE.message_class(),
                                                topics.SCAN_IMAGE_TRACE.name, image_qos)
        self._pub_retrace = self.create_publisher(topics.SCAN_IMAGE_RETRACE.message_class(),
                                                  topics.SCAN_IMAGE_RETRACE.name, image_qos)
        self.get_logger().info(
            f'scanner ready: {sample.describe()}; {r.pixels} px x {r.lines} lines at '
            f'{r.line_rate:g} lines/s, {r.steps} steps ({r.duration:g} s simulated), '
            f'{"open loop" if self._open_loop else "feedback"}')

    def _line_end(self, lines: int) -> int:
        """Return the first step after ``lines`` lines are done."""
        r = self.raster
        return min(r.steps, r.lead_in_steps + int(np.ceil(lines * r.steps_per_line - 1e-9)))

    def _stage_gain(self, axis: str) -> float:
        from afm_controllers.nodes.stage_query import stage_actuator
        try:
            actuator = stage_actuator(
                self, f'{axis}/stage_sim', STAGE_WAIT,
                why='scan.drive is open_loop: the scanner commands each stage through its '
                    'static gain; start the stages', spin=True)
        except ControllerError as err:
            raise ConfigurationError(str(err)) from err
        return float(actuator.static_gain)

    # -- references and open-loop commands ------------------------------------------------
    def _on_measurement(self, axis: str, msg) -> None:
        try:
            ns, value = convert.read_measurement(msg)
        except MessageError as err:
            self.get_logger().warn(f'{axis} measurement rejected: {err}',
                                   throttle_duration_sec=1.0)
            return
        state = self._axes[axis]
        k = ns // self._period_ns
        if ns % self._period_ns or not 0 <= k <= self.raster.steps:
            return                               # not a step of this scan
        resend = ns == state.last_seen
        state.last_seen = ns
        self._reference(axis, k, force=resend)
        if k + 1 <= self.raster.steps:
            self._reference(axis, k + 1, force=resend)
        if self._open_loop and state.gain is not None:
            self._pub_cmd[axis].publish(convert.vector_x(ns, self._refs[axis][k] / state.gain))
        if k < self.raster.steps:
            state.measurement[k] = value
            self._ready(axis, k)

    def _reference(self, axis: str, k: int, force: bool) -> None:
        state = self._axes[axis]
        ns = k * self._period_ns
        if ns <= state.published and not force:
            return
        state.published = max(state.published, ns)
        self._pub_ref[axis].publish(convert.measurement(ns, float(self._refs[axis][k]),
                                                        frame_id='reference'))

    # -- the image --------------------------------------------------------------------------
    def _on_truth(self, axis: str, msg) -> None:
        try:
            ns, values = convert.read_truth(msg)
        except MessageError as err:
            self.get_logger().warn(f'{axis} truth rejected: {err}', throttle_duration_sec=1.0)
            return
        k = ns // self._period_ns
        if ns % self._period_ns or not 0 <= k < self.raster.steps:
            return
        self._axes[axis].displacement[k] = values['displacement']
        self._ready(axis, k)

    def _ready(self, axis: str, k: int) -> None:
        state = self._axes[axis]
        if np.isnan(state.measurement[k]) or np.isnan(state.displacement[k]):
            return
        state.have[k] = True
        # Image every step both axes have, in order (the z noise is drawn in step order),
        # a block at a time: binning one step costs as much as binning hundreds.
        end = self._ready_to
        x, y = self._axes['x'], self._axes['y']
        while end < self.raster.steps and x.have[end] and y.have[end]:
            end += 1
        self._ready_to = end
        if end - self._imaged < _BLOCK and end < self._next_line_end and \
                end < self.raster.steps:
            return
        s = slice(self._imaged, end)
        self.images.add(np.arange(self._imaged, end), self._refs['x'][s], self._refs['y'][s],
                        x.measurement[s], y.measurement[s], x.displacement[s],
                        y.displacement[s])
        self._imaged = end
        line = self.raster.lines if end >= self.raster.steps else int(
            self.raster.phase(np.array([end]))[0][0])
        if line > self._lines_published:
            self._publish_images(line, end)
            self._next_line_end = self._line_end(line + 1)

    def _publish_images(self, lines: int, end: int) -> None:
        r = self.raster
        field = self.images.images(lines)
        full: Dict[str, np.ndarray] = {}
        for name in ('height_trace', 'height_retrace'):
            image = np.full((r.lines, r.pixels), np.nan)
            image[:lines] = getattr(field, name)
            full[name] = image
        ns = end * self._period_ns
        self._pub_trace.publish(convert.image(ns, full['height_trace'], frame_id='scan'))
        self._pub_retrace.publish(convert.image(ns, full['height_retrace'], frame_id='scan'))
        self._lines_published = lines
        if lines == r.lines or lines % max(1, r.lines // 8) == 0:
            self.get_logger().info(f'scan: {lines}/{r.lines} lines')


def main(args: Optional[List[str]] = None) -> int:
    """Run until SIGINT; exit 2 with one line on unusable parameters."""
    return spin_node(ScannerNode, 'scanner', args)


if __name__ == '__main__':
    sys.exit(main())
