"""One place that validates and converts user input to numpy arrays."""

from __future__ import annotations

from typing import Optional, Type

import numpy as np
import numpy.typing as npt

from afm_stage_sim.errors import InputDataError

__all__ = ['as_float_array', 'as_positive_float', 'as_nonnegative_float']


def as_float_array(
    name: str,
    value: npt.ArrayLike,
    *,
    ndim: Optional[int] = 1,
    size: Optional[int] = None,
    nonnegative: bool = False,
    error: Type[ValueError] = InputDataError,
) -> np.ndarray:
    """Return ``value`` as a finite C-contiguous float64 array or raise.

    Parameters
    ----------
    name : str
        What the caller calls the value; used in the error message.
    value : array_like
        The input.
    ndim : int or None
        Required number of dimensions (``None``: any).
    size : int or None
        Required number of elements (``None``: any, but at least one).
    nonnegative : bool
        Reject negative entries.
    error : type
        Exception class to raise (a ``ValueError`` subclass).

    Raises
    ------
    error
        With the name, the offending index and what is accepted.

    Examples
    --------
    >>> as_float_array('E', [0.0, 1e5]).dtype
    dtype('float64')
    >>> as_float_array('E', [0.0, float('nan')])
    Traceback (most recent call last):
    ...
    afm_stage_sim.errors.InputDataError: E[1] is nan; expected finite numbers
    """
    try:
        arr = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise error(f'{name} must be an array of numbers, got {type(value).__name__}') from err
    if ndim is not None and arr.ndim != ndim:
        raise error(f'{name} must have {ndim} dimension(s), got shape {arr.shape}')
    if size is not None and arr.size != size:
        raise error(f'{name} must have {size} elements, got {arr.size}')
    if arr.size == 0:
        raise error(f'{name} is empty; expected at least one value')
    bad = np.flatnonzero(~np.isfinite(arr.ravel()))
    if bad.size:
        idx = np.unravel_index(bad[0], arr.shape)
        where = ','.join(str(int(i)) for i in idx)
        raise error(f'{name}[{where}] is {float(arr.ravel()[bad[0]])}; expected finite numbers')
    if nonnegative:
        neg = np.flatnonzero(arr.ravel() < 0)
        if neg.size:
            idx = np.unravel_index(neg[0], arr.shape)
            where = ','.join(str(int(i)) for i in idx)
            raise error(f'{name}[{where}] = {float(arr.ravel()[neg[0]])!r} is negative; '
                        'densities must be >= 0')
    return arr


def as_positive_float(name: str, value: object, error: Type[ValueError]) -> float:
    """Return ``value`` as a finite float > 0 or raise ``error`` naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise error(f'{name} must be a positive number, got {value!r}')
    out = float(value)
    if not np.isfinite(out) or out <= 0.0:
        raise error(f'{name} must be a finite number > 0, got {out!r}')
    return out


def as_nonnegative_float(name: str, value: object, error: Type[ValueError]) -> float:
    """Return ``value`` as a finite float >= 0 or raise ``error`` naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not np.isfinite(float(value)) or float(value) < 0.0:
        raise error(f'{name} must be a finite number >= 0, got {value!r}')
    return float(value)
