"""The raster: where the x and y stages are told to be at each control step.

A scan of ``lines`` lines at ``line_rate`` (lines/s; one line is a trace and a retrace)
over ``size_x x size_y`` (m) follows a ``lead_in`` (s) in which both stages move from rest
to the raster's first point.  Line ``j`` occupies ``[lead_in + j T, lead_in + (j + 1) T)``,
``T = 1 / line_rate``, at phase ``phi in [0, 1)``:

* fast axis ``x``: a triangle at constant speed over the scan widened by ``overscan``
  (a fraction of ``size_x``) at each end, ``-X .. +X`` on the trace (``phi < 1/2``) and
  back on the retrace, ``X = size_x (1/2 + overscan)``; the turnarounds fall in the
  overscan, outside the image;
* slow axis ``y``: ``staircase`` holds row ``j``'s centre ``y_j`` for the whole line;
  ``ramp`` moves continuously, ``y_j + dy (phi - 1/2)``;
* ``turnaround: smooth`` rounds each reversal inside the overscan: over the phases the
  triangle spends beyond the image, ``2 phi_a`` with ``phi_a = overscan size_x / (4 X)``,
  the velocity goes from ``+v`` to ``-v`` as ``v cos(pi tau)`` (``tau`` in [0, 1] across
  the reversal), so the position is ``size_x / 2 + (2 overscan size_x / pi) sin(pi tau)``
  at the far end (mirrored at the near end): velocity and acceleration continuous, the
  peak acceleration ``pi v / (2 phi_a T)`` where the triangle's is unbounded, the
  excursion 2/pi of the overscan, the image's part unchanged (the same speed and the same
  positions).  The staircase's step is rounded with it: a raised cosine from row ``j``
  to ``j + 1`` over the last ``phi_a`` of row ``j``'s retrace, out of the image, so that
  the y loop settles on the new row while x turns;
* lead-in: a raised-cosine move from 0 to the first point over 70% of ``lead_in``, then
  held (the stages start at rest, displacement 0); with ``lead_in_sweep`` the slow axis
  goes to the last row first and comes back to the first (half the move each), so that
  an open-loop scanner's hysteresis meets row 0 from a reversal at the frame's far end,
  as after a frame scanned before.

Positions are stage displacements ``centre + (scan coordinate)``: ``centre_x``/``centre_y``
(m) is where each stage is at the scan's centre.  The scan coordinate of row ``j``, column
``i`` is ``(-size_x/2 + (i + 1/2) dx, -size_y/2 + (j + 1/2) dy)`` with ``dx = size_x /
pixels``, ``dy = size_y / lines``; the sample coordinate adds the scan's ``offset`` (its
centre on the sample).  The references are computed for integer step indices ``k`` at
``t_k = k * period_ns`` ns, as the nodes stamp them, so the offline engine and the
``scanner`` node send the same numbers.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Tuple

import numpy as np

from afm_controllers.errors import ScanError

__all__ = ['Raster', 'Y_MOTIONS', 'TURNAROUNDS', 'raised_cosine']

Y_MOTIONS = ('staircase', 'ramp')
#: The fast axis's reversals: the triangle's, or rounded inside the overscan.
TURNAROUNDS = ('sharp', 'smooth')
#: At most this many control steps in one scan (two float arrays of it per axis).
MAX_STEPS = 200_000_000


@dataclass(frozen=True)
class Raster:
    """A raster scan's geometry and timing (SI units); see the module docstring.

    Examples
    --------
    >>> r = Raster(size_x=10e-6, size_y=10e-6, pixels=8, lines=4, line_rate=10.0,
    ...            period=1e-4, lead_in=0.1, overscan=0.0, centre_x=20e-6, centre_y=20e-6)
    >>> r.steps, r.steps_per_line
    (5000, 1000.0)
    >>> x, y = r.references(np.array([1000, 1250, 1500, 1750]))
    >>> [round(v * 1e6, 3) for v in x.tolist()], [round(v * 1e6, 3) for v in y.tolist()]
    ([15.0, 20.0, 25.0, 20.0], [16.25, 16.25, 16.25, 16.25])
    """

    size_x: float = 20e-6
    size_y: float = 20e-6
    pixels: int = 256
    lines: int = 256
    line_rate: float = 1.0
    period: float = 1e-4
    overscan: float = 0.1
    y_motion: str = 'staircase'
    lead_in: float = 0.5
    centre_x: float = 20e-6
    centre_y: float = 20e-6
    lead_in_sweep: bool = False
    turnaround: str = 'sharp'

    def __post_init__(self) -> None:
        """Refuse a raster that cannot be scanned, naming the parameter."""
        for name in ('size_x', 'size_y', 'line_rate', 'period'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                unit = {'line_rate': 'lines/s', 'period': 's'}.get(name, 'm')
                raise ScanError(f'scan.{name} must be a positive finite number ({unit}), '
                                f'got {value!r}')
        for name in ('pixels', 'lines'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 2:
                raise ScanError(f'scan.{name} must be a whole number >= 2, got {value!r}')
        if not (math.isfinite(self.overscan) and 0.0 <= self.overscan <= 1.0):
            raise ScanError(f'scan.overscan must lie in [0, 1] (a fraction of size_x at each '
                            f'end), got {self.overscan!r}')
        if not (math.isfinite(self.lead_in) and self.lead_in >= 0.0):
            raise ScanError(f'scan.lead_in must be >= 0 s, got {self.lead_in!r}')
        if self.y_motion not in Y_MOTIONS:
            raise ScanError(f'scan.y_motion must be one of {", ".join(Y_MOTIONS)}, '
                            f'got {self.y_motion!r}')
        if self.turnaround not in TURNAROUNDS:
            raise ScanError(f'scan.turnaround must be one of {", ".join(TURNAROUNDS)}, '
                            f'got {self.turnaround!r}')
        if self.turnaround == 'smooth' and self.overscan <= 0.0:
            raise ScanError('scan.turnaround smooth rounds the reversals inside the overscan: '
                            'scan.overscan must be > 0')
        for name in ('centre_x', 'centre_y'):
            if not math.isfinite(getattr(self, name)):
                raise ScanError(f'scan.{name} must be finite (m)')
        per_pixel = 0.5 * self.steps_per_line / (1.0 + 2.0 * self.overscan) / self.pixels
        if per_pixel < 1.0:
            raise ScanError(
                f'at {self.line_rate:g} lines/s a trace gives {per_pixel:.2f} control steps '
                f'per pixel ({self.pixels} pixels, period {self.period:g} s); at least 1: '
                'lower the line rate or the pixels')
        if self.steps > MAX_STEPS:
            raise ScanError(f'the scan is {self.steps} control steps; at most {MAX_STEPS}: '
                            'fewer lines or a higher line rate')

    @property
    def period_ns(self) -> int:
        """Return the control period in integer nanoseconds (the stamps' unit)."""
        return int(round(self.period * 1e9))

    @property
    def steps_per_line(self) -> float:
        """Return the control steps in one line (a trace and a retrace)."""
        return 1.0 / (self.line_rate * self.period)

    @property
    def lead_in_steps(self) -> int:
        """Return the steps before line 0 starts."""
        return int(math.ceil(self.lead_in / self.period - 1e-9))

    @functools.cached_property      # computed once: the scanner asks it on every message
    def steps(self) -> int:
        """Return the steps of the whole scan, lead-in included."""
        return self.lead_in_steps + int(math.ceil(self.lines * self.steps_per_line - 1e-9))

    @property
    def duration(self) -> float:
        """Return how long the scan takes in simulated time (s)."""
        return self.steps * self.period

    @property
    def pixel_size(self) -> Tuple[float, float]:
        """Return ``(dx, dy)`` (m)."""
        return self.size_x / self.pixels, self.size_y / self.lines

    @property
    def half_travel_x(self) -> float:
        """Return ``X``: the fast axis's excursion from the centre, overscan included (m)."""
        return self.size_x * (0.5 + self.overscan)

    def stage_ranges(self) -> Tuple[Tuple[float, float], Tuple[float, float]]:
        """Return each stage's commanded ``(low, high)`` displacement over the scan (m)."""
        x = (self.centre_x - self.half_travel_x, self.centre_x + self.half_travel_x)
        y = (self.centre_y - 0.5 * self.size_y, self.centre_y + 0.5 * self.size_y)
        return x, y

    def sample_span(self, offset: Tuple[float, float]) -> Tuple[float, float, float, float]:
        """Return the sample area ``(x_low, x_high, y_low, y_high)`` (m) the commands cover.

        ``offset`` is the scan's centre on the sample; the overscan is included.
        """
        ox, oy = offset
        hx, hy = self.half_travel_x, 0.5 * self.size_y
        return ox - hx, ox + hx, oy - hy, oy + hy

    def times(self, k: np.ndarray) -> np.ndarray:
        """Return ``t_k`` (s) from integer step indices, as the nodes compute it."""
        return np.asarray(k, dtype=np.int64) * self.period_ns * 1e-9

    def phase(self, k: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return ``(line, phi)`` of each step: line ``-1`` in the lead-in."""
        # Whole steps from line 0's start, in integers: no step near a line's start
        # falls on the wrong side of it by rounding.
        rel = np.asarray(k, dtype=np.int64) - self.lead_in_steps
        cycles = rel * (self.period_ns * 1e-9 * self.line_rate)
        line = np.floor(cycles).astype(np.int64)
        phi = cycles - line
        lead = rel < 0
        line[lead] = -1
        phi[lead] = 0.0
        return line, phi

    def references(self, k: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return the commanded x and y stage displacements (m) at step indices ``k``."""
        k = np.asarray(k, dtype=np.int64)
        line, phi = self.phase(k)
        big_x = self.half_travel_x
        x = np.where(phi < 0.5, -big_x + 4.0 * big_x * phi, 3.0 * big_x - 4.0 * big_x * phi)
        dy = self.pixel_size[1]
        row = np.clip(line, 0, self.lines - 1)
        y = -0.5 * self.size_y + (row + 0.5) * dy
        if self.y_motion == 'ramp':
            y = y + dy * (phi - 0.5)
        if self.turnaround == 'smooth':
            self._round(x, y, line, phi, dy)
        lead = line < 0
        if np.any(lead):
            # Line 0's first point: the triangle's apex, or the rounded reversal's.
            x0 = -big_x if self.turnaround == 'sharp' else \
                -0.5 * self.size_x - 2.0 * self.overscan * self.size_x / math.pi
            y0 = -0.5 * self.size_y + 0.5 * dy * (1.0 if self.y_motion == 'staircase' else 0.0)
            t = self.times(k[lead])
            move = 0.7 * self.lead_in
            s = np.clip(t / move, 0.0, 1.0) if move > 0 else np.ones_like(t)
            if self.lead_in_sweep:
                # Rest -> the last row -> the first: the slow axis meets row 0 coming back
                # from the frame's far end, as after a frame scanned before.
                there = np.clip(2.0 * s, 0.0, 1.0)
                back = np.clip(2.0 * s - 1.0, 0.0, 1.0)
                far = 0.5 * self.size_y - (y0 + 0.5 * self.size_y)
                x[lead] = -self.centre_x + raised_cosine(there) * (x0 + self.centre_x)
                y[lead] = -self.centre_y + raised_cosine(there) * (far + self.centre_y) + \
                    raised_cosine(back) * (y0 - far)
            else:
                # From rest (displacement 0) to the first point.
                blend = raised_cosine(s)
                x[lead] = -self.centre_x + blend * (x0 + self.centre_x)
                y[lead] = -self.centre_y + blend * (y0 + self.centre_y)
        return self.centre_x + x, self.centre_y + y

    def _round(self, x: np.ndarray, y: np.ndarray, line: np.ndarray, phi: np.ndarray,
               dy: float) -> None:
        """Round the reversals of ``x`` (and the staircase's steps of ``y``) in place."""
        reach = 2.0 * self.overscan * self.size_x / math.pi       # beyond the image's edge
        phi_a = self.overscan * self.size_x / (4.0 * self.half_travel_x)
        edge = 0.5 * self.size_x
        far = np.abs(phi - 0.5) < phi_a
        tau = (phi[far] - (0.5 - phi_a)) / (2.0 * phi_a)
        x[far] = edge + reach * np.sin(np.pi * tau)
        # The near end straddles two lines: tau from the reversal's start in the line before.
        near = (phi < phi_a) | (phi > 1.0 - phi_a)
        tau = np.mod(phi[near] + phi_a, 1.0) / (2.0 * phi_a)
        x[near] = -edge - reach * np.sin(np.pi * tau)
        if self.y_motion != 'staircase':
            return
        # Row j's last steps, after its retrace left the image, rise to row j + 1, which the
        # y loop then settles on while x turns (the last line has no row after it).
        rising = (phi > 1.0 - phi_a) & (line >= 0) & (line < self.lines - 1)
        y[rising] += dy * raised_cosine((phi[rising] - (1.0 - phi_a)) / phi_a)

    def columns(self, x_scan: np.ndarray) -> np.ndarray:
        """Return the image column of scan x coordinates (m); outside: -1 or ``pixels``."""
        dx = self.pixel_size[0]
        col = np.floor((np.asarray(x_scan) + 0.5 * self.size_x) / dx)
        return np.clip(col, -1, self.pixels).astype(np.int64)

    def rows(self, y_scan: np.ndarray) -> np.ndarray:
        """Return the image row of scan y coordinates (m); outside: -1 or ``lines``."""
        dy = self.pixel_size[1]
        row = np.floor((np.asarray(y_scan) + 0.5 * self.size_y) / dy)
        return np.clip(row, -1, self.lines).astype(np.int64)

    def pixel_centres(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return the scan coordinates (m) of the columns' and rows' centres."""
        dx, dy = self.pixel_size
        return (-0.5 * self.size_x + (np.arange(self.pixels) + 0.5) * dx,
                -0.5 * self.size_y + (np.arange(self.lines) + 0.5) * dy)


def raised_cosine(s: np.ndarray) -> np.ndarray:
    """Return the raised-cosine blend of ``s`` in [0, 1]: 0 -> 1 with zero slope at both."""
    return 0.5 - 0.5 * np.cos(np.pi * s)
