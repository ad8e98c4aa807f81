"""Describing tables of a stage and its filter, kept in memory and on disk.

The expensive part of the describing-function verdict
(:mod:`afm_controllers.design.describing`) is the table ``N(a, b, f)`` of the
hysteresis through the filter: over a thousand runs of both models.  It does not
depend on the controller, so every design judged against one stage and filter --
the first at start-up, each live redesign, each law ``afm-sim`` compares -- shares
one table.  :func:`cached_table` returns it from this process's memory, else from
the disk cache, else computes and stores it, under a key made of

* the truth's and the filter's models: their quadrature grids (``Ec_i``, ``Ee_j``),
  kernel weights, ``eta``, ``P_R`` and thermal parameters; the filter's kind, field
  limits and ``P_max``;
* the command range, the loop period and the grid;
* the source of the modules that compute the table and the numpy version.

The folder is ``describing/`` beside the design cache's ``designs/``
(:func:`afm_controllers.design_cache.cache_folder`; ``AFM_STAGE_CACHE=off`` turns
both off).  Entries are ``.npz`` files read with ``allow_pickle=False``; one that
cannot be read is computed again and replaced.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import threading
import zipfile
from pathlib import Path
from typing import Any, Dict, Iterator, Optional, Tuple

import numpy as np

from afm_controllers.design.describing import (DescribingTable, Nonlinearity,
                                               describing_table, hysteresis_through_filter)

__all__ = ['table_key', 'cached_table', 'table_folder', 'forget_tables']

#: Modules whose source is part of every key: they compute the table.
_SOURCES = ('afm_controllers/design/describing.py', 'afm_controllers/filters/inverse_filter.py',
            'afm_stage_sim/hysteresis/thermal.py', 'afm_stage_sim/hysteresis/hem.py',
            'afm_stage_sim/hysteresis/_kernels.py')
_FORMAT = 1
_MEMORY: Dict[str, DescribingTable] = {}
_LOCK = threading.Lock()


def table_folder() -> Optional[Path]:
    """Return the folder of cached tables, or ``None`` when the cache is off."""
    from afm_controllers.design_cache import cache_folder
    designs = cache_folder()
    return None if designs is None else designs.parent / 'describing'


def _model_digest(digest: Any, model: Any) -> None:
    for name in ('coercive_fields', 'effective_fields', 'kernel_weights'):
        digest.update(np.ascontiguousarray(getattr(model, name), dtype=float).tobytes())
    th = model.thermal
    thermal = None if th is None else (th.beta, th.tau, th.eps)
    digest.update(repr((model.eta, model.P_R, thermal)).encode())


def table_key(truth: Any, inverse_filter: Any, command_range: Tuple[float, float],
              dt: float) -> str:
    """Return the key (hex) of the table of ``truth`` through ``inverse_filter``."""
    root = Path(__file__).resolve().parents[2]
    digest = hashlib.sha256(f'format {_FORMAT}; numpy {np.__version__};'.encode())
    for name in _SOURCES:
        digest.update((root / name).read_bytes())
    _model_digest(digest, truth)
    prototype = getattr(inverse_filter, 'filter', inverse_filter)
    if prototype is None:
        digest.update(b'no filter')
    else:
        digest.update(repr((prototype.kind, prototype.E_min, prototype.E_max,
                            prototype.P_max, getattr(prototype, 'E_offset', 0.0))).encode())
        if prototype.kind == 'model':
            _model_digest(digest, prototype.model)
    digest.update(repr((tuple(float(v) for v in command_range), float(dt))).encode())
    return digest.hexdigest()


def _load(path: Path) -> Optional[DescribingTable]:
    try:
        with np.load(path, allow_pickle=False) as data:
            return DescribingTable(data['biases'], data['amplitudes'], data['frequencies'],
                                   data['values'], (float(data['range'][0]),
                                                    float(data['range'][1])),
                                   float(data['dt']))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def _store(path: Path, table: DescribingTable) -> None:
    from afm_controllers.design_cache import write_entry
    try:
        write_entry(path, biases=table.biases, amplitudes=table.amplitudes,
                    frequencies=table.frequencies, values=table.values,
                    range=np.array(table.command_range), dt=np.array(table.dt))
    except OSError:
        pass                               # an unwritable cache costs speed only


def cached_table(truth: Any, inverse_filter: Any, command_range: Tuple[float, float],
                 dt: float, nonlinearity: Optional[Nonlinearity] = None, *,
                 workers: Optional[int] = None) -> DescribingTable:
    """Return the describing table of ``truth`` through ``inverse_filter`` (see above).

    ``nonlinearity`` is :func:`~afm_controllers.design.describing.hysteresis_through_filter`
    of the two unless given; ``workers`` the threads that compute a table not cached
    (:func:`~afm_controllers.design.describing.describing_table`).  A table computed
    here is stored for later calls and later processes.
    """
    key = table_key(truth, inverse_filter, command_range, dt)
    with _LOCK:
        if key in _MEMORY:
            return _MEMORY[key]
    folder = table_folder()
    path = None if folder is None else folder / f'{key}.npz'

    def compute() -> DescribingTable:
        return describing_table(nonlinearity or hysteresis_through_filter(truth, inverse_filter),
                                command_range=command_range, dt=dt, workers=workers)
    if path is None:
        table = compute()
    else:
        # Two nodes starting together (the x and y controllers of a scan) compute it once:
        # the second waits for the first's file.
        with _file_lock(path.with_suffix('.lock')):
            stored = _load(path) if path.exists() else None
            table = stored if stored is not None else compute()
            if stored is None:
                _store(path, table)
    with _LOCK:
        _MEMORY[key] = table
    return table


def forget_tables() -> None:
    """Forget the tables this process holds in memory (the disk cache stays)."""
    with _LOCK:
        _MEMORY.clear()


@contextlib.contextmanager
def _file_lock(path: Path) -> Iterator[None]:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    except OSError:
        yield                               # an unwritable cache: no sharing, no lock
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)
