"""The z loop's artifacts, measured on the trace image as a user measures them on profiles.

Steps are where the undistorted image ``T`` crosses its mid level (halfway between its
5th and 95th percentiles) along a row; the trace runs toward ``+x``, so a step up is a
rising crossing and a step down a falling one.  A pixel is on a plateau when it is at
least ``guard`` pixels (a fifth of the shortest plateau, at least 2) from every step of
its row.

* **step height** (m): the median of the image over the upper plateaus minus that over
  the lower ones; its **error** against the same of ``T`` (m and %);
* **edge width** (m): across each step, the distance between the image's crossings of
  10% and 90% of the way from the lower to the upper plateau level (interpolated
  between pixels; a step up's 10% crossing before its 90% one in ``+x``, a step down's
  the other way), the median over the steps up and over the steps down;
* **overshoot** (%): after each step up, the image's highest value before the next step
  above the upper level, over the step height (the median);
* **parachuting** (m and pixels): after each step down, how far the tip travelled free:
  over the run of pixels from the step on in which it was out of contact for any of
  the readings, the sum of each pixel's free fraction times the pixel size; the
  longest and the mean.  Under one pixel the image does not show it.

A profile without steps (a rough sample) gives NaN for the step figures.
"""

from __future__ import annotations

import math
from typing import Dict, List, Optional, Tuple

import numpy as np

__all__ = ['step_edges', 'crossing', 'z_metrics']

NAN = float('nan')


def step_edges(truth: np.ndarray) -> Tuple[List[Tuple[int, int, bool]], float, float]:
    """Return the steps of every row of ``truth`` and its lower and upper levels (m).

    A step is ``(row, i, up)``: between pixels ``i`` and ``i + 1`` of ``row``.
    """
    low, high = np.percentile(truth, [5.0, 95.0])
    mid = 0.5 * (low + high)
    above = truth > mid
    found: List[Tuple[int, int, bool]] = []
    if high - low <= 0:
        return found, float(low), float(high)
    for row, line in enumerate(above):
        change = np.nonzero(line[1:] != line[:-1])[0]
        found += [(row, int(i), bool(line[i + 1])) for i in change]
    return found, float(low), float(high)


def _plateau_mask(truth: np.ndarray, found: List[Tuple[int, int, bool]],
                  guard: int) -> np.ndarray:
    rows, cols = truth.shape
    near = np.zeros(truth.shape, dtype=bool)
    for row, i, _ in found:
        near[row, max(0, i + 1 - guard):min(cols, i + 1 + guard)] = True
    return ~near


def crossing(profile: np.ndarray, level: float, start: int, stop: int,
             rising: bool) -> float:
    """Return where ``profile`` first crosses ``level`` in ``[start, stop)``; NaN if never.

    Upward (``rising``) or downward, in pixels (pixel ``i``'s centre at ``i``),
    interpolated between the two pixels around the crossing.

    Examples
    --------
    >>> crossing(np.array([0.0, 0.0, 1.0, 1.0]), 0.25, 0, 4, True)
    1.25
    """
    p = np.asarray(profile, dtype=float)[max(0, start):min(len(profile), stop)] - level
    if p.size < 2:
        return NAN
    a, b = p[:-1], p[1:]
    hit = np.nonzero((a < 0) & (b >= 0) if rising else (a >= 0) & (b < 0))[0]
    if not hit.size:
        return NAN
    i = int(hit[0])
    return max(0, start) + i + float(a[i] / (a[i] - b[i]))


def _guard(found: List[Tuple[int, int, bool]], cols: int) -> int:
    lengths = []
    by_row: Dict[int, List[int]] = {}
    for row, i, _ in found:
        by_row.setdefault(row, []).append(i)
    for edges in by_row.values():
        lengths += np.diff(sorted(edges)).tolist()
    shortest = min(lengths) if lengths else cols
    return max(2, int(shortest // 5))


def z_metrics(height: np.ndarray, truth: np.ndarray, pixel: float,
              free: Optional[np.ndarray] = None) -> Dict[str, float]:
    """Return the step figures of the trace ``height`` against ``truth`` (see the module).

    ``pixel`` is the x pixel size (m); ``free`` the fraction of each pixel's readings
    the tip was out of contact (the parachuting figures are NaN without it).
    """
    h = np.asarray(height, dtype=float)
    t = np.asarray(truth, dtype=float)
    out = dict.fromkeys(('step_height_m', 'step_height_true_m', 'step_height_error_m',
                         'step_height_error_pct', 'edge_width_up_m', 'edge_width_down_m',
                         'overshoot_pct', 'parachuting_max_m', 'parachuting_max_px',
                         'parachuting_mean_m'), NAN)
    found, low, high = step_edges(t)
    if not found:
        return out
    rows, cols = t.shape
    guard = _guard(found, cols)
    plateau = _plateau_mask(t, found, guard)
    mid = 0.5 * (low + high)
    upper, lower = plateau & (t > mid), plateau & (t <= mid)
    if not upper.any() or not lower.any():
        return out
    a, b = float(np.median(h[lower])), float(np.median(h[upper]))
    true_step = float(np.median(t[upper]) - np.median(t[lower]))
    step = b - a
    out.update(step_height_m=step, step_height_true_m=true_step,
               step_height_error_m=step - true_step,
               step_height_error_pct=100.0 * (step - true_step) / true_step)
    widths: Dict[bool, List[float]] = {True: [], False: []}
    overshoot, parachutes = [], []
    by_row: Dict[int, List[int]] = {}
    for row, i, _ in found:
        by_row.setdefault(row, []).append(i)
    for row, i, up in found:
        edges = sorted(by_row[row])
        k = edges.index(i)
        before = edges[k - 1] + 1 if k else 0
        after = edges[k + 1] + 1 if k + 1 < len(edges) else cols
        lo10, hi90 = a + 0.1 * (b - a), a + 0.9 * (b - a)
        line = h[row]
        if up:
            x10 = crossing(line, lo10, before, after, True)
            x90 = crossing(line, hi90, int(x10) if math.isfinite(x10) else before, after, True)
            if math.isfinite(x10) and math.isfinite(x90):
                widths[True].append((x90 - x10) * pixel)
            if step > 0:
                overshoot.append(100.0 * max(0.0, float(np.max(line[i + 1:after])) - b) / step)
        else:
            x90 = crossing(line, hi90, before, after, False)
            x10 = crossing(line, lo10, int(x90) if math.isfinite(x90) else before, after,
                           False)
            if math.isfinite(x10) and math.isfinite(x90):
                widths[False].append((x10 - x90) * pixel)
            if free is not None:
                # The true edge lies in pixel i or i + 1: the run may start in either.
                first = i if free[row, i] > 0 else i + 1
                lost = np.asarray(free[row, first:after], dtype=float)
                run = int(np.argmin(lost > 0)) if not (lost > 0).all() else lost.size
                parachutes.append(float(np.sum(lost[:run])))
    for up, key in ((True, 'edge_width_up_m'), (False, 'edge_width_down_m')):
        if widths[up]:
            out[key] = float(np.median(widths[up]))
    if overshoot:
        out['overshoot_pct'] = float(np.median(overshoot))
    if parachutes:
        out.update(parachuting_max_px=max(parachutes),
                   parachuting_max_m=max(parachutes) * pixel,
                   parachuting_mean_m=float(np.mean(parachutes)) * pixel)
    return out
