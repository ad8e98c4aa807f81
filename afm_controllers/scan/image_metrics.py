"""Image metrics, measured on the image as a user measures it in Gwyddion.

On a grating, features are its edges: along each row (x) and each column (y), the
crossings of the mid level (halfway between the 5th and 95th percentile heights),
located to a fraction of a pixel by linear interpolation between the two pixels
around the crossing.  Positions are in scan coordinates (m, pixel centres at
``(i + 1/2) dx``).  Only rows that cross the mid level as often as the undistorted
image's row does are measured (``rows_skipped`` counts the others: rows along a
feature's edge, whose heights hover around the mid level).

* **pitch** (``pitch_x_m``): the slope of a uniform straight grid ``p = a + n P`` fitted
  by least squares to the rising edges of every row (the edge index ``n`` from the
  FFT's pitch); **pitch error** (%) against the sample's pitch; **pitch spread**
  (%): the standard deviation of the local pitches (neighbouring rising edges of a
  row) over their mean, across the field;
* **pitch (FFT)**: ``1 / f`` at the peak of the rows' mean power spectrum (zero-padded
  16 x, parabolic peak);
* **non-linearity** (m): the largest deviation of the edges from that fitted grid;
* **feature position error** (m): each edge against the nearest edge of the sample's
  undistorted image (the sample rendered at the pixel centres), RMS and max;
* **trace-retrace offset** (m): the median shift of the retrace's edges against the
  trace's (signed: retrace minus trace); without edges, the peak of the rows'
  cross-correlation;
* **height RMS error** (m): the RMS of the trace image minus the undistorted image.

The y figures use the columns the same way; a direction without edges (a line grating
in y, a rough sample) gives NaN for its edge figures.
"""

from __future__ import annotations

import math
from typing import Dict, List, Optional, Tuple

import numpy as np

__all__ = ['edges', 'mid_level', 'fft_pitch', 'grid_fit', 'trace_retrace_offset',
           'image_metrics']

NAN = float('nan')


def mid_level(image: np.ndarray) -> float:
    """Return the edge threshold: halfway between the 5th and 95th percentile heights."""
    low, high = np.nanpercentile(image, [5.0, 95.0])
    return float(0.5 * (low + high))


def edges(profile: np.ndarray, pixel: float, level: float,
          rising: bool = True) -> np.ndarray:
    """Return the positions (m) where ``profile`` crosses ``level`` upward (or downward)."""
    p = np.asarray(profile, dtype=float) - level
    a, b = p[:-1], p[1:]
    hit = (a < 0) & (b >= 0) if rising else (a >= 0) & (b < 0)
    i = np.nonzero(hit)[0]
    frac = a[i] / (a[i] - b[i])
    return (i + 0.5 + frac) * pixel


def fft_pitch(image: np.ndarray, pixel: float) -> float:
    """Return the dominant period (m) along the rows of ``image``; NaN without one."""
    rows = image - np.nanmean(image, axis=1, keepdims=True)
    rows = np.nan_to_num(rows)
    n = rows.shape[1]
    pad = 16 * n
    window = np.hanning(n)
    power = np.mean(np.abs(np.fft.rfft(rows * window, n=pad, axis=1)) ** 2, axis=0)
    # Below two cycles over the field the peak is the window's, not the sample's.
    lowest = int(math.ceil(2 * pad / n))
    if power.size <= lowest + 2 or not np.any(power[lowest:] > 0):
        return NAN
    j = lowest + int(np.argmax(power[lowest:-1]))
    a, b, c = np.log(power[j - 1:j + 2] + 1e-300)
    shift = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else 0.0
    return float(pad * pixel / (j + shift))


def _row_edges(image: np.ndarray, pixel: float, level: float) -> List[np.ndarray]:
    return [edges(row, pixel, level) for row in image]


def grid_fit(row_edges: List[np.ndarray], pitch_guess: float
             ) -> Optional[Tuple[float, float, np.ndarray, np.ndarray]]:
    """Fit ``p = a + n P`` to every row's edges; return ``(a, P, residuals, local pitches)``.

    ``n`` counts edges from the first row's first edge by the guessed pitch, so a row
    that misses an edge keeps the others' numbering.  ``None`` with fewer than three
    edges in all.
    """
    found = [e for e in row_edges if e.size]
    if not found or not math.isfinite(pitch_guess) or pitch_guess <= 0:
        return None
    origin = float(np.median([e[0] for e in found]))
    ns, ps, local = [], [], []
    for e in found:
        ns.append(np.round((e - origin) / pitch_guess))
        ps.append(e)
        if e.size > 1:
            gaps = np.diff(e) / np.maximum(np.diff(ns[-1]), 1.0)
            local.append(gaps)
    n, p = np.concatenate(ns), np.concatenate(ps)
    if p.size < 3 or np.ptp(n) == 0:
        return None
    design = np.column_stack([np.ones_like(n), n])
    (a, pitch), *_ = np.linalg.lstsq(design, p, rcond=None)
    residuals = p - (a + n * pitch)
    return float(a), float(pitch), residuals, (np.concatenate(local) if local
                                               else np.empty(0))


def _nearest_differences(found: List[np.ndarray], truth: List[np.ndarray]) -> np.ndarray:
    out = []
    for e, t in zip(found, truth):
        if e.size and t.size:
            j = np.clip(np.searchsorted(t, e), 1, t.size - 1) if t.size > 1 else np.zeros(
                e.size, dtype=int)
            nearest = np.where(np.abs(e - t[j - 1]) < np.abs(e - t[j]), t[j - 1], t[j]) \
                if t.size > 1 else t[0] * np.ones_like(e)
            out.append(e - nearest)
    return np.concatenate(out) if out else np.empty(0)


def trace_retrace_offset(trace: np.ndarray, retrace: np.ndarray, pixel: float) -> float:
    """Return the median shift (m) of the retrace against the trace, retrace minus trace."""
    level = mid_level(trace)
    shifts = []
    for a, b in zip(trace, retrace):
        for rising in (True, False):
            ea, eb = edges(a, pixel, level, rising), edges(b, pixel, level, rising)
            if ea.size and eb.size:
                shifts.append(_nearest_differences([eb], [ea]))
    if shifts and np.concatenate(shifts).size:
        return float(np.median(np.concatenate(shifts)))
    # No edges: the peak of the mean cross-correlation, to a fraction of a pixel.
    a = np.nan_to_num(trace - np.nanmean(trace, axis=1, keepdims=True))
    b = np.nan_to_num(retrace - np.nanmean(retrace, axis=1, keepdims=True))
    n = a.shape[1]
    corr = np.mean(np.fft.irfft(np.conj(np.fft.rfft(a, 2 * n)) * np.fft.rfft(b, 2 * n),
                                axis=1), axis=0)
    lags = np.concatenate([np.arange(0, n), np.arange(-n, 0)])
    window = np.abs(lags) <= n // 4
    j = int(np.argmax(np.where(window, corr, -np.inf)))
    y0, y1, y2 = corr[j - 1], corr[j], corr[(j + 1) % corr.size]
    denom = y0 - 2 * y1 + y2
    shift = 0.5 * (y0 - y2) / denom if denom != 0 else 0.0
    return float((lags[j] + shift) * pixel)


def _direction(image: np.ndarray, truth: np.ndarray, pixel: float,
               sample_pitch: Optional[float]) -> Dict[str, float]:
    level = mid_level(truth)
    found, true_edges = _row_edges(image, pixel, level), _row_edges(truth, pixel, level)
    # A row along a feature's edge (a pillar's side parallel to the row) reads heights
    # around the mid level and crosses it at random: only rows that show as many
    # edges as the undistorted image are measured, as a user picks clean profiles.
    clean = [i for i, (e, t) in enumerate(zip(found, true_edges)) if e.size == t.size]
    skipped = sum(1 for e, t in zip(found, true_edges) if (e.size or t.size)) - \
        sum(1 for i in clean if found[i].size)
    found = [found[i] for i in clean]
    true_edges = [true_edges[i] for i in clean]
    fft = fft_pitch(image, pixel)
    guess = sample_pitch if sample_pitch else fft
    fit = grid_fit(found, guess) if any(e.size for e in true_edges) else None
    out = {'pitch_fft_m': fft, 'pitch_m': NAN, 'pitch_error_pct': NAN,
           'pitch_spread_pct': NAN, 'nonlinearity_m': NAN, 'feature_error_rms_m': NAN,
           'feature_error_max_m': NAN, 'edges': 0.0, 'rows_skipped': float(skipped)}
    if fit is None:
        return out
    _, pitch, residuals, local = fit
    diffs = _nearest_differences(found, true_edges)
    out.update(pitch_m=pitch, nonlinearity_m=float(np.max(np.abs(residuals))),
               edges=float(residuals.size))
    if sample_pitch:
        out['pitch_error_pct'] = 100.0 * (pitch - sample_pitch) / sample_pitch
    if local.size > 1:
        out['pitch_spread_pct'] = float(100.0 * np.std(local) / np.mean(local))
    if diffs.size:
        out['feature_error_rms_m'] = float(np.sqrt(np.mean(diffs ** 2)))
        out['feature_error_max_m'] = float(np.max(np.abs(diffs)))
    return out


def image_metrics(trace: np.ndarray, retrace: np.ndarray, truth: np.ndarray,
                  pixel: Tuple[float, float], *,
                  sample_pitch: Optional[float] = None,
                  y_features: bool = True) -> Dict[str, float]:
    """Return the metrics of the module docstring (SI units; ``_pct`` in percent).

    ``pixel = (dx, dy)``; ``sample_pitch`` the grating's pitch when known (else the
    undistorted image's FFT pitch); ``y_features=False`` skips the y direction.

    Examples
    --------
    >>> x = (np.arange(200) + 0.5) * 0.1e-6
    >>> truth = np.tile(np.where(np.mod(x / 2e-6, 1) < 0.5, 1e-7, 0.0), (20, 1))
    >>> stretched = np.tile(np.where(np.mod(x / 2.02e-6, 1) < 0.5, 1e-7, 0.0), (20, 1))
    >>> m = image_metrics(stretched, stretched, truth, (0.1e-6, 0.1e-6), sample_pitch=2e-6)
    >>> round(m['x_pitch_error_pct']), m['trace_retrace_offset_m']
    (1, 0.0)
    """
    out: Dict[str, float] = {}
    truth_pitch_x = sample_pitch or fft_pitch(truth, pixel[0])
    for key, value in _direction(trace, truth, pixel[0], truth_pitch_x).items():
        out[f'x_{key}'] = value
    if y_features:
        truth_pitch_y = sample_pitch or fft_pitch(truth.T, pixel[1])
        for key, value in _direction(trace.T, truth.T, pixel[1], truth_pitch_y).items():
            out[f'y_{key}'] = value
    out['trace_retrace_offset_m'] = trace_retrace_offset(trace, retrace, pixel[0])
    out['height_rms_error_m'] = float(np.sqrt(np.nanmean((trace - truth) ** 2)))
    out['height_rms_error_retrace_m'] = float(np.sqrt(np.nanmean((retrace - truth) ** 2)))
    return out
