"""Samples: height maps ``z_s(x, y)`` (m) over a physical area, for the virtual scan.

A sample lies in the plane with its origin at its top-left corner, ``x`` to the right,
``y`` down (Gwyddion's convention), and covers ``[0, width] x [0, length]`` (m).  The tip
reads :meth:`Sample.heights` at the stages' true positions.

Built in (each a function of its parameters alone, so a scan is repeatable):

* :class:`PillarGrating`: square pillars of side ``duty * pitch`` on a ``pitch`` grid,
  ``step_height`` tall (a 2-D calibration grating such as TGQ1 or TGX);
* :class:`LineGrating`: lines along ``y`` of width ``duty * pitch`` (a 1-D grating);
* :class:`Step`: one step up at ``x = position``;
* :func:`rough_surface`: a Gaussian random surface of RMS height ``rms`` and Gaussian
  autocorrelation of length ``correlation_length``, from ``seed``.

The analytic samples are exact at any point.  A sample from a file or a generated grid
(:class:`GriddedSample`) holds heights at pixel centres ``((i + 1/2) dx, (j + 1/2) dy)``
and interpolates bilinearly between them (the surface Gwyddion's "bilinear" resampling
assumes), holding the edge pixels' values over the outer half pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Tuple

import numpy as np

from afm_controllers.errors import ScanError

__all__ = ['Sample', 'PillarGrating', 'LineGrating', 'Step', 'GriddedSample', 'rough_surface',
           'SAMPLE_KINDS']

#: The built-in sample kinds (``sample.kind``); ``file`` reads ``sample.file``.
SAMPLE_KINDS = ('pillars', 'lines', 'step', 'rough', 'file')


def _positive(**values: float) -> None:
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0):
            raise ScanError(f'sample.{name} must be a positive finite number (m), got {value!r}')


@dataclass(frozen=True)
class Sample:
    """A height map over ``[0, width] x [0, length]`` (m); see the module docstring."""

    width: float = 30e-6
    length: float = 30e-6

    def __post_init__(self) -> None:
        """Refuse a sample without area."""
        _positive(width=self.width, length=self.length)

    @property
    def kind(self) -> str:
        """Return what sample this is: its ``sample.kind``."""
        raise NotImplementedError

    def describe(self) -> str:
        """Return one line: kind, size and the parameters that shape it."""
        return f'{self.kind}, {self.width * 1e6:g} x {self.length * 1e6:g} um'

    def check_covers(self, x_low: float, x_high: float, y_low: float, y_high: float) -> None:
        """Refuse a scan (sample coordinates, m) that leaves the sample."""
        if x_low < 0 or y_low < 0 or x_high > self.width or y_high > self.length:
            raise ScanError(
                f'the scan, overscan included, covers x {x_low * 1e6:.3f}..{x_high * 1e6:.3f} um,'
                f' y {y_low * 1e6:.3f}..{y_high * 1e6:.3f} um, outside the sample '
                f'(0..{self.width * 1e6:g} um x 0..{self.length * 1e6:g} um): make the scan '
                'smaller, move --offset or use a larger sample')

    def heights(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Return ``z_s`` (m) at points (m); points off the sample read its nearest edge."""
        x = np.clip(np.asarray(x, dtype=float), 0.0, self.width)
        y = np.clip(np.asarray(y, dtype=float), 0.0, self.length)
        return self._heights(x, y)

    def _heights(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def render(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Return the heights on the grid ``y[:, None] x x[None, :]`` (rows are ``y``)."""
        xx, yy = np.meshgrid(np.asarray(x, float), np.asarray(y, float))
        return self.heights(xx, yy)


@dataclass(frozen=True)
class _Grating(Sample):
    pitch: float = 3.0e-6
    duty: float = 0.5
    step_height: float = 100e-9

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive(pitch=self.pitch, step_height=self.step_height)
        if not 0.0 < self.duty < 1.0:
            raise ScanError(f'sample.duty must lie in (0, 1), got {self.duty!r}')

    def describe(self) -> str:
        return (f'{super().describe()}, pitch {self.pitch * 1e6:g} um, duty {self.duty:g}, '
                f'height {self.step_height * 1e9:g} nm')

    def _up(self, s: np.ndarray) -> np.ndarray:
        return np.mod(s / self.pitch, 1.0) < self.duty


@dataclass(frozen=True)
class PillarGrating(_Grating):
    """Square pillars: ``z_s = h`` where ``frac(x/p) < d`` and ``frac(y/p) < d``, else 0.

    Examples
    --------
    >>> g = PillarGrating(pitch=2e-6, duty=0.5, step_height=1e-7, width=10e-6, length=10e-6)
    >>> g.heights(np.array([0.5e-6, 1.5e-6, 0.5e-6]), np.array([0.5e-6, 0.5e-6, 1.5e-6]))
    array([1.e-07, 0.e+00, 0.e+00])
    """

    @property
    def kind(self) -> str:
        return 'pillars'

    def _heights(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.where(self._up(x) & self._up(y), self.step_height, 0.0)


@dataclass(frozen=True)
class LineGrating(_Grating):
    """Lines along ``y``: ``z_s = h`` where ``frac(x/p) < d``, else 0."""

    @property
    def kind(self) -> str:
        return 'lines'

    def _heights(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.where(self._up(x), self.step_height, 0.0 * y)


@dataclass(frozen=True)
class Step(Sample):
    """One step: ``z_s = h`` for ``x >= position``, else 0 (``position < 0``: the centre)."""

    step_height: float = 100e-9
    position: float = -1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive(step_height=self.step_height)
        if self.position >= self.width:
            raise ScanError(f'sample.position = {self.position!r} m lies beyond the sample '
                            f'(width {self.width!r} m)')

    @property
    def kind(self) -> str:
        return 'step'

    @property
    def edge(self) -> float:
        """Return the step's ``x`` (m)."""
        return self.position if self.position >= 0 else 0.5 * self.width

    def describe(self) -> str:
        return (f'{super().describe()}, step {self.step_height * 1e9:g} nm at x = '
                f'{self.edge * 1e6:g} um')

    def _heights(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.where(x >= self.edge, self.step_height, 0.0 * y)


@dataclass(frozen=True)
class GriddedSample(Sample):
    """Heights (m) at pixel centres, ``values[j, i]`` at ``((i + 1/2) dx, (j + 1/2) dy)``.

    ``width = columns * dx`` and ``length = rows * dy`` follow from the grid.

    Examples
    --------
    >>> s = GriddedSample.from_grid(np.array([[0.0, 1.0], [2.0, 3.0]]), 1.0, 1.0)
    >>> s.heights(np.array([0.5, 1.0, 0.75]), np.array([0.5, 0.5, 1.0]))
    array([0.  , 0.5 , 1.25])
    """

    values: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)), repr=False)
    name: str = 'grid'

    @classmethod
    def from_grid(cls, values: np.ndarray, dx: float, dy: float,
                  name: str = 'grid') -> 'GriddedSample':
        """Build from a 2-D array and its pixel sizes (m)."""
        if np.iscomplexobj(values) or np.asarray(values).dtype.kind not in 'fiu':
            raise ScanError(f'{name}: the height map holds {np.asarray(values).dtype} values; '
                            'a sample holds real heights in m')
        values = np.asarray(values, dtype=float)
        if values.ndim != 2 or min(values.shape) < 2:
            raise ScanError(f'{name}: a sample needs a 2-D height map of at least 2 x 2 '
                            f'pixels, got shape {values.shape}')
        if not np.all(np.isfinite(values)):
            raise ScanError(f'{name}: the height map has NaN or infinite values '
                            f'({int(np.sum(~np.isfinite(values)))} of {values.size})')
        _positive(pixel_x=dx, pixel_y=dy)
        return cls(width=values.shape[1] * dx, length=values.shape[0] * dy,
                   values=values, name=name)

    @property
    def kind(self) -> str:
        return 'file' if self.name != 'rough' else 'rough'

    @property
    def pixel(self) -> Tuple[float, float]:
        """Return the pixel sizes ``(dx, dy)`` (m)."""
        rows, cols = self.values.shape
        return self.width / cols, self.length / rows

    def describe(self) -> str:
        rows, cols = self.values.shape
        return f'{self.name}: {cols} x {rows} px, {self.width * 1e6:g} x {self.length * 1e6:g} um'

    def _heights(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        rows, cols = self.values.shape
        dx, dy = self.pixel
        fx = np.clip(x / dx - 0.5, 0.0, cols - 1.0)
        fy = np.clip(y / dy - 0.5, 0.0, rows - 1.0)
        i = np.minimum(fx.astype(np.intp), cols - 2)
        j = np.minimum(fy.astype(np.intp), rows - 2)
        ax, ay = fx - i, fy - j
        v = self.values
        top = v[j, i] * (1 - ax) + v[j, i + 1] * ax
        bottom = v[j + 1, i] * (1 - ax) + v[j + 1, i + 1] * ax
        return top * (1 - ay) + bottom * ay


def rough_surface(rms: float = 5e-9, correlation_length: float = 0.5e-6, *,
                  width: float = 30e-6, length: float = 30e-6, pixel: float = 50e-9,
                  seed: int = 1) -> GriddedSample:
    """Return a Gaussian random surface: white noise filtered to a Gaussian autocorrelation.

    The power spectral density ``exp(-(k_x^2 + k_y^2) L^2 / 4)`` gives the
    autocorrelation ``exp(-r^2 / L^2)``; the heights are then scaled to exactly ``rms``.
    """
    _positive(rms=rms, correlation_length=correlation_length, pixel=pixel)
    cols, rows = int(math.ceil(width / pixel)), int(math.ceil(length / pixel))
    if cols * rows > 64e6:
        raise ScanError(f'sample.pixel = {pixel!r} m makes {cols} x {rows} pixels; at most 64 '
                        'million: choose a larger pixel')
    noise = np.random.default_rng(seed).standard_normal((rows, cols))
    kx = 2 * np.pi * np.fft.fftfreq(cols, d=pixel)
    ky = 2 * np.pi * np.fft.fftfreq(rows, d=pixel)
    psd = np.exp(-(ky[:, None] ** 2 + kx[None, :] ** 2) * correlation_length ** 2 / 4.0)
    z = np.real(np.fft.ifft2(np.fft.fft2(noise) * np.sqrt(psd)))
    z -= z.mean()
    z *= rms / np.sqrt(np.mean(z ** 2))
    return GriddedSample.from_grid(z, pixel, pixel, name='rough')
