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

With ``scan.z_loop`` the scanner is also the cantilever and its optical lever
(:mod:`afm_controllers.scan.contact`): once both lateral stages' and the tube's
(``z/stage_sim``) truth at ``t_k`` are in, it publishes ``z/cantilever/deflection``
``d_k`` at the tip's true position (``point.y`` 1 while out of contact), which the z
``controller`` (``controller.error_sign: -1``) takes as its measurement by remapping,
with the setpoint as its ``z/controller/reference``.  It images the z command (the
tube's static gain read from its stage), the tube's sensor and the deflection error as
``afm-scan --z-loop`` does, and publishes those images on ``scan/image/height_sensor/*``
and ``scan/image/deflection/*`` too.  With ``scan.mode: tapping`` it is the tapping lever
and its amplitude detector (:mod:`afm_controllers.scan.tapping`): it publishes
``z/cantilever/amplitude`` ``a_k`` (``point.y`` 1 while the tip does not tap, ``point.z``
1 while it is pinned) for a controller with ``controller.error_sign: 1``, and the
amplitude-error and phase images on ``scan/image/amplitude/*`` and ``scan/image/phase/*``.

At start it publishes ``stage/run_until`` on each axis (transient local) with the raster's
last step, so stages started by hand with no ``run.duration`` end with the raster.

Run: ``scripts/launch_scan.sh`` (the whole graph, recorded; ``--composed``: in one process,
:mod:`afm_controllers.nodes.scan_composed`), or
``ros2 run afm_stage scanner --ros-args --params-file config/scan.yaml``.
"""

from __future__ import annotations

import functools
import sys
from math import isnan
from typing import Dict, List, Optional

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from afm_controllers.errors import ControllerError, ScanError
from afm_controllers.scan.contact import contact_step
from afm_controllers.scan.schema import (AXES, SCANNER_PARAMETERS, Z_AXIS, accumulator_from,
                                         probe_from, raster_from, sample_from, scan_offset)
from afm_controllers.scan.tapping import tapping_step
from afm_msgs_py import convert, topics
from afm_msgs_py.errors import MessageError
from afm_msgs_py.ros.hotpath import StepGroup
from afm_msgs_py.ros.node import (ConfigurationError, declare_schema, lean_events, run_end_qos,
                                  schema_values, spin_node, step_qos)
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
        self.gain: Optional[float] = None             # open loop (z: always): m per C/m^2


class _Tube(_Axis):
    """The z axis's per-step values: the lateral ones, its command and the lever's."""

    def __init__(self, steps: int) -> None:
        super().__init__(steps)
        self.command = np.full(steps, np.nan)
        self.reading = np.full(steps, np.nan)
        self.free = np.zeros(steps)
        self.pinned = np.zeros(steps)
        self.next = 0                                 # next step the lever reads
        self.in_contact = False
        self.amplitude = 0.0                          # tapping: the envelope's A
        self.detected = 0.0                           # tapping: the detector's a


class ScannerNode(Node):
    """Sends both axes' raster references and images the scan; see the module docstring."""

    def __init__(self, *, stage_gains: Optional[Dict[str, float]] = None, **kwargs) -> None:
        """Declare the parameters, build the raster, sample and image, and the endpoints.

        ``stage_gains``: each stage's static gain (m per C/m^2) where the caller has the
        stages at hand (composed in one process), instead of asking their parameters.
        """
        self._given_gains = dict(stage_gains or {})
        super().__init__('scanner', **kwargs)
        declare_schema(self, SCANNER_PARAMETERS)
        values = adopt_portable_paths(self, schema_values(self, SCANNER_PARAMETERS))
        if values['feedforward.type'] != 'none' or values['feedforward.z'] != 'none':
            # Not silently ignored: the graph's loops do not learn yet.
            raise ConfigurationError('feedforward.type ilc and feedforward.z line run in the '
                                     'offline engine (afm-scan) only: the scanner does not '
                                     'learn yet')
        try:
            self.raster = r = raster_from(values)
            sample = sample_from(values)
            sample.check_covers(*r.sample_span(scan_offset(values, sample)))
            self.images = accumulator_from(values, r, sample)
        except (ScanError, AfmStageError) as err:
            raise ConfigurationError(str(err)) from err
        self._period_ns = r.period_ns
        self._refs = dict(zip(AXES, r.references(np.arange(r.steps + 1))))
        self._axes: Dict[str, _Axis] = {axis: _Axis(r.steps) for axis in AXES}
        self._tube: Optional[_Tube] = None
        if values['scan.z_loop']:
            try:
                self.cantilever = probe_from(values)
            except ScanError as err:
                raise ConfigurationError(str(err)) from err
            self._tube = _Tube(r.steps)
            self._tube.amplitude, self._tube.detected = self.cantilever.start()
            # The same constants as the offline z loop's: the same numbers, bit for bit.
            self._lever_constants = self.cantilever.kernel_constants(r.period).tolist()
            self._lever_topic = topics.LEVER_READING[self.cantilever.mode]
            self._axes[Z_AXIS] = self._tube
            self._refs[Z_AXIS] = np.full(r.steps + 1, self.cantilever.setpoint)
            self._lever_rng = np.random.default_rng(self.cantilever.seed)
        self._open_loop = values['scan.drive'] == 'open_loop'
        self._imaged = 0                       # steps fed to the images
        self._ready_to = 0                     # steps both axes have delivered
        self._lines_published = 0
        self._next_line_end = self._line_end(1)
        step_pub, qos = step_qos()
        pub_events, sub_events = lean_events()
        # Every subscription is per step, and only they touch the scan's state: run alone,
        # a HotPath thread serves them off the executor (afm_msgs_py/ros/hotpath.py).
        self.step_group = StepGroup()
        self._pub_ref, self._pub_cmd = {}, {}
        if self._tube is not None:
            self._tube.gain = self._stage_gain(Z_AXIS, 'scan.z_loop is true: the height image '
                                               'is the z command through the tube\'s static '
                                               'gain; start the tube\'s stage')
            self._pub_deflection = self.create_publisher(
                self._lever_topic.message_class(), f'{Z_AXIS}/{self._lever_topic.name}',
                step_pub, event_callbacks=pub_events)
            self.create_subscription(
                topics.COMMAND.message_class(), f'{Z_AXIS}/{topics.COMMAND.name}',
                self._on_z_command, qos, event_callbacks=sub_events,
                callback_group=self.step_group)
        for axis in self._axes:
            if self._open_loop and axis != Z_AXIS:
                self._axes[axis].gain = self._stage_gain(
                    axis, 'scan.drive is open_loop: the scanner commands each stage through '
                          'its static gain; start the stages')
                self._pub_cmd[axis] = self.create_publisher(
                    topics.COMMAND.message_class(), f'{axis}/{topics.COMMAND.name}', step_pub,
                    event_callbacks=pub_events)
            self._pub_ref[axis] = self.create_publisher(
                topics.REFERENCE.message_class(), f'{axis}/{topics.REFERENCE.name}', step_pub,
                event_callbacks=pub_events)
            self.create_subscription(
                topics.MEASUREMENT.message_class(), f'{axis}/{topics.MEASUREMENT.name}',
                functools.partial(self._on_measurement, axis), qos, event_callbacks=sub_events,
                callback_group=self.step_group)
            self.create_subscription(
                topics.TRUTH.message_class(), f'{axis}/{topics.TRUTH.name}',
                functools.partial(self._on_truth, axis), qos, event_callbacks=sub_events,
                callback_group=self.step_group)
        # Each stage learns where the raster ends, so a graph started by hand (no
        # run.duration) ends with it instead of stalling after the last line.
        self._pub_run_until = {axis: self.create_publisher(
            topics.RUN_UNTIL.message_class(), f'{axis}/{topics.RUN_UNTIL.name}', run_end_qos())
            for axis in self._axes}
        for pub in self._pub_run_until.values():
            pub.publish(convert.run_mark(r.steps * r.period_ns, 'the scanner'))
        image_qos = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
        self._pub_trace = self.create_publisher(topics.SCAN_IMAGE_TRACE.message_class(),
                                                topics.SCAN_IMAGE_TRACE.name, image_qos)
        self._pub_retrace = self.create_publisher(topics.SCAN_IMAGE_RETRACE.message_class(),
                                                  topics.SCAN_IMAGE_RETRACE.name, image_qos)
        z_images = {} if self._tube is None else (
            topics.SCAN_TAPPING_IMAGES if self.cantilever.mode == 'tapping'
            else topics.SCAN_Z_IMAGES)
        self._pub_z_images = {
            (name, trace): self.create_publisher(spec.message_class(), spec.name, image_qos)
            for name, pair in z_images.items()
            for trace, spec in zip(('trace', 'retrace'), pair)}
        self.get_logger().info(
            f'scanner ready: {sample.describe()}; {r.pixels} px x {r.lines} lines at '
            f'{r.line_rate:g} lines/s, {r.steps} steps ({r.duration:g} s simulated), '
            f'{"open loop" if self._open_loop else "feedback"}'
            + (f'; z loop: {self.cantilever.describe()}' if self._tube else ''))

    def _line_end(self, lines: int) -> int:
        """Return the first step after ``lines`` lines are done."""
        r = self.raster
        return min(r.steps, r.lead_in_steps + int(np.ceil(lines * r.steps_per_line - 1e-9)))

    def _stage_gain(self, axis: str, why: str) -> float:
        from afm_controllers.nodes.stage_query import stage_actuator
        if axis in self._given_gains:
            return self._given_gains[axis]
        try:
            actuator = stage_actuator(self, f'{axis}/stage_sim', STAGE_WAIT, why=why, spin=True)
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
        if resend and self._tube is state and k < state.next:
            self._publish_deflection(k)         # the tube waits: its controller may not have it
        self._reference(axis, k, force=resend)
        if k + 1 <= self.raster.steps:
            self._reference(axis, k + 1, force=resend)
        if self._open_loop and state is not self._tube and state.gain is not None:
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
        if self._tube is not None:
            self._read_lever()
        self._ready(axis, k)

    # -- the cantilever ---------------------------------------------------------------------
    def _read_lever(self) -> None:
        """Read the lever at every next step all three stages' truth has come for, in order."""
        tube, x, y = self._tube, self._axes['x'], self._axes['y']
        assert tube is not None
        while tube.next < self.raster.steps:
            k = tube.next
            if isnan(x.displacement[k]) or isnan(y.displacement[k]) or \
                    isnan(tube.displacement[k]):
                return
            h = float(self.images.surface(x.displacement[k:k + 1], y.displacement[k:k + 1],
                                          np.array([k]))[0])
            noise = float(self._lever_rng.standard_normal())
            _, approach, pull_off, rms, _, tapping, A0, growth, gain = self._lever_constants
            if tapping:
                tube.amplitude, tube.detected, free, pinned = tapping_step(
                    tube.displacement[k] + approach - h, tube.amplitude, tube.detected, A0,
                    growth, gain)
                tube.reading[k] = tube.detected + rms * noise
                tube.free[k] = 1.0 if free else 0.0
                tube.pinned[k] = 1.0 if pinned else 0.0
            else:
                tube.in_contact, bent = contact_step(h - (tube.displacement[k] + approach),
                                                     tube.in_contact, pull_off)
                tube.reading[k] = bent + rms * noise
                tube.free[k] = 0.0 if tube.in_contact else 1.0
            tube.next = k + 1
            self._publish_deflection(k)
            self._ready(Z_AXIS, k)

    def _publish_deflection(self, k: int) -> None:
        assert self._tube is not None
        msg = convert.measurement(k * self._period_ns, float(self._tube.reading[k]),
                                  frame_id='cantilever')
        msg.point.y = float(self._tube.free[k])
        msg.point.z = float(self._tube.pinned[k])
        self._pub_deflection.publish(msg)

    def _on_z_command(self, msg) -> None:
        try:
            ns, u = convert.read_vector_x(msg)
        except MessageError as err:
            self.get_logger().warn(f'z command rejected: {err}', throttle_duration_sec=1.0)
            return
        k = ns // self._period_ns
        if ns % self._period_ns or not 0 <= k < self.raster.steps:
            return
        assert self._tube is not None
        self._tube.command[k] = u
        self._ready(Z_AXIS, k)

    def _ready(self, axis: str, k: int) -> None:
        state = self._axes[axis]
        # math.isnan on one element: numpy's ufunc on a scalar costs ten times more, four
        # times a step (docs/benchmarks.md, choices in the code).
        if isnan(state.measurement[k]) or isnan(state.displacement[k]):
            return
        if state is self._tube and (isnan(self._tube.command[k]) or
                                    isnan(self._tube.reading[k])):
            return
        state.have[k] = True
        # Image every step all axes have, in order (the z noise is drawn in step order),
        # a block at a time: binning one step costs as much as binning hundreds.
        end, steps = self._ready_to, self.raster.steps
        haves = [a.have for a in self._axes.values()]
        while end < steps:
            for have in haves:
                if not have[end]:
                    break
            else:
                end += 1
                continue
            break
        self._ready_to = end
        if end - self._imaged < _BLOCK and end < self._next_line_end and \
                end < self.raster.steps:
            return
        s = slice(self._imaged, end)
        x, y = self._axes['x'], self._axes['y']
        self.images.add(np.arange(self._imaged, end), self._refs['x'][s], self._refs['y'][s],
                        x.measurement[s], y.measurement[s], x.displacement[s],
                        y.displacement[s], z=self._z_values(s))
        self._imaged = end
        line = self.raster.lines if end >= self.raster.steps else int(
            self.raster.phase(np.array([end]))[0][0])
        if line > self._lines_published:
            self._publish_images(line, end)
            self._next_line_end = self._line_end(line + 1)

    def _z_values(self, s: slice) -> Optional[Dict[str, np.ndarray]]:
        """Return the z loop's imaged quantities of steps ``s``, as ``ZLoop.images_of``."""
        tube = self._tube
        if tube is None:
            return None
        assert tube.gain is not None
        return self.cantilever.imaged(tube.gain, {
            'command': tube.command[s], 'measurement': tube.measurement[s],
            'deflection': tube.reading[s], 'free': tube.free[s], 'pinned': tube.pinned[s]})

    def _publish_images(self, lines: int, end: int) -> None:
        r = self.raster
        field = self.images.images(lines)
        ns = end * self._period_ns

        def whole(values: np.ndarray) -> np.ndarray:
            image = np.full((r.lines, r.pixels), np.nan)
            image[:lines] = values
            return image

        self._pub_trace.publish(convert.image(ns, whole(field.height_trace), frame_id='scan'))
        self._pub_retrace.publish(convert.image(ns, whole(field.height_retrace),
                                                frame_id='scan'))
        for (name, trace), pub in self._pub_z_images.items():
            pub.publish(convert.image(ns, whole(getattr(field, f'{name}_{trace}')),
                                      frame_id='scan'))
        self._lines_published = lines
        if lines == r.lines or lines % max(1, r.lines // 8) == 0:
            self.get_logger().info(f'scan: {lines}/{r.lines} lines')


def main(args: Optional[List[str]] = None) -> int:
    """Run until SIGINT; exit 2 with one line on unusable parameters."""
    return spin_node(ScannerNode, 'scanner', args)


if __name__ == '__main__':
    sys.exit(main())
