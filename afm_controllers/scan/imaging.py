"""The image, formed as an instrument forms it, from each control step of the scan.

At step ``k`` the tip is where the stages really are: the true displacements ``u_x``,
``u_y`` plus the cross-coupling, ``x_tip = u_x + c_yx u_y`` and ``y_tip = u_y + c_xy u_x``
(a fraction of one stage's displacement carried into the other direction at the tip;
the stages' own sensors do not see it).  It reads the height ``z_k = z_s(x_tip, y_tip)
+ n_k`` (sample coordinates: the scan's offset plus the tip's position from the scan
centre; ``n_k`` the z sensor's white noise, ``height.noise_rms``).

The instrument places the reading where it believes the tip was (``image.placement``):

* ``reference``: the commanded position (an open-loop or an ordinary scanner): the
  column of the x reference and the row of the line being scanned;
* ``sensor``: the x and y position sensors' readings (a closed-loop scanner).

Each pixel is the mean of the readings placed in it, trace (``phi < 1/2``, x moving
forward) and retrace apart; a pixel that no reading fell in takes the linear
interpolation of its row's neighbours (then of its column's).  The undistorted image,
which every metric is measured against, is formed the same way from 16 readings spread
evenly across each pixel at its row's centre.  With a tip shape (``tip.*``) the tip reads,
and the z loop follows, the surface its apex touches (:mod:`afm_controllers.scan.tip`):
the undistorted image is then that surface as a perfect scanner with this tip images it
(the metrics measure the scan, not the tip), and ``Height (sample, no tip)`` is the
sample itself, formed the same way.  The position-error
images hold the mean of ``believed - true`` position over the same readings.  Readings
in the overscan and the lead-in are not imaged.

With the z loop closed (:mod:`afm_controllers.scan.z_loop`) the height is not read
directly: the z loop's outputs are imaged instead, each step's
(:data:`Z_QUANTITIES`): ``height`` the z command through the tube's static gain plus
``z_a + delta_sp`` (what an ordinary instrument shows), ``height_sensor`` the tube's
sensor plus the same (a closed-loop instrument's), ``deflection`` the lever's reading
minus the setpoint (the error image) and ``free`` 1 where the tip was out of contact
(each pixel the fraction of its readings: the height channels' mask marks pixels
free for half of them or more).  In tapping mode (:data:`TAPPING_QUANTITIES`) the offset
is ``z_a - A_sp``, the error image is the ``amplitude`` minus ``A_sp``, ``phase`` the
phase lag (rad), ``free`` where the tip did not tap and ``pinned`` where it was pressed
into the sample; the mask marks pixels free or pinned for half their readings or more.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Mapping, Optional, Tuple

import numpy as np

from afm_controllers.errors import ScanError
from afm_controllers.scan.drift import Drift
from afm_controllers.scan.gwyddion import Channel
from afm_controllers.scan.raster import Raster
from afm_controllers.scan.samples import Sample
from afm_controllers.scan.tip import Tip, tip_surface

__all__ = ['PLACEMENTS', 'Z_QUANTITIES', 'TAPPING_QUANTITIES', 'ImageAccumulator',
           'ScanImages', 'fill_empty']

PLACEMENTS = ('reference', 'sensor')
#: The per-pixel quantities accumulated, each for the trace and the retrace.
_QUANTITIES = ('height', 'x_error', 'y_error')
#: The z loop's per-step quantities imaged besides (``height`` replaces the reading).
Z_QUANTITIES = ('height', 'height_sensor', 'deflection', 'free')
#: The same in tapping mode.
TAPPING_QUANTITIES = ('height', 'height_sensor', 'amplitude', 'phase', 'free', 'pinned')
_Z_MODES = {'contact': Z_QUANTITIES, 'tapping': TAPPING_QUANTITIES}
#: Readings per pixel of the undistorted image.
_SUBSAMPLES = 16


def fill_empty(image: np.ndarray) -> np.ndarray:
    """Return ``image`` with NaN pixels interpolated along rows, then along columns."""
    out = np.array(image, dtype=float)
    for data in (out, out.T):              # rows, then columns (a view: fills in place)
        index = np.arange(data.shape[1])
        for row in data:
            bad = ~np.isfinite(row)
            if bad.any() and not bad.all():
                row[bad] = np.interp(index[bad], index[~bad], row[~bad])
    return out


@dataclass(frozen=True)
class ScanImages:
    """The images of a scan (rows = lines done, m) and how they were formed."""

    raster: Raster
    height_trace: np.ndarray
    height_retrace: np.ndarray
    x_error_trace: np.ndarray
    x_error_retrace: np.ndarray
    y_error_trace: np.ndarray
    y_error_retrace: np.ndarray
    truth: np.ndarray
    empty_pixels: int
    off_sample_steps: int
    lines_done: int
    height_sensor_trace: Optional[np.ndarray] = None
    height_sensor_retrace: Optional[np.ndarray] = None
    deflection_trace: Optional[np.ndarray] = None
    deflection_retrace: Optional[np.ndarray] = None
    free_trace: Optional[np.ndarray] = None
    free_retrace: Optional[np.ndarray] = None
    amplitude_trace: Optional[np.ndarray] = None
    amplitude_retrace: Optional[np.ndarray] = None
    phase_trace: Optional[np.ndarray] = None
    phase_retrace: Optional[np.ndarray] = None
    pinned_trace: Optional[np.ndarray] = None
    pinned_retrace: Optional[np.ndarray] = None
    offset: Tuple[float, float] = (0.0, 0.0)
    sample_no_tip: Optional[np.ndarray] = None

    @property
    def z_loop(self) -> bool:
        """Return whether the heights are the z loop's, not read directly."""
        return self.height_sensor_trace is not None

    @property
    def tapping(self) -> bool:
        """Return whether the z loop held the tapping lever's amplitude."""
        return self.amplitude_trace is not None

    @property
    def size(self) -> Tuple[float, float]:
        """Return the imaged area ``(x, y)`` (m): the lines done, at full width."""
        dx, dy = self.raster.pixel_size
        return self.raster.size_x, self.lines_done * dy

    @property
    def origin(self) -> Tuple[float, float]:
        """Return where the image's top-left corner lies on the sample ``(x, y)`` (m).

        Row 0 (the first line) is at the top, as Gwyddion draws it: the corner is the
        scan's centre on the sample (``offset``) less half the scan's size.
        """
        return (self.offset[0] - 0.5 * self.raster.size_x,
                self.offset[1] - 0.5 * self.raster.size_y)

    def lost_contact(self, trace: bool = True) -> Optional[np.ndarray]:
        """Return the mask of pixels the tip was free (or pinned) for half their readings."""
        free = self.free_trace if trace else self.free_retrace
        if free is None:
            return None
        pinned = self.pinned_trace if trace else self.pinned_retrace
        if pinned is not None:
            free = free + pinned            # the two exclude each other at every step
        return (free >= 0.5).astype(float)

    def channels(self) -> List[Channel]:
        """Return the channels in file order; channel 0 is the trace height.

        With the z loop the heights are the z command's, masked where contact was lost,
        followed by the z sensor's heights and the deflection error.
        """
        if not self.z_loop:
            heights = [Channel('Height (trace)', self.height_trace),
                       Channel('Height (retrace)', self.height_retrace)]
        else:
            assert self.height_sensor_trace is not None and self.height_sensor_retrace is not None
            heights = [Channel('Height (trace)', self.height_trace,
                               mask=self.lost_contact(True)),
                       Channel('Height (retrace)', self.height_retrace,
                               mask=self.lost_contact(False)),
                       Channel('Height, z sensor (trace)', self.height_sensor_trace),
                       Channel('Height, z sensor (retrace)', self.height_sensor_retrace)]
            if self.tapping:
                assert self.amplitude_trace is not None and self.amplitude_retrace is not None
                assert self.phase_trace is not None and self.phase_retrace is not None
                heights += [Channel('Amplitude error (trace)', self.amplitude_trace,
                                    signed=True),
                            Channel('Amplitude error (retrace)', self.amplitude_retrace,
                                    signed=True),
                            Channel('Phase (trace)', self.phase_trace, unit='rad'),
                            Channel('Phase (retrace)', self.phase_retrace, unit='rad')]
            else:
                assert self.deflection_trace is not None and self.deflection_retrace is not None
                heights += [Channel('Deflection error (trace)', self.deflection_trace,
                                    signed=True),
                            Channel('Deflection error (retrace)', self.deflection_retrace,
                                    signed=True)]
        return heights + [
                Channel('X error (trace)', self.x_error_trace, signed=True),
                Channel('X error (retrace)', self.x_error_retrace, signed=True),
                Channel('Y error (trace)', self.y_error_trace, signed=True),
                Channel('Y error (retrace)', self.y_error_retrace, signed=True),
                Channel('Height (sample, undistorted)', self.truth)] + (
                [] if self.sample_no_tip is None else
                [Channel('Height (sample, no tip)', self.sample_no_tip)])


class ImageAccumulator:
    """Bin each step's reading into its pixel; see the module docstring.

    Feed the steps in order (:meth:`add`, any chunking: the z noise is drawn in
    step order from ``height.seed``), then take :meth:`images`.  With ``z_loop`` every
    :meth:`add` brings the z loop's quantities of ``mode`` (:data:`Z_QUANTITIES`,
    :data:`TAPPING_QUANTITIES`) and no noise is drawn.
    """

    def __init__(self, raster: Raster, sample: Sample, *, offset: Tuple[float, float],
                 placement: str = 'reference', coupling: Tuple[float, float] = (0.0, 0.0),
                 noise_rms: float = 0.0, seed: int = 1, z_loop: bool = False,
                 mode: str = 'contact', tip: Optional[Tip] = None, drift: Optional[Drift] = None,
                 tilt: Tuple[float, float] = (0.0, 0.0)) -> None:
        """Set up empty images; ``coupling = (c_yx, c_xy)``, ``offset`` on the sample (m).

        ``tip``: the tip's shape (:mod:`afm_controllers.scan.tip`); the readings, the z
        loop and the undistorted image follow the surface its apex touches.  ``drift``
        moves the tip over the sample and the surface under it with time, ``tilt``
        (m/m) slants the sample (:mod:`afm_controllers.scan.drift`).
        """
        if placement not in PLACEMENTS:
            raise ScanError(f'image.placement must be one of {", ".join(PLACEMENTS)}, '
                            f'got {placement!r}')
        if not (np.isfinite(noise_rms) and noise_rms >= 0):
            raise ScanError(f'height.noise_rms must be >= 0 m, got {noise_rms!r}')
        self.raster, self.sample = raster, sample
        self.tip_shape = tip if tip is not None else Tip()
        # What the apex follows: the sample dilated by the tip (the sample for a point).
        self.touched = tip_surface(sample, self.tip_shape)
        self.drift = drift if drift is not None and not drift.none else None
        self.tilt = (float(tilt[0]), float(tilt[1]))
        for name, slope in zip(('tilt.x', 'tilt.y'), self.tilt):
            if not (np.isfinite(slope) and abs(slope) <= 1.0):
                raise ScanError(f'{name} must be a slope within +-1 (m/m), got {slope!r}')
        self.offset = (float(offset[0]), float(offset[1]))
        self.placement = placement
        self.coupling = (float(coupling[0]), float(coupling[1]))
        self.noise_rms = float(noise_rms)
        self._rng = np.random.default_rng(seed)
        if mode not in _Z_MODES:
            raise ScanError(f'scan.mode must be one of {", ".join(_Z_MODES)}, got {mode!r}')
        self.z_loop = bool(z_loop)
        self._z_quantities = _Z_MODES[mode] if z_loop else ()
        self._quantities = _QUANTITIES + self._z_quantities[1:]
        cells = raster.lines * raster.pixels
        self._sums: Dict[Tuple[str, bool], np.ndarray] = {
            (q, trace): np.zeros(cells) for q in self._quantities for trace in (True, False)}
        self._counts = {trace: np.zeros(cells) for trace in (True, False)}
        self.off_sample_steps = 0
        self.steps = 0

    def tip(self, x_true: np.ndarray, y_true: np.ndarray,
            k: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
        """Return the tip's sample coordinates (m) from the stages' true displacements.

        ``k``: the steps (their drift); needed when the tip drifts.
        """
        c_yx, c_xy = self.coupling
        r = self.raster
        x_tip = x_true + c_yx * y_true - r.centre_x
        y_tip = y_true + c_xy * x_true - r.centre_y
        sx, sy = self.offset[0] + x_tip, self.offset[1] + y_tip
        if self.drift is not None:
            dx, dy, _ = self.drift.at(self._time(k))
            sx, sy = sx + dx, sy + dy
        return sx, sy

    def _time(self, k: Optional[np.ndarray]) -> np.ndarray:
        if k is None:
            raise ScanError('a drifting tip needs the steps it is at')
        return np.asarray(k, dtype=np.int64) * self.raster.period

    def _plane(self, sx: np.ndarray, sy: np.ndarray) -> np.ndarray:
        """Return the tilt's height (m) at sample coordinates, about the sample's centre."""
        return (self.tilt[0] * (sx - 0.5 * self.sample.width)
                + self.tilt[1] * (sy - 0.5 * self.sample.length))

    def _height(self, sample: Sample, sx: np.ndarray, sy: np.ndarray) -> np.ndarray:
        """Return ``sample``'s height (m) at sample coordinates, tilted (no drift)."""
        h = sample.heights(sx, sy)
        return h + self._plane(sx, sy) if self.tilt != (0.0, 0.0) else h

    def surface(self, x_true: np.ndarray, y_true: np.ndarray,
                k: Optional[np.ndarray] = None) -> np.ndarray:
        """Return the height (m) the tip's apex rests at: what the z loop follows.

        ``k``: the steps (the drift's time); needed when the tip drifts.
        """
        sx, sy = self.tip(np.asarray(x_true, float), np.asarray(y_true, float), k)
        return self._apex_height(sx, sy, k)

    def _apex_height(self, sx: np.ndarray, sy: np.ndarray,
                     k: Optional[np.ndarray]) -> np.ndarray:
        """Return the touched surface's height (m) at the tip's sample coordinates, drifted."""
        h = self._height(self.touched, sx, sy)
        if self.drift is not None:
            h = h + self.drift.at(self._time(k))[2]
        return h

    def add(self, k: np.ndarray, x_ref: np.ndarray, y_ref: np.ndarray, x_meas: np.ndarray,
            y_meas: np.ndarray, x_true: np.ndarray, y_true: np.ndarray,
            z: Optional[Mapping[str, np.ndarray]] = None) -> np.ndarray:
        """Image the steps ``k`` (consecutive, in order); return their heights (m).

        ``z``: the z loop's quantities of the same steps (with ``z_loop``).
        """
        k = np.asarray(k, dtype=np.int64)
        if (z is not None) != self.z_loop:
            raise ScanError('the z loop\'s values are imaged exactly when the z loop is closed')
        if k.size == 0:
            return np.empty(0)
        if k[0] != self.steps:
            raise ScanError(f'steps must be imaged in order: expected step {self.steps}, '
                            f'got {int(k[0])}')
        self.steps += k.size
        r, s = self.raster, self.touched
        sx, sy = self.tip(np.asarray(x_true, float), np.asarray(y_true, float), k)
        line, phi = r.phase(k)
        # Off the sample while imaging (the lead-in starts from rest, wherever that is).
        self.off_sample_steps += int(np.count_nonzero(
            (line >= 0) & ((sx < 0) | (sx > s.width) | (sy < 0) | (sy > s.length))))
        if z is not None:
            z_values = {q: np.asarray(z[q], dtype=float) for q in self._z_quantities}
            heights = z_values['height']
        else:
            heights = self._apex_height(sx, sy, k)
            if self.noise_rms > 0:
                heights = heights + self.noise_rms * self._rng.standard_normal(k.size)
        tip_x = sx - self.offset[0]
        tip_y = sy - self.offset[1]
        if self.placement == 'reference':
            bx, by = np.asarray(x_ref) - r.centre_x, np.asarray(y_ref) - r.centre_y
            row = np.where(line < r.lines, line, -1)
        else:
            bx, by = np.asarray(x_meas) - r.centre_x, np.asarray(y_meas) - r.centre_y
            row = np.where(line >= 0, r.rows(by), -1)
        col = r.columns(bx)
        valid = (line >= 0) & (row >= 0) & (row < r.lines) & (col >= 0) & (col < r.pixels)
        cell = row * r.pixels + col
        cells = r.lines * r.pixels
        values = {'height': heights, 'x_error': bx - tip_x, 'y_error': by - tip_y}
        if z is not None:
            values.update((q, z_values[q]) for q in self._z_quantities[1:])
        for trace in (True, False):
            sel = valid & ((phi < 0.5) if trace else (phi >= 0.5))
            idx = cell[sel]
            self._counts[trace] += np.bincount(idx, minlength=cells)
            for q in self._quantities:
                self._sums[(q, trace)] += np.bincount(idx, weights=values[q][sel],
                                                      minlength=cells)
        return heights

    def images(self, lines_done: int) -> ScanImages:
        """Return the images of the first ``lines_done`` lines (rows)."""
        r = self.raster
        if not 1 <= lines_done <= r.lines:
            raise ScanError(f'no image: {lines_done} of {r.lines} lines were scanned')
        shape = (r.lines, r.pixels)
        out: Dict[str, np.ndarray] = {}
        empty = 0
        for trace in (True, False):
            count = self._counts[trace].reshape(shape)[:lines_done]
            empty += int(np.count_nonzero(count == 0))
            with np.errstate(invalid='ignore', divide='ignore'):
                for q in self._quantities:
                    mean = self._sums[(q, trace)].reshape(shape)[:lines_done] / count
                    out[f'{q}_{"trace" if trace else "retrace"}'] = fill_empty(mean)
        xc, yc = r.pixel_centres()
        # The undistorted image as a perfect scanner forms it: each pixel the mean of
        # readings spread evenly across it in x, at its row's y.
        sub = (np.arange(_SUBSAMPLES) + 0.5) / _SUBSAMPLES - 0.5
        xs = (xc[:, None] + sub[None, :] * r.pixel_size[0]).ravel()

        def perfect(sample: Sample) -> np.ndarray:
            gx, gy = np.meshgrid(self.offset[0] + xs, self.offset[1] + yc[:lines_done])
            fine = self._height(sample, gx, gy)
            return fine.reshape(lines_done, r.pixels, _SUBSAMPLES).mean(axis=2)
        truth = perfect(self.touched)
        if self.touched is not self.sample:
            out['sample_no_tip'] = perfect(self.sample)
        return ScanImages(raster=r, truth=truth, empty_pixels=empty,
                          off_sample_steps=self.off_sample_steps, lines_done=lines_done,
                          offset=self.offset, **out)

    def seen(self, images: ScanImages) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the undistorted image at the tip's true ``y``, true ``x``, and both.

        Each pixel as :meth:`images` forms the undistorted one, but with the tip's mean
        position error of the trace taken off: ``(x_j, y_i - e_y)`` for the rows,
        ``(x_j - e_x, y_i)`` for the columns, ``(x_j - e_x, y_i - e_y)`` for the heights
        the trace would show with a perfect z.  A row that differs from the undistorted
        image's was read on other features than it shows (the slow axis by a pillar's
        side): the metrics do not register it.  The third is what each line's height is
        aligned to (:mod:`.image_metrics`).
        """
        r = self.raster
        lines = images.lines_done
        xc, yc = r.pixel_centres()
        sub = ((np.arange(_SUBSAMPLES) + 0.5) / _SUBSAMPLES - 0.5) * r.pixel_size[0]
        shape = (lines, r.pixels, _SUBSAMPLES)
        x = np.broadcast_to(xc[None, :, None] + sub[None, None, :], shape)
        y = np.broadcast_to(yc[:lines, None, None], shape)

        def render(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
            px = self.offset[0] + x - dx[..., None]
            py = self.offset[1] + y - dy[..., None]
            return self._height(self.touched, px, py).mean(axis=2)
        zero = np.zeros((lines, r.pixels))
        ex, ey = np.nan_to_num(images.x_error_trace), np.nan_to_num(images.y_error_trace)
        return render(zero, ey), render(ex, zero), render(ex, ey)
