"""How the demos' tables print a figure: by its key's unit suffix, '-' when not measured."""

from __future__ import annotations

import math
from typing import Any

__all__ = ['figure']


def figure(key: str, value: Any, *, pct_digits: int = 2) -> str:
    """Return ``value`` as a table cell by ``key``'s suffix: ``_pct``, ``_fraction``, ``_s``, m.

    Examples
    --------
    >>> figure('x_error_m', 12.4e-9), figure('gap_pct', -1.234), figure('free_fraction', 0.5)
    ('12 nm', '-1.23 %', '50.00 %')
    >>> figure('wall_s', 3.14159), figure('x_error_m', float('nan'))
    ('3.1 s', '-')
    """
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        return '-'
    if key.endswith('_pct'):
        return f'{value:+.{pct_digits}f} %'
    if key.endswith('_fraction'):
        return f'{100.0 * value:.2f} %'
    if key.endswith('_s'):
        return f'{value:.1f} s'
    return f'{value * 1e9:.0f} nm'
