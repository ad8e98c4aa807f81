"""``afm-scan`` as a user runs it, its files read by Gwyddion, and the image's physics."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.scan.engine import run_scan, scan_metrics
from afm_controllers.scan.gwyddion import read_gwy
from afm_controllers.scan.schema import load_scan

ROOT = Path(__file__).resolve().parents[1]
SCAN = str(ROOT / 'config' / 'scan.yaml')
AFM_SCAN = str(Path(sys.executable).with_name('afm-scan'))
#: A small, quick scan: 6 lines of 48 pixels over 10 um at 20 lines/s.
SMALL = ['--lines', '6', '--pixels', '48', '--line-rate', '20', '--size', '10e-6',
         '--set', 'scan.lead_in=0.2']


def afm_scan(*args, cwd, timeout=300):
    """Run afm-scan from ``cwd``; return the completed process."""
    return subprocess.run([AFM_SCAN, *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout)


def gwyddion():
    """Return Gwyddion's path; CI installs it (.ci/run), elsewhere a missing one skips."""
    path = shutil.which('gwyddion')
    if path is None:
        if os.environ.get('CI'):
            pytest.fail('gwyddion is not installed: .ci/run installs the Debian package')
        pytest.skip('gwyddion is not installed (apt-get install gwyddion)')
    return path


def test_afm_scan_writes_every_file_with_its_sizes_and_units(tmp_path):
    out = tmp_path / 'scan'
    proc = afm_scan('--params', SCAN, '--controller', 'pi', '--output', str(out), *SMALL,
                    cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert 'of 6 lines' in proc.stdout
    for name in ('scan.gwy', 'trace.png', 'retrace.png', 'x_error.png', 'y_error.png',
                 'metrics.json', 'report.md'):
        assert (out / name).stat().st_size > 0, name
    channels = read_gwy(str(out / 'scan.gwy'))
    assert [c.title for c in channels][:2] == ['Height (trace)', 'Height (retrace)']
    assert channels[0].values.shape == (6, 48) and all(c.unit == 'm' for c in channels)
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['lines_done'] == 6 and metrics['interrupted'] is False
    assert 'x_feature_error_max_m' in metrics and 'trace_retrace_offset_m' in metrics
    # Nothing recorded is overwritten.
    again = afm_scan('--params', SCAN, '--controller', 'pi', '--output', str(out), *SMALL,
                     cwd=tmp_path)
    assert again.returncode == 2 and again.stderr.count('\n') == 1
    assert 'refusing to overwrite' in again.stderr


def test_gwyddion_opens_the_scan_with_its_sizes_units_and_titles(tmp_path):
    exe = gwyddion()
    out = tmp_path / 'scan'
    proc = afm_scan('--params', SCAN, '--controller', 'pi', '--output', str(out), *SMALL,
                    cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    check = subprocess.run([exe, '--check', str(out / 'scan.gwy')], capture_output=True,
                           text=True, timeout=60)
    assert check.returncode == 0 and check.stdout.strip() == '', check.stdout + check.stderr
    # Gwyddion reads our file and writes its own: what it wrote is what it understood.
    resaved = tmp_path / 'resaved.gwy'
    subprocess.run([exe, f'--convert-to-gwy={resaved}', str(out / 'scan.gwy')], check=True,
                   timeout=60, capture_output=True)
    import gwyfile
    container = gwyfile.load(str(resaved))
    field = container['/0/data']
    assert container['/0/data/title'] == 'Height (trace)'
    assert (field.xreal, field.yreal) == pytest.approx((10e-6, 10e-6))
    assert (field.si_unit_xy.unitstr, field.si_unit_z.unitstr) == ('m', 'm')
    assert field.data.shape == (6, 48)
    ours = read_gwy(str(out / 'scan.gwy'))
    assert np.array_equal(field.data, ours[0].values)
    thumb = subprocess.run(['gwyddion-thumbnailer', 'kde4', '128', str(out / 'scan.gwy')],
                           capture_output=True, timeout=60)
    assert thumb.returncode == 0 and thumb.stdout[:8] == b'\x89PNG\r\n\x1a\n'


def _resaved(exe, path, tmp_path):
    """Return the container Gwyddion writes back after reading ``path``."""
    import gwyfile
    out = tmp_path / f'resaved_{Path(path).parent.name}.gwy'
    subprocess.run([exe, f'--convert-to-gwy={out}', str(path)], check=True, timeout=60,
                   capture_output=True)
    return gwyfile.load(str(out))


def test_gwyddion_shows_the_scan_where_it_lies_at_its_aspect_on_its_palettes(tmp_path):
    exe = gwyddion()
    out = tmp_path / 'wide'
    # 10 x 10 um in 6 lines of 48 pixels: pixels 8x taller than wide.
    proc = afm_scan('--params', SCAN, '--controller', 'pi', '--output', str(out), *SMALL,
                    '--offset', '12e-6', '9e-6', cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    container = _resaved(exe, out / 'scan.gwy', tmp_path)
    titles = {k.split('/')[1]: container[k] for k in container if k.endswith('/data/title')}
    for n, title in titles.items():
        field = container[f'/{n}/data']
        # The scan's top-left corner on the sample: its centre less half its size.
        assert (field.xoff, field.yoff) == pytest.approx((7e-6, 4e-6)), title
        # Drawn at its physical aspect ratio, not one screen pixel per data pixel.
        assert container[f'/{n}/data/realsquare'] is True, title
        signed = 'error' in title
        assert container[f'/{n}/base/palette'] == ('Blue-Yellow' if signed else
                                                   'Gwyddion.net'), title
        if signed:
            # Zero error at the palette's grey middle: a fixed range symmetric about 0.
            assert container[f'/{n}/base/range-type'] == 1, title
            peak = np.max(np.abs(field.data))
            assert (container[f'/{n}/base/min'], container[f'/{n}/base/max']) == \
                pytest.approx((-peak, peak)), title
    # Square pixels are square already: no aspect flag.
    square = tmp_path / 'square'
    assert afm_scan('--params', SCAN, '--controller', 'pi', '--output', str(square),
                    '--lines', '8', '--pixels', '8', '--line-rate', '20', '--size', '10e-6',
                    '--set', 'scan.lead_in=0.2', cwd=tmp_path).returncode == 0
    container = _resaved(exe, square / 'scan.gwy', tmp_path)
    assert '/0/data/realsquare' not in container
    assert (container['/0/data'].xoff, container['/0/data'].yoff) == pytest.approx(
        (10e-6, 10e-6))


def test_a_sample_file_from_gwyddion_is_scanned(tmp_path):
    exe = gwyddion()
    from afm_controllers.scan.gwyddion import write_gsf
    heights = np.zeros((200, 300))
    heights[:, 150:] = 50e-9                                        # a step at x = 15 um
    write_gsf(str(tmp_path / 'step.gsf'), heights, xreal=30e-6, yreal=20e-6)
    subprocess.run([exe, f'--convert-to-gwy={tmp_path / "step.gwy"}',
                    str(tmp_path / 'step.gsf')], check=True, timeout=60, capture_output=True)
    proc = afm_scan('--params', SCAN, '--controller', 'pi', '--sample',
                    str(tmp_path / 'step.gwy'), '--output', str(tmp_path / 'out'), *SMALL,
                    cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    trace = read_gwy(str(tmp_path / 'out' / 'scan.gwy'))[0].values
    assert trace[:, :10].max() < 5e-9 and trace[:, -10:].min() > 45e-9


@pytest.mark.parametrize('args, match', [
    (['--lines', '0'], 'scan.lines = 0 is outside'),
    (['--pixels', '1'], 'scan.pixels = 1 is outside'),
    (['--line-rate', '-2'], 'scan.line_rate = -2.0 is outside'),
    (['--line-rate', '0'], 'scan.line_rate = 0.0 is outside'),
    (['--size', '29e-6'], 'outside the sample'),
    (['--size', '25e-6', '--set', 'sample.width=80e-6', '--set', 'sample.length=80e-6',
      '--set', 'scan.centre_x=30e-6'], 'the scan needs the x stage from'),
    (['--sample', 'nowhere.gwy'], 'sample file .*nowhere.gwy does not exist'),
    (['--set', 'scan.overscn=0.2'], 'unknown parameter scan.overscn'),
    (['--set', 'sample.kind=waffle'], 'sample.kind must be one of'),
    (['--workers', '0'], '--workers must be >= 1'),
])
def test_bad_input_exits_2_with_one_line(tmp_path, args, match):
    proc = afm_scan('--params', SCAN, '--controller', 'pi', '--output', str(tmp_path / 'o'),
                    *SMALL, *args, cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.count('\n') == 1, proc.stderr
    assert re.search(match, proc.stderr), proc.stderr
    assert not (tmp_path / 'o' / 'scan.gwy').exists()


def test_ctrl_c_keeps_the_lines_done(tmp_path):
    out = tmp_path / 'scan'
    proc = subprocess.Popen([AFM_SCAN, '--params', SCAN, '--controller', 'pi', '--output',
                             str(out), '--lines', '200', '--pixels', '32', '--line-rate', '20',
                             '--size', '10e-6', '--progress'], cwd=tmp_path,
                            stderr=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        seen = b''
        # The bar on stderr counts lines done: interrupt once it counts some.
        while not re.search(rb' [1-9][0-9]*/200 ', seen):
            chunk = os.read(proc.stderr.fileno(), 4096)
            assert chunk, f'afm-scan ended before it showed progress: {seen!r}'
            seen += chunk
        proc.send_signal(signal.SIGINT)
        rest, tail = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, (rest, tail)
    trace = read_gwy(str(out / 'scan.gwy'))[0].values
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['interrupted'] is True
    assert 1 <= trace.shape[0] == metrics['lines_done'] < 200
    assert np.all(np.isfinite(trace))


@pytest.mark.slow
def test_two_processes_give_the_image_of_one():
    setup = load_scan(SCAN, overrides={'scan.lines': 4, 'scan.pixels': 32,
                                       'scan.line_rate': 20.0, 'scan.size_x': 10e-6,
                                       'scan.size_y': 10e-6, 'scan.lead_in': 0.2},
                      controller='pi')
    one, two = run_scan(setup, workers=1), run_scan(setup, workers=2)
    for name in ('height_trace', 'height_retrace', 'x_error_trace', 'y_error_retrace'):
        assert np.array_equal(getattr(one.images, name), getattr(two.images, name)), name


@pytest.mark.slow
def test_the_compensated_loop_images_the_grating_where_open_loop_distorts_it():
    # The scan's goal at 1 line/s on the 3 um grating (20 um scan): features within
    # 100 nm of the truth and trace and retrace within 50 nm with H-infinity + model
    # inverse; the open-loop scanner compensated by the model inverse alone (Chapter 7)
    # leaves several times that, and its features, registered on the truth, say so.
    base = {'scan.lines': 4, 'scan.pixels': 256, 'scan.line_rate': 1.0,
            'sample.kind': 'lines'}
    results = {}
    for name, controller, filt in (('hinf_model', 'hinf', 'model'),
                                   ('open_model', 'none', 'model')):
        setup = load_scan(SCAN, overrides=base, controller=controller, filter_kind=filt)
        results[name] = scan_metrics(run_scan(setup, workers=2), setup)
    good, bad = results['hinf_model'], results['open_model']
    assert good['features_reliable'] and good['x_feature_error_max_m'] < 100e-9, good
    assert abs(good['trace_retrace_offset_m']) < 50e-9, good
    assert bad['x_position_error_rms_m'] > 3 * good['x_position_error_rms_m'], bad
    assert bad['features_reliable'] and \
        bad['x_feature_error_rms_m'] > 2 * good['x_feature_error_rms_m'], bad
    assert good['height_rms_error_m'] < 0.5 * bad['height_rms_error_m']


def _recorded(setup, drop):
    """Each axis's run as read_run returns it from a bag, with the steps ``drop`` missing."""
    from types import SimpleNamespace
    from afm_controllers.scan.engine import AxisLoop
    r = setup.raster
    refs = r.references(np.arange(r.steps))
    out = {}
    for i, axis in enumerate(('x', 'y')):
        run = AxisLoop(axis, setup, refs[i]).run(r.steps)
        keep = np.setdiff1d(np.arange(r.steps), drop)
        out[f'/{axis}'] = SimpleNamespace(
            time=keep * r.period_ns * 1e-9, measurement=run['measurement'][keep],
            displacement=run['displacement'][keep], field=run['field'][keep], counters={},
            command=np.zeros(keep.size), damage=[], complete=True)
    return out


@pytest.mark.parametrize('drop, lines', [(np.arange(0, 80), 4), (np.array([3000]), 2)])
def test_a_recording_missing_steps_gives_the_lines_before_the_gap(monkeypatch, drop, lines):
    # Steps lost in the lead-in (a recorder that matched the stage late) are not imaged:
    # the image is the offline engine's all the same. A gap later ends the image there.
    from afm_controllers.scan import graph
    setup = load_scan(SCAN, overrides={'scan.lines': 4, 'scan.pixels': 32,
                                       'scan.line_rate': 20.0, 'scan.size_x': 10e-6,
                                       'scan.size_y': 10e-6, 'scan.lead_in': 0.2},
                      controller='pi')
    recorded = _recorded(setup, drop)
    monkeypatch.setattr('afm_msgs_py.bag.runs.read_runs',
                        lambda path, namespaces, allow_damaged: {n: recorded[n]
                                                                 for n in namespaces})
    monkeypatch.setattr(graph, 'recorded_with_z_loop', lambda path: False)
    rebuilt = graph.images_from_bag('a bag', setup)
    offline = run_scan(setup, workers=1).images
    assert rebuilt.images.lines_done == lines
    assert np.array_equal(rebuilt.images.height_trace, offline.height_trace[:lines])
    assert rebuilt.warnings == ([] if lines == 4 else
                                [f'the recording holds {lines} of the scan\'s 4 lines: the '
                                 'image is of those'])


@pytest.mark.slow
def test_h_infinity_without_an_inverse_images_the_grating_instead_of_oscillating():
    # The earlier H-infinity design (W_n at 150 Hz) limit-cycled at +-10 um on a raster
    # with the linear filter; the shipped one scans the grating to the 100 nm goal.
    from afm_controllers.scan.schema import ScanSetup
    from afm_stage_sim.io.parameter_file import load_parameter_file
    base = {'scan.lines': 4, 'scan.pixels': 256, 'scan.line_rate': 1.0, 'sample.kind': 'lines'}

    def metrics(**weights):
        sections = load_parameter_file(SCAN)
        for axis in ('x', 'y'):
            sections[f'/{axis}/controller'].update(weights)
        setup = ScanSetup.from_sections(sections, overrides=base, controller='hinf',
                                        filter_kind='linear')
        return scan_metrics(run_scan(setup, workers=2), setup)

    shipped, earlier = metrics(), metrics(**{'weights.Wn.corner': 150.0})
    assert earlier['x_position_error_rms_m'] > 3e-6 and not earlier['features_reliable']
    assert shipped['features_reliable'], shipped
    assert shipped['x_feature_error_max_m'] < 100e-9, shipped
    assert shipped['x_position_error_rms_m'] < 0.1e-6, shipped


@pytest.mark.parametrize('args, match', [
    (['--record', 'b', '--bag', 'old', '--output', 'o'], 'give one'),
    (['--record', 'b'], 'give --output DIR'),
    (['--record', 'b', '--graph-params', 'g'], 'give one'),
    (['--record', 'taken', '--output', 'o'], 'bag taken exists already'),
    (['--composed', '--output', 'o'], r'or run it here: --record BAG'),
    (['--record', 'b', '--output', 'o', '--filter', 'none'], 'exists offline only'),
    (['--record', 'b', '--output', 'o', '--graph-params', 'taken/f'], 'refusing to overwrite'),
])
def test_a_scan_on_the_graph_is_refused_before_anything_is_made(tmp_path, args, match):
    """``afm-scan --record``: misuse exits 2 with one line, and no bag or output appears."""
    (tmp_path / 'taken').mkdir()
    (tmp_path / 'taken' / 'f').write_text('kept\n')
    proc = afm_scan('--params', SCAN, *args, *SMALL, cwd=tmp_path)
    assert proc.returncode == 2 and re.search(match, proc.stderr), proc.stderr
    assert len([line for line in proc.stderr.splitlines() if 'error' in line]) == 1, \
        proc.stderr
    assert not (tmp_path / 'b').exists() and not (tmp_path / 'o').exists()
    assert (tmp_path / 'taken' / 'f').read_text() == 'kept\n'
