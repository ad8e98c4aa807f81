"""A cache of finished controller designs on disk, so a controller node starts without designing.

A controller node's first design imports python-control (1.5 s, with the
matplotlib and scipy.signal it loads), synthesizes (a SLICOT child process) and
computes the sampled margins (a 20001-point frequency response): 2-3 s of every
start for a result fixed by its inputs.  :func:`cached_controller` stores that
result -- the discretized controller's matrices, its margins and its report --
under a key made of

* every controller parameter the design reads (after ``plant.source: stage``
  has put the stage's plant in ``plant.*``) and the stage's mode;
* the source of every module that computes a design or its margins (a changed
  algorithm is a new key) and the versions of python-control, slycot, numpy
  and scipy;

and a later start with the same key rebuilds the same controller from it,
without python-control.  The report says the design came from the cache.

The folder is ``$AFM_STAGE_CACHE`` or ``$XDG_CACHE_HOME/afm_stage`` (default
``~/.cache/afm_stage``), ``designs/`` in it; ``AFM_STAGE_CACHE=off`` turns the
cache off.  Entries are ``.npz`` files read with ``allow_pickle=False``; one
that cannot be read is designed again and replaced.  A folder that cannot be
written only costs the next start its speed.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Dict, Mapping, Optional, Tuple

import numpy as np

__all__ = ['cache_folder', 'design_key', 'cached_controller', 'write_entry']

#: Modules whose source is part of every key: they compute a design or its margins.
_SOURCES = ('design/robust.py', 'design/weights.py', 'design/_synth.py', 'design/margins.py',
            'schema.py', 'design/statespace.py', 'design/pi.py', 'design_cache.py')
_VERSIONS = ('control', 'slycot', 'numpy', 'scipy')
_FORMAT = 1


def cache_folder() -> Optional[Path]:
    """Return the folder of cached designs, or ``None`` when ``AFM_STAGE_CACHE=off``."""
    root = os.environ.get('AFM_STAGE_CACHE', '')
    if root.lower() == 'off':
        return None
    if not root:
        base = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
        root = str(Path(base) / 'afm_stage')
    return Path(root) / 'designs'


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return 'absent'


def design_key(values: Mapping[str, Any], stage_mode: str) -> str:
    """Return the key (hex) of the design of ``values`` for a stage in ``stage_mode``.

    ``values`` are the parameters the design depends on, and only those (the
    caller leaves out what does not change a design, ``schema.NOT_DESIGN``).
    """
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for name in _SOURCES:
        digest.update((here / name).read_bytes())
    for package in _VERSIONS:
        digest.update(f'{package}={_version(package)};'.encode())
    inputs = {name: (list(value) if isinstance(value, (list, tuple)) or
                     hasattr(value, 'tolist') else value)
              for name, value in sorted(values.items())}
    digest.update(json.dumps([_FORMAT, stage_mode, inputs], sort_keys=True,
                             default=repr).encode())
    return digest.hexdigest()


def _store(path: Path, controller: Any, report: str) -> None:
    margins = getattr(controller, 'margins', None)
    fields: Dict[str, Any] = dict(report=report, performance=float(
        getattr(controller, 'performance', float('nan'))))
    if margins is not None:
        fields['margins'] = dict(gain_interval=list(margins.gain_interval),
                                 phase_margin=margins.phase_margin,
                                 disk_margin=margins.disk_margin,
                                 unstable_controller_poles=list(
                                     margins.unstable_controller_poles),
                                 delay_steps=margins.delay_steps)
    arrays: Dict[str, np.ndarray] = {}
    if hasattr(controller, 'A'):
        fields['state_space'] = dict(dt=controller.dt, u_min=controller.u_min,
                                     u_max=controller.u_max)
        arrays = dict(A=controller.A, B=controller.B, C=controller.C, D=controller.D)
    write_entry(path, fields=np.array(json.dumps(fields)), **arrays)


def write_entry(path: Path, **arrays: np.ndarray) -> None:
    """Write a cache entry (``.npz`` of ``arrays``) whole, then rename it into place.

    A reader beside never sees half an entry; the folder is made if need be.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix='.tmp', delete=False) as fh:
        try:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        except BaseException:
            os.unlink(fh.name)
            raise
    os.replace(fh.name, path)


def _load(path: Path, pi_controller: Callable[[], Any]) -> Tuple[Any, str]:
    from afm_controllers.design.margins import LoopMargins
    from afm_controllers.design.statespace import StateSpaceController
    with np.load(path, allow_pickle=False) as data:
        fields = json.loads(str(data['fields']))
        if 'state_space' in fields:
            ss = fields['state_space']
            controller = StateSpaceController(data['A'], data['B'], data['C'], data['D'],
                                              ss['dt'], u_min=ss['u_min'], u_max=ss['u_max'])
            controller.performance = fields['performance']
        else:
            controller = pi_controller()
    margins = fields.get('margins')
    controller.margins = None if margins is None else LoopMargins(
        tuple(margins['gain_interval']), margins['phase_margin'], margins['disk_margin'],
        tuple(margins['unstable_controller_poles']), margins['delay_steps'])
    return controller, fields['report']


def cached_controller(values: Mapping[str, Any], stage_mode: str,
                      design: Callable[[], Tuple[Any, str]],
                      pi_controller: Callable[[], Any]) -> Tuple[Any, str]:
    """Return ``(controller, report)`` from the cache, or from ``design()`` (then stored).

    ``pi_controller()`` makes the PI-family controller of ``values`` (cheap: only
    its margins and report are cached).
    """
    folder = cache_folder()
    if folder is None:
        return design()
    path = folder / f'{design_key(values, stage_mode)}.npz'
    try:
        controller, report = _load(path, pi_controller)
        return controller, f'{report}; design from the cache ({path.name[:12]}), made ' \
            'earlier from these parameters'
    except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile):
        pass                    # none yet, or unreadable: design it (again)
    controller, report = design()
    try:
        _store(path, controller, report)
    except OSError:
        pass                    # a read-only cache costs the next start its speed only
    return controller, report
