"""The closed loop compiled whole gives the Python loop's run bit for bit, or is not used."""

from pathlib import Path

import numpy as np
import pytest

from afm_controllers.errors import ControllerError
from afm_controllers.filters.inverse_filter import InverseFilter
from afm_controllers.loop.loop import ClosedLoopRun, run_closed_loop
from afm_controllers.loop.loop_kernel import compiled_plan
from afm_controllers.design.pi import PIController, PIGains
from afm_controllers.filters.reference import Reference
from afm_controllers.scan.engine import ArrayReference, FeedForward, run_scan
from afm_controllers.scan.schema import load_scan
from afm_controllers.design.statespace import StateSpaceController
from afm_stage_sim.hysteresis.schema import model_from_parameters
from afm_stage_sim.plant.schema import stage_from_parameters

DT = 1e-4
SCAN_FILE = Path(__file__).resolve().parents[1] / 'config' / 'scan.yaml'
THERMAL = {'hysteresis.thermal.enabled': True, 'hysteresis.thermal.beta': 0.005,
           'hysteresis.thermal.tau': 1e-3}
FILTER_MODEL = model_from_parameters(dict(THERMAL, **{'hysteresis.N_i': 12,
                                                      'hysteresis.N_j': 12}))
#: A truth that clamps: the amplifier stops below the fields the loop asks for.
STAGE = dict(THERMAL, **{'hysteresis.N_i': 20, 'hysteresis.N_j': 20,
                         'sensor.line_amplitude': 2e-8, 'sensor.line_harmonics': [5e-9],
                         'sensor.noise_rms': 1e-8, 'sensor.seed': 4,
                         'amplifier.E_min': -0.7e6, 'amplifier.E_max': 1.3e6})
REFERENCE = Reference('crcs', r0=0.0, r1=15e-6, t1=0.02, t2=0.06, t3=0.08, amplitude=20e-6,
                      frequency=25.0)


def _state_space():
    # A PI with a lead, as a 2-state law: integral and a first-order lead state.
    a = 300.0 * DT / 5e-5
    A = np.array([[1.0, 0.0], [0.0, 0.2]])
    B = np.array([[a], [1.0]])
    C = np.array([[1.0, -60.0]])
    D = np.array([[300.0 + a + 60.0]])
    return StateSpaceController(A, B, C, D, DT, u_min=-0.3, u_max=0.2)


CONTROLLERS = {
    'state_space': _state_space,
    'pi': lambda: PIController(PIGains(Kc=300.0, Ti=5e-5, u_min=-0.3, u_max=0.2), DT),
    'p': lambda: PIController(PIGains(law='p', Kc=3000.0, u0=0.1), DT),
}
FILTERS = {
    'model': lambda: InverseFilter('model', FILTER_MODEL, period=DT),
    'linear': lambda: InverseFilter('linear', period=DT),
    'none': lambda: None,
}


def _loop(controller, filter_kind, reference=REFERENCE, **stage):
    return (stage_from_parameters(dict(STAGE, **stage)), CONTROLLERS[controller](),
            FILTERS[filter_kind](), reference)


def _assert_same_runs(compiled, python):
    for name in ClosedLoopRun._fields:
        np.testing.assert_array_equal(getattr(compiled, name), getattr(python, name),
                                      err_msg=name)


@pytest.mark.parametrize('filter_kind', sorted(FILTERS))
@pytest.mark.parametrize('controller', sorted(CONTROLLERS))
def test_the_compiled_loop_is_the_python_loop_bit_for_bit(controller, filter_kind):
    # 9000 periods: three chunks and a part, clamping at the amplifier, a saturating
    # command, 60 Hz with a harmonic and high-pass noise; then a second call continues.
    runs, parts = {}, {}
    for engine in ('auto', 'python'):
        stage, ctl, filt, ref = _loop(controller, filter_kind)
        assert compiled_plan(stage, ctl, filt) is not None
        first = run_closed_loop(stage, ctl, filt, ref, 9000, engine=engine)
        runs[engine] = (first, run_closed_loop(stage, ctl, filt, ref, 500, engine=engine))
        parts[engine] = (stage, ctl, filt)
    for compiled, python in zip(runs['auto'], runs['python']):
        _assert_same_runs(compiled, python)
    (s1, c1, f1), (s2, c2, f2) = parts['auto'], parts['python']
    assert (s1.step_index, s1.clamp_count, s1.measurement, s1.polarization) == \
        (s2.step_index, s2.clamp_count, s2.measurement, s2.polarization)
    assert c1.saturated_steps == c2.saturated_steps
    if f1 is not None:
        assert f1.clamp_count == f2.clamp_count
    if controller != 'p':                           # P lags: it never asks that much
        assert c2.saturated_steps > 0
        assert np.count_nonzero(runs['python'][0].clamped) > 0 or filter_kind == 'none'
    # What a stage holds afterwards is the same too: one more Python step agrees.
    np.testing.assert_array_equal(s1.advance(1e6), s2.advance(1e6))


def test_the_scan_drive_runs_compiled_and_matches_python():
    values = 10e-6 + 8e-6 * np.sin(np.arange(6000) * 2 * np.pi / 2000)
    runs = []
    for engine in ('auto', 'python'):
        stage, _, filt, _ = _loop('pi', 'model')
        ref = ArrayReference(values, DT)
        drive = FeedForward(ref, stage.actuator.static_gain)
        assert compiled_plan(stage, drive, filt) is not None
        runs.append(run_closed_loop(stage, drive, filt, ref, 6000, engine=engine))
    _assert_same_runs(*runs)


def test_the_scan_drive_past_its_last_command_raises_as_the_python_loop_does():
    for engine in ('auto', 'python'):
        stage, _, filt, _ = _loop('pi', 'linear')
        ref = ArrayReference(np.full(100, 5e-6), DT)
        drive = FeedForward(ref, stage.actuator.static_gain)
        with pytest.raises(IndexError):
            run_closed_loop(stage, drive, filt, ref, 101, engine=engine)
        assert stage.step_index == 100, engine


@pytest.mark.parametrize('case, change', [
    ('drift', {'drift.enabled': True}),
    ('quantized sensor', {'sensor.quantization': 1e-9}),
    ('relay truth', {'hysteresis.thermal.enabled': False, 'hysteresis.thermal.beta': None,
                     'hysteresis.thermal.tau': None}),
    ('complete rod', {'rod.model': 'complete'}),
])
def test_what_the_kernel_does_not_cover_runs_in_python(case, change):
    params = {k: v for k, v in dict(STAGE, **change).items() if v is not None}
    stage = stage_from_parameters(params)
    assert compiled_plan(stage, CONTROLLERS['pi'](), FILTERS['model']()) is None, case
    run = run_closed_loop(stage, CONTROLLERS['pi'](), FILTERS['model'](), REFERENCE, 50)
    assert np.all(np.isfinite(run.measurement))


def test_an_on_off_law_and_a_relay_filter_run_in_python():
    stage = stage_from_parameters(STAGE)
    assert compiled_plan(stage, PIController(PIGains(law='onoff'), DT), None) is None
    relay = InverseFilter('model', model_from_parameters({'hysteresis.N_i': 8,
                                                          'hysteresis.N_j': 8}), period=DT)
    assert compiled_plan(stage, CONTROLLERS['pi'](), relay) is None


def test_a_non_finite_error_mid_run_raises_as_the_python_loop_does():
    def bad_reference(t):
        return float('nan') if t >= 0.05 else 1e-6

    for engine in ('auto', 'python'):
        stage, ctl, filt, _ = _loop('state_space', 'model')
        with pytest.raises(ControllerError, match='tracking error must be finite'):
            run_closed_loop(stage, ctl, filt, bad_reference, 1000, engine=engine)
        assert stage.step_index == 500, engine


def test_an_unknown_engine_is_refused_before_anything_runs():
    stage, ctl, filt, ref = _loop('pi', 'none')
    with pytest.raises(ValueError, match="engine must be 'auto' or 'python', got 'numba'"):
        run_closed_loop(stage, ctl, filt, ref, 10, engine='numba')
    assert stage.step_index == 0
    with pytest.raises(ValueError, match="engine must be 'auto' or 'python'"):
        run_scan(load_scan(str(SCAN_FILE), overrides={'scan.lines': 2}), engine='fast')
