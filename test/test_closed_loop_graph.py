"""The closed loop as four ROS 2 processes: equal to the offline engine, live redesign."""

import time

import numpy as np
import pytest

from afm_controllers.loop.engine import load_closed_loop
from afm_controllers.loop.loop import run_closed_loop
from afm_controllers.schema import make_controller, make_filter, make_reference
from afm_stage_sim.plant.schema import stage_from_parameters
from rosgraph import Driver

pytestmark = pytest.mark.ros

PERIOD_NS = 100_000
CONFIG = '''stage_sim:
  ros__parameters:
    sensor:
      line_amplitude: 2.0e-8
      noise_rms: 1.0e-8
      seed: 3
    watchdog:
      timeout: 10.0
    hysteresis:
      N_i: 40
      N_j: 40
controller:
  ros__parameters:
    controller:
      type: pi
inverse_filter:
  ros__parameters:
    filter:
      type: model
      model_params: {root}/config/filter_lognormal_n24.yaml
reference:
  ros__parameters:
    reference:
      kind: crcs
      t1: 0.005
      t2: 0.015
      t3: 0.02
      frequency: 20.0
'''


@pytest.fixture
def config(tmp_path):
    """Write the closed-loop configuration of these tests."""
    from pathlib import Path
    path = tmp_path / 'closed_loop.yaml'
    path.write_text(CONFIG.format(root=Path(__file__).resolve().parents[1]))
    return str(path)


def start_graph(procs, config, *stage_args):
    """Start the four nodes of Figure 6.1 as separate processes."""
    for exe in ('inverse_filter', 'controller', 'reference'):
        procs.start(exe, '--ros-args', '--params-file', config)
    procs.start('stage_sim', '--ros-args', '--params-file', config, *stage_args)


def offline_run(config, steps):
    """Return the offline engine's run of ``config``'s loop over ``steps`` steps."""
    sec = load_closed_loop(config)
    stage = stage_from_parameters(sec['stage_sim'])
    controller, _ = make_controller(dict(sec['controller'], control_period=stage.period))
    return run_closed_loop(stage, controller, make_filter(sec['inverse_filter']),
                           make_reference(sec['reference']), steps)


def assert_equals_offline(measurements, config, steps):
    """Assert the first ``steps`` measurements (by stamp) are the offline run's; return them."""
    got = np.array([measurements[k * PERIOD_NS] for k in range(steps)])
    np.testing.assert_allclose(got, offline_run(config, steps).measurement, rtol=0,
                               atol=1e-12 * 40e-6)
    return got


def test_four_process_loop_equals_the_offline_engine(config, procs):
    steps = 600
    # Step 0 is compared too: the stage waits for controller, reference and this test.
    start_graph(procs, config, '-p', 'start.measurement_subscribers:=3')
    driver = Driver()
    try:
        driver.spin_until(lambda: steps * PERIOD_NS in driver.measurements, 90)
    finally:
        driver.close()
    got = assert_equals_offline(driver.measurements, config, steps)
    assert np.ptp(got) > 5e-6


SHELL = CONFIG.replace("""    watchdog:
      timeout: 10.0
""", """    watchdog:
      timeout: 10.0
    actuator: shell
    shell:
      tip_mass: 0.01
""").replace("""      type: pi
""", """      type: hinf
    plant:
      source: stage
""")


def test_the_loop_on_the_shell_designs_for_the_stage_and_equals_offline(tmp_path, procs):
    from pathlib import Path
    config = tmp_path / 'shell.yaml'
    config.write_text(SHELL.format(root=Path(__file__).resolve().parents[1]))
    config = str(config)
    steps = 400
    start_graph(procs, config, '-p', 'start.measurement_subscribers:=3')
    driver = Driver()
    try:
        driver.spin_until(lambda: steps * PERIOD_NS in driver.measurements, 120)
        # The controller took its plant from the stage's actuator, not its defaults.
        got_plant = driver.get_parameters('controller', 'plant.k', 'plant.m')
    finally:
        driver.close()
    sec = load_closed_loop(config)
    stage = stage_from_parameters(sec['stage_sim'])
    m, _, k, _ = stage.actuator.design_plant()
    assert got_plant == [pytest.approx(k, rel=1e-12), pytest.approx(m, rel=1e-12)]
    assert k != pytest.approx(3.0e7, rel=0.1)               # not the rod's default plant
    controller, _ = make_controller(dict(sec['controller'], control_period=stage.period),
                                    actuator=stage.actuator)
    offline = run_closed_loop(stage, controller, make_filter(sec['inverse_filter']),
                              make_reference(sec['reference']), steps)
    got = np.array([driver.measurements[k * PERIOD_NS] for k in range(steps)])
    np.testing.assert_allclose(got, offline.measurement, rtol=0, atol=1e-12 * 40e-6)
    assert np.ptp(got) > 5e-6


def test_a_controller_designing_for_a_missing_stage_exits_2_with_the_reason(tmp_path, procs):
    proc = procs.start('controller', '--ros-args', '-p', 'plant.source:=stage',
                       '-p', 'plant.stage_wait:=1.0', '-p', 'plant.stage_node:=no_stage')
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert "no parameter service of node 'no_stage'" in err
    assert 'Traceback' not in err


def test_the_controller_designs_for_the_delay_of_the_mode_the_stage_runs(procs):
    # Started before its stage, the controller waits for it (a peer that comes late),
    # then designs for its mode: realtime, one period of loop delay.
    slow = ['-p', 'control_period:=1e-3']
    # No filter here: the span alone is the verdict (the describing function needs one).
    proc = procs.start('controller', '--ros-args', *slow, '-p', 'design.verdict:=frozen_gain')
    driver = Driver()
    status = lambda: driver.node_status.get('/controller: counters', {})   # noqa: E731
    try:
        driver.spin_until(lambda: '/controller: counters' in driver.node_status, 30)
        time.sleep(1.5)         # the stimulus: the stage starts well after the controller
        assert status().get('controller') == ''             # no design without the stage
        stage = procs.start('stage_sim', '--ros-args', '-p', 'mode:=realtime', *slow)
        driver.spin_until(lambda: status().get('controller'), 60)
        report = status()['controller']
    finally:
        driver.close()
    assert 'loop delay 1 period (design.delay_steps -1: the stage runs realtime)' in report
    assert 'sampled loop with a loop delay of 1 period: stable for' in report
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err
    assert "waiting for stage 'stage_sim' to design for the delay of its mode" in err
    assert procs.interrupt(stage)[0] == 0


def test_live_redesign_is_validated_and_switches_bumplessly(config, procs):
    start_graph(procs, config)
    driver = Driver()
    try:
        # The loop runs: 200 steps seen, whichever (the stage does not wait for this
        # listener, and discovery can take it 2-3 s to hear the first).
        driver.spin_until(lambda: len(driver.measurements) > 200, 90)
        assert driver.set_parameters('controller', weights__Wu=0.0)[0].successful   # pi: unused
        refused = driver.set_parameters('controller', controller__type='hinf')
        assert not refused[0].successful and '(ii) D12' in refused[0].reason
        assert driver.set_parameters('controller', weights__Wu=1.0)[0].successful
        bad = driver.set_parameters('controller', controller__type='pid')
        assert not bad[0].successful and 'must be one of pi, p, onoff, h2, hinf' in bad[0].reason
        ok = driver.set_parameters('controller', controller__type='hinf')
        assert ok[0].successful, ok[0].reason
        seen = len(driver.measurements)
        driver.spin_until(lambda: len(driver.measurements) > seen + 3000, 90)
        stamps = sorted(driver.measurements)[-2000:]
        y = np.array([driver.measurements[s] for s in stamps])
        assert np.all(np.isfinite(y)) and np.max(np.abs(y)) < 45e-6   # still tracking
    finally:
        driver.close()


@pytest.mark.parametrize('exe, node, name, value', [
    ('controller', 'controller', 'controller.type', 'pi'),
    ('inverse_filter', 'inverse_filter', 'filter.type', 'model'),
    ('reference', 'reference', 'reference.kind', 'crcs'),
    ('stage_sim', 'stage_sim', 'mode', 'lockstep'),
    ('field_source', 'field_source', 'waveform.type', 'triangle'),
])
def test_every_node_starts_with_its_defaults_alone_and_stops_cleanly(procs, exe, node, name,
                                                                     value):
    proc = procs.start(exe)
    driver = Driver()
    try:
        assert driver.get_parameters(node, name) == [value]
    finally:
        driver.close()
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err
    assert 'Traceback' not in err


def test_composed_loop_with_the_local_bus_equals_the_offline_engine(config, procs):
    # The composed loop does not wait for outside listeners, so the test node
    # sees a stretch of the run, not its start; each stamp seen is compared.
    proc = procs.start('afm-closed-loop', '--ros-args', '--params-file', config)
    driver = Driver()
    try:
        driver.spin_until(lambda: len(driver.measurements) >= 500, 90)
    finally:
        driver.close()
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err
    seen = sorted(driver.measurements)
    steps = seen[-1] // PERIOD_NS + 1
    offline = offline_run(config, steps)
    got = np.array([driver.measurements[ns] for ns in seen])
    expected = offline.measurement[[ns // PERIOD_NS for ns in seen]]
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * 40e-6)
    # Per-step topics go out on DDS while someone outside listens: the truth too.
    truth = [ns for ns in sorted(driver.truth) if ns <= seen[-1]]
    assert len(truth) >= 100
    np.testing.assert_allclose([driver.truth[ns]['displacement'] for ns in truth],
                               offline.displacement[[ns // PERIOD_NS for ns in truth]],
                               rtol=0, atol=1e-12 * 40e-6)


def test_the_adaptive_inverse_filter_learns_inside_the_four_process_loop(tmp_path, procs):
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    text = CONFIG.format(root=root).replace(
        '      type: model\n',
        '      type: model\n      adaptive: true\n      adaptive_window: 0.05\n'
        '      adaptive_blend: 0.005\n').replace(
        '    watchdog:\n', '    drift:\n      enabled: true\n      heating: 1.0e-3\n'
        '    watchdog:\n')
    assert 'adaptive: true' in text and 'heating' in text
    config = tmp_path / 'adaptive.yaml'
    config.write_text(text)
    for exe in ('controller', 'reference', 'stage_sim'):
        procs.start(exe, '--ros-args', '--params-file', str(config))
    filt = procs.start('inverse_filter', '--ros-args', '--params-file', str(config))
    driver = Driver()
    try:
        assert driver.get_parameters('inverse_filter', 'filter.adaptive') == [True]
        driver.spin_until(lambda: 3000 * PERIOD_NS in driver.measurements, 120)
        # The fits run in a worker thread and a window that comes while one runs is
        # skipped, so which windows are fitted, and when an update lands, follows the
        # host's speed, not the step count: wait for the first accepted update.
        status = '/inverse_filter: counters'
        driver.spin_until(lambda: int(driver.node_status.get(status, {}).get(
            'adaptive_updates', 0)) >= 1, 120)
        stamps = sorted(driver.measurements)[-500:]
        y = np.array([driver.measurements[s] for s in stamps])
        assert np.all(np.isfinite(y)) and np.max(np.abs(y)) < 45e-6   # still tracking
    finally:
        driver.close()
    rc, _, err = procs.interrupt(filt)
    assert rc == 0, err
    assert 'adaptive inverse: weights updated, held-out window misfit' in err


def test_a_restarted_controller_joins_the_running_stage_without_a_kick(config, procs):
    # The stage waits (lockstep, watchdog 10 s) while its controller is down; the new
    # controller continues from the filter's last command, so the run goes on as the
    # uninterrupted one (the offline engine) would, not from a zero state (a 15-24 um kick).
    start_graph(procs, config, '-p', 'start.measurement_subscribers:=3')   # as offline
    controller = procs.procs[1]
    driver = Driver()
    try:
        driver.spin_until(lambda: len(driver.truth) > 400, 90)
        assert procs.interrupt(controller)[0] == 0
        # The driver's backlog drains; the stage, without its controller, stops stepping.
        seen = {'last': max(driver.truth), 'since': time.monotonic()}

        def quiet():
            if max(driver.truth) != seen['last']:
                seen['last'], seen['since'] = max(driver.truth), time.monotonic()
            return time.monotonic() - seen['since'] > 1.0
        driver.spin_until(quiet, 60)
        stopped = max(driver.truth) // PERIOD_NS
        again = procs.start('controller', '--ros-args', '--params-file', config)
        driver.spin_until(lambda: max(driver.truth) >= (stopped + 300) * PERIOD_NS, 90)
    finally:
        driver.close()
    rc, _, err = procs.interrupt(again)
    assert rc == 0, err
    import re
    joined = re.search(r'joining a running stage at t = ([\d.]+) s: starting from [-\d.e]+ '
                       r'C/m\^2, the last command /inverse_filter stepped', err)
    assert joined, err
    first = int(round(float(joined[1]) / 1e-4))          # the step it answered first
    assert first == stopped        # truth k+1 came from the old controller's command k
    offline = offline_run(config, first + 201)
    # Truth t_k is the offline run's displacement[k]: the same run up to the restart.
    before = range(first - 200, first + 1)
    x = np.array([driver.truth[k * PERIOD_NS]['displacement'] for k in before])
    np.testing.assert_array_equal(x, offline.displacement[before.start:before.stop])
    # Step `first` is the new controller's first command: from t_{first+1} on, the
    # tracking error is the uninterrupted run's (here 4.6 um at worst; a zero-state
    # start kicked the stage by 24 um).
    after = range(first + 1, first + 201)
    x = np.array([driver.truth[k * PERIOD_NS]['displacement'] for k in after])
    r = offline.reference[after.start:after.stop]
    joined = np.max(np.abs(x - r))
    uninterrupted = np.max(np.abs(offline.displacement[after.start:after.stop] - r))
    assert joined < 1.25 * uninterrupted + 0.1e-6, (joined, uninterrupted)


def test_a_stage_that_crashed_and_restarts_runs_its_new_run_as_a_fresh_graph_would(
        config, procs):
    # A new stage begins at t = 0; the controller, filter and reference, still running from
    # the old run, start over, so the new run is the offline engine's from its first step
    # (before, they took stamp 0 for an old step and the new stage waited for ever).
    import os
    import signal
    start_graph(procs, config, '-p', 'start.measurement_subscribers:=3')
    stage = procs.procs[3]
    driver = Driver()
    steps = 400
    try:
        driver.spin_until(lambda: len(driver.measurements) > 300, 90)
        os.kill(stage.pid, signal.SIGKILL)                   # a crash, not a clean stop
        stage.wait()
        count = {'n': len(driver.measurements), 'since': time.monotonic()}

        def drained():                                  # what it sent before has arrived
            if len(driver.measurements) != count['n']:
                count['n'], count['since'] = len(driver.measurements), time.monotonic()
            return time.monotonic() - count['since'] > 0.5
        driver.spin_until(drained, 30)
        driver.measurements.clear()
        procs.start('stage_sim', '--ros-args', '--params-file', config,
                    '-p', 'start.measurement_subscribers:=3')
        driver.spin_until(lambda: steps * PERIOD_NS in driver.measurements, 90)
    finally:
        driver.close()
    assert_equals_offline(driver.measurements, config, steps)
    for name, proc in zip(('inverse_filter', 'controller', 'reference'), procs.procs):
        rc, _, err = procs.interrupt(proc)
        assert rc == 0, err
        assert 'the stage began a new run at t = 0 (it restarted)' in err, (name, err)


def test_a_stalled_stage_is_an_error_in_every_peers_diagnostics_until_it_steps_again(
        config, procs):
    import os
    import signal
    start_graph(procs, config)
    stage = procs.procs[3]
    driver = Driver()
    levels = {name: f'/{name}: counters'
              for name in ('controller', 'inverse_filter', 'reference')}

    def all_at(level):
        return all(driver.node_level.get(status, (None,))[0] == level
                   for status in levels.values())
    try:
        driver.spin_until(lambda: len(driver.measurements) > 200 and all_at(0), 90)
        os.kill(stage.pid, signal.SIGSTOP)             # a stage that stalls (not gone)
        try:
            driver.spin_until(lambda: all_at(2), 30)   # watch.timeout 2 s, then ERROR
        finally:
            os.kill(stage.pid, signal.SIGCONT)
        messages = {name: driver.node_level[status][1] for name, status in levels.items()}
        assert messages['controller'].startswith('no stage/measurement for ')
        assert messages['reference'].startswith('no stage/measurement for ')
        assert messages['inverse_filter'].startswith('no controller/command for ')
        seen = len(driver.measurements)
        driver.spin_until(lambda: all_at(0) and len(driver.measurements) > seen + 200, 60)
    finally:
        driver.close()
    for name, proc in zip(('inverse_filter', 'controller', 'reference'), procs.procs):
        rc, _, err = procs.interrupt(proc)
        assert rc == 0, err
        assert 'is the stage stalled or gone?' in err and 'arrives again: recovered' in err, \
            (name, err)
