"""Image files in Gwyddion's conventions: ``.gwy`` written and read, ``.gsf``, ``.npy``, PNG.

Gwyddion (the analysis tool of our users) expects, and :func:`write_gwy` writes:

* one ``GwyDataField`` per channel at ``/N/data``, its title at ``/N/data/title``;
* ``xreal``/``yreal`` the field's physical size and ``xoff``/``yoff`` its top-left
  corner, all in metres with ``si_unit_xy = "m"``; ``si_unit_z`` the values' base SI
  unit (``m`` for heights and position errors), never a prefixed one;
* row 0 at the top, ``y`` growing downward; the scan's first line is row 0;
* a channel's mask (1 where set) at ``/N/mask``, a field of the channel's shape and
  size with no z unit, drawn in :data:`MASK_COLOUR` (``/N/mask/red`` ... ``alpha``);
* how each channel is shown: its false-colour map at ``/N/base/palette`` (heights
  ``Gwyddion.net``; signed errors ``Blue-Yellow``, grey at the middle, on a fixed range
  symmetric about zero, ``/N/base/range-type`` 1 with ``/N/base/min``/``max``, so that
  zero error is grey and the sign is the colour); ``/N/data/realsquare`` when the pixels
  are not square, so that Gwyddion draws the field at its physical aspect ratio rather
  than one screen pixel per data pixel;
* the acquisition parameters as strings in the ``/N/meta`` container (Gwyddion's
  "Metadata" browser), and channel 0 visible on opening.

Reading uses the maintained ``gwyfile`` (``.gwy``) and ``gsffile`` (``.gsf``) packages; a
``.npy`` array (m) or a 16-bit grey PNG (``0..65535`` over ``height_range`` m) needs its
pixel size given.  A sample file's declared size is checked against its bytes and
``sample.max_pixels`` before any of those readers allocates
(:mod:`afm_controllers.scan.sample_limits`).  Every failure is a
:class:`~afm_controllers.errors.ScanError` naming the file and what was wrong.
"""

from __future__ import annotations

import math
import os
import struct
import warnings
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

import numpy as np

from afm_controllers.errors import ScanError
from afm_controllers.scan.sample_limits import (MAX_PIXELS, check_pixels, gsf_layout,
                                                gwy_fields, npy_layout, png_size)
from afm_controllers.scan.samples import GriddedSample

__all__ = ['Channel', 'MASK_COLOUR', 'HEIGHT_PALETTE', 'SIGNED_PALETTE', 'write_gwy',
           'read_gwy', 'write_gsf', 'read_sample', 'SAMPLE_FILE_TYPES']

#: The largest height (m) a sample file may hold: a tube scanner's z range is micrometres,
#: so a larger value is a map in other units (nm, pm) or a broken file.
MAX_HEIGHT = 1e-3

#: The largest side (m) of a sample from a file, as ``sample.width`` allows.
MAX_EXTENT = 1e-2

#: The mask's colour (red, green, blue, alpha): Gwyddion's default red is lost on the
#: browns and oranges of the height palette; a light blue is not in it.
MASK_COLOUR = (0.0, 0.6, 1.0, 0.65)

#: The false-colour map of heights, and of signed errors (grey at its middle).
HEIGHT_PALETTE = 'Gwyddion.net'
SIGNED_PALETTE = 'Blue-Yellow'

#: ``/N/base/range-type`` for a fixed colour range (``GWY_LAYER_BASIS_RANGE_FIXED``).
_RANGE_FIXED = 1

#: File types a sample can be read from.
SAMPLE_FILE_TYPES = ('.gwy', '.gsf', '.npy', '.png')


@dataclass(frozen=True)
class Channel:
    """One image channel: title, values ``(rows, columns)``, their SI unit and a mask.

    ``mask`` (optional, the values' shape): 1 where a pixel is marked (the z loop marks
    where the tip lost contact), 0 elsewhere.  ``signed``: the values are an error about
    zero, shown on :data:`SIGNED_PALETTE` over a range symmetric about zero (heights on
    :data:`HEIGHT_PALETTE`, over their full range).
    """

    title: str
    values: np.ndarray
    unit: str = 'm'
    mask: Optional[np.ndarray] = None
    signed: bool = False


def _display(container, n: int, channel: Channel, values: np.ndarray) -> None:
    """Set how Gwyddion shows channel ``n``: palette, and a signed channel's range."""
    container[f'/{n}/base/palette'] = SIGNED_PALETTE if channel.signed else HEIGHT_PALETTE
    if not channel.signed:
        return
    finite = values[np.isfinite(values)]
    peak = float(np.max(np.abs(finite))) if finite.size else 0.0
    if peak > 0.0:
        container[f'/{n}/base/range-type'] = _RANGE_FIXED
        container[f'/{n}/base/min'] = -peak
        container[f'/{n}/base/max'] = peak


def write_gwy(path: str, channels: Sequence[Channel], *, xreal: float, yreal: float,
              xoff: float = 0.0, yoff: float = 0.0,
              meta: Optional[Dict[str, str]] = None) -> None:
    """Write ``channels`` (all one shape) as a Gwyddion ``.gwy`` file; refuse to overwrite.

    ``xreal``/``yreal`` (m) are the fields' size, ``xoff``/``yoff`` (m) the position of
    their top-left corner (on the sample, for a scan).
    """
    from gwyfile.objects import GwyContainer, GwyDataField
    if os.path.exists(path):
        raise ScanError(f'{path} exists; refusing to overwrite it')
    if not channels:
        raise ScanError('a .gwy file needs at least one channel')
    shape = channels[0].values.shape
    container = GwyContainer()
    square = len(shape) == 2 and min(shape) > 0 and math.isclose(
        xreal / shape[1], yreal / shape[0], rel_tol=1e-9)
    for n, channel in enumerate(channels):
        values = np.ascontiguousarray(channel.values, dtype=np.float64)
        if values.shape != shape or values.ndim != 2:
            raise ScanError(f'channel {channel.title!r} has shape {values.shape}, not {shape}')
        container[f'/{n}/data'] = GwyDataField(values, xreal=float(xreal), yreal=float(yreal),
                                               xoff=float(xoff), yoff=float(yoff),
                                               si_unit_xy='m', si_unit_z=channel.unit)
        container[f'/{n}/data/title'] = channel.title
        if not square:
            container[f'/{n}/data/realsquare'] = True
        _display(container, n, channel, values)
        if channel.mask is not None:
            mask = np.ascontiguousarray(channel.mask, dtype=np.float64)
            if mask.shape != shape:
                raise ScanError(f'the mask of {channel.title!r} has shape {mask.shape}, '
                                f'not {shape}')
            container[f'/{n}/mask'] = GwyDataField(mask, xreal=float(xreal),
                                                   yreal=float(yreal), xoff=float(xoff),
                                                   yoff=float(yoff), si_unit_xy='m',
                                                   si_unit_z='')
            for part, level in zip(('red', 'green', 'blue', 'alpha'), MASK_COLOUR):
                container[f'/{n}/mask/{part}'] = level
        if meta:
            container[f'/{n}/meta'] = GwyContainer({k: str(v) for k, v in meta.items()})
    container['/0/data/visible'] = True
    container.filename = os.path.abspath(path)
    tmp = f'{path}.part'
    container.tofile(tmp)
    os.replace(tmp, path)


def _load(path: str):
    import gwyfile
    gwy_fields(path)          # every declared length checked before gwyfile believes it
    try:
        container = gwyfile.load(path)
    except (OSError, ValueError, KeyError, IndexError, UnicodeDecodeError) as err:
        raise ScanError(f'{path}: not a readable Gwyddion .gwy file ({err})') from err
    fields = {k: container[k] for k in container if k.endswith('/data') and k.count('/') == 2}
    if not fields:
        raise ScanError(f'{path}: not a readable Gwyddion .gwy file: it holds no data field')
    order = sorted(fields, key=lambda k: (not k.split('/')[1].isdigit(), k.split('/')[1].zfill(9)))
    return container, {k: fields[k] for k in order}


def read_gwy(path: str) -> List[Channel]:
    """Return every data field of a ``.gwy`` file as channels (title, values, unit, mask)."""
    container, fields = _load(path)
    out = []
    for key, field in fields.items():
        mask = container.get(key.replace('/data', '/mask'))
        out.append(Channel(str(container.get(f'{key}/title', key)), np.array(field.data),
                           field.si_unit_z.unitstr if field.si_unit_z is not None else '',
                           np.array(mask.data) if mask is not None else None))
    return out


def _check_units(path: str, xy: str, z: str) -> None:
    if xy != 'm' or z != 'm':
        raise ScanError(f'{path}: lateral unit {xy!r} and height unit {z!r}; a sample needs '
                        'heights over a plane in metres (units "m" and "m")')


def write_gsf(path: str, values: np.ndarray, *, xreal: float, yreal: float,
              title: str = '', unit: str = 'm') -> None:
    """Write one channel as a Gwyddion Simple Field ``.gsf`` (float32); refuse to overwrite."""
    import gsffile
    if os.path.exists(path):
        raise ScanError(f'{path} exists; refusing to overwrite it')
    gsffile.write_gsf(path, np.asarray(values, dtype=np.float32),
                      {'XReal': float(xreal), 'YReal': float(yreal), 'XYUnits': 'm',
                       'ZUnits': unit, 'Title': title})


def _gwy_sample(path: str, channel: str, max_pixels: int) -> GriddedSample:
    from gwyfile.objects import GwyObject
    fields = gwy_fields(path)
    titles = {f.title: k for k, f in fields.items()}
    key = f'/{channel}/data' if channel.isdigit() else titles.get(channel)
    if key not in fields:
        raise ScanError(f'{path}: no channel {channel!r}; it has '
                        + ', '.join(f'{k.split("/")[1]} ({f.title!r})'
                                    for k, f in fields.items()))
    field = fields[key]
    check_pixels(path, field.columns, field.rows, max_pixels)
    with open(path, 'rb') as fh:
        fh.seek(field.start)
        raw = fh.read(field.end - field.start)
    try:
        data = GwyObject.frombuffer(raw)       # every length in it checked by gwy_fields
        values = np.array(data.data, dtype=float)
        xreal, yreal = float(data.xreal), float(data.yreal)
    except (ValueError, KeyError, TypeError, struct.error, UnicodeDecodeError) as err:
        raise ScanError(f'{path}: not a readable Gwyddion .gwy file ({err})') from err
    _check_units(path, data.si_unit_xy.unitstr if data.si_unit_xy is not None else '',
                 data.si_unit_z.unitstr if data.si_unit_z is not None else '')
    return GriddedSample.from_grid(values, xreal / values.shape[1], yreal / values.shape[0],
                                   name=os.path.basename(path))


def read_sample(path: str, *, pixel: float = 0.0, height_range: float = 0.0,
                channel: str = '0', max_pixels: int = MAX_PIXELS) -> GriddedSample:
    """Read a sample's height map from a file.

    ``.gwy`` (``channel``: its index or title) and ``.gsf`` carry their size; ``.npy``
    (heights in m) needs ``pixel`` (m), a 16-bit PNG ``pixel`` and ``height_range``
    (the height of level 65535, m).  The declared size is checked against the file's
    bytes and ``max_pixels`` before anything is allocated
    (:mod:`afm_controllers.scan.sample_limits`); values that are not real, finite
    heights within :data:`MAX_HEIGHT` (a side within :data:`MAX_EXTENT`) are refused.
    """
    ext = os.path.splitext(path)[1].lower()
    if ext not in SAMPLE_FILE_TYPES:
        raise ScanError(f'{path}: unknown sample file type {ext!r}; accepted: '
                        + ', '.join(SAMPLE_FILE_TYPES))
    if not os.path.isfile(path):
        raise ScanError(f'sample file {path} does not exist' if not os.path.exists(path)
                        else f'sample file {path} is not a regular file')
    name = os.path.basename(path)
    try:
        sample = _read_sample(path, ext, name, pixel, height_range, channel, max_pixels)
    except MemoryError as err:
        raise ScanError(f'{path}: not enough memory to read it ({max_pixels:,} pixels '
                        'allowed); lower sample.max_pixels or free memory') from err
    except OSError as err:
        raise ScanError(f'cannot read sample file {path}: {err.strerror or err}') from err
    peak = float(np.max(np.abs(sample.values)))
    if peak > MAX_HEIGHT:
        raise ScanError(f'{path}: heights up to {peak:.4g} m; a sample\'s heights lie within '
                        f'+-{MAX_HEIGHT:g} m (are they in metres?)')
    if max(sample.width, sample.length) > MAX_EXTENT:
        raise ScanError(f'{path}: {sample.width:.4g} x {sample.length:.4g} m; a sample is at '
                        f'most {MAX_EXTENT:g} m a side (is its size in metres?)')
    return sample


def _read_sample(path: str, ext: str, name: str, pixel: float, height_range: float,
                 channel: str, max_pixels: int) -> GriddedSample:
    if ext == '.gwy':
        return _gwy_sample(path, channel, max_pixels)
    if ext == '.gsf':
        import gsffile
        gsf_layout(path, max_pixels)
        try:
            values, meta = gsffile.read_gsf(path)
        except (ValueError, KeyError, UnicodeDecodeError) as err:
            raise ScanError(f'{path}: not a readable Gwyddion Simple Field ({err})') from err
        _check_units(path, str(meta.get('XYUnits', '')), str(meta.get('ZUnits', '')))
        values = np.array(values, dtype=float)
        rows, cols = values.shape
        xreal, yreal = meta.get('XReal'), meta.get('YReal')
        if xreal is None or yreal is None:
            raise ScanError(f'{path}: the .gsf header has no XReal/YReal: its physical size '
                            'is unknown')
        return GriddedSample.from_grid(values, float(xreal) / cols, float(yreal) / rows,
                                       name=name)
    if not (pixel > 0):
        raise ScanError(f'{path}: a {ext} height map has no physical size; give its pixel '
                        'size (sample.pixel, m)')
    if ext == '.npy':
        shape, dtype, offset = npy_layout(path, max_pixels)
        try:
            values = np.fromfile(path, dtype=dtype, count=shape[0] * shape[1], offset=offset)
        except ValueError as err:
            raise ScanError(f'{path}: not a readable .npy array ({err})') from err
        return GriddedSample.from_grid(values.reshape(shape), pixel, pixel, name=name)
    from PIL import Image, UnidentifiedImageError
    if not (height_range > 0):
        raise ScanError(f'{path}: a PNG holds grey levels; give the height of level 65535 '
                        '(sample.height_range, m)')
    png_size(path, max_pixels)
    try:
        with warnings.catch_warnings():
            # The size is checked: Pillow's own bomb warning would only repeat it.
            warnings.simplefilter('ignore', Image.DecompressionBombWarning)
            with Image.open(path) as image:
                mode = image.mode
                if mode not in ('I;16', 'I;16B', 'I'):
                    raise ScanError(f'{path}: a {mode!r} PNG; a sample PNG must be 16-bit '
                                    'greyscale')
                values = np.array(image, dtype=float)
    except (OSError, UnidentifiedImageError, Image.DecompressionBombError, ValueError) as err:
        raise ScanError(f'{path}: not a readable PNG ({err})') from err
    return GriddedSample.from_grid(values * (height_range / 65535.0), pixel, pixel, name=name)
