"""z, line to line: the line before's command as the z loop's feedforward, offline."""

import numpy as np
import pytest

from afm_controllers.errors import ScanError
from afm_controllers.loop.ilc import Learner, harmonics, robustness_filter, verdict
from afm_controllers.scan.engine import run_scan, scan_metrics, settled_metrics
from afm_controllers.scan.graph import graph_parameters
from afm_controllers.scan.raster import Raster
from afm_controllers.scan.schema import load_scan
from afm_controllers.scan.z_feedforward import ZLineLearner
from test_tapping_scan import SCAN

#: A line grating (every line alike) at 10 lines/s, where the z loop alone measures the
#: steps 16% low: 1,000 steps a line.
ALIKE = {'sample.kind': 'lines', 'scan.lines': 24, 'scan.pixels': 128, 'scan.line_rate': 10.0,
         'scan.z_loop': True}
LINE = {'feedforward.z': 'line'}


def _deflection_rms(images, rows):
    """Return each row's deflection error RMS (m) of the trace."""
    return np.sqrt(np.nanmean(images.deflection_trace[rows] ** 2, axis=1))


@pytest.mark.slow
def test_on_lines_alike_the_line_before_takes_over_the_z_command():
    plain_setup, setup = load_scan(SCAN, overrides=ALIKE), load_scan(SCAN, overrides=dict(
        ALIKE, **LINE))
    plain, run = run_scan(plain_setup, workers=2), run_scan(setup, workers=2)
    m0, m = scan_metrics(plain, plain_setup), scan_metrics(run, setup)
    assert 'z feedforward: the line before\'s command' in run.reports['z']
    assert 'learning convergent' in run.reports['z']
    # The loop alone cannot follow the steps at this rate; with the line before it can.
    assert m0['step_height_error_pct'] < -10.0
    assert abs(m['step_height_error_pct']) < 3.0
    # Once learned (after line 8, as the lateral figures are taken) no parachute lasts a
    # pixel; the first lines, before, parachute as the loop alone does.
    settled = settled_metrics(run, setup, 8)
    assert abs(settled['step_height_error_pct']) < 3.0
    assert settled['parachuting_max_m'] < setup.raster.pixel_size[0]
    assert settled_metrics(plain, plain_setup, 8)['parachuting_max_m'] > \
        setup.raster.pixel_size[0]
    assert m['z_learning_withdrawn_line'] == -1 and not run.warnings
    # The error the z loop sees falls line by line (|Q S| a line) to a fraction of its own.
    late = slice(12, 24)
    assert np.all(_deflection_rms(run.images, late) < _deflection_rms(plain.images, late) / 3)
    # Line 0 has no line before it: scanned as without feedforward.
    assert np.array_equal(run.images.height_trace[0], plain.images.height_trace[0])


@pytest.mark.slow
def test_a_new_feature_breaks_it_the_line_before_is_carried_onto_a_flat_line():
    # The pillars' rows 1.5 um wide at 0.83 um a line: lines differ, and a flat line after
    # a row of pillars inherits that row's command as an error the controller must undo.
    lines = {'scan.lines': 24, 'scan.pixels': 64, 'scan.line_rate': 10.0, 'scan.z_loop': True}
    setup = load_scan(SCAN, overrides=dict(lines, **LINE))
    run, plain = run_scan(setup, workers=2), run_scan(load_scan(SCAN, overrides=lines),
                                                      workers=2)
    truth = run.images.truth
    flat = np.ptp(truth, axis=1) < 10e-9
    after = np.flatnonzero(flat[1:] & ~flat[:-1]) + 1      # flat rows after featured ones
    assert after.size >= 3
    assert np.all(_deflection_rms(run.images, after) > 5 * _deflection_rms(plain.images, after))


@pytest.mark.slow
def test_on_a_rough_sample_with_lines_farther_apart_than_its_correlation_it_hurts():
    # 0.5 um correlation length, 32 lines over 20 um: 0.63 um apart, so unlike.  Measured:
    # the height RMS error 3.7 nm without, 4.5 nm with (at 256 lines, 78 nm apart, 4.6 and
    # 4.4 nm: docs/scan.md).
    rough = {'sample.kind': 'rough', 'scan.lines': 32, 'scan.pixels': 128,
             'scan.line_rate': 10.0, 'scan.z_loop': True}
    errors = {}
    for kind in ('none', 'line'):
        setup = load_scan(SCAN, overrides=dict(rough, **{'feedforward.z': kind}))
        errors[kind] = scan_metrics(run_scan(setup, workers=2), setup)['height_rms_error_m']
    assert errors['line'] > 1.1 * errors['none']


def test_the_compiled_z_loop_learns_as_the_python_one_bit_for_bit():
    setup = load_scan(SCAN, overrides=dict(ALIKE, **LINE, **{'scan.lines': 4,
                                                             'scan.pixels': 32}))
    auto, python = (run_scan(setup, workers=1, engine=e).images for e in ('auto', 'python'))
    for name in ('height_trace', 'height_retrace', 'deflection_trace', 'free_trace'):
        assert np.array_equal(getattr(auto, name), getattr(python, name), equal_nan=True), name


@pytest.mark.parametrize('overrides, match', [
    ({'scan.z_loop': False}, 'feedforward.z line learns the z loop\'s command: it needs '
                             'scan.z_loop true'),
    ({'feedforward.z_cutoff': 5000.0}, 'the z line-to-line law with cut-off 5000 Hz is not '
                                       'convergent on the z loop\'s model'),
    ({'scan.line_rate': 3.0}, 'feedforward.z line learns a line as a period of whole control '
                              'steps'),
    ({'feedforward.z': 'lines'}, 'feedforward.z'),
])
def test_a_z_law_that_cannot_run_or_would_diverge_is_refused(overrides, match):
    with pytest.raises(ScanError, match=match):
        run_scan(load_scan(SCAN, overrides=dict(ALIKE, **dict(LINE, **overrides))), workers=1)


def test_the_graph_refuses_a_z_learning_scan_it_cannot_run():
    with pytest.raises(ScanError, match='run in the offline engine'):
        graph_parameters(load_scan(SCAN, overrides=dict(ALIKE, **LINE)))


def _fed(shares):
    """Feed a z learner lines whose controller's share is ``shares[j] * sin``; return it."""
    raster = Raster(pixels=8, lines=len(shares), line_rate=10.0, lead_in=0.01)
    n = 1000
    w = harmonics(n, raster.period)
    Q = robustness_filter(w, 1000.0)
    Q[0] = 0.0
    learner = ZLineLearner(raster, Learner(np.ones(Q.shape, dtype=complex), Q, n),
                           verdict(np.ones(Q.shape, dtype=complex), np.ones(Q.shape), Q, w))
    shape = np.sin(2 * np.pi * 3 * np.arange(n) / n)
    for j, size in enumerate(shares):
        steps = learner.line_steps(j)
        learner.take(steps.start, learner.feedforward[steps] + size * shape)
    return learner


@pytest.mark.parametrize('shares, withdrawn', [
    ([1.0, 1.5, 2.25, 3.4, 5.1, 7.6, 11.4, 17.1], 5),      # grows line after line: diverging
    ([0.0, 0.0, 1.0, 0.5, 0.25, 0.1, 2.0, 1.0, 0.5], -1),  # new features, then learned
    ([1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7], -1),        # growing, but by under 10% a line
    # The default pillars' first row at 256 lines, measured: flat lines, then the row's
    # edge over two lines (x636, x3.1), then learned.
    ([1.5e-7, 1.3e-7, 1.4e-7, 1.7e-7, 1.1e-4, 3.3e-4, 2.2e-4, 1.4e-4, 9.6e-5], -1),
])
def test_the_z_watch_withdraws_a_share_growing_line_after_line_not_a_new_feature(shares,
                                                                                 withdrawn):
    learner = _fed(shares)
    assert learner.withdrawn_line == withdrawn
    if withdrawn >= 0:
        after = learner.line_steps(withdrawn + 1).start
        assert not np.any(learner.feedforward[after:])
        assert f'withdrawn from line {withdrawn + 1}' in learner.withdrawal()
    else:
        assert learner.withdrawal() == ''
