"""The stage_sim node as a real process: lockstep, offline equality, reconfiguration."""

import math
import time

import numpy as np
import pytest

from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
from afm_stage_sim.plant.schema import stage_from_parameters
from afm_stage_sim.plant.stage import run_open_loop
from afm_stage_sim.plant.waveforms import FieldWaveform
from rosgraph import Driver

pytestmark = pytest.mark.ros

PERIOD_NS = 100_000
PARAMS = '''stage_sim:
  ros__parameters:
    control_period: 1.0e-4
    sensor:
      line_amplitude: 2.0e-8
      noise_rms: 1.0e-8
      seed: 5
    watchdog:
      timeout: 5.0
      safe_field: 1.0e5
    hysteresis:
      N_i: 24
      N_j: 24
'''


@pytest.fixture
def params_file(tmp_path):
    """Write a small-grid stage configuration with noise on."""
    path = tmp_path / 'stage.yaml'
    path.write_text(PARAMS)
    return str(path)


def sine_field(k, _ns=None):
    """Return the test's field sequence: a 50 Hz sine of 2.5 MV/m."""
    return 2.5e6 * math.sin(2 * math.pi * 50.0 * k * 1e-4)


def drive(params_file, procs, steps):
    """Run the stage for ``steps`` lockstep steps; return measurements by step."""
    stage = procs.start('stage_sim', '--ros-args', '--params-file', params_file)
    driver = Driver(answer=lambda k, ns: sine_field(k) if k < steps else None)
    driver.period_ns = PERIOD_NS
    try:
        driver.spin_until(lambda: steps * PERIOD_NS in driver.measurements, 60)
    finally:
        driver.close()
    rc, _, err = procs.interrupt(stage)
    assert rc == 0, err
    assert 'Traceback' not in err
    return np.array([driver.measurements[k * PERIOD_NS] for k in range(steps + 1)])


def test_lockstep_equals_the_offline_run_and_repeats(params_file, procs):
    steps = 400
    first = drive(params_file, procs, steps)
    offline = run_open_loop(
        stage_from_parameters(select_node(load_parameter_file(params_file), 'stage_sim')),
        [sine_field(k) for k in range(steps)])
    np.testing.assert_allclose(first, offline.measurement, rtol=0, atol=1e-12 * 40e-6)
    assert np.ptp(first) > 10e-6                     # it really moved
    second = drive(params_file, procs, steps)
    np.testing.assert_array_equal(first, second)


SHELL = PARAMS + """    actuator: shell
    shell:
      splines: 6
"""


def test_the_shell_stage_in_lockstep_equals_its_offline_run(tmp_path, procs):
    path = tmp_path / 'shell.yaml'
    path.write_text(SHELL)
    steps = 300
    got = drive(str(path), procs, steps)
    stage = stage_from_parameters(select_node(load_parameter_file(str(path)), 'stage_sim'))
    assert stage.actuator.kind == 'shell' and stage.actuator.splines == 6
    offline = run_open_loop(stage, [sine_field(k) for k in range(steps)])
    np.testing.assert_allclose(got, offline.measurement, rtol=0, atol=1e-12 * 40e-6)
    assert np.ptp(got) > 10e-6


def test_live_reconfiguration_is_validated_and_the_node_keeps_running(params_file, procs):
    procs.start('stage_sim', '--ros-args', '--params-file', params_file)
    driver = Driver(answer=lambda k, ns: 0.0 if k < 5 else None)
    driver.period_ns = PERIOD_NS
    try:
        driver.spin_until(lambda: 5 * PERIOD_NS in driver.measurements, 60)
        ok = driver.set_parameters('stage_sim', sensor__noise_rms=5e-8)
        assert ok[0].successful, ok[0].reason
        bad = driver.set_parameters('stage_sim', sensor__noise_rms=-1.0)
        assert not bad[0].successful and 'out of range' in bad[0].reason
        assert 'sensor.noise_rms' in bad[0].reason
        cross = driver.set_parameters('stage_sim', amplifier__E_min=5.0e6)
        assert not cross[0].successful and 'must be below amplifier.E_max' in cross[0].reason
        read_only = driver.set_parameters('stage_sim', mode='realtime')
        assert not read_only[0].successful and 'read-only' in read_only[0].reason
        typed = driver.set_parameters('stage_sim', amplifier__E_max='high')
        assert not typed[0].successful
        # Still stepping after the refusals.
        driver.answer = lambda k, ns: 0.0 if k < 10 else None
        driver.send(5 * PERIOD_NS, 0.0)
        driver.spin_until(lambda: 10 * PERIOD_NS in driver.measurements, 30)
    finally:
        driver.close()


def test_bad_commands_are_counted_and_the_watchdog_ramps_to_the_safe_field(params_file, procs):
    # A short wall-clock timeout: a slow peer would trip it, so only this test uses it.
    # 2e6 -> 1e5 V/m at 2e9 V/m/s: 2e5 V/m a period (1e-4 s), ten watchdog steps.
    procs.start('stage_sim', '--ros-args', '--params-file', params_file, '-p',
                'diagnostics.period:=0.1', '-p', 'watchdog.timeout:=0.1', '-p',
                'watchdog.ramp_rate:=2.0e9', '-p', 'watchdog.lockstep:=ramp')
    driver = Driver(answer=lambda k, ns: 2.0e6 if k < 3 else None)
    driver.period_ns = PERIOD_NS
    try:
        driver.spin_until(lambda: 3 * PERIOD_NS in driver.measurements, 60)
        driver.send(3 * PERIOD_NS, float('nan'))           # non-finite: rejected
        driver.send(1 * PERIOD_NS, 1.0e6)                  # stale stamp: rejected
        driver.send(2 * PERIOD_NS, 2.0e6)                  # the step just taken: a duplicate
        driver.send(3 * PERIOD_NS, 1.0e6, y=1.0)           # reserved axis used: rejected
        # Then silence: after 0.1 s the stage steps toward the safe field, a ramp.
        driver.spin_until(lambda: 14 * PERIOD_NS in driver.truth, 30)
        ramp = [driver.truth[k * PERIOD_NS]['field'] for k in range(3, 15)]
        assert ramp[0] == 2.0e6                               # the last command's
        assert ramp[1:] == pytest.approx([1.8e6 - 2.0e5 * i for i in range(9)] + [1.0e5] * 2,
                                         rel=0, abs=1e-3)
        driver.spin_until(lambda: driver.diagnostics and
                          int(driver.diagnostics[-1]['watchdog_trips']) >= 1 and
                          int(driver.diagnostics[-1]['rejected_nonfinite']) >= 1, 10)
        last = driver.diagnostics[-1]
        assert int(last['rejected_stale']) >= 1 and int(last['duplicate_commands']) >= 1
        assert int(last['rejected_invalid']) >= 1
        assert last['touched'] == '1' and last['node'] == '/stage_sim'
    finally:
        driver.close()
    rc, _, err = procs.interrupt(procs.procs[-1])
    assert rc == 0 and 'TOUCHED: no command for 0.1 s of wall time at step 3' in err, err


def test_by_default_a_silence_is_held_counted_and_the_run_goes_on_unchanged(params_file,
                                                                            procs):
    # watchdog.lockstep: hold -- simulated time waits with the stage: no step, no ramp.
    procs.start('stage_sim', '--ros-args', '--params-file', params_file, '-p',
                'diagnostics.period:=0.1', '-p', 'watchdog.timeout:=0.1')
    quiet = {'until': None}
    driver = Driver(answer=lambda k, ns: None if k == 3 and quiet['until'] is None or
                    k == 3 and time.monotonic() < quiet['until'] else 2.0e6)
    driver.period_ns = PERIOD_NS
    try:
        driver.spin_until(lambda: 3 * PERIOD_NS in driver.measurements, 60)
        quiet['until'] = time.monotonic() + 1.0         # ten timeouts of silence
        driver.spin_until(lambda: driver.diagnostics and
                          int(driver.diagnostics[-1]['stalls']) == 1, 10)
        assert max(driver.truth) == 3 * PERIOD_NS        # held at step 3, nothing stepped
        assert driver.node_level['/stage_sim: counters'][0] == 1
        driver.spin_until(lambda: time.monotonic() > quiet['until'], 5)
        driver.send(3 * PERIOD_NS, 2.0e6)               # the command comes after all
        driver.spin_until(lambda: 8 * PERIOD_NS in driver.truth, 30)
        assert [driver.truth[k * PERIOD_NS]['field'] for k in range(4, 8)] == [2.0e6] * 4
        driver.spin_until(lambda: float(driver.diagnostics[-1]['stalled_s']) > 0.5, 10)
        last = driver.diagnostics[-1]
        assert last['watchdog_steps'] == '0' and last['touched'] == '0'
    finally:
        driver.close()
    rc, _, err = procs.interrupt(procs.procs[-1])
    assert rc == 0 and 'stalled: no command for step 3' in err and 'TOUCHED' not in err, err


@pytest.mark.parametrize('override, message', [
    ('sensor.noise_rms:=-1.0', 'sensor.noise_rms'),
    ('amplifier.E_max:=3000000', '3000000.0 or 3.0e+6'),
    ('use_sim_time:=true', 'use_sim_time must be false on stage_sim: the stage owns /clock'),
    ('hysteresis.density:=gaussian', 'choose one of lognormal_normal, general, joint'),
    ('shell.radius:=0.004', 'shell.radius set, but actuator is rod: they would have no effect'),
    ('actuator:=tube', 'actuator must be one of rod, shell'),
])
def test_unusable_parameters_exit_2_with_the_reason(params_file, procs, override, message):
    proc = procs.start('stage_sim', '--ros-args', '--params-file', params_file, '-p', override)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert message in err
    assert 'Traceback' not in err


def test_field_source_drives_the_stage_like_the_offline_engine(params_file, procs, tmp_path):
    steps = 300
    # The stage waits for the source and this test's node, so step 0 is seen too.
    procs.start('stage_sim', '--ros-args', '--params-file', params_file, '-p',
                'start.measurement_subscribers:=2')
    source = procs.start('field_source', '--ros-args', '-p', 'waveform.type:=triangle', '-p',
                         'waveform.amplitude:=2.0e6', '-p', 'waveform.frequency:=27.9')
    driver = Driver()
    try:
        driver.spin_until(lambda: steps * PERIOD_NS in driver.measurements, 60)
    finally:
        driver.close()
    rc, _, err = procs.interrupt(source)
    assert rc == 0, err
    wave = FieldWaveform('triangle', amplitude=2.0e6, frequency=27.9)
    offline = run_open_loop(
        stage_from_parameters(select_node(load_parameter_file(params_file), 'stage_sim')),
        [wave(k * 1e-4) for k in range(steps)])
    got = np.array([driver.measurements[k * PERIOD_NS] for k in range(steps + 1)])
    np.testing.assert_allclose(got, offline.measurement, rtol=0, atol=1e-12 * 40e-6)


def test_realtime_mode_runs_on_the_wall_clock(params_file, procs):
    procs.start('stage_sim', '--ros-args', '--params-file', params_file, '-p', 'mode:=realtime',
                '-p', 'control_period:=0.002', '-p', 'diagnostics.period:=0.2')
    procs.start('field_source', '--ros-args', '-p', 'waveform.type:=sine')
    driver = Driver()
    try:
        driver.spin_until(lambda: len(driver.measurements) > 200, 60)
        driver.spin_until(lambda: driver.diagnostics and
                          int(driver.diagnostics[-1]['steps']) > 200, 30)
    finally:
        driver.close()
    stamps = sorted(driver.measurements)
    assert all(b - a == 2_000_000 for a, b in zip(stamps[-100:], stamps[-99:]))
    assert driver.diagnostics[-1]['actuator'] == 'rod'


def test_the_shell_stage_runs_in_realtime_and_reports_its_actuator(tmp_path, procs):
    path = tmp_path / 'shell.yaml'
    path.write_text(SHELL)
    # 1 kHz: at the file's 10 kHz a loaded two-core host cannot answer every tick.
    procs.start('stage_sim', '--ros-args', '--params-file', str(path), '-p', 'mode:=realtime',
                '-p', 'control_period:=0.001', '-p', 'diagnostics.period:=0.2')
    procs.start('field_source', '--ros-args', '-p', 'waveform.type:=sine')
    driver = Driver()
    try:
        # The field source may be discovered after the stage starts ticking: wait for
        # the tube to move, not for a number of steps.
        driver.spin_until(lambda: driver.diagnostics and
                          int(driver.diagnostics[-1]['steps']) > 1000 and
                          len(driver.measurements) > 1 and
                          np.ptp(list(driver.measurements.values())) > 10e-6, 60)
        # A shell parameter needs a re-build: refused live, with the reason.
        result, = driver.set_parameters('stage_sim', shell__radius=4.0e-3)
    finally:
        driver.close()
    last = driver.diagnostics[-1]
    assert last['actuator'] == 'shell'
    assert float(last['first_resonance_hz']) == pytest.approx(
        stage_from_parameters({'actuator': 'shell', 'shell.splines': 6}).actuator
        .first_resonance(), rel=1e-3)
    assert not result.successful and 'read-only' in result.reason


def test_open_loop_demo_runs_the_graph_and_matches_offline(tmp_path):
    import subprocess
    import sys
    from pathlib import Path
    out = tmp_path / 'demo'
    proc = subprocess.run([str(Path(sys.executable).with_name('afm-open-loop-demo')),
                           '--duration', '0.05', '--output', str(out)], capture_output=True,
                          text=True, timeout=180, cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'max |y difference| = 0 m' in proc.stdout
    assert (out / 'open_loop.png').read_bytes()[:4] == b'\x89PNG'
    assert (out / 'open_loop.csv').read_text().startswith('t,E,P,u,y')
