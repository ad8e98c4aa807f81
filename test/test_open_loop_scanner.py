"""The calibrated open-loop scanner: a poled stack, its linear drive, its image."""

import math

import numpy as np
import pytest

from afm_controllers.errors import ControllerError, ScanError
from afm_controllers.filters.inverse_filter import InverseFilter
from afm_controllers.scan.calibration import TOLERANCE, calibrate_axis
from afm_controllers.scan.engine import run_scan, scan_metrics
from afm_controllers.scan.raster import Raster
from afm_controllers.scan.schema import ScanSetup, load_scan, open_loop_sections
from afm_controllers.schema import make_filter
from afm_stage_sim.io.parameter_file import load_parameter_file
from afm_stage_sim.io.paths import resolve_path
from afm_stage_sim.plant.schema import stage_from_parameters
from afm_stage_sim.plant.stage import poling_history, run_open_loop

SCAN = resolve_path('package://afm_stage/config/scan.yaml')


def _sections():
    return load_parameter_file(SCAN)


@pytest.mark.parametrize('u', [0.0, 0.05, 0.12])
def test_the_calibrated_linear_filter_is_the_straight_line_it_was_given(u):
    s, y_c, E_c, g = 12e-12, 117e-6, 1.1e6, 1.081e-4
    filt = make_filter({'filter.type': 'linear', 'filter.E_min': 0.0, 'filter.E_max': 3e6,
                        'filter.sensitivity': s, 'filter.centre': y_c, 'filter.E_centre': E_c,
                        'filter.rod_gain': g})
    want = min(max(E_c + (g * u - y_c) / s, 0.0), 3e6)
    assert filt.step(u) == pytest.approx(want, rel=1e-12, abs=1e-6)
    # Uncalibrated, it is the nominal scaling it always was.
    assert InverseFilter('linear').step(u) == u * 3e6 / 0.375


def test_a_poled_stack_rests_where_driving_it_through_its_poling_leaves_it():
    section = dict(_sections()['/x/open_loop/stage_sim'])
    poled = stage_from_parameters(section)
    virgin = stage_from_parameters(dict(section, **{'poling.field': 0.0}))
    assert virgin.actuator.displacement == 0.0
    by_hand = run_open_loop(virgin, poling_history(3e6, 10.0, virgin.period))
    # The remanent strain of the poled state: tens of micrometres at zero field.
    assert poled.actuator.displacement > 50e-6
    assert poled.actuator.displacement == pytest.approx(by_hand.displacement[-1], abs=1e-9)
    assert poled.time == 0.0 and poled.step_index == 0


def test_the_raster_sweep_lead_in_meets_row_0_coming_back_from_the_last_row():
    r = Raster(lines=8, pixels=16, size_x=10e-6, size_y=10e-6, lead_in=0.5,
               lead_in_sweep=True)
    _, y = r.references(np.arange(r.lead_in_steps + 1))
    first, last = -5e-6 + 0.5 * r.pixel_size[1], 5e-6 - 0.5 * r.pixel_size[1]
    assert np.max(y) == pytest.approx(r.centre_y + last, abs=1e-12)
    assert y[-1] == pytest.approx(r.centre_y + first, abs=1e-12)
    assert y[0] == pytest.approx(0.0, abs=1e-12)                    # from rest


def test_the_calibration_is_what_the_sensor_reads_over_the_scan_range():
    sections = _sections()
    setup = load_scan(SCAN, controller='none')
    cal = calibrate_axis('x', open_loop_sections(sections, 'x'), setup.raster)
    # The shipped file carries this calibration (`make scan-calibrate`).
    shipped = sections['/x/open_loop/inverse_filter']
    assert cal.sensitivity == pytest.approx(shipped['filter.sensitivity'], rel=1e-3)
    assert cal.centre == pytest.approx(shipped['filter.centre'], abs=20e-9)
    # Driven through its own line, the sensor's straight line over the scan range has
    # the slope and the centre it was given.
    again = calibrate_axis('x', {'stage_sim': sections['/x/open_loop/stage_sim'],
                                 'inverse_filter': dict(shipped, **cal.filter_values())},
                           setup.raster)
    assert again.rounds == 1
    assert abs(again.sensitivity - cal.sensitivity) <= 2 * TOLERANCE * cal.sensitivity
    # The fields stay inside a unipolar stack's range, and the line leaves the loop.
    assert 0.0 < cal.field_range[0] < cal.field_range[1] < 3e6
    assert 0.02 < cal.residual_max / cal.fit_range < 0.2


@pytest.mark.parametrize('change, match', [
    ({'filter.sensitivity': 0.0}, 'not calibrated'),
    ({'filter.E_centre': 3.5e6}, 'outside the filter'),
])
def test_an_uncalibrated_or_impossible_drive_is_refused(change, match):
    sections = {k: dict(v) for k, v in _sections().items()}
    sections['/x/open_loop/inverse_filter'].update(change)
    with pytest.raises(ScanError, match=match):
        if 'filter.sensitivity' in change:
            ScanSetup.from_sections(sections, controller='none')
        else:
            calibrate_axis('x', open_loop_sections(sections, 'x'),
                           load_scan(SCAN, controller='none').raster)


def test_a_scan_file_without_an_open_loop_scanner_says_what_to_do():
    sections = {k: v for k, v in _sections().items() if '/open_loop/' not in k}
    with pytest.raises(ScanError, match='scan.open_loop_scanner=stage'):
        ScanSetup.from_sections(sections, controller='none')
    # The feedback stages driven open loop, as before, when asked for.
    setup = ScanSetup.from_sections(sections, controller='none',
                                    overrides={'scan.open_loop_scanner': 'stage'})
    assert setup.raster.centre_x == 20e-6 and not setup.raster.lead_in_sweep


def test_the_calibrated_scanners_centre_is_its_calibrations_not_a_command_lines():
    with pytest.raises(ScanError, match='is its calibration'):
        load_scan(SCAN, controller='none', overrides={'scan.centre_x': 30e-6})
    setup = load_scan(SCAN, controller='none')
    shipped = _sections()['/x/open_loop/inverse_filter']['filter.centre']
    assert setup.raster.centre_x == shipped and setup.raster.lead_in_sweep


def test_the_poling_a_filter_follows_is_checked():
    with pytest.raises(ControllerError, match='poling needs a finite field'):
        make_filter({'filter.type': 'model', 'filter.poling_field': 3e6,
                     'filter.poling_rest': math.nan})


@pytest.mark.slow
def test_the_open_loop_image_is_distorted_as_a_scanners_is_and_the_model_corrects_it():
    # 32 lines of the default 20 um scan at 1 line/s: what the image shows, measured
    # against the truth channels the scan also writes.
    base = {'scan.lines': 32, 'scan.pixels': 256}
    out = {}
    for filt in ('linear', 'model'):
        setup = load_scan(SCAN, overrides=base, controller='none', filter_kind=filt)
        run = run_scan(setup, workers=2)
        out[filt] = (scan_metrics(run, setup), run.images)
    linear, model = out['linear'][0], out['model'][0]
    assert linear['x_features_reliable'] and model['x_features_reliable']
    size = 20e-6
    # Open loop: the classic distortion -- non-linearity of several % and a trace/retrace
    # shift of a few % of the range -- in an image whose grating is recognisable.
    assert 0.03 < linear['x_nonlinearity_m'] / size < 0.15, linear
    assert 0.02 < abs(linear['trace_retrace_offset_m']) / size < 0.10, linear
    # The figures are the truth's: the X error channels' spread agrees with the feature error.
    images = out['linear'][1]
    truth = np.nanpercentile(np.abs(images.x_error_trace), 95)
    assert linear['x_feature_error_p95_m'] == pytest.approx(truth, rel=0.25)
    # Chapter 7's compensation with a model identified over the scan's minor loops: the
    # shift and the non-linearity at least 5x smaller, the figures still the truth's.
    assert abs(model['trace_retrace_offset_m']) < abs(linear['trace_retrace_offset_m']) / 5
    assert model['x_nonlinearity_m'] < linear['x_nonlinearity_m'] / 5
    assert model['x_feature_error_p95_m'] < linear['x_feature_error_p95_m'] / 5
    truth = np.nanpercentile(np.abs(out['model'][1].x_error_trace), 95)
    assert model['x_feature_error_p95_m'] == pytest.approx(truth, rel=0.25, abs=10e-9)
