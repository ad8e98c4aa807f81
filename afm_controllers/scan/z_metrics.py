"""The z loop's artifacts, measured on the trace image as a user measures them on profiles.

Steps are where a profile crosses its image's mid level (halfway between the 5th and
95th percentiles) along a row; the trace runs toward ``+x``, so a step up is a rising
crossing and a step down a falling one.  The image's steps are its own, not the
sample's: a lateral error moves them, and the z figures measure what the z loop did
wherever the tip was.  A row's leading or trailing image step of the other direction
than the sample's first or last (the loop settling from the overscan) is dropped; only
rows that then step as often as the undistorted image ``T``'s row are measured.  A
pixel is on a plateau when it is at least ``guard`` pixels (a fifth of the shortest
plateau of ``T``, at least 2) from every step of its row.

* **step height** (m): the median over the upper plateaus minus that over the lower
  ones; its **error** against the same of ``T`` (m and %);
* **step height at the tip** (m, and its error in %): the same medians, but over the
  pixels the tip really was on an upper or lower plateau of the sample (``expected``: the
  undistorted image at the tip's true positions, ``guard`` pixels from its own crossings
  of an edge along the line), with no need for the image's lines to step as the
  sample's.  Where the loop settles on every plateau the two agree (within 4 nm at 1
  and 5 lines/s on the default grating); where it never does, a lagging image has no
  single step height, and the two say how far apart the definitions are;
* **edge width** (m): across each step, the distance between the image's crossings of
  10% and 90% of the way from the lower to the upper plateau level (interpolated
  between pixels; a step up's 10% crossing before its 90% one in ``+x``, a step down's
  the other way), the median over the steps up and over the steps down;
* **overshoot** (%): after each step up, the image's highest value before the next step
  above the upper level (or above the lower level plus the true step, if higher: a loop
  too slow to settle rises past its plateau's median), over the step height (the
  median);
* **parachuting** (m and pixels): after each step down, how far the tip travelled free:
  the sum of the free fractions of the pixels from the step up before it to the step up
  after it (each pixel's fraction of readings out of contact) times the pixel size;
  the longest and the mean.  Under one pixel the image does not show it.

A sample without plateaus (:func:`~afm_controllers.scan.image_metrics.has_plateaus`: a
rough surface, whose mid-level crossings are not steps) gives NaN for the step figures,
and so does an image none of whose lines steps as often as the sample's; ``step_reason``
says which ('' when measured).
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from afm_controllers.scan.image_metrics import has_plateaus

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


def _by_row(found: List[Tuple[int, int, bool]]) -> Dict[int, List[Tuple[int, bool]]]:
    rows: Dict[int, List[Tuple[int, bool]]] = {}
    for row, i, up in found:
        rows.setdefault(row, []).append((i, up))
    return rows


def _aligned(steps: List[Tuple[int, bool]],
             truth: List[Tuple[int, bool]]) -> List[Tuple[int, bool]]:
    """Drop a row's leading and trailing steps of the other direction than the sample's.

    A loop still settling from the overscan starts (or ends) the row with a step of its
    own, before the sample's first: it belongs to no step of the sample.
    """
    out = list(steps)
    while out and out[0][1] != truth[0][1]:
        out.pop(0)
    while out and out[-1][1] != truth[-1][1]:
        out.pop()
    return out


def _levels(image: np.ndarray, found: List[Tuple[int, int, bool]], rows: List[int],
            guard: int) -> Tuple[float, float]:
    """Return the medians of ``image`` over the lower and upper plateaus of ``rows``."""
    low, high = np.percentile(image, [5.0, 95.0])
    mid = 0.5 * (low + high)
    plateau = _plateau_mask(image, found, guard)
    keep = np.zeros(image.shape, dtype=bool)
    keep[rows] = True
    lower, upper = plateau & keep & (image <= mid), plateau & keep & (image > mid)
    if not lower.any() or not upper.any():
        return NAN, NAN
    return float(np.median(image[lower])), float(np.median(image[upper]))


def _at_tip(h: np.ndarray, expected: np.ndarray, guard: int) -> float:
    """Return the image's step (m) over the plateaus the tip really was on; NaN if none."""
    from scipy.ndimage import binary_erosion
    low, high = np.percentile(expected, [5.0, 95.0])
    upper = expected > 0.5 * (low + high)
    # Away from the tip's own crossings of an edge by the guard, along its line.
    along = np.ones((1, 2 * guard + 1), dtype=bool)
    on_top = binary_erosion(upper, structure=along, border_value=1)
    below = binary_erosion(~upper, structure=along, border_value=1)
    if not on_top.any() or not below.any():
        return NAN
    return float(np.median(h[on_top]) - np.median(h[below]))


def z_metrics(height: np.ndarray, truth: np.ndarray, pixel: float,
              free: Optional[np.ndarray] = None,
              expected: Optional[np.ndarray] = None) -> Dict[str, Any]:
    """Return the step figures of the trace ``height`` against ``truth`` (see the module).

    ``pixel`` is the x pixel size (m); ``free`` the fraction of each pixel's readings
    the tip was out of contact (the parachuting figures are NaN without it);
    ``expected`` the undistorted image at the tip's true positions (the step height at
    the tip is NaN without it).
    """
    h = np.asarray(height, dtype=float)
    t = np.asarray(truth, dtype=float)
    out: Dict[str, Any] = dict.fromkeys((
        'step_height_m', 'step_height_true_m', 'step_height_error_m', 'step_height_error_pct',
        'step_height_at_tip_m', 'step_height_at_tip_error_pct',
        'edge_width_up_m', 'edge_width_down_m', 'overshoot_pct', 'parachuting_max_m',
        'parachuting_max_px', 'parachuting_mean_m'), NAN)
    out['step_reason'] = ''
    if not has_plateaus(t):
        # Mid-level crossings of a rough surface are not steps: no height to give.
        out['step_reason'] = 'the sample has no plateaus: no steps to measure'
        return out
    true_found, _, _ = step_edges(t)
    if not true_found:
        out['step_reason'] = 'the sample has no steps in the image'
        return out
    cols = t.shape[1]
    guard = _guard(true_found, cols)
    true_rows = _by_row(true_found)
    if expected is not None:
        t_low, t_high = _levels(t, true_found, sorted(true_rows), guard)
        at_tip = _at_tip(h, np.asarray(expected, dtype=float), guard)
        if math.isfinite(at_tip) and math.isfinite(t_low) and t_high > t_low:
            out.update(step_height_at_tip_m=at_tip, step_height_at_tip_error_pct=100.0 * (
                at_tip - (t_high - t_low)) / (t_high - t_low))
    found, _, _ = step_edges(h)
    image_rows = {r: _aligned(steps, true_rows[r]) for r, steps in _by_row(found).items()
                  if r in true_rows}
    found = [(r, i, up) for r, steps in image_rows.items() for i, up in steps]
    # The rows the image steps as often as the sample: a row along a feature's edge
    # hovers around the mid level and is not measured.
    rows = sorted(r for r, steps in true_rows.items() if len(image_rows.get(r, ())) ==
                  len(steps))
    if not rows:
        out['step_reason'] = 'no line of the image steps as often as the sample\'s'
        return out
    a, b = _levels(h, [e for e in found if e[0] in rows], rows, guard)
    t_low, t_high = _levels(t, true_found, rows, guard)
    if not (math.isfinite(a) and math.isfinite(t_low)):
        out['step_reason'] = 'the measured lines hold no plateau on one side of the steps'
        return out
    true_step, step = t_high - t_low, b - a
    out.update(step_height_m=step, step_height_true_m=true_step,
               step_height_error_m=step - true_step,
               step_height_error_pct=100.0 * (step - true_step) / true_step)
    widths: Dict[bool, List[float]] = {True: [], False: []}
    overshoot, parachutes = [], []
    lo10, hi90 = a + 0.1 * (b - a), a + 0.9 * (b - a)
    # A loop too slow to settle on a plateau rises past its median without overshooting.
    top = max(b, a + true_step)
    for row in rows:
        steps, line = image_rows[row], h[row]
        for k, (i, up) in enumerate(steps):
            before = steps[k - 1][0] + 1 if k else 0
            after = steps[k + 1][0] + 1 if k + 1 < len(steps) else cols
            if up:
                x10 = crossing(line, lo10, before, after, True)
                x90 = crossing(line, hi90, int(x10) if math.isfinite(x10) else before, after,
                               True)
                if math.isfinite(x10) and math.isfinite(x90):
                    widths[True].append((x90 - x10) * pixel)
                if step > 0:
                    peak = float(np.max(line[i + 1:after]))
                    overshoot.append(100.0 * max(0.0, peak - top) / step)
                continue
            x90 = crossing(line, hi90, before, after, False)
            x10 = crossing(line, lo10, int(x90) if math.isfinite(x90) else before, after,
                           False)
            if math.isfinite(x10) and math.isfinite(x90):
                widths[False].append((x10 - x90) * pixel)
            if free is not None:
                # Free from the step down (the tip leaves at the true edge, before the
                # image falls) until the next step up.
                parachutes.append(float(np.sum(free[row, before:after])))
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
