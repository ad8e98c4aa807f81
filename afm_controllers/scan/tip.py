"""The tip: its shape, and the surface its apex follows over a sample (grey-scale dilation).

A real tip is not a point.  With the tip's height above its apex ``T(r) >= 0``, ``T(0) = 0``
(``r`` the lateral distance from the apex axis; ``T = inf`` where the tip has no material
below that height), the apex, pressed down onto the sample ``z_s``, rests at the dilation
of the sample by the reflected tip (Villarrubia 1997, J. Res. NIST 102, eq. 8)::

    I(x) = max_u [ z_s(x + u) - T(u) ]

which is what the tip images and what the z loop follows.  :class:`Tip` gives ``T``:

* ``tip.radius = 0`` and ``tip.half_angle = 0``: a point, ``I = z_s`` (the default);
* a cone of half-angle ``a`` (rad, from the tip's axis): ``T = r / tan a``;
* a spherical apex of radius ``R``: ``T = R - sqrt(R^2 - r^2)`` for ``r <= R cos a``, then
  the cone tangent to the sphere, ``T = R (1 - sin a) + (r - R cos a) / tan a``
  (``a = 0``: the sphere on a cylinder, ``T = inf`` beyond ``R``);
* a parabolic apex ``T = r^2 / (2 R)`` up to the slope ``1 / tan a`` (``r = R / tan a``),
  then the tangent cone.

Closed forms (:func:`tip_surface`), exact at any point: a grating of flat-topped features
with vertical walls and a flat base (pillars, lines, a step) is imaged at
``I = max(0, h - T(d))`` with ``d`` the distance from the point to the nearest feature
(the tip touches the feature's top edge first, the base only where ``T(d) >= h``); for
pillars ``d = sqrt(d_x^2 + d_y^2)``, each the distance to the grating's raised interval
along its axis.  A sample on a grid (a file, the rough surface) is dilated on its own
grid by ``scipy.ndimage.grey_dilation`` with the structuring element ``-T`` at the grid's
offsets, out to the radius at which ``T`` exceeds the sample's height range; a tip finer
than the sample's pixel acts only through it.  A tip from a file over a built-in sample
dilates the sample rendered at the tip's pixels (its edges then a pixel wide, as a file's
are), at most :data:`MAX_GRID` of them.

The widening of an edge ``h`` tall, seen at a depth ``delta`` below its top, is the reach
``T^{-1}(delta)`` (:meth:`Tip.reach`): a pillar measured at half height is
``2 T^{-1}(h / 2)`` wider than it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from afm_controllers.errors import ScanError
from afm_controllers.scan.samples import (GriddedSample, LineGrating, PillarGrating, Sample,
                                          Step)

__all__ = ['APEXES', 'TIP_FILE_TYPES', 'Tip', 'TipSurface', 'tip_from', 'tip_surface',
           'MAX_FOOTPRINT']

#: Apex shapes (``tip.apex``).
APEXES = ('sphere', 'parabola')

#: Files a tip is read from (Gwyddion's: their size is in them).
TIP_FILE_TYPES = ('.gwy', '.gsf')

#: The most grid points the dilation of a gridded sample may look at for one point.
MAX_FOOTPRINT = 40_000
#: The most pixels a built-in sample is rendered at for a tip from a file (8 bytes each).
MAX_GRID = 4096 * 4096


@dataclass(frozen=True)
class Tip:
    """A radially symmetric tip: apex radius ``radius`` (m), cone ``half_angle`` (rad).

    Examples
    --------
    >>> tip = Tip(radius=20e-9, half_angle=math.radians(20))
    >>> float(tip.height(np.array([0.0]))[0])
    0.0
    >>> round(tip.reach(50e-9) * 1e9, 2)          # the widening at 50 nm depth, nm
    32.2
    """

    radius: float = 0.0
    half_angle: float = 0.0
    apex: str = 'sphere'
    tip_field: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Refuse a shape that is not a tip."""
        if self.tip_field is not None:
            if self.radius or self.half_angle:
                raise ScanError('give the tip as tip.file or as tip.radius and '
                                'tip.half_angle, not both')
            return
        if not (math.isfinite(self.radius) and self.radius >= 0):
            raise ScanError(f'tip.radius must be >= 0 (m), got {self.radius!r}')
        if not (math.isfinite(self.half_angle) and 0 <= self.half_angle < 0.5 * math.pi):
            raise ScanError(f'tip.half_angle must lie in [0, pi/2) (rad), got '
                            f'{self.half_angle!r}')
        if self.apex not in APEXES:
            raise ScanError(f'tip.apex must be one of {", ".join(APEXES)}, got {self.apex!r}')
        if self.apex == 'parabola' and self.radius > 0 and self.half_angle == 0:
            raise ScanError('a parabolic apex needs a cone (tip.half_angle > 0): without one '
                            'it never reaches a vertical side')

    @property
    def is_point(self) -> bool:
        """Return whether the tip is a point (no radius, no cone): it images the sample."""
        return self.radius == 0 and self.half_angle == 0 and self.tip_field is None

    def offsets(self, dx: float, dy: float, depth: float) -> np.ndarray:
        """Return ``T`` (m) on a grid of ``dx`` x ``dy`` offsets out to ``depth``'s reach.

        Rows are ``y`` offsets, columns ``x`` offsets, the apex at the centre; ``inf``
        where the tip has no material that low (or a file's tip has no data).
        """
        if self.tip_field is None:
            reach = self.reach(depth) if depth > 0 else 0.0
            a, b = int(math.floor(reach / dx)), int(math.floor(reach / dy))
            ox, oy = np.arange(-a, a + 1) * dx, np.arange(-b, b + 1) * dy
            return self.height(np.hypot(ox[None, :], oy[:, None]))
        tip = self.tip_field
        j, i = np.unravel_index(int(np.argmax(tip.values)), tip.values.shape)
        tx, ty = tip.pixel
        ax, ay = (i + 0.5) * tx, (j + 0.5) * ty
        # Out to the field's own edges, on the sample's grid.
        a = int(math.floor(max(ax, tip.width - ax) / dx))
        b = int(math.floor(max(ay, tip.length - ay) / dy))
        ox, oy = np.arange(-a, a + 1) * dx, np.arange(-b, b + 1) * dy
        px, py = np.meshgrid(ax + ox, ay + oy)
        inside = (px >= 0) & (px <= tip.width) & (py >= 0) & (py <= tip.length)
        t = float(tip.values[j, i]) - tip.heights(px, py)
        return np.where(inside, np.maximum(t, 0.0), np.inf)

    def _tangent(self):
        """Return the apex's end ``(r_t, T_t)`` where the cone takes over."""
        R, a = self.radius, self.half_angle
        if R == 0:
            return 0.0, 0.0
        if self.apex == 'sphere':
            return R * math.cos(a), R * (1.0 - math.sin(a))
        r_t = R / math.tan(a)
        return r_t, r_t * r_t / (2.0 * R)

    def height(self, r: np.ndarray) -> np.ndarray:
        """Return ``T(r)`` (m): the tip's height above its apex at distance ``r`` (m)."""
        r = np.abs(np.asarray(r, dtype=float))
        R, a = self.radius, self.half_angle
        if self.is_point:
            return np.where(r == 0, 0.0, np.inf)
        r_t, t_t = self._tangent()
        if R == 0:
            apex = np.zeros_like(r)
        elif self.apex == 'sphere':
            apex = R - np.sqrt(np.maximum(R * R - np.minimum(r, R) ** 2, 0.0))
        else:
            apex = r * r / (2.0 * R)
        if a == 0:
            return np.where(r <= R, apex, np.inf)
        cone = t_t + (r - r_t) / math.tan(a)
        return np.where(r <= r_t, apex, cone)

    def reach(self, depth: float) -> float:
        """Return ``T^{-1}(depth)`` (m): how far from an edge the apex is ``depth`` below it."""
        if depth <= 0:
            return 0.0
        R, a = self.radius, self.half_angle
        if self.is_point:
            return 0.0
        r_t, t_t = self._tangent()
        if depth <= t_t:
            if self.apex == 'sphere':
                return math.sqrt(max(R * R - (R - depth) ** 2, 0.0))
            return math.sqrt(2.0 * R * depth)
        if a == 0:
            return R          # the sphere's equator; below it the tip's side is vertical
        return r_t + (depth - t_t) * math.tan(a)

    def describe(self) -> str:
        """Return one line: the tip's shape and size."""
        if self.tip_field is not None:
            return f'from {self.tip_field.describe()}, apex at its highest point'
        if self.is_point:
            return 'point (no tip shape)'
        parts = []
        if self.radius > 0:
            parts.append(f'{self.apex} apex of radius {self.radius * 1e9:g} nm')
        if self.half_angle > 0:
            parts.append(f'cone of half-angle {math.degrees(self.half_angle):g} deg')
        return ' on a '.join(parts) if self.half_angle > 0 and self.radius > 0 else parts[0]


def tip_from(params: Mapping[str, Any]) -> Tip:
    """Build the tip of the ``tip.*`` parameters (defaults: a point)."""
    path = str(params.get('tip.file', '') or '')
    if path:
        from afm_controllers.scan.gwyddion import read_sample
        if not path.lower().endswith(TIP_FILE_TYPES):
            raise ScanError(f'tip.file {path}: a tip is read from a file that carries its '
                            f'size: {", ".join(TIP_FILE_TYPES)}')
        return Tip(radius=float(params.get('tip.radius', 0.0)),
                   half_angle=float(params.get('tip.half_angle', 0.0)),
                   tip_field=read_sample(path))
    return Tip(radius=float(params.get('tip.radius', 0.0)),
               half_angle=float(params.get('tip.half_angle', 0.0)),
               apex=str(params.get('tip.apex', 'sphere')))


def _interval_distance(s: np.ndarray, pitch: float, duty: float) -> np.ndarray:
    """Return the distance (m) from ``s`` to the set ``frac(s / pitch) < duty``."""
    t = np.mod(s, pitch)
    up = duty * pitch
    return np.where(t < up, 0.0, np.minimum(t - up, pitch - t))


@dataclass(frozen=True)
class TipSurface(Sample):
    """The surface a tip's apex follows over ``sample``: its dilation by ``tip``."""

    sample: Sample = field(default_factory=Sample)
    tip: Tip = field(default_factory=Tip)
    _grid: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Dilate a gridded sample once, on its own grid."""
        super().__post_init__()
        if isinstance(self.sample, GriddedSample) and not self.tip.is_point:
            object.__setattr__(self, '_grid', _dilate_grid(self.sample, self.tip))
        elif not isinstance(self.sample, (PillarGrating, LineGrating, Step, GriddedSample)):
            raise ScanError(f'no tip dilation for a {type(self.sample).__name__} sample')
        elif self.tip.tip_field is not None and not self.tip.is_point:
            object.__setattr__(self, '_grid', _dilate_grid(_rendered(self.sample, self.tip),
                                                           self.tip))

    @property
    def kind(self) -> str:
        return self.sample.kind

    def describe(self) -> str:
        return f'{self.sample.describe()}; tip: {self.tip.describe()}'

    def _heights(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        s, tip = self.sample, self.tip
        if tip.is_point:
            return s.heights(x, y)
        if self._grid is not None:
            return self._grid.heights(x, y)
        if isinstance(s, PillarGrating):
            d = np.hypot(_interval_distance(x, s.pitch, s.duty),
                         _interval_distance(y, s.pitch, s.duty))
            h = s.step_height
        elif isinstance(s, LineGrating):
            d = _interval_distance(x, s.pitch, s.duty) + 0.0 * y
            h = s.step_height
        else:
            assert isinstance(s, Step)
            d = np.maximum(s.edge - x, 0.0) + 0.0 * y
            h = s.step_height
        return np.maximum(h - tip.height(d), 0.0)


def _rendered(sample: Sample, tip: Tip) -> GriddedSample:
    """Return a built-in ``sample`` at the pixel centres of ``tip``'s file."""
    tx, ty = tip.tip_field.pixel
    cols, rows = int(math.ceil(sample.width / tx)), int(math.ceil(sample.length / ty))
    if cols * rows > MAX_GRID:
        raise ScanError(f'a tip from a file dilates the {sample.kind} sample on the tip\'s '
                        f'{tx * 1e9:.4g} x {ty * 1e9:.4g} nm pixels: {cols} x {rows} of them, '
                        f'more than {MAX_GRID}: a tip file with coarser pixels, or a smaller '
                        'sample (sample.width, sample.length)')
    dx, dy = sample.width / cols, sample.length / rows
    values = sample.render((np.arange(cols) + 0.5) * dx, (np.arange(rows) + 0.5) * dy)
    return GriddedSample.from_grid(values, dx, dy, name=sample.kind)


def _dilate_grid(sample: GriddedSample, tip: Tip) -> GriddedSample:
    from scipy.ndimage import grey_dilation
    v = sample.values
    dx, dy = sample.pixel
    depth = float(v.max() - v.min())
    if depth <= 0:
        return sample
    t = tip.offsets(dx, dy, depth)
    footprint = np.isfinite(t) & (t <= depth)
    rows, cols = np.nonzero(footprint)
    # Only the offsets the tip can touch with, the apex kept at the centre.
    cy, cx = t.shape[0] // 2, t.shape[1] // 2
    b, a = int(np.max(np.abs(rows - cy))), int(np.max(np.abs(cols - cx)))
    t = t[cy - b:cy + b + 1, cx - a:cx + a + 1]
    footprint = footprint[cy - b:cy + b + 1, cx - a:cx + a + 1]
    if footprint.size > MAX_FOOTPRINT:
        raise ScanError(f'the tip reaches over {footprint.shape[1]} x {footprint.shape[0]} of '
                        f'this sample\'s {dx * 1e9:.4g} x {dy * 1e9:.4g} nm pixels within its '
                        f'{depth * 1e9:.4g} nm of height, more than {MAX_FOOTPRINT} points: '
                        'use a smaller tip or a coarser grid')
    if footprint.size == 1:
        return sample
    # grey_dilation takes max_o v[x - o] + s[o]; the tip rests at max_u v[x + u] - T(u).
    structure = np.where(footprint, -t, 0.0)[::-1, ::-1]
    out = grey_dilation(v, footprint=footprint[::-1, ::-1], structure=structure,
                        mode='nearest')
    return GriddedSample.from_grid(out, dx, dy, name=sample.name)


def tip_surface(sample: Sample, tip: Tip) -> Sample:
    """Return the surface ``tip`` follows over ``sample`` (``sample`` itself for a point)."""
    if tip.is_point:
        return sample
    return TipSurface(width=sample.width, length=sample.length, sample=sample, tip=tip)
