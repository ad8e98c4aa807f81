"""Safe and robust loops: anti-windup that cannot latch, margins that tell the truth."""

import math
from pathlib import Path

import control
import numpy as np
import pytest

from afm_controllers.loop.engine import load_closed_loop
from afm_controllers.errors import ControllerError
from afm_controllers.loop.loop import run_closed_loop
from afm_controllers.design.margins import (filter_gain_span, hysteresis_gain_span, loop_margins,
                                            margins_of_loop, sampled_loop)
from afm_controllers.design.robust import Butterworth, PlantParameters, Weights, design
from afm_controllers.schema import make_controller, make_filter
from afm_controllers.design.statespace import anti_windup_gain
from afm_stage_sim.plant.schema import stage_from_parameters

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = str(ROOT / 'config' / 'closed_loop.yaml')
THESIS = str(ROOT / 'config' / 'closed_loop_thesis_weights.yaml')
DT = 1e-4
#: The thesis's W_d (gain 1 in these units) with W_u = 1: the open-loop-unstable designs.
UNSTABLE = Weights(Wd=Butterworth(2, 10.0, 'lowpass', 1.0))


def saturating(t):
    """10 um, then 48 um (beyond the 40 um travel) from 0.3 s to 0.8 s, then 10 um again."""
    return 48e-6 if 0.3 <= t < 0.8 else 10e-6


def closed_loop(kind, reference, seconds=1.6, filter_type='model', controller=None):
    sec = load_closed_loop(SHIPPED)
    stage = stage_from_parameters(sec['stage_sim'])
    ctl, _ = make_controller(dict(sec['controller'], control_period=stage.period,
                                  **{'controller.type': kind, **(controller or {})}))
    inverse = make_filter(dict(sec['inverse_filter'], control_period=stage.period,
                               **{'filter.type': filter_type}))
    return run_closed_loop(stage, ctl, inverse, reference, int(round(seconds / stage.period)))


@pytest.mark.slow
@pytest.mark.parametrize('kind', ['hinf', 'h2', 'pi', 'p'])
def test_every_law_tracks_again_within_half_a_second_after_saturation(kind):
    # At a gain the sampled loop tolerates, the P law's command stays far inside the
    # +-0.37 C/m^2 limits: a tighter limit makes it saturate too.
    extra = {'controller.u_max': 0.01} if kind == 'p' else {}
    run = closed_loop(kind, saturating, controller=extra)
    calm = closed_loop(kind, lambda t: 10e-6, controller=extra)
    u_max = extra.get('controller.u_max', 0.37)
    excursion = (run.time >= 0.3) & (run.time < 0.8)
    assert np.mean(run.command[excursion] >= u_max - 1e-12) > 0.5    # it did saturate
    after = run.time >= 0.8 + 0.5
    # Within 0.5 s of the reference's return the run is the calm one again (a P law keeps
    # its own steady-state error) ...
    assert np.max(np.abs(run.displacement[after] - calm.displacement[after])) < 1e-6
    if kind != 'p':          # ... and the laws with integral action track to < 1 um.
        assert np.max(np.abs((run.reference - run.displacement)[after])) < 1e-6


@pytest.mark.parametrize('weights', [Weights(), UNSTABLE], ids=['shipped', 'thesis Wd'])
@pytest.mark.parametrize('kind', ['h2', 'hinf'])
def test_the_anti_windup_observer_is_stable_even_for_an_unstable_controller(kind, weights):
    d = design(kind, weights=weights)
    ctl = d.discretize(DT)
    A, C = ctl.A, ctl.C
    L = anti_windup_gain(A, C)
    assert np.max(np.abs(np.linalg.eigvals(A - np.outer(L, C[0])))) < 1.0
    # Held at the limit by an unreachable demand for 1 s, then given a small error of the
    # other sign: the state stays bounded and the output leaves the limit within 0.1 s (a
    # held state of an open-loop-unstable controller would sit there for ever).
    for _ in range(10000):
        ctl.step(50e-6)
    assert ctl.saturated_steps > 9000
    assert np.all(np.isfinite(ctl.x)) and np.linalg.norm(ctl.x) < 1e3
    outputs = [ctl.step(-1e-6) for _ in range(1000)]
    assert min(outputs) < 0.37 - 1e-3


def test_anti_windup_gain_refuses_an_undetectable_controller():
    A = np.diag([2.0, 0.5])             # the unstable mode is invisible in the output
    with pytest.raises(ControllerError, match='not detectable'):
        anti_windup_gain(A, np.array([[0.0, 1.0]]))


def test_unsaturated_steps_are_the_designs_recursion():
    d = design('hinf')
    ctl = d.discretize(DT)
    Kd = control.c2d(d.controller, DT, method='tustin')
    e = 1e-7 * np.sin(np.arange(500) * 0.05)
    x = np.zeros(Kd.nstates)
    for k in range(e.size):
        u = float((Kd.C @ x)[0] + Kd.D[0, 0] * e[k])
        x = Kd.A @ x + Kd.B[:, 0] * e[k]
        assert ctl.step(e[k]) == pytest.approx(u, rel=1e-9, abs=1e-15)


def _closed_loop_radius(L, k):
    d = 1.0 + k * float(L.D[0, 0])
    return np.max(np.abs(np.linalg.eigvals(L.A - (k / d) * (L.B @ L.C))))


@pytest.mark.parametrize('kind, weights', [('h2', Weights()), ('hinf', Weights()),
                                           ('h2', UNSTABLE), ('hinf', UNSTABLE)])
def test_the_stable_gain_interval_is_where_the_closed_loop_poles_are_inside(kind, weights):
    ctl = design(kind, weights=weights).discretize(DT)
    K = control.ss(ctl.A, ctl.B, ctl.C, ctl.D, DT)
    L = sampled_loop(K, PlantParameters(), DT)
    m = loop_margins(K, PlantParameters(), DT)
    low, high = m.gain_interval
    assert low < 1.0 < high
    for k in (max(low, 1e-6) * 1.02, 1.0, high * 0.98):
        assert _closed_loop_radius(L, k) < 1.0
    assert _closed_loop_radius(L, high * 1.02) > 1.0
    if low > 0:
        assert _closed_loop_radius(L, low * 0.98) > 1.0
    # The disk margin's guaranteed gain range lies inside the stable interval.
    a = m.disk_margin
    assert low <= (2 - a) / (2 + a) and (2 + a) / (2 - a) <= high
    # Unstable controller poles are reported, and only those.
    assert bool(m.unstable_controller_poles) == bool(
        np.any(np.abs(np.linalg.eigvals(ctl.A)) > 1.0))


def test_the_sampled_pi_loop_has_the_gain_margin_a_simulation_finds():
    # Kc = 300 is stable on the linear plant and 2.1 x 300 is not (the margin is 6.3 dB).
    law = make_controller({'controller.type': 'pi', 'control_period': DT,
                           'controller.Ti': 5e-5})[0]
    m = law.margins
    assert 20 * math.log10(m.gain_interval[1]) == pytest.approx(6.3, abs=0.1)
    L = sampled_loop(law.linear_law(), PlantParameters(), DT)
    assert _closed_loop_radius(L, 2.0) < 1.0 < _closed_loop_radius(L, 2.1)


def test_margins_of_a_constant_loop():
    m = margins_of_loop(control.ss([], [], [], [[3.0]], DT))
    assert m.gain_interval == (0.0, math.inf)
    assert m.disk_margin == pytest.approx(2 * 4.0 / 2.0)     # 2 (1 + c) / |1 - c|
    assert m.phase_margin == math.inf and m.unstable_controller_poles == ()


def test_the_hysteresis_gain_span_through_each_filter():
    sec = load_closed_loop(SHIPPED)
    stage = stage_from_parameters(sec['stage_sim'])
    truth = stage.model
    low, high = hysteresis_gain_span(truth, 'linear', E_max=3e6, P_max=0.375)
    assert low == pytest.approx(truth.slope * 3e6 / 0.375, rel=1e-12)   # reversible slope
    assert 5.0 < high < 8.0                                            # the steep flanks
    assert hysteresis_gain_span(truth, 'model', truth, E_max=3e6) == (1.0, 1.0)  # exact model
    assert hysteresis_gain_span(truth, 'none', E_max=3e6) == (1.0, 1.0)
    model = filter_gain_span(stage, make_filter(dict(sec['inverse_filter'],
                                                     control_period=stage.period)))
    assert model[0] < 1.0 <= model[1] and model[1] - model[0] < 0.5
    # The shipped controller checks live redesigns against this span.
    shipped = sec['controller']['design.gain_span']
    assert shipped == pytest.approx(list(model), rel=0.01)


def test_the_shipped_designs_are_stable_with_frozen_gains_even_without_an_inverse_filter():
    sec = load_closed_loop(SHIPPED)
    stage = stage_from_parameters(sec['stage_sim'])
    linear = filter_gain_span(stage, make_filter(dict(sec['inverse_filter'],
                                                      control_period=stage.period,
                                                      **{'filter.type': 'linear'})))
    for kind in ('h2', 'hinf'):
        ctl, report = make_controller(dict(sec['controller'], control_period=stage.period,
                                           **{'controller.type': kind,
                                              'design.gain_span': list(linear)}))
        assert ctl.margins.covers(linear), report
        assert ctl.margins.unstable_controller_poles == ()
        assert 'stable with frozen gains over the hysteresis gain span' in report


def test_the_thesis_weights_mapped_exactly_are_reported_not_robust():
    sec = load_closed_loop(THESIS)
    assert sec['controller']['weights.Wu'] == 5.0
    assert sec['controller']['weights.Wd.gain'] == 1e-6
    assert sec['controller']['controller.type'] == 'h2'
    ctl, report = make_controller(dict(sec['controller'], control_period=DT,
                                       **{'design.gain_span': [0.229, 6.93]}))
    low, high = ctl.margins.gain_interval
    assert 0.8 < low and high < 1.3                 # stable only near the nominal gain
    assert 'NOT stable with frozen gains over the hysteresis gain span' in report
    assert f'({low:.3g}, {high:.3g})' in report


@pytest.mark.parametrize('span, match', [([1.0], r'\[low, high\]'), ([2.0, 1.0], 'low <= high'),
                                         ([0.0, 1.0], '0 < low')])
def test_a_bad_gain_span_is_refused_with_the_form_expected(span, match):
    with pytest.raises(ControllerError, match=match):
        make_controller({'controller.type': 'pi', 'control_period': DT,
                         'design.gain_span': span})


@pytest.mark.ros
def test_a_live_redesign_not_robust_to_the_hysteresis_is_refused_naming_the_interval(procs):
    from rosgraph import Driver
    # Alone, with no stage to ask for its mode (the lockstep delay is given) nor for its
    # hysteresis: the frozen-gain verdict.
    proc = procs.start('controller', '--ros-args', '--params-file', SHIPPED,
                       '-p', 'design.gain_span:=[0.23, 6.7]', '-p', 'design.delay_steps:=0',
                       '-p', 'design.verdict:=frozen_gain')
    driver = Driver()
    status = lambda: driver.node_status.get('/controller: counters', {})   # noqa: E731
    try:
        # The first design runs in a thread: diagnostics before it carry an empty report.
        driver.spin_until(lambda: status().get('controller'), 60)
        assert 'stable with frozen gains over the hysteresis gain span (0.23, 6.7)' in \
            status()['controller']
        # The thesis's W_d gain makes H-infinity stable only for k in (0.27, 3.9):
        # accepted as a value, refused as a design.
        result = driver.set_parameters('controller', weights__Wd__gain=1.0)
        assert result[0].successful, result[0].reason
        driver.spin_until(lambda: status().get('design_failures') == '1', 60)
        assert status()['designs'] == '0'
        assert 'stable with frozen gains over the hysteresis gain span (0.23, 6.7)' in \
            status()['controller']
        # The refused value does not stay as if it ran: the parameter returns to the
        # running design's, and the diagnostics say WARN with the reason.
        assert driver.get_parameters('controller', 'weights.Wd.gain') == [0.03]
        driver.spin_until(lambda: driver.node_level.get('/controller: counters', (0,))[0] == 1,
                          10)
        level, message = driver.node_level['/controller: counters']
        assert 'new design refused, parameters returned to the running design: NOT ' \
            'stable with frozen gains' in message
        # A robust change: designed and switched in, and the warning ends.
        assert driver.set_parameters('controller', weights__Wd__gain=0.04)[0].successful
        driver.spin_until(lambda: status().get('designs') == '1', 60)
        driver.spin_until(lambda: driver.node_level['/controller: counters'] == (0, 'ok'), 10)
        assert driver.get_parameters('controller', 'weights.Wd.gain') == [0.04]
    finally:
        driver.close()
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err
    assert ('new design refused, keeping the running controller: NOT stable with frozen '
            'gains over the hysteresis gain span: the loop is stable for plant gain k in '
            '(0.271, 3.87) only') in err


@pytest.mark.ros
def test_a_live_change_is_refused_at_once_when_it_can_be_and_redesigns_only_what_is_used(
        procs, tmp_path):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from rosgraph import Driver
    from test_ros_user import _dump_as_ros2_param_dump
    proc = procs.start('controller', '--ros-args', '--params-file', SHIPPED,
                       '-p', 'design.delay_steps:=0', '-p', 'design.verdict:=frozen_gain')
    driver = Driver()
    name = '/controller: counters'

    def fresh_status():
        # The second diagnostics after now: published after whatever was just done.
        for _ in range(2):
            driver.node_status.pop(name, None)
            driver.spin_until(lambda: name in driver.node_status, 10)
        return driver.node_status[name]

    def ros2_param_set(**values):
        # What `ros2 param set` sends, and what it prints of the answer.
        future = driver.answered(lambda: client.set_parameters(
            [Parameter(k.replace('__', '.'), value=v) for k, v in values.items()]),
            what='set_parameters')
        return future.result().results[0]
    try:
        driver.spin_until(lambda: driver.node_status.get(name, {}).get('controller'), 60)
        client = AsyncParameterClient(driver.node, 'controller')
        assert client.wait_for_services(timeout_sec=30)
        # A span the running H-infinity design does not cover: known now, refused now.
        wide = ros2_param_set(design__gain_span=[0.1, 10.0])
        assert not wide.successful
        assert 'NOT stable with frozen gains' in wide.reason and \
            'the running design does not cover design.gain_span [0.1, 10.0]' in wide.reason
        assert list(driver.get_parameters('controller', 'design.gain_span')[0]) == [0.822, 1.0]
        # One it covers: accepted, nothing to redesign.
        assert ros2_param_set(design__gain_span=[0.85, 1.0]).successful
        # A PI gain means nothing to H-infinity: stored, said so, no redesign.
        kc = ros2_param_set(controller__Kc=500.0)
        assert kc.successful and 'hinf design does not use controller.Kc: no redesign' in \
            kc.reason
        assert fresh_status()['design_requests'] == '0'
        # A weight it uses: accepted, designing, judged before it is switched in.
        wu = ros2_param_set(weights__Wu=1.2)
        assert wu.successful and wu.reason.startswith('accepted: designing; judged')
        driver.spin_until(lambda: driver.node_status[name].get('designs') == '1', 90)
        # ros2 param load of its own dump changes nothing, and designs nothing.
        dump = tmp_path / 'dump.yaml'
        dump.write_text(_dump_as_ros2_param_dump(driver, 'controller'))
        driver.answered(lambda: client.load_parameter_file(str(dump)), wait=20,
                        what='load_parameter_file')
        after = fresh_status()
        assert (after['design_requests'], after['designs']) == ('1', '1')
    finally:
        driver.close()
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err
    assert err.count('new controller ready, switching bumplessly') == 1, err


@pytest.mark.ros
def test_a_live_redesign_the_hysteresis_would_drive_into_a_limit_cycle_is_refused(procs):
    """The node judges with the describing function of the running stage and filter."""
    from rosgraph import Driver
    procs.start('stage_sim', '--ros-args', '--params-file', SHIPPED)
    procs.start('inverse_filter', '--ros-args', '--params-file', SHIPPED,
                '-p', 'filter.type:=linear')
    # The first design is judged as a redesign is: one the hysteresis would drive into a
    # limit cycle never drives the stage (exit 2, saying why and what to do).
    refused = procs.start('controller', '--ros-args', '--params-file', SHIPPED,
                          '-p', 'weights.Wn.corner:=150.0')
    _, err = refused.communicate(timeout=120)
    assert refused.returncode == 2, err
    assert 'the design of these parameters is refused: NOT robust to the hysteresis' in err
    assert 'design.verdict: frozen_gain' in err
    proc = procs.start('controller', '--ros-args', '--params-file', SHIPPED)
    driver = Driver()
    status = lambda: driver.node_status.get('/controller: counters', {})   # noqa: E731
    try:
        driver.spin_until(lambda: status().get('controller'), 60)
        # The earlier W_n corner: stable with frozen gains over any span here, but the
        # hysteresis through the linear filter closes an 80 Hz cycle: refused.
        assert driver.set_parameters('controller', weights__Wn__corner=150.0)[0].successful
        driver.spin_until(lambda: status().get('design_failures') == '1', 120)
        assert driver.get_parameters('controller', 'weights.Wn.corner') == [50.0]
        # One the describing function clears: designed, judged and switched in.
        assert driver.set_parameters('controller', weights__Wn__corner=40.0)[0].successful
        driver.spin_until(lambda: status().get('designs') == '1', 120)
        assert 'no limit cycle' in status()['controller'] and \
            'robust to the hysteresis' in status()['controller']
    finally:
        driver.close()
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err
    assert "judging the first design with the hysteresis of 'stage_sim' through " \
        "'inverse_filter'" in err
    assert "judging the new design with the hysteresis of 'stage_sim' through " \
        "'inverse_filter'" in err
    assert 'new design refused, keeping the running controller: NOT robust to the ' \
        'hysteresis: describing function of the hysteresis through the filter predicts' in err
    assert 'limit cycle' in err


# -- the loop's transport delay (design.delay_steps) ----------------------------------------

@pytest.mark.parametrize('d', [1, 2, 3])
@pytest.mark.parametrize('Kc, Ti', [(300.0, 2e-5), (600.0, 2e-5), (1000.0, 5e-5)])
def test_the_delayed_loops_stable_interval_is_where_its_poles_are_inside(Kc, Ti, d):
    law = make_controller({'controller.type': 'pi', 'control_period': DT, 'controller.Kc': Kc,
                           'controller.Ti': Ti, 'design.delay_steps': d})[0]
    m = law.margins
    assert m.delay_steps == d and f'with a loop delay of {d} period' in m.summary()
    L = sampled_loop(law.linear_law(), PlantParameters(), DT, d)
    assert L.nstates == sampled_loop(law.linear_law(), PlantParameters(), DT).nstates + d
    low, high = m.gain_interval
    if math.isnan(low):                   # unstable at the nominal gain: and it is
        assert _closed_loop_radius(L, 1.0) > 1.0
        return
    for k in (max(low, 1e-6) * 1.02, 1.0, high * 0.98):
        assert _closed_loop_radius(L, k) < 1.0
    assert _closed_loop_radius(L, high * 1.02) > 1.0


def _delayed_run(Kc, Ti, delay, seconds=0.1):
    """Run the shipped stage and model filter with a PI law, the stage ``delay`` periods late."""
    sec = load_closed_loop(SHIPPED)
    stage = stage_from_parameters(sec['stage_sim'])
    inverse = make_filter(dict(sec['inverse_filter'], control_period=stage.period))
    span = filter_gain_span(stage, inverse)
    law, report = make_controller(dict(sec['controller'], control_period=stage.period, **{
        'controller.type': 'pi', 'controller.Kc': Kc, 'controller.Ti': Ti,
        'design.delay_steps': delay, 'design.gain_span': list(span)}))
    run = run_closed_loop(stage, law, inverse, lambda t: 10e-6,
                          int(round(seconds / stage.period)), delay_steps=delay)
    settled = run.time >= seconds / 2
    rms = float(np.sqrt(np.mean((run.reference - run.displacement)[settled] ** 2)))
    return law.margins.covers(span), report, rms


# Cases the verdict was not tuned on: a delay helps or breaks a loop by where it puts the
# rod's resonance in phase, so the verdict must follow the delay, not the gains.
@pytest.mark.parametrize('Kc, Ti, delay', [
    (600.0, 2e-5, 0), (600.0, 2e-5, 1), (600.0, 2e-5, 2), (600.0, 2e-5, 3),
    (1000.0, 5e-5, 0), (1000.0, 5e-5, 1), (300.0, 2e-5, 0), (300.0, 2e-5, 3)])
def test_the_verdict_for_a_delay_is_what_the_loop_with_that_delay_does(Kc, Ti, delay):
    robust, report, rms = _delayed_run(Kc, Ti, delay)
    assert f'loop delay {delay} period' in report
    if robust:
        assert rms < 0.1e-6, report       # tracks 10 um to better than 0.1 um
    else:
        assert rms > 10e-6, report        # a limit cycle of tens of um


def test_a_design_for_the_realtime_delay_is_robust_on_the_delayed_loop():
    sec = load_closed_loop(SHIPPED)
    stage = stage_from_parameters(sec['stage_sim'])
    for kind in ('h2', 'hinf'):
        ctl, report = make_controller(dict(sec['controller'], control_period=stage.period,
                                           **{'controller.type': kind}), stage_mode='realtime')
        assert 'loop delay 1 period (design.delay_steps -1: the stage runs realtime)' in report
        assert 'designed for a loop delay of 0.0001 s' in report
        assert ctl.margins.delay_steps == 1 and ctl.margins.covers(
            tuple(sec['controller']['design.gain_span']))
        inverse = make_filter(dict(sec['inverse_filter'], control_period=stage.period))
        run = run_closed_loop(stage, ctl, inverse, lambda t: 10e-6, 2000, delay_steps=1)
        late = run.time >= 0.1
        rms = np.sqrt(np.mean((run.reference - run.displacement)[late] ** 2))
        assert rms < 0.2e-6, (kind, rms)   # settled: no limit cycle (one is tens of um)


def test_the_offline_engine_runs_and_designs_a_realtime_file_one_period_late():
    from afm_controllers.loop.engine import build_loop
    sec = load_closed_loop(SHIPPED)
    sec['stage_sim'] = dict(sec['stage_sim'], mode='realtime')
    parts = build_loop(sec, controller='pi')
    assert parts.delay_steps == 1 and parts.controller.margins.delay_steps == 1
    assert 'the stage runs realtime' in parts.report
    sec['controller'] = dict(sec['controller'], **{'design.delay_steps': 0})
    parts = build_loop(sec, controller='pi')
    assert parts.delay_steps == 1 and parts.controller.margins.delay_steps == 0
    assert 'loop delay 0 periods (design.delay_steps)' in parts.report


@pytest.mark.parametrize('call, match', [
    (lambda: run_closed_loop(None, None, None, None, 1, delay_steps=-1), 'whole number'),
    (lambda: run_closed_loop(None, None, None, None, 1, delay_steps=1.5), r'0\.\.100'),
    (lambda: run_closed_loop(None, None, None, None, 1, delay_steps=True), 'got True'),
    (lambda: make_controller({'controller.type': 'pi', 'control_period': DT},
                             stage_mode='fast'), "mode 'fast'"),
    (lambda: make_controller({'controller.type': 'pi', 'control_period': DT,
                              'design.delay_steps': -2}), 'got -2'),
])
def test_a_bad_delay_is_refused_saying_what_is_accepted(call, match):
    with pytest.raises(ControllerError, match=match):
        call()
