"""The topic contract of the afm_stage graph.

Every message on the control path carries ``header.stamp`` = the simulation
time ``t_k = k * control_period`` of the step it belongs to, so a command can
be matched to the measurement it answers.  Names are relative: they resolve
inside the node's namespace (run two stages under ``/x`` and ``/y``).

=============================  ===============================  ===========================
topic                          type                             content (SI)
=============================  ===============================  ===========================
``stage/field_command`` (in)   ``geometry_msgs/Vector3Stamped``  ``vector.x``: field ``E_k``
                                                                (V/m) to hold over
                                                                ``[t_k, t_{k+1})``; ``y``,
                                                                ``z`` must be 0 (reserved)
``stage/measurement``          ``geometry_msgs/PointStamped``   ``point.x``: measured
                                                                displacement ``y_k = u + s +
                                                                n`` (m); ``y = z = 0``
``stage/truth``                ``sensor_msgs/JointState``       ``name`` = TRUTH_FIELDS,
                                                                ``position`` = their values
                                                                at ``t_k`` (see below)
``/clock``                     ``rosgraph_msgs/Clock``          simulation time ``t_k``
``/diagnostics``               ``diagnostic_msgs/               counters: steps, clamps,
                               DiagnosticArray``                rejected commands, late
                                                                commands, watchdog trips
``controller/reference``       ``geometry_msgs/PointStamped``   ``point.x``: reference
                                                                ``r_k`` (m) for stamp ``t_k``
``controller/command``         ``geometry_msgs/Vector3Stamped``  ``vector.x``: controller
                                                                output ``u_k`` (C/m^2,
                                                                polarization units)
``stage/run_until`` (in)       ``std_msgs/Header``              from a peer that knows the
                                                                run's length (the scanner):
                                                                ``stamp`` = ``t_N``, the run
                                                                ends after step ``N``
``stage/run_end``              ``std_msgs/Header``              once, when a run is done:
                                                                ``stamp`` = its last step's
                                                                ``t_k``, ``frame_id`` = why
                                                                (``complete``)
=============================  ===============================  ===========================

Truth fields (``stage/truth``, ``position[i]`` for ``name[i]``):
``displacement`` (m), ``velocity`` (m/s), ``polarization`` (C/m^2), ``field``
applied over the step that ended at ``t_k`` (V/m), ``temperature`` drift rise
(K).  ``velocity`` and ``effort`` arrays of the message are empty.

QoS: control-path topics are reliable, volatile, keep-last 10 (``CONTROL_QOS``);
``/clock`` is reliable keep-last 1, which the best-effort subscription of
rclpy's time source accepts; diagnostics are reliable keep-last 10; ``stage/run_end``
and ``stage/run_until`` are reliable, transient-local keep-last 1, so a peer that
matches late still learns them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

__all__ = ['TopicSpec', 'message_class', 'FIELD_COMMAND', 'MEASUREMENT', 'TRUTH', 'CLOCK',
           'DIAGNOSTICS', 'REFERENCE', 'COMMAND', 'RUN_END', 'RUN_UNTIL', 'TRUTH_FIELDS',
           'ALL_TOPICS',
           'SCAN_IMAGE_TRACE', 'SCAN_IMAGE_RETRACE', 'DEFLECTION', 'AMPLITUDE', 'LEVER_READING',
           'SCAN_Z_IMAGES', 'SCAN_TAPPING_IMAGES',
           'CONTROL_QOS_DEPTH', 'WRITER_HISTORY_DEPTH', 'starts_a_new_run']

#: Depth of the keep-last history a reader keeps on the control path.
CONTROL_QOS_DEPTH = 10

#: Depth of the keep-last history a writer keeps on the control path: a second of steps
#: at 1 kHz.  A writer counts a reader as matched (and sends to it) before the reader's
#: side has matched the writer; what the reader drops meanwhile it gets back by reliable
#: repair, from this history.  With 10, such a late match lost the first 55-61 of 300
#: messages in 4 of 12 starts here; with 1000, none in 32 (``docs/decisions.md``).
WRITER_HISTORY_DEPTH = 1000


def starts_a_new_run(stamp_ns: int, last_ns: int) -> bool:
    """Return whether a per-step message stamped ``stamp_ns`` begins a new run.

    The stage owns simulation time and starts every run at ``t_0 = 0``, so a stamp 0
    after a later step (``last_ns > 0``) means a new stage (a restart) began a run: a
    node downstream starts over as a fresh one would.  It is never a late duplicate of
    the old run's step 0: one writer's reliable messages arrive in order.

    Examples
    --------
    >>> starts_a_new_run(0, 400_000), starts_a_new_run(0, 0), starts_a_new_run(100, 400)
    (True, False, False)
    """
    return stamp_ns == 0 and last_ns > 0


#: Order of the quantities in a ``stage/truth`` message.
TRUTH_FIELDS: Tuple[str, ...] = ('displacement', 'velocity', 'polarization', 'field',
                                 'temperature')


@dataclass(frozen=True)
class TopicSpec:
    """One topic: name, ROS type (``pkg/msg/Type``), meaning and units."""

    name: str
    type: str
    description: str
    depth: int = CONTROL_QOS_DEPTH

    def message_class(self):
        """Import and return the message class (needs the ROS message packages)."""
        return message_class(self.type)


def message_class(type_name: str):
    """Import and return the class of a ``pkg/msg/Type`` message."""
    pkg, _, cls = type_name.split('/')
    return getattr(__import__(f'{pkg}.msg', fromlist=[cls]), cls)


FIELD_COMMAND = TopicSpec('stage/field_command', 'geometry_msgs/msg/Vector3Stamped',
                          'vector.x: field E_k (V/m) held over [t_k, t_k+1); stamp t_k')
MEASUREMENT = TopicSpec('stage/measurement', 'geometry_msgs/msg/PointStamped',
                        'point.x: measured displacement y_k (m) at stamp t_k')
TRUTH = TopicSpec('stage/truth', 'sensor_msgs/msg/JointState',
                  'position[i]: TRUTH_FIELDS[i] at stamp t_k (m, m/s, C/m^2, V/m, K)')
CLOCK = TopicSpec('/clock', 'rosgraph_msgs/msg/Clock', 'simulation time t_k', depth=1)
DIAGNOSTICS = TopicSpec('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
                        'counters of each node')
REFERENCE = TopicSpec('controller/reference', 'geometry_msgs/msg/PointStamped',
                      'point.x: reference displacement r_k (m) at stamp t_k')
COMMAND = TopicSpec('controller/command', 'geometry_msgs/msg/Vector3Stamped',
                    'vector.x: controller output u_k in polarization units (C/m^2), stamp t_k')
ALL_TOPICS = (FIELD_COMMAND, MEASUREMENT, TRUTH, CLOCK, DIAGNOSTICS, REFERENCE, COMMAND)
#: The stage's word that its run is over: its peers stop watching for the next step (a
#: normal end is no stall) and a recording says how the run ended.
RUN_END = TopicSpec('stage/run_end', 'std_msgs/msg/Header',
                    'stamp: t_k of the run\'s last step; frame_id: why it ended (complete)',
                    depth=1)
#: Where a run ends, from the peer that knows (the scanner: its raster's last step), for a
#: graph started by hand with no ``run.duration``; the earlier of the two ends the run.
RUN_UNTIL = TopicSpec('stage/run_until', 'std_msgs/msg/Header',
                      'stamp: t_N; the stage ends its run after step N (frame_id: who asks)',
                      depth=1)
#: The virtual scan's images, the whole field each time a line is done (NaN: not yet).
SCAN_IMAGE_TRACE = TopicSpec('scan/image/trace', 'sensor_msgs/msg/Image',
                             '32FC1 height (m) of the trace, row j = line j; stamp: sim time')
SCAN_IMAGE_RETRACE = TopicSpec('scan/image/retrace', 'sensor_msgs/msg/Image',
                               '32FC1 height (m) of the retrace; stamp: sim time')
#: The cantilever's deflection as the optical lever reads it: what the z controller of
#: contact mode holds (remapped onto its ``stage/measurement``).
DEFLECTION = TopicSpec('cantilever/deflection', 'geometry_msgs/msg/PointStamped',
                       'point.x: the lever\'s reading d_k (m) at stamp t_k; point.y: 1 while '
                       'the tip is out of contact, else 0')
#: The tapping lever's amplitude as the detector reads it: what the z controller of
#: tapping mode holds (remapped onto its ``stage/measurement``).
AMPLITUDE = TopicSpec('cantilever/amplitude', 'geometry_msgs/msg/PointStamped',
                      'point.x: the detector\'s amplitude a_k (m) at stamp t_k; point.y: 1 '
                      'while the tip does not tap (free); point.z: 1 while it is pinned')
#: The lever's reading the z controller holds, by ``scan.mode``.
LEVER_READING = {'contact': DEFLECTION, 'tapping': AMPLITUDE}
#: The z loop's further images, by channel (``scan.z_loop``): ``(trace, retrace)``.
SCAN_Z_IMAGES = {
    'height_sensor': (TopicSpec('scan/image/height_sensor/trace', 'sensor_msgs/msg/Image',
                                '32FC1 height (m) from the tube\'s sensor, trace'),
                      TopicSpec('scan/image/height_sensor/retrace', 'sensor_msgs/msg/Image',
                                '32FC1 height (m) from the tube\'s sensor, retrace')),
    'deflection': (TopicSpec('scan/image/deflection/trace', 'sensor_msgs/msg/Image',
                             '32FC1 deflection error d - delta_sp (m), trace'),
                   TopicSpec('scan/image/deflection/retrace', 'sensor_msgs/msg/Image',
                             '32FC1 deflection error d - delta_sp (m), retrace')),
}
#: The same in tapping mode (``scan.mode: tapping``).
SCAN_TAPPING_IMAGES = {
    'height_sensor': SCAN_Z_IMAGES['height_sensor'],
    'amplitude': (TopicSpec('scan/image/amplitude/trace', 'sensor_msgs/msg/Image',
                            '32FC1 amplitude error a - A_sp (m), trace'),
                  TopicSpec('scan/image/amplitude/retrace', 'sensor_msgs/msg/Image',
                            '32FC1 amplitude error a - A_sp (m), retrace')),
    'phase': (TopicSpec('scan/image/phase/trace', 'sensor_msgs/msg/Image',
                        '32FC1 phase lag (rad), trace'),
              TopicSpec('scan/image/phase/retrace', 'sensor_msgs/msg/Image',
                        '32FC1 phase lag (rad), retrace')),
}
