"""Whether a node's per-step input still arrives: ``ERROR`` after ``watch.timeout`` of silence.

A controller, filter or reference whose stage stalled or died would otherwise go on
reporting ``OK`` while nothing moves.  An :class:`InputWatch` is told of every input
(one float store on the hot path) and checked by the node's diagnostics timer: once
input has come and then stops for longer than ``watch.timeout`` wall seconds, it logs
one error and the node's diagnostics report ``ERROR`` with the reason; the first input
after that logs the recovery and the diagnostics return to ``OK``.
"""

from __future__ import annotations

import time
from typing import Optional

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

    def heard(self) -> None:
        """Note one input (any thread)."""
        self._last = time.monotonic()

    def check(self) -> Optional[str]:
        """Return why the input is overdue (logging it once), or ``None``; log a recovery."""
        if self._last is None:
            return None                         # nothing yet: not started, not stalled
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
