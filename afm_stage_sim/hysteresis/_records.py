"""Exact JSON records of kernel states: arrays as base64, floats as hex."""

from __future__ import annotations

import base64
from typing import Any, Callable, Dict, TypeVar

import numpy as np

from afm_stage_sim.errors import StateError

__all__ = ['encode', 'decode']

T = TypeVar('T')


def encode(kind: str, version: int, arrays: Dict[str, np.ndarray],
           floats: Dict[str, float]) -> Dict[str, Any]:
    """Build a record; every array must have the same shape."""
    shape = next(iter(arrays.values())).shape
    out: Dict[str, Any] = {'version': version, 'kind': kind, 'shape': list(shape)}
    for name, arr in arrays.items():
        out[name] = base64.b64encode(np.ascontiguousarray(arr).tobytes()).decode('ascii')
    for name, value in floats.items():
        out[name] = float(value).hex()
    return out


def decode(data: Dict[str, Any], kind: str, version: int, dtypes: Dict[str, str],
           floats: tuple, build: Callable[..., T]) -> T:
    """Check kind and version, decode arrays and floats, call ``build(**fields)``."""
    try:
        if data.get('kind') != kind or data.get('version') != version:
            raise StateError(f'state record must have kind {kind!r} and version {version}, got '
                             f"{data.get('kind')!r} v{data.get('version')!r}")
        shape = tuple(int(s) for s in data['shape'])
        fields: Dict[str, Any] = {
            name: np.frombuffer(base64.b64decode(data[name]), dtype=dt).reshape(shape).copy()
            for name, dt in dtypes.items()}
        fields.update({name: float.fromhex(data[name]) for name in floats})
    except StateError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise StateError(f'malformed {kind} state record: {err}') from err
    return build(**fields)
