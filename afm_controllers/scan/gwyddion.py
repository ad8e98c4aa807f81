"""Image files in Gwyddion's conventions: ``.gwy`` written and read, ``.gsf``, ``.npy``, PNG.

Gwyddion (the analysis tool of our users) expects, and :func:`write_gwy` writes:

* one ``GwyDataField`` per channel at ``/N/data``, its title at ``/N/data/title``;
* ``xreal``/``yreal`` the field's physical size and ``xoff``/``yoff`` its top-left
  corner, all in metres with ``si_unit_xy = "m"``; ``si_unit_z`` the values' base SI
  unit (``m`` for heights and position errors), never a prefixed one;
* row 0 at the top, ``y`` growing downward; the scan's first line is row 0;
* a channel's mask (Gwyddion's red overlay, 1 where set) at ``/N/mask``, a field of
  the channel's shape and size with no z unit;
* the acquisition parameters as strings in the ``/N/meta`` container (Gwyddion's
  "Metadata" browser), and channel 0 visible on opening.

Reading uses the maintained ``gwyfile`` (``.gwy``) and ``gsffile`` (``.gsf``) packages; a
``.npy`` array (m) or a 16-bit grey PNG (``0..65535`` over ``height_range`` m) needs its
pixel size given.  Every failure is a :class:`~afm_controllers.errors.ScanError` naming the
file and what was wrong.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

import numpy as np

from afm_controllers.errors import ScanError
from afm_controllers.scan.samples import GriddedSample

__all__ = ['Channel', 'write_gwy', 'read_gwy', 'write_gsf', 'read_sample', 'SAMPLE_FILE_TYPES']

#: File types a sample can be read from.
SAMPLE_FILE_TYPES = ('.gwy', '.gsf', '.npy', '.png')


@dataclass(frozen=True)
class Channel:
    """One image channel: title, values ``(rows, columns)``, their SI unit and a mask.

    ``mask`` (optional, the values' shape): 1 where a pixel is marked (the z loop marks
    where the tip lost contact), 0 elsewhere.
    """

    title: str
    values: np.ndarray
    unit: str = 'm'
    mask: Optional[np.ndarray] = None


def write_gwy(path: str, channels: Sequence[Channel], *, xreal: float, yreal: float,
              xoff: float = 0.0, yoff: float = 0.0,
              meta: Optional[Dict[str, str]] = None) -> None:
    """Write ``channels`` (all one shape) as a Gwyddion ``.gwy`` file; refuse to overwrite."""
    from gwyfile.objects import GwyContainer, GwyDataField
    if os.path.exists(path):
        raise ScanError(f'{path} exists; refusing to overwrite it')
    if not channels:
        raise ScanError('a .gwy file needs at least one channel')
    shape = channels[0].values.shape
    container = GwyContainer()
    for n, channel in enumerate(channels):
        values = np.ascontiguousarray(channel.values, dtype=np.float64)
        if values.shape != shape or values.ndim != 2:
            raise ScanError(f'channel {channel.title!r} has shape {values.shape}, not {shape}')
        container[f'/{n}/data'] = GwyDataField(values, xreal=float(xreal), yreal=float(yreal),
                                               xoff=float(xoff), yoff=float(yoff),
                                               si_unit_xy='m', si_unit_z=channel.unit)
        container[f'/{n}/data/title'] = channel.title
        if channel.mask is not None:
            mask = np.ascontiguousarray(channel.mask, dtype=np.float64)
            if mask.shape != shape:
                raise ScanError(f'the mask of {channel.title!r} has shape {mask.shape}, '
                                f'not {shape}')
            container[f'/{n}/mask'] = GwyDataField(mask, xreal=float(xreal),
                                                   yreal=float(yreal), xoff=float(xoff),
                                                   yoff=float(yoff), si_unit_xy='m',
                                                   si_unit_z='')
        container[f'/{n}/base/palette'] = 'Gwyddion.net'
        if meta:
            container[f'/{n}/meta'] = GwyContainer({k: str(v) for k, v in meta.items()})
    container['/0/data/visible'] = True
    container.filename = os.path.abspath(path)
    tmp = f'{path}.part'
    container.tofile(tmp)
    os.replace(tmp, path)


def _load(path: str):
    import gwyfile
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


def _field_of(path: str, channel: str):
    container, fields = _load(path)
    titles = {str(container.get(f'{k}/title', '')): k for k in fields}
    key = f'/{channel}/data' if channel.isdigit() else titles.get(channel)
    if key not in fields:
        raise ScanError(f'{path}: no channel {channel!r}; it has '
                        + ', '.join(f'{k.split("/")[1]} ({container.get(k + "/title", "")!r})'
                                    for k in fields))
    return fields[key]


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


def read_sample(path: str, *, pixel: float = 0.0, height_range: float = 0.0,
                channel: str = '0') -> GriddedSample:
    """Read a sample's height map from a file.

    ``.gwy`` (``channel``: its index or title) and ``.gsf`` carry their size; ``.npy``
    (heights in m) needs ``pixel`` (m), a 16-bit PNG ``pixel`` and ``height_range``
    (the height of level 65535, m).
    """
    ext = os.path.splitext(path)[1].lower()
    if ext not in SAMPLE_FILE_TYPES:
        raise ScanError(f'{path}: unknown sample file type {ext!r}; accepted: '
                        + ', '.join(SAMPLE_FILE_TYPES))
    if not os.path.isfile(path):
        raise ScanError(f'sample file {path} does not exist')
    name = os.path.basename(path)
    if ext == '.gwy':
        data = _field_of(path, channel)
        _check_units(path, data.si_unit_xy.unitstr if data.si_unit_xy is not None else '',
                     data.si_unit_z.unitstr if data.si_unit_z is not None else '')
        values = np.array(data.data, dtype=float)
        return GriddedSample.from_grid(values, data.xreal / values.shape[1],
                                       data.yreal / values.shape[0], name=name)
    if ext == '.gsf':
        import gsffile
        try:
            values, meta = gsffile.read_gsf(path)
        except (OSError, ValueError, KeyError, UnicodeDecodeError) as err:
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
        try:
            values = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise ScanError(f'{path}: not a readable .npy array ({err})') from err
        return GriddedSample.from_grid(values, pixel, pixel, name=name)
    from PIL import Image, UnidentifiedImageError
    if not (height_range > 0):
        raise ScanError(f'{path}: a PNG holds grey levels; give the height of level 65535 '
                        '(sample.height_range, m)')
    try:
        with Image.open(path) as image:
            mode = image.mode
            values = np.array(image, dtype=float)
    except (OSError, UnidentifiedImageError) as err:
        raise ScanError(f'{path}: not a readable PNG ({err})') from err
    if mode not in ('I;16', 'I;16B', 'I'):
        raise ScanError(f'{path}: a {mode!r} PNG; a sample PNG must be 16-bit greyscale')
    return GriddedSample.from_grid(values * (height_range / 65535.0), pixel, pixel, name=name)
