"""Sample files in and out: CSV or Parquet columns, row-named errors, no partial output.

Every tool that reads or writes sample records (``afm-hem``, ``afm-identify``,
``afm-sim --output``, ``afm-table41``, references and waveforms from files)
goes through :func:`read_columns` and :func:`write_columns`.  The format
follows the extension: ``.parquet`` is Apache Parquet, anything else a CSV
with a header row.  Both are read and written by pyarrow's vectorized C++
readers and writers, so a million-sample record costs well under a second,
not the seconds a per-value Python loop takes (``afm-hem bench`` measures
it).  Doubles are written in their shortest round-trip form, so a value read
back is the value written, bit for bit.

A CSV that pyarrow refuses (a cell that is not a number, a short row) is read
again by the standard library's ``csv`` module only to name the offending line
and column: the error path, never the normal one.
"""

from __future__ import annotations

import csv
import os
import tempfile
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

from afm_stage_sim.errors import InputDataError
from afm_stage_sim.io.output import check_output_file

__all__ = ['read_columns', 'write_columns', 'write_text', 'is_parquet']


def is_parquet(path: str) -> bool:
    """Return whether ``path`` names a Parquet file (by its extension)."""
    return str(path).lower().endswith('.parquet')


def read_columns(path: str, required: Sequence[str],
                 optional: Sequence[str] = ()) -> Dict[str, np.ndarray]:
    """Read a CSV (header row) or Parquet file; return the ``required`` columns as floats.

    ``optional`` columns are returned too when the file has them.  Raises
    :class:`InputDataError` for a missing file or column, an empty table, and
    any cell that is not a finite number (naming its line).
    """
    header = _parquet_header(path) if is_parquet(path) else _csv_header(path, required)
    twice = sorted({c for c in header if header.count(c) > 1})
    if twice:
        raise InputDataError(f'{path}: column(s) {",".join(twice)} appear more than once in '
                             f'the header ({",".join(header)}); name each column once')
    missing = [c for c in required if c not in header]
    if missing:
        raise InputDataError(f'{path}: missing column(s) {",".join(missing)}; the header has '
                             f'{",".join(header) or "nothing"}, expected {",".join(required)}')
    wanted = list(required) + [c for c in optional if c in header and c not in required]
    table = _read_parquet(path, wanted) if is_parquet(path) else _read_csv(path, wanted)
    out = {}
    for col in wanted:
        values = np.asarray(table[col], dtype=float)
        if values.size == 0:
            raise InputDataError(f'{path}: no data rows after the header')
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise InputDataError(f'{path}: line {int(bad[0]) + 2}, column {col} is '
                                 f'{values[bad[0]]}; expected a finite number')
        out[col] = values
    return out


def _csv_header(path: str, required: Sequence[str]) -> List[str]:
    try:
        with open(path, newline='', encoding='utf-8') as fh:
            first = fh.readline()
    except OSError as err:
        raise InputDataError(f'cannot read {path}: {err.strerror}') from err
    except UnicodeDecodeError as err:
        raise InputDataError(f'{path} is not a text CSV file: {err}') from err
    if not first.strip():
        raise InputDataError(f'{path} is empty; expected a header row with columns '
                             f'{",".join(required)}')
    return [h.strip() for h in next(csv.reader([first]))]


def _parquet_header(path: str) -> List[str]:
    import pyarrow.parquet as pq
    try:
        return list(pq.read_schema(path).names)
    except OSError as err:
        raise InputDataError(f'cannot read {path}: {err}') from err
    except Exception as err:  # noqa: B902 -- pyarrow's ArrowInvalid for a damaged file
        raise InputDataError(f'{path} is not a Parquet file: {err}') from err


def _read_parquet(path: str, wanted: List[str]) -> Dict[str, np.ndarray]:
    import pyarrow.parquet as pq
    try:
        table = pq.read_table(path, columns=wanted)
        return {c: table.column(c).to_numpy().astype(float) for c in wanted}
    except (ValueError, TypeError) as err:
        raise InputDataError(f'{path}: a column of {",".join(wanted)} is not numeric: '
                             f'{err}') from err
    except Exception as err:  # noqa: B902 -- pyarrow's ArrowInvalid for a damaged file
        raise InputDataError(f'{path} is not a readable Parquet file: {err}') from err


def _read_csv(path: str, wanted: List[str]) -> Dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.csv as pacsv
    try:
        table = pacsv.read_csv(
            path, read_options=pacsv.ReadOptions(use_threads=True),
            parse_options=pacsv.ParseOptions(ignore_empty_lines=True),
            convert_options=pacsv.ConvertOptions(
                include_columns=wanted, column_types={c: pa.float64() for c in wanted},
                strings_can_be_null=False, quoted_strings_can_be_null=False))
    except pa.ArrowInvalid:
        _name_the_bad_cell(path, wanted)
        raise                               # not reached: the slow reader names the cell
    except pa.ArrowKeyError as err:          # duplicate or absent column names
        raise InputDataError(f'{path}: {err}') from err
    return {c: table.column(c).to_numpy() for c in wanted}


def _name_the_bad_cell(path: str, wanted: List[str]) -> None:
    """Raise :class:`InputDataError` naming the first cell pyarrow could not read."""
    with open(path, newline='', encoding='utf-8') as fh:
        rows = csv.reader(fh)
        header = [h.strip() for h in next(rows)]
        idx = [header.index(c) for c in wanted]
        for line, row in enumerate(rows, start=2):
            if not row:
                continue
            for col, i in zip(wanted, idx):
                try:
                    float(row[i])
                except (IndexError, ValueError):
                    cell = row[i] if i < len(row) else '<missing>'
                    raise InputDataError(f'{path}: line {line}, column {col}: {cell!r} is not '
                                         'a number') from None
    raise InputDataError(f'{path}: not a CSV table of numbers with columns '
                         f'{",".join(wanted)}')


def write_columns(path: str, columns: Mapping[str, np.ndarray], *, overwrite: bool = False,
                  formats: Optional[Mapping[str, str]] = None) -> None:
    """Write columns to ``path`` atomically (temp file + rename): all or nothing.

    CSV or Parquet by the extension.  Doubles are written in their shortest
    round-trip form unless ``formats`` gives a column a ``format`` spec
    (``'d'`` for an integer column is written as integers; any other spec is
    applied per value, for small files).  Refuses to replace an existing file
    unless ``overwrite``.
    """
    check_output_file(path, overwrite=overwrite)
    names = list(columns)
    formats = dict(formats or {})
    directory = os.path.dirname(os.path.abspath(path))
    suffix = '.parquet.tmp' if is_parquet(path) else '.csv.tmp'
    fd, tmp = tempfile.mkstemp(prefix='.afm-', suffix=suffix, dir=directory)
    os.close(fd)
    try:
        if is_parquet(path):
            _write_parquet(tmp, names, columns, formats)
        elif any(spec != 'd' for spec in formats.values()):
            _write_csv_formatted(tmp, names, columns, formats)
        else:
            _write_csv(tmp, names, columns, formats)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)                # mkstemp's 0600 is not what a user expects
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def _table(names: List[str], columns: Mapping[str, np.ndarray], formats: Mapping[str, str]):
    import pyarrow as pa
    arrays = []
    for n in names:
        values = np.asarray(columns[n])
        arrays.append(pa.array(values.astype(np.int64) if formats.get(n) == 'd'
                               else values.astype(float)))
    return pa.table(arrays, names=names)


def _write_csv(tmp: str, names: List[str], columns: Mapping[str, np.ndarray],
               formats: Mapping[str, str]) -> None:
    import pyarrow.csv as pacsv
    pacsv.write_csv(_table(names, columns, formats), tmp,
                    write_options=pacsv.WriteOptions(quoting_style='none', quoting_header='none'))


def _write_parquet(tmp: str, names: List[str], columns: Mapping[str, np.ndarray],
                   formats: Mapping[str, str]) -> None:
    import pyarrow.parquet as pq
    pq.write_table(_table(names, columns, formats), tmp)


def _write_csv_formatted(tmp: str, names: List[str], columns: Mapping[str, np.ndarray],
                         formats: Mapping[str, str]) -> None:
    with open(tmp, 'w', newline='', encoding='utf-8') as fh:
        writer = csv.writer(fh)
        writer.writerow(names)
        cols = [np.asarray(columns[n]) for n in names]
        for row in zip(*cols):
            writer.writerow([format(v, formats.get(n, '.17g')) for n, v in zip(names, row)])


def write_text(path: str, text: str) -> None:
    """Write a text file (a report) atomically: a reader never sees half of it."""
    check_output_file(path, overwrite=True)
    tmp = path + '.tmp'
    with open(tmp, 'w', encoding='utf-8') as fh:
        fh.write(text)
    os.replace(tmp, path)
