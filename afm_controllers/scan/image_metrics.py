"""Image metrics, measured on the image as a user measures it, registered on the truth.

On a sample with features (plateaus: :func:`has_plateaus`), features are its edges:
along each row (x) and each column (y), the crossings of the mid level (halfway between
the undistorted image's 5th and 95th percentile heights), rising and falling, located to
a fraction of a pixel by linear interpolation between the two pixels around the crossing.
Positions are in scan coordinates (m, pixel centres at ``(i + 1/2) dx``).

**Registration.**  The simulator knows where the tip really was: the position-error
image ``e = believed - true`` (the ``X error`` channel for rows, ``Y error`` for
columns).  An image edge at ``b`` was read with the tip at ``t = b - e(b)`` (``e``
interpolated between pixel centres), so it images the undistorted image's edge of the
same direction nearest to ``t``, not the one nearest to ``b``: errors of several pitches
pair each edge with its own feature.  An edge whose ``t`` lies farther than 0.3 of the
local spacing of those edges from every one, or that shares its feature with another
edge of the same line (a tip ringing back over it), is not registered.  Only lines
whose features the sample shows alike where the tip really was across them are measured
(``seen``: the undistorted image at the tip's true perpendicular position; without it,
the lines the undistorted image shows alike within ``|e_y| + 1`` rows): a row by a
pillar's side that the slow axis moved onto the pillar is skipped (``rows_skipped``),
and only features the line's true positions reach count.  The figures of a direction
are measured only when at least 3 features registered and at least 80% of the features
in view did, with at most 20% of its image edges left over; otherwise they are NaN and
``features_reason`` says why (so it does for a sample without plateaus, such as a rough
surface).

* **feature position error** (m): each registered edge minus its feature's position,
  RMS, 95th percentile of the magnitude (``_p95_m``: the figure a few edges along a
  feature's side do not set) and maximum (``_max_m``, with the row or column it came
  from);
* **pitch** (``pitch_m``): the slope of a uniform straight grid ``p = a + n P`` fitted
  by least squares to the registered rising edges, ``n`` their feature's index on the
  sample's grid; **pitch error** (%) against the sample's pitch; **pitch spread** (%):
  the standard deviation of the local pitches (neighbouring rising edges of a line)
  over their mean;
* **pitch (FFT)**: ``1 / f`` at the peak of the lines' mean power spectrum (zero-padded
  16 x, parabolic peak), measured on the image alone;
* **non-linearity** (m): the largest deviation of the edges from that fitted grid, and
  its 95th percentile;
* **trace-retrace offset** (m): the median, over the features both registered, of the
  retrace's edge minus the trace's (signed); on a sample without plateaus, the peak of
  the rows' mean cross-correlation searched within 4 pixels of the offset the error
  images predict (NaN, with a reason, when it sits at that window's edge);
* **height RMS error** (m): the RMS of the trace image minus the undistorted image
  (``_rows_aligned_m``: after the alignment below, what a height drift leaves).

Every figure is measured levelled (``levelled`` says how): the sample's tilt (the
undistorted image's plane, :func:`truth_plane`) off every image, then, with ``seen``,
each line of the trace and retrace moved by its median difference to the heights the tip
really passed over (a height drift during the frame; Gwyddion's "align rows").

Without the error images (``errors=None``) the tip is taken to be where it was believed
to be: edges pair with their nearest feature, right only for errors under 0.3 spacing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Tuple

import numpy as np

__all__ = ['edges', 'mid_level', 'fft_pitch', 'has_plateaus', 'register', 'Registration',
           'truth_plane', 'align_rows', 'image_metrics']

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


#: Registered within this fraction of the local spacing of same-direction features.
TOLERANCE = 0.3
#: A direction is measured when this fraction of its features in view registered.
MIN_REGISTERED = 0.8
#: Fewest registered features a direction's figures are measured on.
MIN_FEATURES = 3
#: A sample has plateaus when this fraction of its undistorted pixels lie at its levels.
PLATEAU_FRACTION = 0.6


def truth_plane(truth: np.ndarray) -> np.ndarray:
    """Return the plane ``a + b i + c j`` (m) the undistorted image is tilted by.

    Fitted with the plateaus' step as a term of its own (``+ h [upper]``, the upper
    pixels re-chosen from the residual three times): a least-squares plane through a grating
    would tilt toward wherever more of its pillars happen to lie in the field; this one
    is the sample's tilt alone, and zero for an untilted grating.
    """
    rows, cols = truth.shape
    j, i = np.mgrid[0:rows, 0:cols]
    good = np.isfinite(truth)
    base = [np.ones(good.sum()), i[good].astype(float), j[good].astype(float)]
    values = truth[good]
    coef, *_ = np.linalg.lstsq(np.column_stack(base), values, rcond=None)
    for _ in range(3):
        residual = values - np.column_stack(base) @ coef[:3]
        low, high = np.percentile(residual, [5.0, 95.0])
        upper = (residual > 0.5 * (low + high)).astype(float)
        columns = base + ([upper] if 0 < upper.sum() < upper.size else [])
        coef, *_ = np.linalg.lstsq(np.column_stack(columns), values, rcond=None)
    a, b, c = coef[:3]
    return a + b * i + c * j


def align_rows(image: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """Return ``image`` with each row moved by its median difference to ``expected``'s.

    Gwyddion's "align rows", against the heights the tip really passed over
    (``expected``: the undistorted image at the tip's true positions): a height drift
    during the frame moves a whole line, and what is left is the z loop's own error.
    """
    with np.errstate(invalid='ignore'):
        return image - np.nanmedian(image - expected, axis=1, keepdims=True)


def has_plateaus(truth: np.ndarray) -> bool:
    """Return whether the undistorted image has plateaus: features with edges.

    True when at least :data:`PLATEAU_FRACTION` of its pixels lie within 10% of the
    height range of its lower or upper level (5th, 95th percentiles): a grating or a
    step does (but the pixels on its edges), a Gaussian rough surface (14%) does not.
    """
    low, high = np.nanpercentile(truth, [5.0, 95.0])
    span = high - low
    if not span > 0:
        return False
    near = (np.abs(truth - low) <= 0.1 * span) | (np.abs(truth - high) <= 0.1 * span)
    return bool(np.mean(near) >= PLATEAU_FRACTION)


def _centres(n: int, pixel: float) -> np.ndarray:
    return (np.arange(n) + 0.5) * pixel


@dataclass
class Registration:
    """The registered edges of one image along one direction (see the module docstring).

    Each registered edge: its line, direction (rising), image position ``b`` and its
    feature's position ``s`` (m) and index ``n`` in the line's features of that
    direction; ``features`` counts the features in view, ``left_over`` the image edges
    that registered to none.
    """

    line: List[int] = field(default_factory=list)
    rising: List[bool] = field(default_factory=list)
    b: List[float] = field(default_factory=list)
    s: List[float] = field(default_factory=list)
    n: List[int] = field(default_factory=list)
    features: int = 0
    left_over: int = 0
    lines_skipped: int = 0

    def error(self) -> np.ndarray:
        """Return each registered edge's position error ``b - s`` (m)."""
        return np.asarray(self.b, dtype=float) - np.asarray(self.s, dtype=float)

    def keyed(self) -> Dict[Tuple[int, bool, int], float]:
        """Return ``{(line, rising, feature index): b}``."""
        return {(ln, up, n): b for ln, up, n, b in zip(self.line, self.rising, self.n, self.b)}


def _register_line(found: np.ndarray, features: np.ndarray, error: np.ndarray,
                   pixel: float, reach: Tuple[float, float]) -> Tuple[List[int], int, int]:
    """Return ``(feature index of each found edge or -1, features in view, left over)``."""
    if features.size == 0:
        return [-1] * found.size, 0, int(found.size)
    centres = _centres(error.size, pixel)
    true = found - np.interp(found, centres, error)
    j = np.clip(np.searchsorted(features, true), 0, features.size - 1)
    left = np.clip(j - 1, 0, features.size - 1)
    j = np.where(np.abs(true - features[left]) < np.abs(true - features[j]), left, j)
    if features.size > 1:
        gaps = np.diff(features)
        spacing = np.minimum(np.concatenate([[np.inf], gaps])[j],
                             np.concatenate([gaps, [np.inf]])[j])
    else:
        spacing = np.full(j.shape, centres[-1] + 0.5 * pixel)
    ok = np.abs(true - features[j]) <= TOLERANCE * spacing
    index = np.where(ok, j, -1)
    # Two edges on one feature: the tip crossed it twice; neither says where it is.
    taken, counts = np.unique(index[index >= 0], return_counts=True)
    index[np.isin(index, taken[counts > 1])] = -1
    # Read with the tip off the undistorted image's field, or within a feature spacing
    # of its border: its feature may lie outside it, where the image does not show it.
    length = error.size * pixel
    margin = np.minimum(spacing, length)
    beyond = (true < margin) | (true > length - margin)
    in_view = int(np.count_nonzero((features >= reach[0]) & (features <= reach[1])))
    return index.tolist(), max(in_view, int(np.count_nonzero(index >= 0))), \
        int(np.count_nonzero((index < 0) & ~beyond))


def _measured_lines(truth: np.ndarray, level: float, across: Optional[np.ndarray],
                    across_pixel: float, seen: Optional[np.ndarray] = None) -> List[bool]:
    """Return which lines to measure: the truth alike where the tip really was.

    With ``seen`` (the undistorted image at the tip's true perpendicular position), the
    lines whose features it shows as the undistorted image does; without, the lines
    the undistorted image shows alike over the perpendicular error.
    """
    above = truth > level
    lines = truth.shape[0]
    if seen is not None:
        return [bool(np.array_equal(a, b)) for a, b in zip(above, seen > level)]
    out = []
    for i in range(lines):
        worst = float(np.nanmax(np.abs(across[i]))) if across is not None else 0.0
        off = int(math.ceil(worst / across_pixel))
        # Read off the field, where the undistorted image does not say what is there.
        if i - off < 0 or i + off > lines - 1:
            out.append(False)
            continue
        lo, hi = max(0, i - off - 1), min(lines, i + off + 2)
        out.append(bool(np.all(above[lo:hi] == above[i])))
    return out


def register(image: np.ndarray, truth: np.ndarray, pixel: float, *,
             error: Optional[np.ndarray] = None, across: Optional[np.ndarray] = None,
             across_pixel: float = 1.0, seen: Optional[np.ndarray] = None) -> Registration:
    """Register ``image``'s edges along its rows on ``truth``'s (see the module docstring).

    ``error`` is the position-error image along the rows (believed minus true, m; zeros
    when ``None``), ``across`` the perpendicular one (m, pixels ``across_pixel``);
    ``seen`` the undistorted image at the tip's true perpendicular position, when known
    (:meth:`~afm_controllers.scan.imaging.ImageAccumulator.seen`).

    Examples
    --------
    >>> x = (np.arange(100) + 0.5) * 1e-7
    >>> truth = np.tile(np.where(np.mod(x / 2e-6, 1) < 0.5, 1.0, 0.0), (3, 1))
    >>> shifted = np.roll(truth, 30, axis=1)      # 3 um off: 1.5 pitches
    >>> reg = register(shifted, truth, 1e-7, error=np.full(truth.shape, 3e-6))
    >>> np.unique(np.round(reg.error() * 1e6, 3)).tolist()
    [3.0]
    """
    level = mid_level(truth)
    err = np.zeros(image.shape) if error is None else np.nan_to_num(error)
    out = Registration()
    centres = _centres(image.shape[1], pixel)
    for i, measured in enumerate(_measured_lines(truth, level, across, across_pixel, seen)):
        if not measured:
            out.lines_skipped += int(np.any(np.diff(truth[i] > level)))
            continue
        true_at = centres - err[i]
        reach = (float(np.min(true_at)), float(np.max(true_at)))
        for rising in (True, False):
            found = edges(image[i], pixel, level, rising)
            features = edges(truth[i], pixel, level, rising)
            index, in_view, left = _register_line(found, features, err[i], pixel, reach)
            out.features += in_view
            out.left_over += left
            for b, n in zip(found, index):
                if n >= 0:
                    out.line.append(i)
                    out.rising.append(rising)
                    out.b.append(float(b))
                    out.s.append(float(features[n]))
                    out.n.append(int(n))
    return out


def _why_not(reg: Registration) -> str:
    """Return why a direction's figures cannot be measured from ``reg`` ('' if they can)."""
    got = len(reg.b)
    if reg.features == 0:
        return 'no features in the measured lines'
    if got < MIN_FEATURES:
        return f'only {got} features registered (at least {MIN_FEATURES} needed)'
    if got < MIN_REGISTERED * reg.features:
        return (f'only {got} of the {reg.features} features in view registered on the '
                f'truth (at least {100 * MIN_REGISTERED:.0f}% needed)')
    if reg.left_over > (1.0 - MIN_REGISTERED) * (got + reg.left_over):
        return (f'{reg.left_over} of the image\'s {got + reg.left_over} edges image no '
                'feature (more than 20%)')
    return ''


def _grid(reg: Registration, pitch: float) -> Optional[Tuple[float, np.ndarray, np.ndarray]]:
    """Fit ``b = a + n P`` to the registered rising edges; return ``(P, residuals, local)``."""
    up = np.asarray(reg.rising, dtype=bool)
    if np.count_nonzero(up) < 3 or not (pitch > 0):
        return None
    b = np.asarray(reg.b)[up]
    s = np.asarray(reg.s)[up]
    line = np.asarray(reg.line)[up]
    # The feature's index on the sample's grid, from the truth: not from ``b``.
    n = np.round((s - float(np.min(s))) / pitch)
    if np.ptp(n) == 0:
        return None
    design = np.column_stack([np.ones_like(n), n])
    (a, slope), *_ = np.linalg.lstsq(design, b, rcond=None)
    residuals = b - (a + n * slope)
    local = []
    for ln in np.unique(line):
        mine = np.argsort(n[line == ln])
        bl, nl = b[line == ln][mine], n[line == ln][mine]
        if bl.size > 1:
            local.append(np.diff(bl) / np.maximum(np.diff(nl), 1.0))
    return float(slope), residuals, (np.concatenate(local) if local else np.empty(0))


_FIGURES = ('pitch_m', 'pitch_error_pct', 'pitch_spread_pct', 'nonlinearity_m',
            'nonlinearity_p95_m', 'feature_error_rms_m', 'feature_error_p95_m',
            'feature_error_max_m', 'feature_error_max_line')


def _direction(image: np.ndarray, truth: np.ndarray, pixel: float,
               sample_pitch: Optional[float], error: Optional[np.ndarray],
               across: Optional[np.ndarray], across_pixel: float,
               plateaus: bool, seen: Optional[np.ndarray]) -> Dict[str, Any]:
    out: Dict[str, Any] = {'pitch_fft_m': fft_pitch(image, pixel), 'edges': 0.0,
                           'edges_left_over': 0.0, 'rows_skipped': 0.0, 'features_in_view': 0.0,
                           'pitch_reason': 'the features are not measured'}
    out.update({k: NAN for k in _FIGURES})
    # Whether the sample has edges along this direction at all (y of a line grating has
    # none): a direction that has them and cannot measure them makes the figures unreliable.
    steps = np.diff(truth > mid_level(truth), axis=1)
    out['features_present'] = bool(plateaus and np.any(steps))
    if not plateaus:
        out.update(features_reliable=False,
                   features_reason='the sample has no plateaus: no edges to measure')
        return out
    reg = register(image, truth, pixel, error=error, across=across, across_pixel=across_pixel,
                   seen=seen)
    out.update(edges=float(len(reg.b)), edges_left_over=float(reg.left_over),
               rows_skipped=float(reg.lines_skipped), features_in_view=float(reg.features))
    reason = _why_not(reg)
    out.update(features_reliable=not reason, features_reason=reason)
    if reason:
        return out
    diffs = reg.error()
    worst = int(np.argmax(np.abs(diffs)))
    out.update(feature_error_rms_m=float(np.sqrt(np.mean(diffs ** 2))),
               feature_error_p95_m=float(np.percentile(np.abs(diffs), 95.0)),
               feature_error_max_m=float(np.abs(diffs[worst])),
               feature_error_max_line=float(reg.line[worst]))
    pitch = sample_pitch if sample_pitch else fft_pitch(truth, pixel)
    fit = _grid(reg, pitch) if math.isfinite(pitch) else None
    out['pitch_reason'] = '' if fit is not None else (
        'the sample has no pitch' if not math.isfinite(pitch) else
        'the registered rising edges span fewer than two features of the grid')
    if fit is not None:
        slope, residuals, local = fit
        out.update(pitch_m=slope, nonlinearity_m=float(np.max(np.abs(residuals))),
                   nonlinearity_p95_m=float(np.percentile(np.abs(residuals), 95.0)))
        if sample_pitch:
            out['pitch_error_pct'] = 100.0 * (slope - sample_pitch) / sample_pitch
        if local.size > 1:
            out['pitch_spread_pct'] = float(100.0 * np.std(local) / np.mean(local))
    return out


def _correlation_offset(trace: np.ndarray, retrace: np.ndarray, pixel: float,
                        predicted: float) -> Tuple[float, str]:
    """Return the rows' cross-correlation peak (m) within 4 pixels of ``predicted``."""
    a = np.nan_to_num(trace - np.nanmean(trace, axis=1, keepdims=True))
    b = np.nan_to_num(retrace - np.nanmean(retrace, axis=1, keepdims=True))
    n = a.shape[1]
    corr = np.mean(np.fft.irfft(np.conj(np.fft.rfft(a, 2 * n)) * np.fft.rfft(b, 2 * n),
                                axis=1), axis=0)
    lags = np.concatenate([np.arange(0, n), np.arange(-n, 0)])
    centre = int(round(predicted / pixel))
    if abs(centre) > n // 2:
        return NAN, 'trace and retrace are more than half the field apart'
    window = np.abs(lags - centre) <= 4
    j = int(np.argmax(np.where(window, corr, -np.inf)))
    if abs(lags[j] - centre) == 4:
        return NAN, ('the trace-retrace correlation peaks at the edge of its window around '
                     'the offset the position errors predict')
    y0, y1, y2 = corr[j - 1], corr[j], corr[(j + 1) % corr.size]
    denom = y0 - 2 * y1 + y2
    shift = 0.5 * (y0 - y2) / denom if denom != 0 else 0.0
    return float((lags[j] + shift) * pixel), ''


def trace_retrace_offset(trace: np.ndarray, retrace: np.ndarray, truth: np.ndarray,
                         pixel: float, *, errors: Tuple[Optional[np.ndarray],
                                                        Optional[np.ndarray]] = (None, None),
                         across: Optional[np.ndarray] = None, across_pixel: float = 1.0,
                         seen: Optional[np.ndarray] = None) -> Tuple[float, str]:
    """Return the retrace's shift against the trace (m, retrace minus trace) and why not.

    The median over the features registered in both (see the module docstring).
    """
    if has_plateaus(truth):
        kw: Dict[str, Any] = dict(across=across, across_pixel=across_pixel, seen=seen)
        a = register(trace, truth, pixel, error=errors[0], **kw).keyed()
        b = register(retrace, truth, pixel, error=errors[1], **kw).keyed()
        shifts = [b[k] - a[k] for k in a.keys() & b.keys()]
        if len(shifts) >= MIN_FEATURES:
            return float(np.median(shifts)), ''
        return NAN, (f'only {len(shifts)} features registered in both the trace and the '
                     f'retrace (at least {MIN_FEATURES} needed)')
    e_tr = np.zeros(trace.shape) if errors[0] is None else errors[0]
    e_re = np.zeros(trace.shape) if errors[1] is None else errors[1]
    return _correlation_offset(trace, retrace, pixel, float(np.nanmedian(e_re - e_tr)))


def image_metrics(trace: np.ndarray, retrace: np.ndarray, truth: np.ndarray,
                  pixel: Tuple[float, float], *,
                  sample_pitch: Optional[float] = None,
                  y_features: bool = True,
                  errors: Optional[Mapping[str, np.ndarray]] = None,
                  seen: Optional[Tuple[np.ndarray, ...]] = None) -> Dict[str, Any]:
    """Return the metrics of the module docstring (SI units; ``_pct`` in percent).

    ``pixel = (dx, dy)``; ``sample_pitch`` the grating's pitch when known (else the
    undistorted image's FFT pitch); ``y_features=False`` skips the y direction;
    ``errors`` the position-error images ``x_trace``, ``x_retrace``, ``y_trace``,
    ``y_retrace`` (believed minus true, m) the edges are registered with; ``seen`` the
    undistorted image at the tip's true ``y``, at its true ``x`` and at both
    (:meth:`~afm_controllers.scan.imaging.ImageAccumulator.seen`), which pick the lines
    to measure and align each line's height.  Besides the
    figures: ``x_features_reliable`` and ``x_features_reason`` ('' when measured), the
    same for ``y``, and ``trace_retrace_reason``.

    Examples
    --------
    >>> x = (np.arange(200) + 0.5) * 0.1e-6
    >>> truth = np.tile(np.where(np.mod(x / 2e-6, 1) < 0.5, 1e-7, 0.0), (20, 1))
    >>> stretched = np.tile(np.where(np.mod(x / 2.02e-6, 1) < 0.5, 1e-7, 0.0), (20, 1))
    >>> m = image_metrics(stretched, stretched, truth, (0.1e-6, 0.1e-6), sample_pitch=2e-6)
    >>> round(m['x_pitch_error_pct']), m['trace_retrace_offset_m']
    (1, 0.0)
    """
    e = dict(errors or {})
    raw_trace, raw_retrace = trace, retrace
    # Levelled as a user levels before measuring: the sample's tilt (the undistorted
    # image's plane) off every image, then each line aligned to the undistorted one.
    plane = truth_plane(truth)
    truth = truth - plane
    trace, retrace = trace - plane, retrace - plane
    levelled = 'the undistorted image\'s tilt'
    if seen is not None:
        expected = seen[2] - plane
        trace, retrace = align_rows(trace, expected), align_rows(retrace, expected)
        levelled += ', each line aligned to the heights the tip passed over'
    plateaus = has_plateaus(truth)
    out: Dict[str, Any] = {'levelled': levelled}
    truth_pitch_x = sample_pitch or fft_pitch(truth, pixel[0])
    rows, columns = (seen[0] - plane, seen[1] - plane) if seen is not None else (None, None)
    x = _direction(trace, truth, pixel[0], truth_pitch_x, e.get('x_trace'), e.get('y_trace'),
                   pixel[1], plateaus, rows)
    x['feature_error_max_row'] = x.pop('feature_error_max_line')
    for key, value in x.items():
        out[f'x_{key}'] = value
    if y_features:
        truth_pitch_y = sample_pitch or fft_pitch(truth.T, pixel[1])
        t = (lambda a: None if a is None else a.T)
        y = _direction(trace.T, truth.T, pixel[1], truth_pitch_y, t(e.get('y_trace')),
                       t(e.get('x_trace')), pixel[0], plateaus, t(columns))
        y['feature_error_max_column'] = y.pop('feature_error_max_line')
        for key, value in y.items():
            out[f'y_{key}'] = value
    out['trace_retrace_offset_m'], out['trace_retrace_reason'] = trace_retrace_offset(
        trace, retrace, truth, pixel[0], errors=(e.get('x_trace'), e.get('x_retrace')),
        across=e.get('y_trace'), across_pixel=pixel[1], seen=rows)
    out['height_rms_error_m'] = float(np.sqrt(np.nanmean((raw_trace - plane - truth) ** 2)))
    out['height_rms_error_rows_aligned_m'] = float(np.sqrt(np.nanmean((trace - truth) ** 2)))
    out['height_rms_error_retrace_m'] = float(np.sqrt(np.nanmean(
        (raw_retrace - plane - truth) ** 2)))
    return out
