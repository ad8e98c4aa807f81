"""Drift and tilt: the tip wandering over the sample with time, a slanted sample, levelled."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.errors import ScanError
from afm_controllers.scan.drift import WALK_STEP, Drift
from afm_controllers.scan.engine import run_scan, scan_metrics
from afm_controllers.scan.gwyddion import read_gwy
from afm_controllers.scan.schema import load_scan

ROOT = Path(__file__).resolve().parents[1]
SCAN = str(ROOT / 'config' / 'scan.yaml')
AFM_SCAN = str(Path(sys.executable).with_name('afm-scan'))
#: 16 lines of 128 px over 20 um at 5 lines/s, PI on both axes: 3.4 s of scan.
BASE = {'scan.lines': 16, 'scan.pixels': 128, 'scan.line_rate': 5.0, 'scan.lead_in': 0.2}


def _scan(**overrides):
    setup = load_scan(SCAN, overrides={**BASE, **overrides}, controller='pi')
    run = run_scan(setup, workers=2)
    return setup, run, scan_metrics(run, setup)


def test_the_drift_is_steady_plus_a_walk_of_its_variance_and_one_number_per_step():
    d = Drift(rate=(2e-9, -1e-9, 3e-9), walk=(1e-9, 2e-9), seed=3, duration=100.0)
    t = np.linspace(0.0, 100.0, 100_001)
    x, y, z = d.at(t)
    # One step asked alone is the same number as in a block (the scanner node's way).
    for i in (0, 17, 54_321, 100_000):
        alone = [float(v[0]) for v in d.at(t[i:i + 1])]
        assert alone == [float(x[i]), float(y[i]), float(z[i])]
    # The walk: increments over tau independent, of variance sigma^2 tau.
    walk = x - 2e-9 * t
    steps = np.diff(walk[::int(WALK_STEP / (t[1] - t[0]))])
    assert np.std(steps) == pytest.approx(1e-9 * math.sqrt(WALK_STEP), rel=0.05)
    assert np.std(np.diff((z - 3e-9 * t)[::10])) == pytest.approx(
        2e-9 * math.sqrt(WALK_STEP), rel=0.05)
    # No walk: the steady rate alone, exactly.
    assert np.array_equal(Drift(rate=(2e-9, 0, 0)).at(t)[0], 2e-9 * t)


@pytest.mark.parametrize('kwargs, match', [
    (dict(rate=(float('nan'), 0.0, 0.0)), r'drift.x must be a finite rate \(m/s\)'),
    (dict(walk=(-1e-9, 0.0)), r'drift.walk must be >= 0 \(m/sqrt\(s\)\)'),
    (dict(walk=(0.0, float('inf'))), r'drift.walk_z must be >= 0'),
])
def test_bad_drift_is_refused_naming_what_is_accepted(kwargs, match):
    with pytest.raises(ScanError, match=match):
        Drift(**kwargs)


def test_a_tilted_grating_images_tilted_and_measures_as_a_level_one():
    # 100 nm over the 20 um field: as much as the pillars are tall.
    _, level_run, level = _scan()
    _, run, tilted = _scan(**{'tilt.x': 5e-3, 'tilt.y': -2e-3})
    # The image shows the slant: its rows' slope is the tilt.
    trace = run.images.height_trace
    dx = 20e-6 / 128
    slope = np.median(np.diff(np.median(trace - level_run.images.height_trace, axis=0))) / dx
    assert slope == pytest.approx(5e-3, rel=0.02)
    # Levelled, its figures are the level grating's, to the pixel.
    assert tilted['features_reliable'] and 'tilt' in tilted['levelled']
    for key in ('x_feature_error_rms_m', 'trace_retrace_offset_m'):
        assert tilted[key] == pytest.approx(level[key], abs=0.3 * dx), key
    assert tilted['height_rms_error_m'] == pytest.approx(level['height_rms_error_m'],
                                                         rel=0.05)


def test_a_height_drift_shows_in_the_image_and_aligned_rows_take_it_out():
    rate = 30e-9                                 # 30 nm/s: 100 nm over the frame
    _, run, m = _scan(**{'drift.z': rate})
    _, _, still = _scan()
    r_lines = run.images.height_trace.shape[0]
    # Each line sits higher by the drift at its time (a line takes 0.2 s).
    offsets = np.median(run.images.height_trace - run.images.truth, axis=1)
    slope = np.polyfit(np.arange(r_lines) * 0.2, offsets, 1)[0]
    assert slope == pytest.approx(rate, rel=0.05)
    # The ramp adds its own RMS (about a third of its 100 nm) until the rows are aligned.
    ramp = float(np.std(offsets))
    assert ramp > 25e-9
    assert m['height_rms_error_m'] > 0.9 * math.hypot(still['height_rms_error_m'], ramp)
    assert m['height_rms_error_rows_aligned_m'] == pytest.approx(
        still['height_rms_error_rows_aligned_m'], rel=0.1)
    assert m['features_reliable'], m['features_reason']


def test_a_lateral_drift_shears_the_frame_and_the_features_register_through_it():
    rate = 300e-9                                # 300 nm/s: 1 um over the frame
    _, run, m = _scan(**{'drift.x': rate})
    im = run.images
    # The tip is ahead of where it is believed by the drift: believed minus true = -d.
    rows = np.mean(im.x_error_trace, axis=1) - np.mean(_scan()[1].images.x_error_trace, axis=1)
    times = 0.2 + np.arange(im.height_trace.shape[0]) * 0.2 + 0.05
    assert np.polyfit(times, rows, 1)[0] == pytest.approx(-rate, rel=0.05)
    assert m['features_reliable'], m['features_reason']
    # The features are found where the drift put them, as the position errors say.
    from test_image_metrics import _true_feature_errors
    truth = _true_feature_errors(im, 20e-6 / 128)
    assert np.ptp(truth) > 0.7e-6                      # the shear: about 1 um top to bottom
    assert m['x_feature_error_rms_m'] == pytest.approx(np.sqrt(np.mean(truth ** 2)),
                                                       rel=0.1)


def test_afm_scan_says_the_drift_and_the_tilt_and_refuses_bad_ones(tmp_path):
    small = ['--lines', '4', '--pixels', '32', '--line-rate', '20', '--size', '10e-6',
             '--set', 'scan.lead_in=0.2', '--controller', 'pi']
    out = tmp_path / 'scan'
    proc = subprocess.run([AFM_SCAN, '--params', SCAN, *small, '--set', 'drift.x=1e-9',
                           '--set', 'drift.walk=0.5e-9', '--set', 'tilt.y=1e-3',
                           '--output', str(out), '--quiet'],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = (out / 'report.md').read_text()
    assert 'Drift: x 1 nm/s, y 0 nm/s, z 0 nm/s; random walk 0.5 nm/sqrt(s)' in report
    assert 'Tilt: 0 along x, 0.001 along y (m/m)' in report
    assert 'tilt' in json.loads((out / 'metrics.json').read_text())['levelled']
    assert len(read_gwy(str(out / 'scan.gwy'))) >= 7
    for bad, match in (('drift.walk=-1e-9', 'drift.walk = -1e-09 is outside'),
                       ('tilt.x=2', 'tilt.x = 2.0 is outside')):
        proc = subprocess.run([AFM_SCAN, '--params', SCAN, *small, '--set', bad,
                               '--output', str(tmp_path / 'bad')],
                              capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert proc.returncode == 2 and proc.stderr.count('\n') == 1, proc.stderr
        assert match in proc.stderr, proc.stderr
