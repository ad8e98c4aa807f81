"""Progress of long work on stderr: one helper for every command.

A bar (tqdm: done / total, rate, ETA) goes to stderr, and only when stderr is a
terminal or ``--progress`` asks for it; ``--quiet`` turns it off.  It never
writes to stdout, so a table, CSV or JSON piped into a file stays clean.
Nested work (cases x runs) shows the outer count.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Optional

__all__ = ['add_progress_options', 'progress_enabled', 'progress']


def add_progress_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--progress`` (show a bar even when stderr is not a terminal) and ``--quiet``."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--progress', action='store_true',
                       help='show progress on stderr even when it is not a terminal')
    group.add_argument('--quiet', action='store_true', help='show no progress')


def progress_enabled(args: Optional[argparse.Namespace] = None) -> bool:
    """Return whether to show progress: ``--progress``, else a terminal on stderr."""
    if args is not None and getattr(args, 'quiet', False):
        return False
    if args is not None and getattr(args, 'progress', False):
        return True
    return sys.stderr.isatty()


def progress(total: Optional[float], desc: str, *, enabled: bool, unit: str = 'step') -> Any:
    """Return a tqdm bar on stderr (a silent one when not ``enabled``).

    Use as a context manager; ``update(n)`` advances it.
    """
    import os

    from tqdm import tqdm
    # A terminal that reports no size (a fresh pseudo-terminal) would get a bar of width 0
    # and, with 0 rows, none at all: give it a plain 100 x 24.
    try:
        size = os.get_terminal_size(sys.stderr.fileno())
        sized = size.columns > 0 and size.lines > 0
    except (OSError, ValueError, AttributeError):
        sized = False
    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled, file=sys.stderr,
                dynamic_ncols=sized, ncols=None if sized else 100, nrows=None if sized else 24,
                mininterval=0.25, unit_scale=unit == 'step', leave=True)
