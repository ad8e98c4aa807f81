"""Values quoted in error lines: never longer than a reader can take in.

A parameter value, a key or a list of names can be a megabyte long; an error line that
quotes it whole is as useless as none.  :func:`excerpt` quotes at most
:data:`QUOTE_LIMIT` characters and says how long the whole was.

Examples
--------
>>> excerpt('x' * 1000)[-24:]
'xx... (1,002 characters)'
>>> excerpt(1.5)
'1.5'
>>> names(['a', 'b', 'c'], limit=2)
'a, b and 1 more'
"""

from __future__ import annotations

from typing import Iterable

__all__ = ['QUOTE_LIMIT', 'excerpt', 'names']

#: The most characters of a value an error line quotes.
QUOTE_LIMIT = 200


def excerpt(value: object, limit: int = QUOTE_LIMIT) -> str:
    """Return ``repr(value)`` cut to ``limit`` characters, saying how long it was."""
    text = repr(value)
    if len(text) <= limit:
        return text
    return f'{text[:limit]}... ({len(text):,} characters)'


def names(items: Iterable[str], limit: int = 10) -> str:
    """Return ``items`` joined with commas, the first ``limit`` of them and a count of the rest."""
    items = list(items)
    shown = ', '.join(excerpt(n, 60)[1:-1] if len(n) > 60 else n for n in items[:limit])
    rest = len(items) - limit
    return f'{shown} and {rest:,} more' if rest > 0 else shown
