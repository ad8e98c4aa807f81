"""A sample file's declared size checked against its bytes and a pixel limit, before reading.

A height-map file says how large it is before it holds anything: a ``.npy`` header its
shape and dtype, a ``.gsf`` header ``XRes``/``YRes``, a PNG its ``IHDR``, a ``.gwy``
container every field's ``xres``/``yres`` and the length of every array.  The readers
(``numpy``, ``gsffile``, ``gwyfile``, Pillow) believe them: a 60-byte ``.gsf`` declaring
100000 x 100000 pixels makes ``gsffile`` ask for a 40 GB buffer, a 330 KB PNG of
13000 x 13000 costs Pillow 3.3 GB, a ``.gwy`` whose lengths lie sends ``gwyfile`` past the
end of its buffer.  The functions here read only the headers (at most
:data:`HEADER_LIMIT` bytes; a ``.gwy`` is walked over a memory map, nothing copied) and
refuse, with a :class:`~afm_controllers.errors.ScanError` naming the file and what was
wrong, before anything is allocated:

* more pixels than ``max_pixels`` (``sample.max_pixels``, default :data:`MAX_PIXELS`);
* a declared size the file's bytes cannot hold, or fewer than 2 x 2 pixels;
* values that are not real numbers (strings, objects, complex, booleans).

The values' magnitude and finiteness are checked once read
(:meth:`~afm_controllers.scan.samples.GriddedSample.from_grid`).

Examples
--------
>>> import os, tempfile
>>> d = tempfile.mkdtemp()
>>> np.save(os.path.join(d, 'h.npy'), np.zeros((3, 4)))
>>> npy_layout(os.path.join(d, 'h.npy'), MAX_PIXELS)[:2]
((3, 4), dtype('float64'))
>>> npy_layout(os.path.join(d, 'h.npy'), 10)  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
afm_controllers.errors.ScanError: ...h.npy: 4 x 3 pixels (12) is more than sample.max_pixels...
>>> os.remove(os.path.join(d, 'h.npy')); os.rmdir(d)
"""

from __future__ import annotations

import mmap
import os
import struct
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np

from afm_controllers.errors import ScanError

__all__ = ['MAX_PIXELS', 'HEADER_LIMIT', 'check_pixels', 'npy_layout', 'gsf_layout',
           'png_size', 'GwyField', 'gwy_fields']

#: ``sample.max_pixels``'s default: 4096 x 4096, 128 MiB of heights as doubles.
MAX_PIXELS = 4096 * 4096

#: The most header bytes read before the size is known (a ``.gsf`` header is a few
#: hundred bytes, a ``.npy`` one at most 10,000 as numpy reads it).
HEADER_LIMIT = 65536


def check_pixels(path: str, columns: int, rows: int, max_pixels: int) -> None:
    """Refuse a map of fewer than 2 x 2 or more than ``max_pixels`` pixels."""
    if columns < 2 or rows < 2:
        raise ScanError(f'{path}: {columns} x {rows} pixels; a sample needs a height map of '
                        'at least 2 x 2 pixels')
    if columns * rows > max_pixels:
        raise ScanError(f'{path}: {columns} x {rows} pixels ({columns * rows:,}) is more than '
                        f'sample.max_pixels = {max_pixels:,}; crop or resample it in Gwyddion, '
                        'or raise sample.max_pixels (8 bytes of memory a pixel, several times)')


def _short(path: str, what: str, declared: int, have: int) -> ScanError:
    return ScanError(f'{path}: {what} declares {declared:,} bytes of data but the file holds '
                     f'{have:,}: the file is cut short or its header is damaged')


def npy_layout(path: str, max_pixels: int) -> Tuple[Tuple[int, int], np.dtype, int]:
    """Return ``(shape, dtype, data offset)`` of a ``.npy`` file, checked; never unpickle."""
    from numpy.lib import format as npy
    size = os.path.getsize(path)
    try:
        with open(path, 'rb') as fh:
            version = npy.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = npy.read_array_header_1_0(fh)
            else:
                shape, fortran, dtype = npy.read_array_header_2_0(fh)
            offset = fh.tell()
    except (ValueError, EOFError, OSError, SyntaxError, TypeError) as err:
        what = 'empty' if size == 0 else f'not a .npy array ({str(err)[:200]})'
        raise ScanError(f'{path}: {what}; a .npy sample is a 2-D array of heights in m, as '
                        'numpy.save writes it') from err
    if dtype.hasobject or dtype.fields is not None or dtype.kind not in 'fiu':
        kind = {'c': 'complex numbers', 'U': 'strings', 'S': 'bytes', 'O': 'Python objects',
                'b': 'booleans', 'V': 'records'}.get(dtype.kind, f'dtype {dtype}')
        raise ScanError(f'{path}: the array holds {kind}; a .npy sample holds real heights in '
                        'm (float or integer dtype); objects are never unpickled')
    if len(shape) != 2:
        raise ScanError(f'{path}: an array of shape {shape}; a sample is a 2-D height map '
                        '(rows, columns)')
    rows, columns = (int(n) for n in shape)
    check_pixels(path, columns, rows, max_pixels)
    need = rows * columns * dtype.itemsize
    if offset + need > size:
        raise _short(path, f'the header ({rows} x {columns} {dtype})', need, size - offset)
    return (rows, columns), dtype, offset


@dataclass(frozen=True)
class GsfLayout:
    """A ``.gsf`` header: ``XRes``, ``YRes`` and the offset of the float32 data."""

    columns: int
    rows: int
    offset: int


def gsf_layout(path: str, max_pixels: int) -> GsfLayout:
    """Return a ``.gsf`` file's declared size, checked against its bytes and the limit."""
    size = os.path.getsize(path)
    with open(path, 'rb') as fh:
        head = fh.read(HEADER_LIMIT)
    if not head.startswith(b'Gwyddion Simple Field 1.0\n'):
        raise ScanError(f'{path}: not a readable Gwyddion Simple Field (it does not start '
                        'with "Gwyddion Simple Field 1.0")')
    end = head.find(b'\0')
    if end < 0:
        raise ScanError(f'{path}: no end of the .gsf header (a NUL byte) in its first '
                        f'{HEADER_LIMIT:,} bytes')
    fields: Dict[str, str] = {}
    for line in head[:end].decode('utf-8', 'replace').splitlines()[1:]:
        key, _, value = line.partition('=')
        fields[key.strip()] = value.strip()
    try:
        columns, rows = int(fields['XRes']), int(fields['YRes'])
    except (KeyError, ValueError) as err:
        raise ScanError(f'{path}: the .gsf header needs whole numbers XRes and YRes, got '
                        f'XRes = {fields.get("XRes", "(none)")[:40]!r}, YRes = '
                        f'{fields.get("YRes", "(none)")[:40]!r}') from err
    check_pixels(path, columns, rows, max_pixels)
    offset = end + (4 - end % 4)          # 1-4 NUL bytes pad the header to a multiple of 4
    need = 4 * columns * rows
    if offset + need != size:
        raise _short(path, f'the header ({columns} x {rows} float32)', need, size - offset) \
            if offset + need > size else \
            ScanError(f'{path}: {size - offset - need:,} bytes after the {columns} x {rows} '
                      'data the header declares; the header does not match the data')
    return GsfLayout(columns, rows, offset)


def png_size(path: str, max_pixels: int) -> Tuple[int, int]:
    """Return a PNG's ``(width, height)`` from its ``IHDR``, checked against the limit."""
    with open(path, 'rb') as fh:
        head = fh.read(33)
    if len(head) < 24 or head[:8] != b'\x89PNG\r\n\x1a\n' or head[12:16] != b'IHDR':
        raise ScanError(f'{path}: not a PNG (no PNG signature and IHDR header)')
    width, height = struct.unpack('>II', head[16:24])
    check_pixels(path, width, height, max_pixels)
    return width, height


@dataclass(frozen=True)
class GwyField:
    """One ``/N/data`` field of a ``.gwy`` file as the walk found it."""

    key: str
    title: str
    start: int       # the serialized GwyDataField's bytes within the file
    end: int
    columns: int
    rows: int


class _Walk:
    """A bounds-checked cursor over a GWYP serialization (Gwyddion's file format)."""

    def __init__(self, path: str, buf: 'mmap.mmap') -> None:
        self.path, self.buf = path, buf

    def fail(self, what: str) -> ScanError:
        return ScanError(f'{self.path}: not a readable Gwyddion .gwy file ({what})')

    def name(self, pos: int, end: int) -> Tuple[str, int]:
        stop = self.buf.find(b'\0', pos, min(end, pos + 4096))
        if stop < 0:
            raise self.fail(f'an unterminated name at byte {pos:,}')
        return self.buf[pos:stop].decode('utf-8', 'replace'), stop + 1

    def u32(self, pos: int, end: int) -> int:
        if pos + 4 > end:
            raise self.fail(f'cut short at byte {pos:,}')
        return struct.unpack_from('<I', self.buf, pos)[0]

    def obj(self, pos: int, end: int) -> Tuple[str, int, int]:
        """Return ``(type name, first component, end)`` of the object at ``pos``."""
        kind, pos = self.name(pos, end)
        size = self.u32(pos, end)
        if pos + 4 + size > end:
            raise self.fail(f'a {kind[:40]} declares {size:,} bytes at byte {pos:,}, past the '
                            'end of what holds it')
        return kind, pos + 4, pos + 4 + size

    def component(self, pos: int, end: int) -> Tuple[str, str, int, int]:
        """Return ``(name, typecode, start of the value, end of the component)``."""
        name, pos = self.name(pos, end)
        if pos >= end:
            raise self.fail(f'cut short at byte {pos:,}')
        code = chr(self.buf[pos])
        pos += 1
        fixed = {'b': 1, 'c': 1, 'i': 4, 'q': 8, 'd': 8}
        if code in fixed:
            stop = pos + fixed[code]
        elif code == 's':
            stop = self.buf.find(b'\0', pos, end) + 1
            if stop <= 0:
                raise self.fail(f'an unterminated string {name[:40]!r}')
        elif code == 'o':
            stop = self.obj(pos, end)[2]
        elif code in 'CIQD':
            count = self.u32(pos, end)
            stop = pos + 4 + count * {'C': 1, 'I': 4, 'Q': 8, 'D': 8}[code]
        elif code in 'SO':
            count, stop = self.u32(pos, end), pos + 4
            for _ in range(count):
                if code == 'S':
                    stop = self.buf.find(b'\0', stop, end) + 1
                    if stop <= 0:
                        raise self.fail(f'an unterminated string in {name[:40]!r}')
                else:
                    stop = self.obj(stop, end)[2]
        else:
            raise self.fail(f'unknown component type {code!r} of {name[:40]!r}')
        if stop > end:
            raise self.fail(f'{name[:40]!r} declares more bytes than the file holds')
        return name, code, pos, stop


def _field_shape(walk: _Walk, key: str, start: int, end: int) -> Tuple[int, int]:
    kind, pos, stop = walk.obj(start, end)
    if kind != 'GwyDataField':
        raise walk.fail(f'{key} is a {kind[:40]}, not a GwyDataField')
    ints: Dict[str, int] = {}
    count: Optional[int] = None
    while pos < stop:
        name, code, value, pos = walk.component(pos, stop)
        if name in ('xres', 'yres') and code == 'i':
            ints[name] = struct.unpack_from('<i', walk.buf, value)[0]
        elif name == 'data' and code == 'D':
            count = walk.u32(value, stop)
    if 'xres' not in ints or 'yres' not in ints or count is None:
        raise walk.fail(f'{key} lacks its xres, yres or data')
    columns, rows = ints['xres'], ints['yres']
    if columns < 1 or rows < 1:
        raise walk.fail(f'{key} declares {columns} x {rows} pixels')
    if count != columns * rows:
        raise walk.fail(f'{key} declares {columns} x {rows} pixels but holds {count:,} values')
    return columns, rows


def gwy_fields(path: str) -> Dict[str, GwyField]:
    """Return every ``/N/data`` field of a ``.gwy`` file, each checked; nothing is copied.

    Every length in the file is checked against the bytes that hold it, each data field's
    ``xres * yres`` against its values; the reader checks the one it reads against
    ``max_pixels`` (:func:`check_pixels`).
    """
    size = os.path.getsize(path)
    if size < 4 + 14:
        raise ScanError(f'{path}: not a readable Gwyddion .gwy file ({size} bytes)')
    with open(path, 'rb') as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        walk = _Walk(path, buf)
        if buf[:4] != b'GWYP':
            raise walk.fail('no GWYP signature')
        kind, pos, stop = walk.obj(4, size)
        if kind != 'GwyContainer':
            raise walk.fail(f'its top object is a {kind[:40]}, not a GwyContainer')
        found: Dict[str, Tuple[int, int]] = {}
        titles: Dict[str, str] = {}
        while pos < stop:
            name, code, value, pos = walk.component(pos, stop)
            parts = name.split('/')
            if code == 'o' and len(parts) == 3 and parts[2] == 'data':
                found[name] = (value, pos)
            elif code == 's' and name.endswith('/data/title'):
                titles[name[:-len('/title')]] = buf[value:pos - 1].decode('utf-8', 'replace')
        out = {}
        for key, (start, end) in found.items():
            columns, rows = _field_shape(walk, key, start, end)
            out[key] = GwyField(key, titles.get(key, key), start, end, columns, rows)
    if not out:
        raise ScanError(f'{path}: not a readable Gwyddion .gwy file: it holds no data field')
    return out
