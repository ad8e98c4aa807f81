"""Sensor noise, amplifier limits, drift and the offline open-loop engine."""

import numpy as np
import pytest
from scipy import signal

from afm_stage_sim.errors import ModelError
from afm_stage_sim.hysteresis.model import ThermalParameters
from afm_stage_sim.plant.highpass import butterworth_highpass_sos, sosfilt
from afm_stage_sim.plant.schema import check_stage_value, stage_from_parameters
from afm_stage_sim.plant.sensor import Sensor, SensorParameters
from afm_stage_sim.plant.stage import AmplifierLimits, DriftParameters, Stage, run_open_loop
from conftest import lognormal

PERIOD = 1e-4


def noise(params, n=2 ** 16):
    """N samples of s + n."""
    sensor = Sensor(params, PERIOD)
    return np.array([sensor.noise(k) for k in range(n)])


def test_high_frequency_noise_has_its_rms_and_lives_above_the_corner():
    x = noise(SensorParameters(noise_rms=1e-8, noise_corner=150.0, seed=4))
    assert np.std(x) == pytest.approx(1e-8, rel=0.03)
    f, pxx = signal.welch(x, fs=1 / PERIOD, nperseg=8192)
    below = pxx[(f > 5) & (f < 50)].mean()
    above = pxx[(f > 500) & (f < 2000)].mean()
    assert below < 0.02 * above                  # 2nd-order high-pass: ~-40 dB/decade


def test_line_noise_is_a_60_hz_sine_with_harmonics():
    x = noise(SensorParameters(line_amplitude=3e-8, line_harmonics=(1e-8,), line_phase=0.3),
              n=10000)
    t = np.arange(x.size) * PERIOD
    expected = 3e-8 * np.sin(2 * np.pi * 60 * t + 0.3) + 1e-8 * np.sin(2 * np.pi * 120 * t + 0.6)
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-20)


def test_noise_is_reproducible_by_seed_and_differs_across_seeds():
    a = noise(SensorParameters(noise_rms=1e-8, seed=1), n=5000)
    b = noise(SensorParameters(noise_rms=1e-8, seed=1), n=5000)
    c = noise(SensorParameters(noise_rms=1e-8, seed=2), n=5000)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_live_level_change_keeps_the_stream():
    ref = noise(SensorParameters(noise_rms=1e-8, seed=3), n=3000)
    sensor = Sensor(SensorParameters(noise_rms=1e-8, seed=3), PERIOD)
    first = [sensor.noise(k) for k in range(1000)]
    sensor.set_params(SensorParameters(noise_rms=2e-8, seed=3))
    rest = [sensor.noise(k) for k in range(1000, 3000)]
    np.testing.assert_array_equal(first, ref[:1000])
    np.testing.assert_allclose(rest, 2 * ref[1000:], rtol=1e-12)


def test_quantization_rounds_the_measurement():
    sensor = Sensor(SensorParameters(quantization=1e-9), PERIOD)
    assert sensor.measure(1.2345678e-6, 0) == pytest.approx(1.235e-6, abs=1e-18)


def test_noise_reaches_the_measurement_only():
    E = 2.5e6 * np.sin(2 * np.pi * 5 * np.arange(2000) * PERIOD)
    quiet = run_open_loop(Stage(lognormal(24), PERIOD), E)
    noisy = run_open_loop(Stage(lognormal(24), PERIOD,
                                sensor=SensorParameters(noise_rms=5e-8, line_amplitude=5e-8)), E)
    np.testing.assert_array_equal(noisy.displacement, quiet.displacement)
    np.testing.assert_array_equal(quiet.measurement, quiet.displacement)
    assert np.std(noisy.measurement - noisy.displacement) > 3e-8


def test_commands_outside_the_amplifier_limits_are_clamped_and_counted():
    stage = Stage(lognormal(24), PERIOD, limits=AmplifierLimits(-1e6, 2e6))
    run = run_open_loop(stage, [5e6, -5e6, 1e6])
    np.testing.assert_array_equal(run.field[1:], [2e6, -1e6, 1e6])
    np.testing.assert_array_equal(run.clamped[1:], [True, True, False])
    assert stage.clamp_count == 2


def test_non_finite_command_is_refused_and_the_state_kept():
    stage = Stage(lognormal(24), PERIOD)
    stage.advance(1e6)
    before = (stage.step_index, stage.measurement, stage.actuator.displacement)
    with pytest.raises(ModelError, match='finite'):
        stage.advance(float('nan'))
    assert (stage.step_index, stage.measurement, stage.actuator.displacement) == before


@pytest.mark.parametrize('thermal', [False, True])
def test_the_offline_engine_gives_the_samples_of_stepping_bit_for_bit(thermal):
    # run_open_loop runs the hysteresis as one block; the stage_sim node steps it.
    model = lognormal(16, thermal=ThermalParameters(beta=0.01, tau=2e-3) if thermal else None)
    E = 3.5e6 * np.sin(2 * np.pi * 50 * np.arange(3000) * PERIOD) + 2e5

    def stage():
        return Stage(model, PERIOD, limits=AmplifierLimits(-2e6, 3e6),
                     drift=DriftParameters(enabled=True, heating=1e-5, time_constant=0.2),
                     sensor=SensorParameters(noise_rms=5e-8, line_amplitude=5e-8,
                                             quantization=1e-10, seed=4))
    blocked, stepped = stage(), stage()
    run = run_open_loop(blocked, E)
    samples = [stepped.advance(e) for e in E]
    for name in ('measurement', 'displacement', 'velocity', 'polarization', 'field',
                 'temperature', 'clamped'):
        np.testing.assert_array_equal(getattr(run, name)[1:],
                                      [getattr(s, name) for s in samples], err_msg=name)
    np.testing.assert_array_equal(run.time[1:], [s.step * PERIOD for s in samples])
    assert run.clamped.any() and blocked.temperature > 0.0
    assert (blocked.clamp_count, blocked.step_index, blocked.measurement) == \
        (stepped.clamp_count, stepped.step_index, stepped.measurement)
    assert blocked.advance(1e6) == stepped.advance(1e6)     # the states carry on alike
    with pytest.raises(ModelError, match=r'must be finite, got nan at index 1'):
        blocked.advance_block([1e6, float('nan')])
    assert blocked.step_index == stepped.step_index          # nothing applied
    assert blocked.advance_block([]) == [] and blocked.step_index == stepped.step_index


def test_drift_off_repeats_and_drift_on_makes_repeated_runs_differ():
    E = 2.5e6 * np.sin(2 * np.pi * 10 * np.arange(5000) * PERIOD)
    for enabled in (False, True):
        stage = Stage(lognormal(24), PERIOD,
                      drift=DriftParameters(enabled=enabled, heating=1e-5, time_constant=0.2))
        run_open_loop(stage, E)                 # leave the depoled state behind
        first = run_open_loop(stage, E).displacement
        second = run_open_loop(stage, E).displacement
        difference = np.max(np.abs(second - first))
        if enabled:
            assert difference > 1e-7            # warmer stage, larger stroke
            assert stage.temperature > 0.1
        else:
            assert difference < 1e-12 * 40e-6    # the loop is closed: same cycle again


def test_stage_from_parameters_and_refusals():
    stage = stage_from_parameters({'hysteresis.N_i': 8, 'hysteresis.N_j': 8,
                                   'sensor.noise_rms': 1e-8, 'rod.model': 'complete'})
    assert stage.actuator.model == 'complete'
    assert check_stage_value('sensor.noise_rms', -1.0).startswith(
        'sensor.noise_rms = -1.0 is outside')
    assert 'one of lockstep, realtime' in check_stage_value('mode', 'fast')
    assert 'must be a double' in check_stage_value('amplifier.E_max', 'high')
    # As rcl and the node: an integer is not a double.
    assert 'got the integer value 3000000' in check_stage_value('amplifier.E_max', 3000000)
    with pytest.raises(ValueError, match='whole number of nanoseconds'):
        stage_from_parameters({'control_period': 1.0000001e-4})
    with pytest.raises(ValueError, match=r'unknown stage parameter\(s\) sensr.noise'):
        stage_from_parameters({'sensr.noise': 1.0})


@pytest.mark.parametrize('order', range(1, 9))
@pytest.mark.parametrize('corner, fs', [(150.0, 1e4), (150.0, 1e3), (400.0, 1e3), (10.0, 1e5)])
def test_the_sensor_high_pass_is_scipys_butterworth(order, corner, fs):
    ours = butterworth_highpass_sos(order, corner, fs)
    theirs = signal.butter(order, corner, 'highpass', fs=fs, output='sos')
    w = np.linspace(0.0, np.pi, 513)
    np.testing.assert_allclose(np.abs(signal.sosfreqz(ours, w)[1]),
                               np.abs(signal.sosfreqz(theirs, w)[1]), rtol=1e-9, atol=1e-12)
    x = np.random.default_rng(order).standard_normal(3000)
    y, zf = sosfilt(ours, x[:1000], np.zeros((ours.shape[0], 2)))
    y2, _ = sosfilt(ours, x[1000:], zf)                 # the state carries across blocks
    expected = signal.sosfilt(theirs, x)
    np.testing.assert_allclose(np.concatenate([y, y2]), expected, rtol=0,
                               atol=1e-9 * np.max(np.abs(expected)))


@pytest.mark.parametrize('order, corner, match', [(0, 150.0, 'order 1..8'),
                                                  (9, 150.0, 'order 1..8'),
                                                  (2, 5000.0, 'corner < fs/2'),
                                                  (2, 0.0, '0 < corner')])
def test_a_high_pass_that_cannot_be_made_is_refused(order, corner, match):
    with pytest.raises(ModelError, match=match):
        butterworth_highpass_sos(order, corner, 1e4)


@pytest.mark.parametrize('field, target, expected', [
    (7.0e5, 0.0, 6.9e5),              # down by rate * period
    (-7.0e5, 0.0, -6.9e5),            # up, from below
    (5.0e3, 0.0, 0.0),                # within one step: lands, never overshoots
    (0.0, 1.0e5, 1.0e4),              # toward a nonzero safe field
    (float('nan'), 1.0e5, 1.0e5),     # no field yet: the safe field at once
])
def test_the_watchdog_ramp_moves_one_period_of_its_rate_toward_the_safe_field(
        field, target, expected):
    from afm_stage_sim.plant.safe_field import ramp_seconds, ramp_toward
    assert ramp_toward(field, target, rate=1.0e8, period=1.0e-4) == pytest.approx(expected)
    if field == field:
        assert ramp_seconds(field, target, 1.0e8) == pytest.approx(abs(target - field) / 1e8)
