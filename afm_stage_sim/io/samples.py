"""CSV columns in and out, with row-named errors and no partial output."""

from __future__ import annotations

import csv
import os
import tempfile
from typing import Dict, Mapping, Optional, Sequence

import numpy as np

from afm_stage_sim.errors import InputDataError

__all__ = ['read_columns', 'write_columns', 'write_text']


def read_columns(path: str, required: Sequence[str],
                 optional: Sequence[str] = ()) -> Dict[str, np.ndarray]:
    """Read a CSV with a header row; return the ``required`` columns as float arrays.

    ``optional`` columns are returned too when the header has them.  Raises
    :class:`InputDataError` for a missing file or column, an empty table, and
    any cell that is not a finite number (naming its line).
    """
    try:
        with open(path, newline='', encoding='utf-8') as fh:
            rows = list(csv.reader(fh))
    except OSError as err:
        raise InputDataError(f'cannot read {path}: {err.strerror}') from err
    except (UnicodeDecodeError, csv.Error) as err:
        raise InputDataError(f'{path} is not a text CSV file: {err}') from err
    if not rows:
        raise InputDataError(f'{path} is empty; expected a header row with columns '
                             f'{",".join(required)}')
    header = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in header]
    if missing:
        raise InputDataError(f'{path}: missing column(s) {",".join(missing)}; the header has '
                             f'{",".join(header) or "nothing"}, expected {",".join(required)}')
    if len(rows) < 2:
        raise InputDataError(f'{path}: no data rows after the header')
    wanted = list(required) + [c for c in optional if c in header and c not in required]
    idx = [header.index(c) for c in wanted]
    out = {c: np.empty(len(rows) - 1) for c in wanted}
    for line, row in enumerate(rows[1:], start=2):
        for col, i in zip(wanted, idx):
            try:
                value = float(row[i])
            except (IndexError, ValueError):
                cell = row[i] if i < len(row) else '<missing>'
                raise InputDataError(f'{path}: line {line}, column {col}: {cell!r} is not a '
                                     'number') from None
            if not np.isfinite(value):
                raise InputDataError(f'{path}: line {line}, column {col} is {value}; expected '
                                     'a finite number')
            out[col][line - 2] = value
    return out


def write_columns(path: str, columns: Mapping[str, np.ndarray], *, overwrite: bool = False,
                  formats: Optional[Mapping[str, str]] = None) -> None:
    """Write columns to ``path`` atomically (temp file + rename): all or nothing.

    Refuses to replace an existing file unless ``overwrite``.
    """
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(f'{path} exists; refusing to overwrite it (use --force)')
    names = list(columns)
    formats = formats or {}
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix='.afm-', suffix='.csv.tmp', dir=directory)
    try:
        with os.fdopen(fd, 'w', newline='', encoding='utf-8') as fh:
            writer = csv.writer(fh)
            writer.writerow(names)
            cols = [np.asarray(columns[n]) for n in names]
            for row in zip(*cols):
                writer.writerow([format(v, formats.get(n, '.17g')) for n, v in zip(names, row)])
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)                # mkstemp's 0600 is not what a user expects
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def write_text(path: str, text: str) -> None:
    """Write a text file (a report) atomically: a reader never sees half of it."""
    tmp = path + '.tmp'
    with open(tmp, 'w', encoding='utf-8') as fh:
        fh.write(text)
    os.replace(tmp, path)
