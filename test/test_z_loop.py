"""The z loop of contact mode: cantilever, metrics on known artifacts, and the scans' physics."""

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.errors import ScanError
from afm_controllers.scan.contact import Cantilever, contact_step
from afm_controllers.scan.engine import run_scan, scan_metrics
from afm_controllers.scan.gwyddion import read_gwy
from afm_controllers.scan.schema import load_scan
from afm_controllers.scan.z_loop import ZLoop
from afm_controllers.scan.z_metrics import z_metrics
from test_scan_cli import afm_scan, gwyddion

ROOT = Path(__file__).resolve().parents[1]
SCAN = str(ROOT / 'config' / 'scan.yaml')
#: Eight lines over the default grating: enough rows for the step figures.
EIGHT = {'scan.z_loop': True, 'scan.lines': 8, 'scan.lead_in': 0.2}
PX = 78e-9


@pytest.mark.parametrize('field, value, match', [
    ('spring_constant', 0.0, r'cantilever.spring_constant must be finite > 0 \(N/m\)'),
    ('spring_constant', float('nan'), 'cantilever.spring_constant must be finite'),
    ('setpoint', -1e-9, r'cantilever.setpoint must be finite > 0 \(m, the deflection'),
    ('adhesion', -1e-9, r'cantilever.adhesion must be finite >= 0 \(N\)'),
    ('noise_rms', float('inf'), 'cantilever.noise_rms must be finite'),
    ('approach', 'high', r'cantilever.approach must be a number \(m\)'),
    ('seed', -3, 'cantilever.seed must be a whole number'),
])
def test_a_cantilever_that_cannot_hold_contact_is_refused(field, value, match):
    with pytest.raises(ScanError, match=match):
        Cantilever(**{field: value})


def test_contact_breaks_at_zero_or_at_the_pull_off_with_adhesion():
    assert contact_step(1e-9, False, 0.0) == (True, 1e-9)
    assert contact_step(-1e-12, True, 0.0) == (False, 0.0)
    assert contact_step(0.0, False, 0.0) == (False, 0.0)          # touching is not pressing
    sticky = Cantilever(spring_constant=0.1, adhesion=1e-9).pull_off     # -10 nm
    assert contact_step(-9e-9, True, sticky) == (True, -9e-9)     # held down
    assert contact_step(-11e-9, True, sticky) == (False, 0.0)     # snapped free
    assert contact_step(-9e-9, False, sticky) == (False, 0.0)     # no jump to contact


# -- the metrics on profiles with known artifacts ---------------------------------------
def _grating(rows=6, cols=800, period=400, high=100e-9):
    x = np.arange(cols)
    row = np.where((x % period) >= period // 2, high, 0.0)
    return np.tile(row, (rows, 1))


def _lagged(truth, length_px):
    # The image of a first-order lag along +x: each step approaches exponentially.
    out = np.empty_like(truth)
    a = np.exp(-1.0 / length_px)
    for r, line in enumerate(truth):
        v = line[0]
        for i, target in enumerate(line):
            v = a * v + (1 - a) * target
            out[r, i] = v
    return out


def test_edge_width_of_a_first_order_lag_is_its_length_times_ln_9():
    truth = _grating()
    m = z_metrics(_lagged(truth, 8.0), truth, PX)
    # 10-90 % of an exponential rise: lambda ln 9, to the sampling's fraction of a pixel.
    assert m['edge_width_up_m'] == pytest.approx(8.0 * np.log(9) * PX, abs=0.3 * PX)
    assert m['edge_width_down_m'] == pytest.approx(8.0 * np.log(9) * PX, abs=0.3 * PX)
    assert abs(m['step_height_error_pct']) < 0.5        # plateaus reached before the guard
    assert m['overshoot_pct'] < 0.01                  # a lag does not overshoot


def test_step_height_overshoot_and_parachuting_of_known_artifacts():
    truth = _grating()
    image = 1.05 * truth + 7e-9                      # 5 % tall, offset: offsets do not count
    up = np.nonzero(np.diff(truth[0]) > 0)[0] + 1
    down = np.nonzero(np.diff(truth[0]) < 0)[0] + 1
    image[:, up] += 10e-9                            # a 10 nm spike after every step up
    free = np.zeros_like(truth)
    for i in down:
        free[:, i:i + 4] = 1.0                       # 4 pixels free, then half of one
        free[:, i + 4] = 0.5
    m = z_metrics(image, truth, PX, free)
    assert m['step_height_error_pct'] == pytest.approx(5.0, abs=1e-9)
    assert m['step_height_error_m'] == pytest.approx(5e-9, rel=1e-9)
    assert m['overshoot_pct'] == pytest.approx(100 * 10 / 105, rel=1e-9)
    assert m['parachuting_max_px'] == pytest.approx(4.5)
    assert m['parachuting_max_m'] == pytest.approx(4.5 * PX)
    assert m['parachuting_mean_m'] == pytest.approx(4.5 * PX)
    assert np.isnan(z_metrics(image, truth, PX)['parachuting_max_m'])   # no mask, no figure


def test_the_step_height_at_the_tip_takes_the_plateaus_the_tip_was_on():
    truth = _grating()
    # 5% tall and 120 px late (past the 40 px guard): the tip was on the truth's plateaus,
    # shifted, and the figure finds the 5%.
    image = np.roll(1.05 * truth, 120, axis=1)
    m = z_metrics(image, truth, PX, expected=np.roll(truth, 120, axis=1))
    assert m['step_height_at_tip_error_pct'] == pytest.approx(5.0, abs=1e-9)
    # Against the truth's own plateaus, most of each kept plateau is the other level.
    wrong = z_metrics(image, truth, PX, expected=truth)['step_height_at_tip_error_pct']
    assert abs(wrong - 5.0) > 1.0
    # A loop that never settles: the two definitions part, and both are given.
    slow = _lagged(truth, 60.0)
    m = z_metrics(slow, truth, PX, expected=truth)
    assert m['step_height_at_tip_m'] < m['step_height_true_m']
    assert np.isnan(z_metrics(slow, truth, PX)['step_height_at_tip_m'])   # no truth, none


def test_a_row_starting_with_the_loop_still_settling_is_measured():
    truth = _grating()
    image = truth.copy()
    image[:, :20] = np.linspace(90e-9, 0.0, 20)      # coming down from the overscan
    m = z_metrics(image, truth, PX)
    assert m['step_height_error_pct'] == pytest.approx(0.0, abs=1e-9)
    assert m['edge_width_up_m'] < 1.0 * PX


def test_a_profile_without_steps_gives_no_step_figures():
    rng = np.random.default_rng(0)
    truth = np.zeros((5, 50))
    m = z_metrics(truth + 1e-10 * rng.standard_normal(truth.shape), truth, PX)
    assert all(np.isnan(v) for k, v in m.items() if k != 'step_reason')
    assert m['step_reason'] == 'the sample has no plateaus: no steps to measure'


# -- the loop ------------------------------------------------------------------------------
def _z_loop(engine, **cantilever):
    setup = load_scan(SCAN, overrides=EIGHT)
    return ZLoop(setup.z, Cantilever(**dict(dict(seed=3), **cantilever)), engine=engine)


def test_the_compiled_z_loop_steps_as_the_python_one_bit_for_bit():
    # A 100 nm step up and down every 30 ms, faster than the loop: contact is lost.
    t = np.arange(1500)
    heights = np.where((t // 300) % 2 == 1, 100e-9, 0.0)
    runs = {engine: _z_loop(engine).run(heights) for engine in ('auto', 'python')}
    auto, python = runs['auto'], runs['python']
    assert np.array_equal(auto['free'], python['free'])
    assert auto['free'].sum() > 10                     # the case covers lost contact
    for name in ('deflection', 'displacement', 'measurement', 'command', 'field'):
        assert np.array_equal(auto[name], python[name]), name


def test_free_steps_are_where_the_tip_really_was_off_the_surface():
    lever = Cantilever(seed=3)
    loop = _z_loop('auto')
    t = np.arange(3000)
    heights = np.where((t // 500) % 2 == 1, 100e-9, 0.0)
    run = loop.run(heights)
    bend = heights - (run['displacement'] + lever.approach)
    # Without adhesion the tip is free exactly where the surface is below it.
    assert np.array_equal(run['free'] > 0.5, bend <= 0.0)
    free_reading = run['deflection'][run['free'] > 0.5]
    assert np.abs(free_reading).max() < 6 * lever.noise_rms     # a free lever reads noise


@pytest.mark.slow
def test_the_grating_at_one_line_per_second_within_2_percent_and_no_parachute():
    setup = load_scan(SCAN, overrides=EIGHT)
    m = scan_metrics(run_scan(setup, workers=2), setup)
    assert abs(m['step_height_error_pct']) < 2.0
    # Settled on every plateau, the two definitions of the step height agree.
    assert m['step_height_at_tip_m'] == pytest.approx(m['step_height_m'], abs=4e-9)
    assert abs(m['z_sensor_step_height_error_pct']) < 0.5
    # The tip leaves each step down, but finds the surface within a pixel: no parachute.
    assert m['free_intervals'] > 0 and m['parachuting_max_px'] < 1.0
    assert m['edge_width_up_m'] < 2.5 * PX and m['edge_width_down_m'] < 2.5 * PX
    fast_setup = load_scan(SCAN, overrides=dict(EIGHT, **{'scan.line_rate': 10.0}))
    fast = scan_metrics(run_scan(fast_setup, workers=2), fast_setup)
    assert fast['parachuting_max_px'] > 3.0
    assert fast['edge_width_down_m'] > 4 * m['edge_width_down_m']
    assert abs(fast['step_height_error_pct']) > 5 * abs(m['step_height_error_pct'])


@pytest.mark.slow
def test_a_flat_sample_images_flat_to_the_noise_within_each_line():
    setup = load_scan(SCAN, overrides=dict(EIGHT, **{'sample.kind': 'step',
                                                     'sample.position': 29.9e-6}))
    run = run_scan(setup, workers=1)
    im = run.images
    lever = setup.cantilever()
    # Within a line the command's height holds to the lever's noise; from line to line
    # the tube's creep (thermal activation) moves it, as on an instrument.
    assert np.std(im.height_trace, axis=1).max() < lever.noise_rms
    assert np.std(im.height_sensor_trace) < 2e-10       # the tube sensor's own noise
    assert np.abs(im.deflection_trace).max() < 3 * lever.noise_rms
    assert run.contact == {'free_steps': 0, 'free_intervals': 0}
    assert np.nanmax(im.free_trace) == 0.0


@pytest.mark.slow
def test_one_process_gives_the_z_image_of_three():
    setup = load_scan(SCAN, overrides=dict(EIGHT, **{'scan.lines': 3, 'scan.pixels': 64}))
    one, two = run_scan(setup, workers=1).images, run_scan(setup, workers=2).images
    for name in ('height_trace', 'height_sensor_retrace', 'deflection_trace', 'free_retrace'):
        assert np.array_equal(getattr(one, name), getattr(two, name)), name


# -- afm-scan --z-loop ---------------------------------------------------------------------
Z_SMALL = ['--z-loop', '--lines', '4', '--pixels', '64', '--set', 'scan.lead_in=0.2']


def test_afm_scan_z_loop_writes_its_channels_and_says_the_contact_lost(tmp_path):
    out = tmp_path / 'z'
    proc = afm_scan('--params', SCAN, *Z_SMALL, '--output', str(out), '--quiet', cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert re.search(r'WARNING: the tip lost contact \d+ times', proc.stderr), proc.stderr
    channels = read_gwy(str(out / 'scan.gwy'))
    assert [c.title for c in channels][:6] == [
        'Height (trace)', 'Height (retrace)', 'Height, z sensor (trace)',
        'Height, z sensor (retrace)', 'Deflection error (trace)', 'Deflection error (retrace)']
    assert channels[0].mask is not None and set(np.unique(channels[0].mask)) <= {0.0, 1.0}
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['free_intervals'] > 0 and metrics['free_steps'] > 0
    assert (out / 'z_loop.png').stat().st_size > 0
    # A setpoint above the steps keeps the tip down: said so, on stdout.
    held = afm_scan('--params', SCAN, *Z_SMALL, '--set', 'cantilever.setpoint=150e-9',
                    '--output', str(tmp_path / 'held'), '--quiet', cwd=tmp_path)
    assert held.returncode == 0 and 'the tip stayed in contact' in held.stdout, held.stderr
    assert json.loads((tmp_path / 'held' / 'metrics.json').read_text())['free_steps'] == 0


def test_gwyddion_reads_the_lost_contact_mask(tmp_path):
    exe = gwyddion()
    out = tmp_path / 'z'
    assert afm_scan('--params', SCAN, *Z_SMALL, '--output', str(out), '--quiet',
                    cwd=tmp_path).returncode == 0
    resaved = tmp_path / 'resaved.gwy'
    subprocess.run([exe, f'--convert-to-gwy={resaved}', str(out / 'scan.gwy')], check=True,
                   timeout=60, capture_output=True)
    import gwyfile
    container = gwyfile.load(str(resaved))
    ours = read_gwy(str(out / 'scan.gwy'))[0]
    assert np.array_equal(container['/0/mask'].data, ours.mask)
    # Drawn in a light blue that the height palette's browns and oranges do not hold.
    from afm_controllers.scan.gwyddion import MASK_COLOUR
    colour = tuple(container[f'/0/mask/{c}'] for c in ('red', 'green', 'blue', 'alpha'))
    assert colour == MASK_COLOUR
    # Far from every colour of the height palette, where Gwyddion's default red is not.
    stops = np.loadtxt('/usr/share/gwyddion/gradients/Gwyddion.net', skiprows=1)
    t = np.linspace(0.0, 1.0, 257)
    palette = np.stack([np.interp(t, stops[:, 0], stops[:, i]) for i in (1, 2, 3)], axis=1)

    def nearest(rgb):
        return float(np.min(np.linalg.norm(palette - np.asarray(rgb), axis=1)))
    assert nearest(colour[:3]) > 0.5 and nearest((1.0, 0.0, 0.0)) < 0.4
    assert container['/4/data/title'] == 'Deflection error (trace)'


@pytest.mark.parametrize('args, match', [
    (['--set', 'cantilever.spring_constant=0'], 'cantilever.spring_constant = 0.0 is outside'),
    (['--set', 'cantilever.setpoint=-2e-8'], 'cantilever.setpoint = -2e-08 is outside'),
    (['--set', 'cantilever.approach=-5e-5'], 'the tube cannot hold the setpoint over this '
                                             'sample: it needs z from 49.950'),
    (['--set', 'cantilever.adhesion=-1e-9'], 'cantilever.adhesion = -1e-09 is outside'),
])
def test_bad_cantilever_or_approach_exits_2_with_one_line(tmp_path, args, match):
    proc = afm_scan('--params', SCAN, *Z_SMALL, *args, '--output', str(tmp_path / 'o'),
                    cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.count('\n') == 1 and re.search(match, proc.stderr), proc.stderr
    assert not (tmp_path / 'o').exists()


def test_a_z_controller_without_the_z_loop_or_with_the_wrong_sign_is_refused(tmp_path):
    proc = afm_scan('--params', SCAN, '--z-controller', 'hinf', '--output',
                    str(tmp_path / 'o'), cwd=tmp_path)
    assert proc.returncode == 2 and 'the z loop is open' in proc.stderr, proc.stderr
    filter_file = str(ROOT / 'config' / 'filter_thermal_n24.yaml')
    for sign, mode, want in ((1, 'contact', 'must be -1 in contact mode'),
                             (-1, 'tapping', 'must be 1 in tapping mode')):
        wrong = tmp_path / f'wrong_{mode}.yaml'
        wrong.write_text(Path(SCAN).read_text().replace(
            "# controller.error_sign is the mode's", f'error_sign: {sign}\n        #')
            .replace('filter_thermal_n24.yaml', filter_file))
        proc = afm_scan('--params', str(wrong), *Z_SMALL, '--mode', mode, '--output',
                        str(tmp_path / 'o'), cwd=tmp_path)
        assert proc.returncode == 2 and f'controller.error_sign {want}' in proc.stderr, \
            proc.stderr
