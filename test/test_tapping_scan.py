"""Tapping mode's z loop: the lever against its envelope and detector, the scans' physics."""

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.scan.engine import run_scan, scan_metrics
from afm_controllers.scan.gwyddion import read_gwy
from afm_controllers.scan.schema import load_scan
from afm_controllers.scan.tapping import Detector, Envelope, Lever, TappingCantilever
from afm_controllers.scan.z_loop import ZLoop
from test_scan_cli import afm_scan

ROOT = Path(__file__).resolve().parents[1]
SCAN = str(ROOT / 'config' / 'scan.yaml')
#: Eight lines over the default grating in tapping mode.
EIGHT = {'scan.z_loop': True, 'scan.mode': 'tapping', 'scan.lines': 8, 'scan.lead_in': 0.2}
#: A 20 nm lever (A_sp 16 nm, below the grating's 100 nm steps): it pins and parachutes.
SMALL_LEVER = TappingCantilever(Lever(), seed=3)


def _z_loop(engine, probe=SMALL_LEVER):
    setup = load_scan(SCAN, overrides=EIGHT)
    return ZLoop(setup.z, probe, engine=engine)


def _steps(n=3000, every=500):
    t = np.arange(n)
    return np.where((t // every) % 2 == 1, 100e-9, 0.0)


def test_the_compiled_tapping_loop_steps_as_the_python_one_bit_for_bit():
    heights = _steps(1500, 300)
    runs = {engine: _z_loop(engine).run(heights) for engine in ('auto', 'python')}
    auto, python = runs['auto'], runs['python']
    # The case covers both the lever ringing free and the tip pressed in.
    assert auto['free'].sum() > 10 and auto['pinned'].sum() > 10
    for name in ('free', 'pinned', 'deflection', 'displacement', 'measurement', 'command',
                 'field'):
        assert np.array_equal(auto[name], python[name]), name


def test_free_and_pinned_are_where_the_envelope_says_and_the_reading_is_the_detectors():
    lever = SMALL_LEVER
    loop = _z_loop('auto')
    heights = _steps()
    run = loop.run(heights)
    gap = run['displacement'] + lever.approach - heights
    # Pinned exactly where the gap closed: the tip pressed into the sample.
    assert np.array_equal(run['pinned'] > 0.5, gap <= 0.0)
    # The envelope (tested against the oscillator's integration) over the same gaps.
    envelope = Envelope(lever.lever, period=1e-4)
    grown = []
    for d in gap:
        A = envelope.amplitude
        grown.append(A + envelope.growth * (lever.lever.free_amplitude - A))
        envelope.run(np.array([d]))
    amplitude = np.minimum(grown, np.maximum(gap, 0.0))
    assert np.array_equal(run['free'] > 0.5, np.asarray(grown) < np.maximum(gap, 0.0))
    assert run['free'].sum() > 100 and run['pinned'].sum() > 10
    detector = Detector(lever.detector_bandwidth, 1e-4, start=lever.lever.free_amplitude)
    noise = run['deflection'] - detector.run(amplitude)
    assert np.std(noise) == pytest.approx(lever.noise_rms, rel=0.1)
    assert abs(np.mean(noise)) < 4 * lever.noise_rms / math.sqrt(noise.size)


def test_on_a_flat_sample_the_amplitude_holds_the_setpoint_and_the_sensor_images_it():
    # The step lies beyond the scanned area: the tip sees a flat surface at 0.
    setup = load_scan(SCAN, overrides=dict(EIGHT, **{'sample.kind': 'step',
                                                     'sample.position': 29.9e-6}))
    run = run_scan(setup, workers=1)
    im, lever = run.images, setup.cantilever()
    assert isinstance(lever, TappingCantilever)
    assert run.contact == {'free_steps': 0, 'free_intervals': 0, 'pinned_steps': 0}
    assert np.abs(im.amplitude_trace).max() < 3 * lever.noise_rms
    # Held at A_sp = z + z_a - h, the z sensor's height image is the sample's 0.
    assert abs(np.mean(im.height_sensor_trace)) < 0.2e-9
    assert np.std(im.height_trace, axis=1).max() < 2 * lever.noise_rms
    # No dissipation: the phase of a conservative tap, sin(phi) = A_sp / A_0.
    assert np.mean(im.phase_trace) == pytest.approx(math.asin(lever.setpoint_ratio), abs=1e-3)


def test_the_phase_adds_the_energy_dissipated_per_tap():
    lever = TappingCantilever(Lever(free_amplitude=100e-9), dissipation=1e-17)
    reading = np.full(3, lever.setpoint)
    run = {'command': np.zeros(3), 'measurement': np.zeros(3), 'deflection': reading,
           'free': np.array([0.0, 0.0, 1.0]), 'pinned': np.zeros(3)}
    phase = lever.imaged(1.0, run)['phase']
    q, k = lever.lever.quality, lever.lever.spring_constant
    tapping = math.asin(0.8 + q * 1e-17 / (math.pi * k * 80e-9 * 100e-9))
    assert phase[0] == pytest.approx(tapping, rel=1e-12)
    assert phase[2] == pytest.approx(math.asin(0.8), rel=1e-12)      # free: no tap, no loss


@pytest.mark.slow
def test_the_grating_at_one_line_per_second_within_3_percent_and_no_pixel_pinned():
    setup = load_scan(SCAN, overrides=EIGHT)
    m = scan_metrics(run_scan(setup, workers=2), setup)
    assert abs(m['step_height_error_pct']) < 3.0
    assert m['pinned_pixel_fraction'] == 0.0
    assert m['pinned_steps'] > 0                  # pressed in at each step up, briefly
    # The verdicts beyond the tuned case.  At 5 lines/s the tube lags: it parachutes
    # after each step down and never settles on the lower plateau, so the step it meets
    # next is lower and does not pin the tip; the step height says so.
    fast_setup = load_scan(SCAN, overrides=dict(EIGHT, **{'scan.line_rate': 5.0}))
    fast = scan_metrics(run_scan(fast_setup, workers=2), fast_setup)
    assert fast['step_height_error_pct'] < -5.0
    assert fast['free_pixel_fraction'] > 2 * m['free_pixel_fraction']
    assert fast['parachuting_max_m'] > 2 * m['parachuting_max_m']
    # A 20 nm lever (A_sp 16 nm under 100 nm steps) is pressed in at each step up, and
    # the mask shows what the run's counts say.
    small_setup = load_scan(SCAN, overrides=dict(EIGHT, **{'tapping.free_amplitude': 20e-9}))
    run = run_scan(small_setup, workers=2)
    small = scan_metrics(run, small_setup)
    mask = run.images.lost_contact(True)
    assert mask is not None
    assert mask.mean() >= small['pinned_pixel_fraction'] > 0.01
    assert mask.mean() >= small['free_pixel_fraction'] > 2 * m['free_pixel_fraction']


TAP_SMALL = ['--mode', 'tapping', '--lines', '4', '--pixels', '64', '--set',
             'scan.lead_in=0.2']


def test_afm_scan_tapping_writes_amplitude_and_phase_and_says_what_the_tip_did(tmp_path):
    out = tmp_path / 't'
    proc = afm_scan('--params', SCAN, *TAP_SMALL, '--set', 'tapping.free_amplitude=20e-9',
                    '--output', str(out), '--quiet', cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert re.search(r'WARNING: the tip was pinned \(pressed in, amplitude 0\) \d+ steps',
                     proc.stderr), proc.stderr
    assert re.search(r'WARNING: the tip lost contact \d+ times', proc.stderr), proc.stderr
    channels = read_gwy(str(out / 'scan.gwy'))
    titles = [c.title for c in channels]
    assert titles[:8] == ['Height (trace)', 'Height (retrace)', 'Height, z sensor (trace)',
                          'Height, z sensor (retrace)', 'Amplitude error (trace)',
                          'Amplitude error (retrace)', 'Phase (trace)', 'Phase (retrace)']
    assert channels[6].unit == 'rad' and channels[4].unit == 'm'
    assert channels[0].mask is not None and channels[0].mask.max() == 1.0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['z_mode'] == 'tapping' and metrics['pinned_pixel_fraction'] > 0
    assert 'Tapping' in (out / 'report.md').read_text()


@pytest.mark.parametrize('args, match', [
    (['--set', 'tapping.quality=0.5'], 'tapping.quality = 0.5 is outside'),
    (['--set', 'tapping.setpoint=1.2'], 'tapping.setpoint = 1.2 is outside'),
    (['--set', 'tapping.free_amplitude=-1e-9'], 'tapping.free_amplitude = -1e-09 is outside'),
    (['--set', 'tapping.detector_bandwidth=0'], 'tapping.detector_bandwidth = 0.0 is outside'),
    (['--set', 'tapping.mass=1'], 'tapping.mass'),
    (['--set', 'cantilever.approach=-0.9e-3'], 'the tube cannot hold the setpoint'),
])
def test_bad_lever_parameters_exit_2_with_one_line(tmp_path, args, match):
    proc = afm_scan('--params', SCAN, *TAP_SMALL, *args, '--output', str(tmp_path / 'o'),
                    cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and match in lines[0], proc.stderr
    assert not (tmp_path / 'o').exists()


def test_tapping_without_the_z_loop_is_refused(tmp_path):
    proc = afm_scan('--params', SCAN, '--set', 'scan.mode=tapping', '--lines', '4',
                    '--output', str(tmp_path / 'o'), cwd=tmp_path)
    assert proc.returncode == 2 and 'scan.mode tapping needs the z loop' in proc.stderr, \
        proc.stderr
