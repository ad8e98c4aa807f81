"""The tip's shape and the surface its apex follows: closed forms against brute force."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.errors import ScanError
from afm_controllers.scan.gwyddion import read_gwy
from afm_controllers.scan.image_metrics import edges
from afm_controllers.scan.samples import GriddedSample, LineGrating, PillarGrating, Step
from afm_controllers.scan.tip import MAX_FOOTPRINT, Tip, tip_surface

ROOT = Path(__file__).resolve().parents[1]
AFM_SCAN = str(Path(sys.executable).with_name('afm-scan'))
DEG = math.pi / 180

SHAPES = [Tip(radius=20e-9, half_angle=20 * DEG), Tip(radius=20e-9),
          Tip(half_angle=10 * DEG), Tip(radius=50e-9, half_angle=30 * DEG, apex='parabola')]


def brute_force(sample, tip, x, y, reach, n=201):
    """Return ``max_u z_s(x + u) - T(u)`` over a dense disc of offsets (Villarrubia eq. 8)."""
    u = np.linspace(-reach, reach, n)
    ux, uy = np.meshgrid(u, u)
    inside = np.hypot(ux, uy) <= reach
    ux, uy = ux[inside], uy[inside]
    t = tip.height(np.hypot(ux, uy))
    return np.array([np.max(sample.heights(px + ux, py + uy) - t) for px, py in zip(x, y)])


@pytest.mark.parametrize('tip', SHAPES, ids=lambda t: t.describe())
def test_the_tips_height_is_continuous_increasing_and_reach_inverts_it(tip):
    r = np.linspace(0.0, 200e-9, 4001)
    t = tip.height(r)
    finite = np.isfinite(t)
    assert t[0] == 0.0 and np.all(np.diff(t[finite]) >= 0)
    if tip.half_angle > 0:
        # Nowhere steeper than its cone, so no jump where the cone takes over the apex.
        slope = np.diff(t) / np.diff(r)
        assert slope.max() <= (1 + 1e-9) / math.tan(tip.half_angle)
        assert slope[-1] == pytest.approx(1 / math.tan(tip.half_angle))
    for depth in (1e-9, 10e-9, 50e-9, 100e-9):
        if tip.half_angle == 0 and depth > tip.radius:
            assert tip.reach(depth) == pytest.approx(tip.radius)   # the vertical side
            continue
        assert float(tip.height(np.array([tip.reach(depth)]))[0]) == pytest.approx(
            depth, rel=1e-9)


def test_a_sphere_on_a_cone_has_its_closed_form():
    R, a = 20e-9, 20 * DEG
    tip = Tip(radius=R, half_angle=a)
    # Tangent where the sphere's slope is the cone's: r = R cos a, T = R (1 - sin a).
    assert float(tip.height(np.array([R * math.cos(a)]))[0]) == pytest.approx(
        R * (1 - math.sin(a)))
    # Half height of a 100 nm edge: on the cone, 32.2 nm out.
    assert tip.reach(50e-9) == pytest.approx(
        R * math.cos(a) + (50e-9 - R * (1 - math.sin(a))) * math.tan(a))


@pytest.mark.parametrize('tip', SHAPES, ids=lambda t: t.describe())
def test_a_tip_over_a_step_images_the_closed_form_and_brute_force(tip):
    step = Step(step_height=100e-9, position=5e-6, width=10e-6, length=10e-6)
    surface = tip_surface(step, tip)
    x = 5e-6 - np.linspace(0.0, 80e-9, 41)
    y = np.full_like(x, 3e-6)
    ours = surface.heights(x, y)
    # The closed form: h - T(d) at a distance d before the edge, never below the base.
    assert np.allclose(ours, np.maximum(100e-9 - tip.height(5e-6 - x), 0.0), atol=1e-15)
    # Brute force over a grid of offsets misses the exact contact by at most its spacing.
    gap = ours - brute_force(step, tip, x, y, 100e-9, n=1601)
    assert gap.min() >= -1e-18 and gap.max() < 0.5e-9
    # On top of the step and far from it the tip reads the sample.
    assert surface.heights(np.array([6e-6, 1e-6]), np.array([1e-6, 1e-6])).tolist() == \
        [100e-9, 0.0]


def test_a_cone_over_a_narrow_line_images_a_trapezoid_of_its_width_plus_2_h_tan_a():
    a, h, w = 15 * DEG, 100e-9, 40e-9
    line = LineGrating(pitch=2e-6, duty=w / 2e-6, step_height=h, width=10e-6, length=10e-6)
    surface = tip_surface(line, Tip(half_angle=a))
    x = np.linspace(2e-6 - 100e-9, 2e-6 + w + 100e-9, 2001)
    profile = surface.heights(x, np.full_like(x, 1e-6))
    up = x[profile > 0]
    base = up.max() - up.min()
    assert base == pytest.approx(w + 2 * h * math.tan(a), abs=2 * (x[1] - x[0]))
    top = x[profile >= h - 1e-15]
    assert top.max() - top.min() == pytest.approx(w, abs=2 * (x[1] - x[0]))
    few = x[::50]
    gap = profile[::50] - brute_force(line, Tip(half_angle=a), few, np.full_like(few, 1e-6),
                                      50e-9, n=1601)
    assert gap.min() >= -1e-18 and gap.max() < 0.5e-9


def test_a_tip_over_pillars_rounds_their_corners_as_brute_force_does():
    tip = Tip(radius=30e-9, half_angle=25 * DEG)
    pillars = PillarGrating(pitch=1e-6, duty=0.5, step_height=80e-9, width=5e-6,
                            length=5e-6)
    surface = tip_surface(pillars, tip)
    rng = np.random.default_rng(3)
    # Points around a corner (1.5, 1.5) um, off it diagonally and along the sides.
    x = 1.5e-6 + rng.uniform(-10e-9, 70e-9, 30)
    y = 1.5e-6 + rng.uniform(-10e-9, 70e-9, 30)
    gap = surface.heights(x, y) - brute_force(pillars, tip, x, y, 80e-9, n=1201)
    assert gap.min() >= -1e-18 and gap.max() < 0.5e-9


def test_a_gridded_sample_is_dilated_on_its_grid_as_the_closed_form():
    tip = Tip(radius=20e-9, half_angle=20 * DEG)
    dx = 2e-9
    x = (np.arange(600) + 0.5) * dx
    values = np.tile(np.where(x >= 0.6e-6, 100e-9, 0.0), (8, 1))
    grid = GriddedSample.from_grid(values, dx, dx, name='step.gsf')
    exact = tip_surface(Step(step_height=100e-9, position=0.6e-6, width=1.2e-6,
                             length=8 * dx), tip)
    xs = np.linspace(0.5e-6, 0.7e-6, 501)
    ys = np.full_like(xs, 4 * dx)
    ours = tip_surface(grid, tip).heights(xs, ys)
    # The grid's own step is a pixel wide: the two agree to its slope over a pixel.
    assert np.max(np.abs(ours - exact.heights(xs, ys))) < 12e-9
    widen = xs[np.argmax(ours >= 50e-9)] - xs[np.argmax(exact.heights(xs, ys) >= 50e-9)]
    assert abs(widen) <= 1.5 * dx


@pytest.mark.parametrize('kwargs, match', [
    (dict(radius=-1e-9), r'tip.radius must be >= 0 \(m\), got -1e-09'),
    (dict(radius=float('nan')), 'tip.radius must be >= 0'),
    (dict(half_angle=math.pi / 2), r'tip.half_angle must lie in \[0, pi/2\) \(rad\)'),
    (dict(radius=1e-8, apex='cube'), 'tip.apex must be one of sphere, parabola'),
    (dict(radius=1e-8, apex='parabola'), 'a parabolic apex needs a cone'),
])
def test_bad_tips_are_refused_naming_what_is_accepted(kwargs, match):
    with pytest.raises(ScanError, match=match):
        Tip(**kwargs)


def test_a_tip_too_wide_for_a_fine_grid_is_refused_with_the_sizes():
    values = np.zeros((400, 400))
    values[:, 200:] = 1e-6
    grid = GriddedSample.from_grid(values, 1e-9, 1e-9)
    with pytest.raises(ScanError, match=f'more than {MAX_FOOTPRINT} points: use a smaller'):
        tip_surface(grid, Tip(radius=500e-9, half_angle=30 * DEG))


def _widths(image, dx, level):
    out = []
    for row in image:
        up, down = edges(row, dx, level, True), edges(row, dx, level, False)
        out += [down[down > u][0] - u for u in up if np.any(down > u)]
    return np.array(out)


def test_afm_scan_images_a_20_nm_tip_widening_the_pillars_by_the_closed_form(tmp_path):
    tip = Tip(radius=20e-9, half_angle=20 * DEG)
    out = tmp_path / 'scan'
    proc = subprocess.run(
        [AFM_SCAN, '--params', str(ROOT / 'config' / 'scan.yaml'), '--controller', 'pi',
         '--lines', '16', '--pixels', '256', '--size', '4e-6', '--line-rate', '2',
         '--set', 'scan.lead_in=0.2', '--set', 'tip.radius=20e-9',
         '--set', f'tip.half_angle={20 * DEG!r}', '--output', str(out), '--quiet'],
        capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    channels = {c.title: c.values for c in read_gwy(str(out / 'scan.gwy'))}
    dx = 4e-6 / 256
    perfect = _widths(channels['Height (sample, undistorted)'], dx, 50e-9)
    bare = _widths(channels['Height (sample, no tip)'], dx, 50e-9)
    assert perfect.size >= 6 and bare.size == perfect.size
    # Pillars 1.5 um wide, widened by 2 T^-1(h / 2) = 64.4 nm at half height.
    assert np.median(perfect - bare) == pytest.approx(2 * tip.reach(50e-9), abs=2e-9)
    # The scan itself images the tip's surface: its pillars as wide, to its own x error.
    trace = _widths(channels['Height (trace)'], dx, 50e-9)
    metrics = json.loads((out / 'metrics.json').read_text())
    assert abs(np.median(trace) - np.median(perfect)) <= 2 * metrics['x_position_error_max_m']
    report = (out / 'report.md').read_text()
    assert 'Tip: sphere apex of radius 20 nm on a cone of half-angle 20 deg' in report


def _tip_file(path, values, pixel):
    from afm_controllers.scan.gwyddion import write_gsf
    write_gsf(str(path), values, xreal=values.shape[1] * pixel, yreal=values.shape[0] * pixel,
              title='tip')
    return str(path)


def _on_grid(surface, sample):
    """Return ``surface`` at ``sample``'s pixel centres."""
    rows, cols = sample.values.shape
    dx, dy = sample.pixel
    return surface.render((np.arange(cols) + 0.5) * dx, (np.arange(rows) + 0.5) * dy)


def _gridded_step(dx=5e-9, cols=400, rows=9, at=200):
    values = np.zeros((rows, cols))
    values[:, at:] = 100e-9
    return GriddedSample.from_grid(values, dx, dx, name='step.gsf')


def test_a_tip_from_a_file_dilates_as_the_shape_it_was_made_from(tmp_path):
    from afm_controllers.scan.tip import tip_from
    shape = Tip(radius=30e-9, half_angle=25 * DEG)
    dx = 5e-9
    # The tip as Gwyddion's tip images hold it: apex up, at the field's highest point.
    o = (np.arange(61) - 30) * dx
    image = 150e-9 - np.minimum(shape.height(np.hypot(o[None, :], o[:, None])), 150e-9)
    tip = tip_from({'tip.file': _tip_file(tmp_path / 'tip.gsf', image, dx)})
    assert 'tip.gsf' in tip.describe() and not tip.is_point
    step = _gridded_step()
    ours = _on_grid(tip_surface(step, tip), step)
    exact = _on_grid(tip_surface(step, shape), step)
    # The file holds the shape at its pixels: the two agree to a pixel's slope.
    assert np.max(np.abs(ours - exact)) < 1 / math.tan(25 * DEG) * dx / 2 + 1e-12


def test_a_file_tips_sides_act_on_their_own_sides_of_the_sample(tmp_path):
    from afm_controllers.scan.tip import tip_from
    dx = 5e-9
    # A blade: material low only at +x of the apex (1 nm up over 20 nm), none at -x.
    image = np.full((3, 41), 0.0)
    image[:, 20] = 200e-9
    image[:, 21:] = 200e-9 - 1e-9 * (np.arange(20) + 1) / 20
    tip = tip_from({'tip.file': _tip_file(tmp_path / 'blade.gsf', image, dx)})
    step = _gridded_step()
    profile = _on_grid(tip_surface(step, tip), step)[4]
    # With the apex left of a step up, the tip's +x side rests on it: raised before it.
    assert profile[200 - 19] > 98e-9 and profile[200 - 25] < 1e-15
    down = GriddedSample.from_grid(100e-9 - step.values, dx, dx, name='down.gsf')
    # A step down, to the apex's right, is met by nothing on that side: as sharp as it is.
    assert np.allclose(_on_grid(tip_surface(down, tip), down)[4][200:], 0.0, atol=1e-15)


@pytest.mark.parametrize('params, match', [
    ({'tip.file': 'tip.npy'}, r'tip.file tip.npy: a tip is read from a file that carries its '
                              r'size: .gwy, .gsf'),
    ({'tip.file': 'missing.gsf'}, 'missing.gsf does not exist'),
])
def test_a_tip_file_that_cannot_be_read_is_refused(tmp_path, params, match):
    from afm_controllers.scan.tip import tip_from
    with pytest.raises(ScanError, match=match):
        tip_from({k: str(tmp_path / v) if k == 'tip.file' and v == 'missing.gsf' else v
                  for k, v in params.items()})


def test_a_file_tip_with_a_shape_too_or_a_grid_too_fine_is_refused(tmp_path):
    from afm_controllers.scan.tip import MAX_GRID, tip_from
    path = _tip_file(tmp_path / 'tip.gsf', np.ones((5, 5)) * 1e-9, 5e-9)
    with pytest.raises(ScanError, match='as tip.file or as tip.radius and tip.half_angle, not'):
        tip_from({'tip.file': path, 'tip.radius': 10e-9})
    pillars = PillarGrating(width=30e-6, length=30e-6)
    with pytest.raises(ScanError, match=f'6000 x 6000 of them, more than {MAX_GRID}: a tip '
                                        'file with coarser pixels'):
        tip_surface(pillars, tip_from({'tip.file': path}))


@pytest.mark.parametrize('kind', ['lines', 'pillars'])
def test_a_file_tip_over_a_built_in_grating_widens_it_as_the_closed_form(tmp_path, kind):
    from afm_controllers.scan.tip import tip_from
    shape = Tip(radius=20e-9, half_angle=20 * DEG)
    dx = 10e-9
    o = (np.arange(41) - 20) * dx
    image = 200e-9 - np.minimum(shape.height(np.hypot(o[None, :], o[:, None])), 200e-9)
    tip = tip_from({'tip.file': _tip_file(tmp_path / 'tip.gsf', image, dx)})
    cls = LineGrating if kind == 'lines' else PillarGrating
    grating = cls(pitch=1e-6, duty=0.5, step_height=100e-9, width=4e-6, length=4e-6)
    ours, exact = tip_surface(grating, tip), tip_surface(grating, shape)
    # Across a feature through its middle (y = 0.25 um): the widening at half height.
    xs = np.linspace(0.75e-6, 1.75e-6, 4001)
    ys = np.full_like(xs, 0.25e-6)
    step = xs[1] - xs[0]
    ours_width = np.count_nonzero(ours.heights(xs, ys) >= 50e-9) * step
    exact_width = np.count_nonzero(exact.heights(xs, ys) >= 50e-9) * step
    # The grating rendered at the tip's 10 nm pixels: within two of them.
    assert abs(ours_width - exact_width) <= 2 * dx
    assert exact_width == pytest.approx(0.5e-6 + 2 * shape.reach(50e-9), abs=2 * step)


def test_afm_scan_takes_a_tip_from_a_gwyddion_file_over_a_sample_file(tmp_path):
    from afm_controllers.scan.gwyddion import write_gsf
    dx = 25e-9
    heights = np.zeros((400, 600))
    heights[:, 300:] = 100e-9
    write_gsf(str(tmp_path / 'step.gsf'), heights, xreal=600 * dx, yreal=400 * dx)
    o = (np.arange(9) - 4) * dx
    cone = Tip(half_angle=30 * DEG)
    image = 200e-9 - np.minimum(cone.height(np.hypot(o[None, :], o[:, None])), 200e-9)
    _tip_file(tmp_path / 'cone.gsf', image, dx)
    out = tmp_path / 'scan'
    proc = subprocess.run(
        [AFM_SCAN, '--params', str(ROOT / 'config' / 'scan.yaml'), '--controller', 'pi',
         '--sample', 'step.gsf', '--size', '8e-6', '--lines', '4', '--pixels', '200',
         '--line-rate', '2', '--set', 'scan.lead_in=0.2', '--set', 'tip.file=cone.gsf',
         '--output', str(out), '--quiet'], capture_output=True, text=True, timeout=300,
        cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert 'Tip: from cone.gsf: 9 x 9 px' in (out / 'report.md').read_text()
    channels = {c.title: c.values for c in read_gwy(str(out / 'scan.gwy'))}
    perfect, bare = channels['Height (sample, undistorted)'], channels['Height (sample, no tip)']
    # The cone widens the step's foot: the undistorted image rises before the bare one.
    assert np.sum(perfect > 1e-9) > np.sum(bare > 1e-9)
