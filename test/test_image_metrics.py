"""Image metrics registered on the truth: known distortions, several pitches, files, rough.

Each imposed distortion maps where the instrument believes the tip is to where it really
is, so the expected figures are known in closed form: a constant offset ``c`` (believed
minus true) puts every feature ``c`` off, and a lag of ``l`` in the direction of motion
puts the retrace ``2 l`` from the trace.  The metrics must find them, or say they cannot.
"""

import math

import numpy as np
import pytest

from afm_controllers.scan.engine import run_scan, scan_metrics
from afm_controllers.scan.image_metrics import has_plateaus, image_metrics
from afm_controllers.scan.imaging import ImageAccumulator
from afm_controllers.scan.raster import Raster
from afm_controllers.scan.samples import GriddedSample, LineGrating, PillarGrating
from afm_controllers.scan.samples import rough_surface
from afm_controllers.scan.schema import load_scan

SCAN = dict(size_x=12e-6, size_y=12e-6, pixels=240, lines=24, line_rate=5.0, period=1e-4,
            overscan=0.1, lead_in=0.1, centre_x=20e-6, centre_y=20e-6)


def _image(raster, sample, distort):
    acc = ImageAccumulator(raster, sample, offset=(sample.width / 2, sample.length / 2))
    k = np.arange(raster.steps)
    x, y = raster.references(k)
    xt, yt = distort(x, y)
    acc.add(k, x, y, xt, yt, xt, yt)
    im = acc.images(raster.lines)
    return im, acc.seen(im)


def _metrics(imaged, raster, pitch):
    im, seen = imaged
    errors = {'x_trace': im.x_error_trace, 'x_retrace': im.x_error_retrace,
              'y_trace': im.y_error_trace, 'y_retrace': im.y_error_retrace}
    return image_metrics(im.height_trace, im.height_retrace, im.truth, raster.pixel_size,
                         sample_pitch=pitch, errors=errors, seen=seen)


def _lagged(offset, lag):
    """Return a distortion: the tip ``offset`` behind the belief, ``lag`` more against motion."""
    def distort(x, y):
        forward = np.gradient(x) >= 0
        return x - offset - np.where(forward, lag, -lag), y
    return distort


@pytest.mark.parametrize('pitch', [1e-6, 2e-6, 3e-6])
@pytest.mark.parametrize('pitches', [0.0, 0.45, 0.9, 1.5, 2.0])
def test_features_are_found_where_they_are_with_errors_up_to_two_pitches(pitch, pitches):
    r = Raster(**SCAN)
    grating = PillarGrating(pitch=pitch, duty=0.5, step_height=1e-7, width=60e-6,
                            length=60e-6)
    offset, lag = pitches * pitch, 0.1 * pitch
    m = _metrics(_image(r, grating, _lagged(offset, lag)), r, pitch)
    dx = r.pixel_size[0]
    assert m['x_features_reliable'], m['x_features_reason']
    # The trace (which the features are measured on) is offset + lag off, the retrace
    # offset - lag (believed minus true): 2 lag apart.
    assert m['x_feature_error_rms_m'] == pytest.approx(offset + lag, abs=0.2 * dx)
    assert m['x_feature_error_max_m'] == pytest.approx(offset + lag, abs=0.6 * dx)
    assert m['trace_retrace_offset_m'] == pytest.approx(-2 * lag, abs=0.3 * dx)
    assert m['trace_retrace_reason'] == ''
    if math.isnan(m['x_pitch_m']):
        # Two pitches off on a four-pitch field: one rising feature a row is left in view.
        assert pitches * pitch > 0.4 * 12e-6 and 'fewer than two' in m['x_pitch_reason']
        return
    # Edges located to a fraction of a pixel, over the span of the features fitted.
    assert m['x_pitch_error_pct'] == pytest.approx(0.0, abs=100 * dx / (12e-6 - pitch))


def test_a_stretched_scan_beyond_half_a_pitch_keeps_its_pitch_and_features():
    # The tip goes 30% farther than believed from the centre: the outer features are
    # more than half a pitch from where the image shows them, where the nearest edge
    # is already the wrong one.
    r = Raster(**SCAN)
    grating = PillarGrating(pitch=2e-6, duty=0.5, step_height=1e-7, width=60e-6,
                            length=60e-6)
    imaged = _image(r, grating, lambda x, y: (20e-6 + 1.3 * (x - 20e-6), y))
    m = _metrics(imaged, r, 2e-6)
    assert m['x_features_reliable'], m['x_features_reason']
    dx = r.pixel_size[0]
    assert m['x_pitch_error_pct'] == pytest.approx(100 * (1 / 1.3 - 1), abs=0.3)
    # A feature s from the centre is imaged at s / 1.3: 0.3 / 1.3 of s off.
    from afm_controllers.scan.image_metrics import mid_level
    im = imaged[0]
    centre = 0.5 * r.size_x
    seen = [abs(s - centre) for row in im.truth for s in _features(row, dx, mid_level(im.truth))
            if abs(s - centre) * 1 / 1.3 < centre]
    assert 0.3 / 1.3 * max(seen) > 1e-6                          # beyond half a pitch
    assert m['x_feature_error_max_m'] == pytest.approx(0.3 / 1.3 * max(seen), abs=0.5 * dx)


def test_a_row_the_tip_left_to_a_neighbour_is_not_measured_and_not_counted_wrong():
    # The slow axis 1.2 rows off: rows by a pillar's side read the row the tip was on.
    r = Raster(**SCAN)
    grating = PillarGrating(pitch=3e-6, duty=0.5, step_height=1e-7, width=60e-6,
                            length=60e-6)
    dy = r.pixel_size[1]
    m = _metrics(_image(r, grating, lambda x, y: (x, y - 1.2 * dy)), r, 3e-6)
    assert m['x_features_reliable'] and m['x_rows_skipped'] > 0
    # The rows measured image their features where they are, to the sampling of a pixel.
    assert m['x_feature_error_max_m'] < 0.25 * r.pixel_size[0]
    # And y measures the columns' 1.2-row offset itself, to the row each line samples.
    assert m['y_features_reliable'], m['y_features_reason']
    assert m['y_feature_error_rms_m'] == pytest.approx(1.2 * dy, abs=0.5 * dy)


def test_a_sample_from_a_file_with_irregular_features_is_measured():
    # Pillars of random sizes at random places (no pitch): registered all the same.
    rng = np.random.default_rng(5)
    dx = 25e-9
    values = np.zeros((1600, 1600))
    for _ in range(60):
        i, j = rng.integers(0, 1500, 2)
        w, h = rng.integers(20, 80, 2)
        values[i:i + h, j:j + w] = 80e-9
    sample = GriddedSample.from_grid(values, dx, dx, name='particles.gwy')
    r = Raster(**SCAN)
    m = _metrics(_image(r, sample, _lagged(0.9e-6, 0.1e-6)), r, None)
    assert m['x_features_reliable'], m['x_features_reason']
    assert m['x_feature_error_rms_m'] == pytest.approx(1.0e-6, abs=0.3 * r.pixel_size[0])
    assert m['trace_retrace_offset_m'] == pytest.approx(-0.2e-6, abs=0.3 * r.pixel_size[0])


def test_a_rough_surface_has_no_features_and_its_offset_comes_from_the_correlation():
    r = Raster(**SCAN)
    rough = rough_surface(5e-9, 0.5e-6, width=40e-6, length=40e-6, pixel=25e-9)
    imaged = _image(r, rough, _lagged(0.3e-6, 0.1e-6))
    assert not has_plateaus(imaged[0].truth)
    m = _metrics(imaged, r, None)
    assert not m['x_features_reliable'] and 'no plateaus' in m['x_features_reason']
    assert math.isnan(m['x_feature_error_max_m']) and math.isnan(m['x_pitch_m'])
    assert m['trace_retrace_offset_m'] == pytest.approx(-0.2e-6, abs=0.3 * r.pixel_size[0])


def test_an_image_that_shows_no_feature_of_the_sample_says_so():
    r = Raster(**SCAN)
    grating = LineGrating(pitch=2e-6, duty=0.5, step_height=1e-7, width=60e-6, length=60e-6)
    im, _ = _image(r, grating, lambda x, y: (x, y))
    noise = 0.5e-7 + 30e-9 * np.random.default_rng(1).standard_normal(im.height_trace.shape)
    m = image_metrics(noise, noise, im.truth, r.pixel_size, sample_pitch=2e-6)
    assert not m['x_features_reliable']
    assert 'image no feature' in m['x_features_reason'] or 'registered' in \
        m['x_features_reason']
    assert math.isnan(m['x_feature_error_rms_m'])
    # A line grating has no edges along y: nothing to say there, nothing wrong either.
    assert m['y_features_in_view'] == 0


def _crossing(true_at, centres, s):
    """Return the believed position where the tip really crossed ``s``, if it did once."""
    side = np.sign(true_at - s)
    i = np.flatnonzero(side[1:] != side[:-1])
    if i.size != 1:
        return None                             # never, or back and forth: no one answer
    i = int(i[0])
    f = (s - true_at[i]) / (true_at[i + 1] - true_at[i])
    return centres[i] + f * (centres[i + 1] - centres[i])


def _features(row, dx, level):
    from afm_controllers.scan.image_metrics import edges
    return np.concatenate([edges(row, dx, level, True), edges(row, dx, level, False)])


def _true_feature_errors(im, dx):
    """Return the truth's feature errors: where the tip really crossed each feature.

    From the position-error image alone (the simulator's truth, not the heights): for
    each feature ``s`` of a row of the undistorted image, the believed position ``b``
    with ``b - e(b) = s``, and ``e(b)`` there.
    """
    from afm_controllers.scan.image_metrics import mid_level
    level = mid_level(im.truth)
    centres = (np.arange(im.truth.shape[1]) + 0.5) * dx
    out = []
    for row, err in zip(im.truth, im.x_error_trace):
        for s in _features(row, dx, level):
            b = _crossing(centres - err, centres, s)
            if b is not None:
                out.append(float(np.interp(b, centres, err)))
    return np.array(out)


def _retrace_truth(im, dx):
    """Return the median over features of ``e_retrace - e_trace`` where each crossed it."""
    from afm_controllers.scan.image_metrics import mid_level
    level = mid_level(im.truth)
    centres = (np.arange(im.truth.shape[1]) + 0.5) * dx
    out = []
    for row, e_tr, e_re in zip(im.truth, im.x_error_trace, im.x_error_retrace):
        for s in _features(row, dx, level):
            b = [_crossing(centres - e, centres, s) for e in (e_tr, e_re)]
            if None not in b:
                out.append(np.interp(b[1], centres, e_re) - np.interp(b[0], centres, e_tr))
    return float(np.median(out))


@pytest.mark.parametrize('controller, filt, rate, pixels', [
    ('hinf', 'model', 1.0, 128), ('hinf', 'model', 10.0, 128), ('hinf', 'model', 20.0, 128),
    ('pi', 'model', 10.0, 128), ('pi', 'linear', 10.0, 128), ('pi', 'linear', 50.0, 64),
    ('hinf', 'model', 50.0, 64), ('none', 'linear', 1.0, 128)])
def test_the_scans_figures_agree_with_the_truth_or_say_they_cannot(controller, filt,
                                                                   rate, pixels):
    from pathlib import Path
    scan = str(Path(__file__).resolve().parents[1] / 'config' / 'scan.yaml')
    setup = load_scan(scan, overrides={'scan.lines': 16, 'scan.pixels': pixels,
                                       'scan.line_rate': rate, 'scan.lead_in': 0.2},
                      controller=controller, filter_kind=filt)
    run = run_scan(setup, workers=2)
    m = scan_metrics(run, setup)
    im = run.images
    dx = setup.raster.pixel_size[0]
    truth = _true_feature_errors(im, dx)
    # The verdict covers every direction the sample has edges along.
    assert m['features_reliable'] == (m['x_features_reliable'] and (
        m['y_features_reliable'] or not m['y_features_present']))
    if not m['x_features_reliable']:
        assert m['x_features_reason'] and math.isnan(m['x_feature_error_rms_m'])
        return
    # Within 10% (or 10 nm), or the half pixel an edge is located to.
    tolerance = max(10e-9, 0.1 * np.sqrt(np.mean(truth ** 2)), 0.5 * dx)
    assert m['x_feature_error_rms_m'] == pytest.approx(np.sqrt(np.mean(truth ** 2)),
                                                       abs=tolerance)
    assert m['x_feature_error_p95_m'] == pytest.approx(np.percentile(np.abs(truth), 95),
                                                       abs=max(tolerance, 0.5 * dx))
    # Trace-retrace: the retrace's error minus the trace's, at the features.
    if m['trace_retrace_reason'] == '':
        expected = _retrace_truth(im, dx)
        assert m['trace_retrace_offset_m'] == pytest.approx(
            expected, abs=max(10e-9, 0.1 * abs(expected), 0.5 * dx))
