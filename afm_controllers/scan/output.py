"""A scan's output folder: ``scan.gwy``, PNGs of the images, ``metrics.json``, ``report.md``.

Every file is new: :func:`prepare_folder` refuses a folder that holds any of them
unless ``force`` is given, so nothing recorded is overwritten by accident.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Dict, List, Mapping, Sequence, Tuple

import numpy as np

from afm_controllers.errors import ScanError
from afm_controllers.scan.gwyddion import write_gwy
from afm_controllers.scan.imaging import ScanImages

__all__ = ['OUTPUT_FILES', 'prepare_folder', 'write_outputs', 'plot_images', 'metric_rows']

OUTPUT_FILES = ('scan.gwy', 'trace.png', 'retrace.png', 'x_error.png', 'y_error.png',
                'z_loop.png', 'metrics.json', 'report.md')


def prepare_folder(path: str, *, force: bool) -> None:
    """Create ``path``; refuse one holding a scan's files unless ``force`` (then remove them)."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise ScanError(f'--output {path} is a file; give a folder')
    present = [f for f in OUTPUT_FILES if os.path.exists(os.path.join(path, f))]
    if present and not force:
        raise ScanError(f'{path} already holds {", ".join(present)}; refusing to overwrite '
                        '(use --force or another --output)')
    try:
        os.makedirs(path, exist_ok=True)
        for name in present:
            os.remove(os.path.join(path, name))
    except OSError as err:
        raise ScanError(f'cannot write to {path}: {err.strerror}') from err
    if not os.access(path, os.W_OK):
        raise ScanError(f'cannot write to {path}: permission denied')


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_images(path: str, panels: Sequence[Tuple[str, np.ndarray]],
                size: Tuple[float, float], *, unit: str = 'nm') -> None:
    """Write the panels side by side, in Gwyddion's orientation (row 0 at the top).

    A title ending ``, fraction`` or ``, rad`` is drawn as it is, the others in ``unit``.
    """
    plt = _pyplot()
    scale = {'nm': 1e9, 'um': 1e6}[unit]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8), dpi=90,
                             squeeze=False)
    extent = (0.0, size[0] * 1e6, size[1] * 1e6, 0.0)
    for ax, (title, values) in zip(axes[0], panels):
        own = title.rsplit(', ', 1)[-1] if title.endswith((', fraction', ', rad')) else None
        im = ax.imshow(values * (1.0 if own else scale), extent=extent,
                       cmap='afmhot' if 'eight' in title else 'coolwarm',
                       interpolation='nearest', aspect='equal')
        ax.set_title(title, fontsize=9)
        ax.set_xlabel('x (um)')
        ax.set_ylabel('y (um)')
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04,
                     label={'fraction': '', 'rad': 'rad'}.get(own or '', unit))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _fmt(key: str, value: float) -> str:
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        return '-'
    if key.endswith('_m'):
        return f'{value * 1e9:.1f} nm'
    if key.endswith('_pct'):
        return f'{value:.2f} %'
    if key.endswith('_px'):
        return f'{value:.2f} px'
    return f'{value:g}'


def metric_rows(metrics: Mapping[str, float]) -> List[Tuple[str, str]]:
    """Return ``(name, formatted value)`` rows of the image metrics."""
    return [(k, _fmt(k, v)) for k, v in metrics.items()]


def write_outputs(path: str, images: ScanImages, metrics: Dict[str, Any], *,
                  meta: Dict[str, str], reports: Mapping[str, str], title: str,
                  warnings: Sequence[str] = ()) -> None:
    """Write every file of :data:`OUTPUT_FILES` into ``path`` (prepared already).

    ``warnings`` (what makes the image other than a whole, untouched run) head
    ``report.md`` and are ``metrics.json``'s ``warnings`` list.
    """
    r = images.raster
    xreal, yreal = images.size
    xoff, yoff = images.origin
    write_gwy(os.path.join(path, 'scan.gwy'), images.channels(), xreal=xreal, yreal=yreal,
              xoff=xoff, yoff=yoff, meta=meta)
    panels = {'trace.png': [('Height (trace)', images.height_trace),
                            ('Height (sample, undistorted)', images.truth)],
              'retrace.png': [('Height (retrace)', images.height_retrace),
                              ('Height (trace)', images.height_trace)],
              'x_error.png': [('X error (trace)', images.x_error_trace),
                              ('X error (retrace)', images.x_error_retrace)],
              'y_error.png': [('Y error (trace)', images.y_error_trace),
                              ('Y error (retrace)', images.y_error_retrace)]}
    if images.tapping:
        assert images.amplitude_trace is not None and images.phase_trace is not None
        assert images.free_trace is not None and images.pinned_trace is not None
        panels['z_loop.png'] = [('Amplitude error (trace)', images.amplitude_trace),
                                ('Phase (trace), rad', images.phase_trace),
                                ('Free or pinned (trace), fraction',
                                 images.free_trace + images.pinned_trace)]
    elif images.z_loop:
        assert images.height_sensor_trace is not None and images.deflection_trace is not None
        assert images.free_trace is not None
        panels['z_loop.png'] = [('Height, z sensor (trace)', images.height_sensor_trace),
                                ('Deflection error (trace)', images.deflection_trace),
                                ('Contact lost (trace), fraction', images.free_trace)]
    for name, items in panels.items():
        plot_images(os.path.join(path, name), items, (xreal, yreal))
    with open(os.path.join(path, 'metrics.json'), 'x', encoding='utf-8') as fh:
        record = {k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                  for k, v in metrics.items()}
        record['warnings'] = list(warnings)
        json.dump(record, fh, indent=2, sort_keys=True)
        fh.write('\n')
    lines = [f'# {title}', '',
             f'{images.lines_done} of {r.lines} lines x {r.pixels} pixels, '
             f'{r.size_x * 1e6:g} x {r.size_y * 1e6:g} um at {r.line_rate:g} lines/s '
             f'({r.y_motion} y, overscan {r.overscan:g}); channel 0 of `scan.gwy` is the trace '
             'height.', '']
    if warnings:
        lines += ['**Warnings** (this image is not that of a whole, untouched run):', '']
        lines += [f'- WARNING: {w}' for w in warnings] + ['']
    lines += [f'- {k}: {v}' for k, v in meta.items()]
    lines += ['', '| metric | value |', '|---|---|']
    lines += [f'| {k} | {v} |' for k, v in metric_rows(metrics) if not k.startswith('meta.')]
    lines += ['', '![trace](trace.png)', '', '![retrace](retrace.png)', '',
              '![x error](x_error.png)', '', '![y error](y_error.png)', '']
    if images.z_loop:
        lines += ['![z loop](z_loop.png)', '']
    lines += ['## Designs', '']
    for axis, report in reports.items():
        lines += [f'{axis}:', '', '```', report, '```', '']
    with open(os.path.join(path, 'report.md'), 'x', encoding='utf-8') as fh:
        fh.write('\n'.join(lines))
