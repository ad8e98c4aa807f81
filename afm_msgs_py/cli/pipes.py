"""Standard output into a pipe its reader closed early (``| head``, ``| true``).

Python raises ``BrokenPipeError`` at the next write and prints a traceback on
exit; a tool should neither die mid-work (its files half written) nor blame
the user.  :func:`tolerate_closed_stdout` makes the rest of the tool's output
go to ``/dev/null`` once the reader has gone, so the command finishes its work
and exits with its own status.
"""

from __future__ import annotations

import os
import sys
from typing import Any, TextIO

__all__ = ['tolerate_closed_stdout']


class _ClosedPipeTolerant:
    """Wrap a text stream: once its pipe is closed, later writes go nowhere."""

    def __init__(self, stream: TextIO) -> None:
        self._stream = stream
        self.closed_by_reader = False

    def _gone(self) -> None:
        # Point the file descriptor at /dev/null too: the interpreter's final flush
        # then succeeds instead of printing "Exception ignored ... BrokenPipeError".
        self.closed_by_reader = True
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, self._stream.fileno())
        finally:
            os.close(devnull)

    def write(self, text: str) -> int:
        if self.closed_by_reader:
            return len(text)
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._gone()
            return len(text)

    def flush(self) -> None:
        if self.closed_by_reader:
            return
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._gone()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def tolerate_closed_stdout() -> None:
    """Make ``sys.stdout`` tolerate a reader that closes the pipe early (idempotent)."""
    if not isinstance(sys.stdout, _ClosedPipeTolerant) and sys.stdout is not None:
        sys.stdout = _ClosedPipeTolerant(sys.stdout)
