"""The describing-function verdict: harmonic balance on known loops, and what the engine does."""

import math
from pathlib import Path

import control
import numpy as np
import pytest

from afm_controllers.design.describing import (describe_loop, describing_function,
                                               hysteresis_through_filter)
from afm_controllers.errors import DesignError
from afm_controllers.filters.reference import Reference
from afm_controllers.loop.engine import build_loop, describe_hysteresis, load_closed_loop, simulate
from afm_controllers.loop.metrics import tracking_errors
from afm_controllers.study.robustness_matrix import (MATRIX_REFERENCES, MatrixRow, matrix_table,
                                                     robustness_matrix)

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = str(ROOT / 'config' / 'closed_loop.yaml')


def _relay(u, dt):
    # +-1 with 0 taken as +: sampled on a sine's zeros it stays odd-symmetric, so a
    # coarse cycle gives it no false lag.
    return np.where(u >= 0.0, 1.0, -1.0)


def _saturation(u, dt):
    return np.clip(u, -0.2, 0.2)


@pytest.mark.parametrize('nonlinearity, amplitude, expected', [
    (lambda u, dt: 3.0 * u, 0.4, 3.0),                   # a gain is its own describing function
    (_relay, 0.5, 4.0 / (math.pi * 0.5)),                # relay: 4 M / (pi a)
    (_saturation, 0.1, 1.0),                             # inside the saturation: linear
    # saturation at s = 0.2, a = 0.4: (2/pi)(asin(s/a) + (s/a) sqrt(1 - (s/a)^2))
    (_saturation, 0.4, 2 / math.pi * (math.asin(0.5) + 0.5 * math.sqrt(0.75))),
])
def test_the_describing_function_of_textbook_nonlinearities(nonlinearity, amplitude, expected):
    N = describing_function(nonlinearity, 0.0, amplitude, 5.0, samples=4000)
    assert N.real == pytest.approx(expected, rel=2e-3)
    assert abs(N.imag) < 2e-3 * expected          # memoryless: no lag


def test_a_hysteresis_lags_and_its_gain_grows_past_the_coercive_field():
    sec = load_closed_loop(SHIPPED)
    parts = build_loop(sec, controller='pi', filter_kind='linear')
    nl = hysteresis_through_filter(parts.stage.model, parts.inverse_filter)
    small = describing_function(nl, 0.0, 0.005, 10.0)
    large = describing_function(nl, 0.0, 0.12, 10.0)
    # Small loops stay reversible (the truth's reversible slope through the filter, 0.229);
    # a loop past the coercive field switches kernels: larger gain, and a lag.
    assert abs(small) == pytest.approx(0.229, rel=0.05) and abs(np.angle(small)) < 0.05
    assert abs(large) > 0.8 and math.degrees(np.angle(large)) < -20.0


@pytest.mark.parametrize('call, match', [
    (lambda: describing_function(_relay, 0.0, 0.0, 1.0), 'amplitude > 0'),
    (lambda: describing_function(_relay, 0.0, 1.0, -1.0), 'frequency > 0 Hz'),
    (lambda: describing_function(_relay, 0.0, 1.0, 1.0, samples=4), 'samples >= 8'),
    (lambda: describe_loop(control.ss([], [], [], [[0.5]], 1e-3), _relay,
                           command_range=(1.0, -1.0), plant_response=np.ones_like),
     'command_range must be'),
])
def test_bad_input_says_what_is_accepted(call, match):
    with pytest.raises(DesignError, match=match):
        call()


def _relay_loop(gain):
    """Return ``gain / (s (s + 1) (s + 2))`` sampled at 1 ms.

    Its Nyquist curve meets the negative real axis at w = sqrt(2) rad/s, ``|L| = gain / 6``.
    """
    plant = control.tf([gain], [1.0, 3.0, 2.0, 0.0])
    return control.ss(control.c2d(plant, 1e-3, 'zoh'))


def test_a_relay_around_a_third_order_plant_cycles_where_the_textbook_says():
    gain = 3.0
    amplitudes = np.geomspace(0.02, 2.0, 60)
    verdict = describe_loop(_relay_loop(gain), _relay, command_range=(-2.0, 2.0),
                            plant_response=np.ones_like, biases=1, amplitudes=amplitudes,
                            frequencies=(0.05, 1.0))
    assert not verdict.robust
    cycle = verdict.cycles[0]
    # Harmonic balance: 4 / (pi a) * gain / 6 = 1 at w = sqrt(2) rad/s.
    assert cycle.frequency == pytest.approx(math.sqrt(2) / (2 * math.pi), rel=0.03)
    assert cycle.amplitude == pytest.approx(4 * gain / (6 * math.pi), rel=0.1)
    assert 'predicts a limit cycle at 0.22' in verdict.summary()


def test_a_saturation_in_a_loop_stable_at_full_gain_closes_no_cycle():
    # The same plant at a gain of 3 is stable (it loses stability at 6); a saturation's
    # describing function is at most 1, so no amplitude can balance it.
    L = _relay_loop(3.0)
    verdict = describe_loop(L, _saturation, command_range=(-2.0, 2.0),
                            plant_response=np.ones_like, biases=3, frequencies=(0.05, 1.0))
    assert verdict.robust and not verdict.cycles
    # Nearest at small amplitudes, where the saturation is linear: the loop's own 1 / max |S|.
    f = np.geomspace(0.01, 10.0, 20001)
    H = np.asarray(L(np.exp(2j * math.pi * f * 1e-3))).ravel()
    assert verdict.closest == pytest.approx(float(np.min(np.abs(1.0 + H))), rel=0.01)
    assert 'no limit cycle' in verdict.summary()


# -- the verdict against the offline engine ---------------------------------------------
#: References the verdict and the designs are held to (lengths in m), with the max error
#: after the first second the shipped H2 and H-infinity designs must keep on the linear
#: filter: triangles and a sine at scan rates over the travel, run 3 s.
REFERENCES = {
    'triangle 1 Hz, 10 -> 30 um': (Reference('triangle', frequency=1.0, offset=10e-6,
                                             amplitude=20e-6), 1.0e-6),
    'triangle 1 Hz, 0 -> 10 um': (Reference('triangle', frequency=1.0, offset=0.0,
                                            amplitude=10e-6), 1.0e-6),
    'triangle 5 Hz, 10 -> 30 um': (Reference('triangle', frequency=5.0, offset=10e-6,
                                             amplitude=20e-6), 2.0e-6),
    'sine 3 Hz, 18 +- 9 um': (Reference('sine', frequency=3.0, offset=18e-6, amplitude=9e-6),
                              2.0e-6),
}

#: The weights of the earlier release: W_n's corner at the thesis's 150 Hz.
EARLIER = {'weights.Wn.corner': 150.0}


def _loop(controller, filter_kind, **controller_params):
    sec = load_closed_loop(SHIPPED)
    sec['controller'].update(controller_params)
    return build_loop(sec, controller=controller, filter_kind=filter_kind)


def _max_error(controller, filter_kind, reference, **controller_params):
    """Max error after 1 s of a 3 s run of fresh parts (a run leaves its parts' state)."""
    parts = _loop(controller, filter_kind, **controller_params)
    run = simulate(parts._replace(reference=reference), 30000)
    return tracking_errors(run, 1.0)[1]


@pytest.mark.parametrize('controller', ['hinf', 'h2'])
def test_the_earlier_designs_on_the_linear_filter_are_called_what_they_do(controller):
    """The frozen-gain interval calls both stable over the span; they limit-cycle at 80 Hz."""
    parts = _loop(controller, 'linear', **EARLIER)
    assert 'stable with frozen gains over the hysteresis gain span' in parts.report
    verdict = describe_hysteresis(parts)
    assert not verdict.robust
    assert 'limit cycle' in verdict.summary()
    assert any(60.0 < c.frequency < 100.0 and c.displacement > 3e-6 for c in verdict.cycles)
    reference = REFERENCES['triangle 1 Hz, 10 -> 30 um'][0]
    assert _max_error(controller, 'linear', reference, **EARLIER) > 5e-6   # +-10 um cycle


@pytest.mark.parametrize('controller', ['hinf', 'h2'])
def test_the_shipped_designs_are_called_robust_without_an_inverse(controller):
    verdict = describe_hysteresis(_loop(controller, 'linear'))
    assert verdict.robust, verdict.summary()
    assert 'no limit cycle' in verdict.summary()


@pytest.mark.parametrize('name', list(REFERENCES))
@pytest.mark.parametrize('controller', ['hinf', 'h2'])
def test_the_shipped_designs_track_without_an_inverse_and_no_worse_with_it(controller, name):
    reference, goal = REFERENCES[name]
    assert _max_error(controller, 'linear', reference) < goal
    # With the model inverse: no worse than the earlier weights' design by more than 10%,
    # or than the 60 Hz line's 20 nm where both sit at the sensor-noise floor (~0.1 um).
    earlier = _max_error(controller, 'model', reference, **EARLIER)
    assert _max_error(controller, 'model', reference) < max(1.1 * earlier, earlier + 20e-9)


def test_pi_on_the_linear_filter_is_called_robust_and_tracks():
    parts = _loop('pi', 'linear')
    verdict = describe_hysteresis(parts)
    assert verdict.robust, verdict.summary()
    for name, (reference, _) in REFERENCES.items():
        if name.startswith('triangle 5'):
            continue                       # a PI lag, not a cycle: not what is held here
        assert _max_error('pi', 'linear', reference) < 1.0e-6, name


def test_h_infinity_with_the_model_inverse_is_called_robust_and_tracks():
    parts = _loop('hinf', 'model')
    verdict = describe_hysteresis(parts)
    assert verdict.robust, verdict.summary()
    for name, (reference, _) in REFERENCES.items():
        assert _max_error('hinf', 'model', reference) < 1.0e-6, name


def test_a_thin_disk_margin_the_frozen_gain_calls_robust_is_caught():
    """PI Kc = 600, Ti = 20 us, four periods of delay, on the model filter.

    Stable over the span by the frozen-gain interval (disk margin 0.15), a 4 um limit
    cycle in the engine.
    """
    parts = _loop('pi', 'model', **{'controller.Kc': 600.0, 'controller.Ti': 2e-5,
                                    'design.delay_steps': 4})
    parts = parts._replace(delay_steps=4)
    assert 'stable with frozen gains over the hysteresis gain span' in parts.report
    verdict = describe_hysteresis(parts)
    assert not verdict.robust
    assert any(400.0 < c.frequency < 800.0 for c in verdict.cycles), verdict.summary()
    rest = Reference('step', offset=10e-6, t1=10.0, t2=10.0, t3=10.0)     # 10 um throughout
    run = simulate(parts._replace(reference=rest), 1000)
    late = run.time >= 0.05
    rms = float(np.sqrt(np.mean((run.reference - run.displacement)[late] ** 2)))
    assert rms > 1e-6


def test_the_matrix_tells_the_earlier_design_s_cycle_from_the_shipped_one_s_tracking():
    one = [r for r in MATRIX_REFERENCES if r[0] == 'triangle 1 Hz, 10 -> 30 um']
    laws = (('hinf', 'hinf', {}), ('earlier', 'hinf', EARLIER))
    shipped, earlier = robustness_matrix(load_closed_loop(SHIPPED), controllers=laws,
                                         filters=('linear',), references=one)
    assert shipped.robust and not shipped.oscillates and shipped.agreement == 'yes'
    assert earlier.robust is False and earlier.oscillates and earlier.agreement == 'yes'
    assert earlier.verdict.startswith('NOT robust: cycles to')
    table = matrix_table([shipped, earlier])
    assert len(table) == 4 and table[3].startswith('| earlier | linear | triangle 1 Hz, 10 -> 30')


@pytest.mark.parametrize('robust, oscillation, agreement', [
    (True, 0.0, 'yes'), (True, 1e-6, '**NO**'), (False, 1e-6, 'yes'),
    (False, 0.0, 'conservative'), (None, 1e-6, '-')])
def test_a_matrix_row_says_whether_its_verdict_held(robust, oscillation, agreement):
    row = MatrixRow('hinf', 'linear', 'a reference', 0.0, 0.0, oscillation, robust, '')
    assert row.agreement == agreement


def test_the_adaptive_filter_is_judged_by_the_model_it_inverts():
    sec = load_closed_loop(SHIPPED)
    sec['inverse_filter']['filter.adaptive'] = True
    parts = build_loop(sec, controller='hinf', filter_kind='model')
    try:
        adaptive = hysteresis_through_filter(parts.stage.model, parts.inverse_filter)
    finally:
        parts.inverse_filter.close()
    fixed = _loop('hinf', 'model')
    fixed = hysteresis_through_filter(fixed.stage.model, fixed.inverse_filter)
    for bias, amplitude, frequency in ((0.0, 0.1, 30.0), (0.1, 0.02, 300.0)):
        assert describing_function(adaptive, bias, amplitude, frequency) == \
            describing_function(fixed, bias, amplitude, frequency)


@pytest.mark.parametrize('controller', ['pi', 'p', 'h2', 'hinf'])
@pytest.mark.parametrize('delay', [0, 1, 2])
def test_the_loop_from_matrices_is_python_controls_sampled_loop(controller, delay):
    """The verdict's ``L(z)`` and rod, without python-control, are the ones it builds."""
    from afm_controllers.design.margins import LoopResponse, sampled_loop, zoh_rod
    from afm_controllers.design.weights import PlantParameters
    from afm_controllers.loop.engine import law_matrices, linear_law
    law = 'pi' if controller == 'p' else controller
    parts = _loop(law, 'model', **({'controller.law': 'p'} if controller == 'p' else {}))
    dt, plant = parts.stage.period, PlantParameters()
    ours = LoopResponse(law_matrices(parts.controller), plant, dt, delay)
    theirs = sampled_loop(linear_law(parts.controller, dt), plant, dt, delay)
    z = np.exp(2j * math.pi * np.geomspace(1e-3, 0.5 / dt * (1 - 1e-9), 2001) * dt)
    H = np.asarray(theirs(z)).ravel()
    # One rational function evaluated two ways in floating point: relative where |L| > 1,
    # absolute below (where 1 + N L, the verdict's balance, is about 1). Both lose digits
    # near a pole or zero on the circle: the integrator's z = 1 (1 mHz is 6e-7 from it)
    # and the ZOH zero near z = -1.
    assert np.all(np.abs(ours(z) - H) <= 1e-6 * np.maximum(np.abs(H), 1.0))
    rod = np.asarray(zoh_rod(plant, dt)(z)).ravel()
    scale = np.maximum(np.abs(rod), 1e-6 * np.max(np.abs(rod)))
    assert np.all(np.abs(ours.rod_response(z) - rod) <= 1e-8 * scale)


@pytest.mark.parametrize('controller, filter_kind', [('hinf', 'model'), ('pi', 'linear'),
                                                     ('h2', 'linear')])
def test_the_verdict_from_matrices_is_the_verdict_of_python_controls_loop(
        controller, filter_kind):
    from afm_controllers.design.describing_cache import cached_table
    from afm_controllers.design.margins import sampled_loop, zoh_rod
    from afm_controllers.loop.engine import linear_law
    from afm_controllers.loop.metrics import command_limits
    from afm_controllers.schema import plant_from, stage_plant
    parts = _loop(controller, filter_kind)
    dt = parts.stage.period
    ours = describe_hysteresis(parts)
    plant = plant_from(stage_plant(parts.controller_params, parts.stage.actuator))
    limits = command_limits(parts.controller)
    rod = zoh_rod(plant, dt)
    theirs = describe_loop(
        sampled_loop(linear_law(parts.controller, dt), plant, dt, parts.delay_steps), None,
        command_range=limits, table=cached_table(parts.stage.model, parts.inverse_filter,
                                                 limits, dt),
        plant_response=lambda f: np.asarray(rod(np.exp(2j * math.pi * np.asarray(f) * dt))))
    assert ours.robust == theirs.robust
    assert [c.frequency for c in ours.cycles] == pytest.approx(
        [c.frequency for c in theirs.cycles], rel=1e-6)
    assert ours.closest == pytest.approx(theirs.closest, rel=1e-6)
    assert ours.closest_at.frequency == pytest.approx(theirs.closest_at.frequency, rel=1e-6)
