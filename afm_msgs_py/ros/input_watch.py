"""Whether a node's per-step input still arrives: ``ERROR`` after ``watch.timeout`` of silence.

A controller, filter or reference whose stage stalled or died would otherwise go on
reporting ``OK`` while nothing moves.  An :class:`InputWatch` is told of every input
(one float store on the hot path) and checked by the node's diagnostics timer: once
input has come and then stops for longer than ``watch.timeout`` wall seconds, it logs
one error and the node's diagnostics report ``ERROR`` with the reason; the first input
after that logs the recovery and the diagnostics return to ``OK``.

The end of a run is not a stall: the watch listens on the stage's ``stage/run_end``
(in the node's namespace) and, once the stage said its run is over, stops watching
until the node calls :meth:`InputWatch.restart` for a new run.
"""

from __future__ import annotations

import time
from typing import Optional

from afm_msgs_py import convert, topics
from afm_msgs_py.ros.node import run_end_qos

__all__ = ['InputWatch', 'ERROR']

#: DiagnosticStatus level of a stalled input.
ERROR = 2


class InputWatch:
    """Watch one input of a node: heard on every message, checked once a second or so."""

    def __init__(self, node, what: str, timeout: float) -> None:
        self._node = node
        self.what = what
        self.timeout = timeout
        self._last: Optional[float] = None      # monotonic time of the last input
        self._silent = False
        #: ``(stamp ns, why)`` once the stage said its run ended, else ``None``.
        self.run_ended: Optional[tuple] = None
        node.create_subscription(topics.RUN_END.message_class(), topics.RUN_END.name,
                                 self._on_run_end, run_end_qos())

    def _on_run_end(self, msg) -> None:
        self.run_ended = convert.read_run_mark(msg)
        self._node.get_logger().info(
            f'the stage ended its run at t = {self.run_ended[0] * 1e-9:.4f} s '
            f'({self.run_ended[1]}): {self.what} is no longer expected')

    def restart(self) -> None:
        """Watch afresh: the stage began a new run (after a restart)."""
        self._last, self._silent, self.run_ended = None, False, None

    def heard(self) -> None:
        """Note one input (any thread)."""
        self._last = time.monotonic()

    def check(self) -> Optional[str]:
        """Return why the input is overdue (logging it once), or ``None``; log a recovery."""
        if self._last is None or self.run_ended is not None:
            return None                         # not started, or over: not stalled
        quiet = time.monotonic() - self._last
        if quiet > self.timeout:
            if not self._silent:
                self._silent = True
                self._node.get_logger().error(
                    f'no {self.what} for {quiet:.1f} s (watch.timeout {self.timeout:g} s): is '
                    'the stage stalled or gone?')
            return f'no {self.what} for {quiet:.1f} s (watch.timeout {self.timeout:g} s)'
        if self._silent:
            self._silent = False
            self._node.get_logger().info(f'{self.what} arrives again: recovered')
        return None
