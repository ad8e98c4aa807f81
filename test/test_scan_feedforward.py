"""Feedforward that learns the raster: the fast axis's ILC in the offline scan."""

import numpy as np
import pytest

from afm_controllers.errors import ScanError
from afm_controllers.scan.engine import run_scan, scan_metrics, settled_metrics
from afm_controllers.scan.graph import graph_parameters
from afm_controllers.scan.schema import load_scan
from test_tapping_scan import SCAN

#: 24 lines of 128 pixels at 10 lines/s: 1,000 steps a line.
FAST = {'scan.lines': 24, 'scan.pixels': 128, 'scan.line_rate': 10.0}


def _learned(images, settle=8):
    both = np.concatenate([images.x_error_trace[settle:].ravel(),
                           images.x_error_retrace[settle:].ravel()])
    return float(np.sqrt(np.mean(both ** 2))), float(np.max(np.abs(both)))


@pytest.mark.slow
def test_learning_the_line_cuts_the_true_x_error_and_the_trace_retrace_offset():
    plain_setup = load_scan(SCAN, overrides=FAST)
    plain = run_scan(plain_setup, workers=2)
    setup = load_scan(SCAN, overrides=dict(FAST, **{'feedforward.type': 'ilc'}))
    run = run_scan(setup, workers=2)
    m = scan_metrics(run, setup)
    assert 'learning convergent' in run.reports['x']
    # The X error channels are the tip's true position against the raster's: what the
    # learning leaves, measured on the truth, not on the sensor it learned from.
    rms, peak = _learned(run.images)
    rms0, peak0 = _learned(plain.images)
    assert rms < rms0 / 10 and peak < peak0 / 5
    assert m['x_position_error_rms_learned_m'] == pytest.approx(rms)
    assert m['x_position_error_max_learned_m'] == pytest.approx(peak)
    assert abs(m['trace_retrace_offset_m']) < 25e-9
    assert abs(m['trace_retrace_offset_learned_m']) < 25e-9
    assert m['learning_withdrawn_line'] == -1 and not run.warnings
    assert m['x_feature_error_p95_m'] < scan_metrics(plain, plain_setup)[
        'x_feature_error_p95_m'] / 3
    # The first line is scanned before anything is learned: as without feedforward.
    assert np.array_equal(run.images.x_error_trace[0], plain.images.x_error_trace[0])


def test_one_process_learns_as_two_do_and_the_image_keeps_the_rasters_reference():
    setup = load_scan(SCAN, overrides=dict(FAST, **{'scan.lines': 4, 'scan.pixels': 32,
                                                    'feedforward.type': 'ilc'}))
    one, two = run_scan(setup, workers=1).images, run_scan(setup, workers=2).images
    for name in ('height_trace', 'x_error_trace', 'x_error_retrace', 'y_error_trace'):
        assert np.array_equal(getattr(one, name), getattr(two, name)), name
    m = scan_metrics(run_scan(setup, workers=1), setup)
    assert np.isnan(m['x_position_error_rms_learned_m'])
    assert m['learned_reason'] == '4 lines scanned: none after the first 8 ' \
                                  '(feedforward.settle_lines)'


@pytest.mark.parametrize('overrides, match', [
    ({'scan.line_rate': 3.0}, r'gives 3333.33 steps a line'),
    ({'feedforward.learning': 'gain', 'feedforward.alpha': 2.0, 'feedforward.cutoff': 3000.0},
     'feedforward refused: the gain learning law .* is not convergent'),
    ({'feedforward.cutoff': 3000.0}, 'vanishes at a harmonic in the learning\'s band'),
    ({'scan.drive': 'open_loop'}, 'it needs scan.drive feedback'),
])
def test_a_learning_law_that_cannot_run_or_would_diverge_is_refused(overrides, match):
    with pytest.raises(ScanError, match=match):
        setup = load_scan(SCAN, overrides=dict(FAST, **{'feedforward.type': 'ilc'},
                                               **overrides))
        run_scan(setup, workers=1)


def test_the_graph_refuses_a_learning_scan_it_cannot_run():
    setup = load_scan(SCAN, overrides=dict(FAST, **{'feedforward.type': 'ilc'}))
    with pytest.raises(ScanError, match='run in the offline engine'):
        graph_parameters(setup)


def _line_rms(images):
    both = np.concatenate([images.x_error_trace, images.x_error_retrace], axis=1)
    return np.sqrt(np.mean(both ** 2, axis=1))


@pytest.mark.slow
@pytest.mark.parametrize('rate, alpha', [(20.0, 1.9), (10.0, 1.5)])
def test_a_law_the_model_takes_but_the_stage_does_not_is_withdrawn_and_the_scan_recovers(
        rate, alpha):
    # The design model's verdict calls both convergent; through the hysteresis the stage's
    # loop gain at 0.5-0.8 kHz is 2-3 times the model's, and the error grows line by line.
    lines = {'scan.lines': 24, 'scan.pixels': 64, 'scan.line_rate': rate}
    setup = load_scan(SCAN, overrides=dict(lines, **{'feedforward.type': 'ilc',
                                                     'feedforward.alpha': alpha}))
    run = run_scan(setup, workers=2)
    plain = run_scan(load_scan(SCAN, overrides=lines), workers=2)
    assert 'learning convergent' in run.reports['x']
    withdrawn = run.learning_withdrawn_line
    assert 0 < withdrawn < 20
    assert scan_metrics(run, setup)['learning_withdrawn_line'] == withdrawn
    assert run.warnings == [w for w in run.warnings if 'feedforward withdrawn from line '
                            f'{withdrawn + 1}' in w] and len(run.warnings) == 1
    rms, rms0 = _line_rms(run.images), _line_rms(plain.images)
    # It really diverged: on the truth too, the error had grown well above its smallest ...
    assert rms[withdrawn] > 1.8 * np.min(rms[:withdrawn])
    # ... and without the feedforward the loop is back to it within a few lines.
    assert rms[-4:] == pytest.approx(rms0[-4:], rel=0.1)


def test_the_settled_figures_of_no_lines_left_out_are_the_whole_images():
    setup = load_scan(SCAN, overrides=dict(FAST, **{'scan.lines': 6, 'scan.pixels': 64}))
    run = run_scan(setup, workers=2)
    whole, settled = scan_metrics(run, setup), settled_metrics(run, setup, 0)
    for key in ('x_position_error_rms_m', 'x_position_error_max_m', 'trace_retrace_offset_m',
                'x_feature_error_p95_m'):
        assert settled[key] == pytest.approx(whole[key], nan_ok=True), key
    later = settled_metrics(run, setup, 2)
    assert later['x_position_error_max_m'] == pytest.approx(float(np.max(np.abs(
        np.concatenate([run.images.x_error_trace[2:], run.images.x_error_retrace[2:]])))))
    assert np.isnan(settled_metrics(run, setup, 6)['x_position_error_rms_m'])


@pytest.mark.slow
def test_rounded_turnarounds_leave_less_y_error_and_no_more_x_error():
    # Measured at 20 lines/s, 128 px: the y error's maximum 72 -> 46 nm (the staircase's
    # step rounded out of the image), the x error's 1725 -> 1670 nm.
    fast = dict(FAST, **{'scan.line_rate': 20.0})
    m = {kind: scan_metrics(run_scan(setup, workers=2), setup) for kind, setup in (
        (kind, load_scan(SCAN, overrides=dict(fast, **{'scan.turnaround': kind})))
        for kind in ('sharp', 'smooth'))}
    assert m['smooth']['y_position_error_max_m'] < 0.8 * m['sharp']['y_position_error_max_m']
    assert m['smooth']['x_position_error_max_m'] <= m['sharp']['x_position_error_max_m']
