"""Feedforward that learns the raster: the fast axis's ILC in the offline scan."""

import numpy as np
import pytest

from afm_controllers.errors import ScanError
from afm_controllers.scan.engine import run_scan, scan_metrics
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
    with pytest.raises(ScanError, match='runs in the offline engine'):
        graph_parameters(setup)
