"""The virtual scan's ROS-free parts: samples, files, raster, image formation, metrics."""

import numpy as np
import pytest

from afm_controllers.errors import ScanError
from afm_controllers.scan.gwyddion import read_gwy, read_sample, write_gsf, write_gwy
from afm_controllers.scan.image_metrics import image_metrics
from afm_controllers.scan.imaging import ImageAccumulator, fill_empty
from afm_controllers.scan.raster import Raster
from afm_controllers.scan.samples import (GriddedSample, LineGrating, PillarGrating, Step,
                                          rough_surface)
from afm_controllers.scan.gwyddion import Channel


# -- samples ------------------------------------------------------------------------------
def test_gratings_have_their_pitch_duty_and_height():
    g = PillarGrating(pitch=3e-6, duty=0.5, step_height=1e-7)
    x = np.linspace(0, 30e-6, 30001)
    row = g.heights(x, np.full_like(x, 0.75e-6))           # through a row of pillars
    assert np.mean(row == 1e-7) == pytest.approx(0.5, abs=1e-3)
    gap = g.heights(x, np.full_like(x, 2.25e-6))           # between two rows of pillars
    assert np.all(gap == 0.0)
    lines = LineGrating(pitch=2e-6, duty=0.25, step_height=5e-8)
    assert np.mean(lines.heights(x, 0 * x) > 0) == pytest.approx(0.25, abs=1e-3)
    assert Step(step_height=1e-8).heights(np.array([14.9e-6, 15.1e-6]),
                                          np.zeros(2)).tolist() == [0.0, 1e-8]


def test_a_gridded_sample_interpolates_bilinearly_between_pixel_centres():
    plane = lambda x, y: 2.0 * x + 3.0 * y                               # noqa: E731
    dx, dy = 0.1, 0.2
    xc, yc = (np.arange(20) + 0.5) * dx, (np.arange(10) + 0.5) * dy
    s = GriddedSample.from_grid(plane(xc[None, :], yc[:, None]), dx, dy)
    rng = np.random.default_rng(0)
    x, y = rng.uniform(xc[0], xc[-1], 500), rng.uniform(yc[0], yc[-1], 500)
    # Bilinear interpolation is exact on a plane.
    assert np.allclose(s.heights(x, y), plane(x, y), rtol=0, atol=1e-12)
    assert (s.width, s.length) == pytest.approx((2.0, 2.0))


def test_the_rough_surface_has_its_rms_and_correlation_length():
    s = rough_surface(rms=5e-9, correlation_length=0.5e-6, width=40e-6, length=40e-6,
                      pixel=50e-9, seed=3)
    z = s.values
    assert np.sqrt(np.mean(z ** 2)) == pytest.approx(5e-9, rel=1e-9)
    # Autocorrelation exp(-r^2 / L^2): at r = L it is 1/e.
    lag = 10                                                     # 10 x 50 nm = L
    c = np.mean(z[:, :-lag] * z[:, lag:]) / np.mean(z ** 2)
    assert c == pytest.approx(np.exp(-1.0), abs=0.05)
    again = rough_surface(rms=5e-9, correlation_length=0.5e-6, width=40e-6, length=40e-6,
                          pixel=50e-9, seed=3)
    assert np.array_equal(again.values, z)


def test_a_sample_file_is_read_with_its_physical_size(tmp_path):
    values = np.random.default_rng(1).uniform(0, 1e-7, (12, 16))
    write_gwy(str(tmp_path / 's.gwy'), [Channel('Height', values)], xreal=16e-6, yreal=6e-6)
    s = read_sample(str(tmp_path / 's.gwy'))
    assert (s.width, s.length) == pytest.approx((16e-6, 6e-6))
    assert np.array_equal(s.values, values)
    write_gsf(str(tmp_path / 's.gsf'), values, xreal=16e-6, yreal=6e-6)
    g = read_sample(str(tmp_path / 's.gsf'))
    assert np.allclose(g.values, values, rtol=1e-6) and g.pixel == pytest.approx((1e-6, 0.5e-6))
    np.save(tmp_path / 's.npy', values)
    assert read_sample(str(tmp_path / 's.npy'), pixel=2e-7).width == pytest.approx(3.2e-6)
    from PIL import Image
    levels = (values / 1e-7 * 65535).astype(np.uint16)
    Image.fromarray(levels).save(tmp_path / 's.png')
    p = read_sample(str(tmp_path / 's.png'), pixel=1e-6, height_range=1e-7)
    assert np.allclose(p.values, levels * (1e-7 / 65535))


@pytest.mark.parametrize('name, content, kwargs, match', [
    ('s.txt', b'1 2', {}, r"unknown sample file type '\.txt'; accepted: \.gwy"),
    ('s.gwy', b'GWYPjunk', {}, 'not a readable Gwyddion .gwy file'),
    ('s.npy', None, {}, 'give its pixel size'),
    ('s.png', None, {'pixel': 1e-6}, 'height of level 65535'),
    ('s.gsf', b'not a gsf\n', {}, 'not a readable Gwyddion Simple Field'),
    ('missing.gwy', False, {}, 'does not exist'),
])
def test_bad_sample_files_are_refused_with_the_reason(tmp_path, name, content, kwargs, match):
    path = tmp_path / name
    if content is None:
        if name.endswith('.npy'):
            np.save(path, np.zeros((4, 4)))
        else:
            from PIL import Image
            Image.fromarray(np.zeros((4, 4), np.uint16)).save(path)
    elif content is not False:
        path.write_bytes(content)
    with pytest.raises(ScanError, match=match):
        read_sample(str(path), **kwargs)


def test_a_gwy_channel_without_metres_is_refused(tmp_path):
    write_gwy(str(tmp_path / 'v.gwy'), [Channel('Phase', np.zeros((3, 3)), unit='deg')],
              xreal=1e-6, yreal=1e-6)
    with pytest.raises(ScanError, match="height unit 'deg'"):
        read_sample(str(tmp_path / 'v.gwy'))
    with pytest.raises(ScanError, match=r"no channel 'Height'; it has 0 \('Phase'\)"):
        read_sample(str(tmp_path / 'v.gwy'), channel='Height')


def test_write_gwy_refuses_to_overwrite(tmp_path):
    path = str(tmp_path / 'a.gwy')
    write_gwy(path, [Channel('Height (trace)', np.zeros((2, 2)))], xreal=1e-6, yreal=1e-6)
    with pytest.raises(ScanError, match='exists; refusing to overwrite'):
        write_gwy(path, [Channel('Height (trace)', np.ones((2, 2)))], xreal=1e-6, yreal=1e-6)
    assert read_gwy(path)[0].values.max() == 0.0


# -- raster -------------------------------------------------------------------------------
RASTER = dict(size_x=10e-6, size_y=4e-6, pixels=40, lines=8, line_rate=10.0, period=1e-4,
              overscan=0.1, lead_in=0.2, centre_x=20e-6, centre_y=15e-6)


def test_the_fast_axis_traces_and_retraces_the_widened_scan_at_constant_speed():
    r = Raster(**RASTER)
    k = np.arange(r.steps)
    x, y = r.references(k)
    line, phi = r.phase(k)
    assert (x[0], y[0]) == pytest.approx((0.0, 0.0), abs=1e-12)        # from rest
    scan = line >= 0
    assert x[scan].min() == pytest.approx(20e-6 - 6e-6)                 # 10 um + 2 x 10 %
    assert x[scan].max() == pytest.approx(20e-6 + 6e-6, abs=1e-12)
    trace = scan & (phi < 0.5)
    speed = np.diff(x)[trace[:-1] & trace[1:]] / r.period
    assert np.allclose(speed, 12e-6 / 0.05)                            # 12 um per half line
    # Staircase: one y per line, at the row's centre, in order.
    for j in range(r.lines):
        assert np.unique(y[line == j]) == pytest.approx(15e-6 - 2e-6 + (j + 0.5) * 0.5e-6)
    assert line.max() == r.lines - 1 and np.count_nonzero(line < 0) == r.lead_in_steps


def test_the_ramp_moves_y_one_row_per_line():
    r = Raster(**dict(RASTER, y_motion='ramp'))
    k = np.arange(r.steps)
    _, y = r.references(k)
    line, _ = r.phase(k)
    j = line == 3
    assert y[j].min() == pytest.approx(15e-6 - 2e-6 + 3 * 0.5e-6, abs=1e-9)
    assert y[j].max() == pytest.approx(15e-6 - 2e-6 + 4 * 0.5e-6, abs=1e-9)
    assert np.all(np.diff(y[j]) > 0)


def test_a_smooth_turnaround_rounds_the_reversals_outside_the_image_and_keeps_the_image():
    sharp, smooth = Raster(**RASTER), Raster(**dict(RASTER, turnaround='smooth'))
    k = np.arange(sharp.steps)
    (xs, ys), (x, y) = sharp.references(k), smooth.references(k)
    line, _ = sharp.phase(k)
    scan = line >= 0
    # Where the tip is over the image both rasters are the same, step for step.
    inside = scan & (np.abs(xs - 20e-6) <= 5e-6)
    assert np.array_equal(x[inside], xs[inside]) and np.array_equal(y[inside], ys[inside])
    # The reversal reaches 2/pi of the overscan (1 um here), with no corner: the largest
    # change of velocity a step is the cosine's peak acceleration, pi v / (2 phi_a T) dt^2.
    reach = 2.0 * 0.1 * 10e-6 / np.pi
    assert x[scan].max() == pytest.approx(20e-6 + 5e-6 + reach, rel=1e-6)
    v = 12e-6 / 0.05                                   # the trace's speed, m/s
    phi_a = 0.1 * 10e-6 / (4.0 * 6e-6)
    peak = np.pi * v / (2.0 * phi_a / sharp.line_rate) * sharp.period ** 2
    assert np.abs(np.diff(x[scan], 2)).max() == pytest.approx(peak, rel=0.02)
    assert np.abs(np.diff(xs[scan], 2)).max() > 10 * peak
    # The lead-in ends at rest where line 0 begins (the rounded reversal's apex).
    lead = sharp.lead_in_steps
    assert x[lead - 1] == pytest.approx(x[lead], abs=1e-12)
    # The staircase rises from row j to j + 1 out of the image, and only there.
    rows = 15e-6 - 2e-6 + (np.arange(smooth.lines) + 0.5) * 0.5e-6
    moving = scan & ~np.isin(y, rows)
    assert np.all(np.abs(x[moving] - 20e-6) > 5e-6) and np.count_nonzero(moving) > 0
    assert np.all(np.diff(y[scan]) >= 0)


@pytest.mark.parametrize('change, match', [
    (dict(turnaround='round'), r'scan.turnaround must be one of sharp, smooth'),
    (dict(turnaround='smooth', overscan=0.0), r'inside the overscan: scan.overscan must be > 0'),
    (dict(lines=0), r'scan.lines must be a whole number >= 2, got 0'),
    (dict(pixels=1), r'scan.pixels must be a whole number >= 2'),
    (dict(line_rate=-1.0), r'scan.line_rate must be a positive finite number \(lines/s\)'),
    (dict(line_rate=0.0), r'scan.line_rate must be a positive'),
    (dict(size_x=float('nan')), r'scan.size_x must be a positive finite number \(m\)'),
    (dict(overscan=2.0), r'scan.overscan must lie in \[0, 1\]'),
    (dict(y_motion='zigzag'), r'scan.y_motion must be one of staircase, ramp'),
    (dict(line_rate=400.0), r'control steps per pixel'),
])
def test_a_raster_that_cannot_be_scanned_is_refused(change, match):
    with pytest.raises(ScanError, match=match):
        Raster(**dict(RASTER, **change))


# -- image formation ----------------------------------------------------------------------
def _image(raster, sample, distort=lambda x, y: (x, y), placement='reference', noise=0.0,
           chunks=1):
    acc = ImageAccumulator(raster, sample, offset=(sample.width / 2, sample.length / 2),
                           placement=placement, noise_rms=noise, seed=3)
    k = np.arange(raster.steps)
    x, y = raster.references(k)
    xt, yt = distort(x, y)
    for part in np.array_split(k, chunks):
        acc.add(part, x[part], y[part], xt[part], yt[part], xt[part], yt[part])
    return acc.images(raster.lines)


SCAN = dict(size_x=12e-6, size_y=12e-6, pixels=120, lines=24, line_rate=5.0, period=1e-4,
            overscan=0.1, lead_in=0.1, centre_x=20e-6, centre_y=20e-6)
GRATING = PillarGrating(pitch=3e-6, duty=0.5, step_height=1e-7, width=20e-6, length=20e-6)


def _metrics(im, raster, pitch=3e-6):
    return image_metrics(im.height_trace, im.height_retrace, im.truth, raster.pixel_size,
                         sample_pitch=pitch)


def test_a_perfect_stage_images_the_sample_undistorted():
    r = Raster(**SCAN)
    im = _image(r, GRATING)
    m = _metrics(im, r)
    dx = r.pixel_size[0]
    assert m['x_feature_error_max_m'] < 0.1 * dx
    assert abs(m['x_pitch_error_pct']) < 0.1 and abs(m['y_pitch_error_pct']) < 0.5
    assert abs(m['trace_retrace_offset_m']) < 0.01 * dx
    assert np.max(np.abs(im.x_error_trace)) < 1e-15 and im.empty_pixels == 0


def test_the_metrics_recover_an_imposed_pitch_error():
    # The tip travels 2 % farther than commanded: features look 2 % closer.
    r = Raster(**SCAN)
    im = _image(r, GRATING, lambda x, y: (20e-6 + 1.02 * (x - 20e-6), y))
    m = _metrics(im, r)
    assert m['x_pitch_error_pct'] == pytest.approx(100 * (1 / 1.02 - 1), abs=0.1)
    assert abs(m['y_pitch_error_pct']) < 0.5
    assert np.mean(im.x_error_trace) == pytest.approx(0.0, abs=5e-9)


def test_the_metrics_recover_an_imposed_bow_and_a_trace_retrace_shift():
    r = Raster(**SCAN)
    bow = 200e-9

    def bowed(x, y):
        s = (y - 20e-6) / 6e-6                                  # -1..1 over the field
        return x + bow * s ** 2, y

    m = _metrics(_image(r, GRATING, bowed), r)
    # The fitted straight grid sits between the bow's middle and ends.
    assert 0.4 * bow < m['x_nonlinearity_m'] < 1.0 * bow

    def lag(x, y):
        # The tip lags the command by 150 nm in the direction of motion.
        forward = np.gradient(x) >= 0
        return x - np.where(forward, 150e-9, -150e-9), y

    m = _metrics(_image(r, GRATING, lag), r)
    assert m['trace_retrace_offset_m'] == pytest.approx(-300e-9, abs=0.15 * r.pixel_size[0])


def test_sensor_placement_puts_pixels_where_the_sensor_saw_the_tip():
    r = Raster(**SCAN)
    # The tip goes 2 % too far; a sensor that sees the truth puts every pixel right.
    im = _image(r, GRATING, lambda x, y: (20e-6 + 1.02 * (x - 20e-6), y), placement='sensor')
    m = _metrics(im, r)
    assert abs(m['x_pitch_error_pct']) < 0.1
    assert np.max(np.abs(im.x_error_trace)) == pytest.approx(0.0, abs=1e-15)


def test_the_image_does_not_depend_on_how_the_steps_are_chunked():
    r = Raster(**SCAN)
    one = _image(r, GRATING, noise=1e-9)
    many = _image(r, GRATING, noise=1e-9, chunks=7)
    assert np.array_equal(one.height_trace, many.height_trace)
    assert np.array_equal(one.height_retrace, many.height_retrace)


def test_empty_pixels_are_filled_from_their_row():
    a = np.array([[1.0, np.nan, 3.0], [np.nan, np.nan, np.nan], [5.0, 6.0, np.nan]])
    assert fill_empty(a).tolist() == [[1.0, 2.0, 3.0], [3.0, 4.0, 4.5], [5.0, 6.0, 6.0]]


def test_a_scan_off_the_sample_is_refused():
    with pytest.raises(ScanError, match='outside the sample'):
        GRATING.check_covers(-1e-6, 5e-6, 0, 5e-6)


def test_a_row_along_a_feature_edge_is_not_measured():
    # A row whose heights hover around the mid level crosses it at random: the
    # metrics skip it instead of reporting its spurious edges as misplaced features.
    r = Raster(**SCAN)
    im = _image(r, GRATING)
    trace = im.height_trace.copy()
    rows = np.flatnonzero(np.ptp(im.truth, axis=1) > 0)
    trace[rows[0]] = 0.5e-7 + 1e-9 * np.random.default_rng(0).standard_normal(r.pixels)
    m = image_metrics(trace, im.height_retrace, im.truth, r.pixel_size, sample_pitch=3e-6)
    assert m['x_rows_skipped'] >= 1
    assert m['x_feature_error_max_m'] < 0.1 * r.pixel_size[0]
