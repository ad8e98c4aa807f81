"""Fast forward model: agreement with Algorithm 1 and the relay model's properties."""

import json

import numpy as np
import pytest

from afm_stage_sim.errors import ModelError, StateError
from afm_stage_sim.hysteresis.algorithm1 import forward_matrix
from afm_stage_sim.hysteresis.hem import HysteresisState, RelayHysteresis
from conftest import lognormal, reversal_rich_field


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_fast_forward_matches_algorithm_1(any_model, seed):
    E = reversal_rich_field(2500, seed=seed)
    reference = forward_matrix(any_model, E)
    fast = RelayHysteresis(any_model).run(E)
    span = np.ptp(reference)
    assert span > 0.05          # the input really exercises the hysteresis
    np.testing.assert_allclose(fast, reference, rtol=0, atol=1e-12 * max(1.0, span))


def test_fast_forward_matches_algorithm_1_at_thesis_size():
    model = lognormal(80)
    E = reversal_rich_field(600, seed=5)
    np.testing.assert_allclose(RelayHysteresis(model).run(E), forward_matrix(model, E),
                               rtol=0, atol=1e-12)


def test_streaming_and_batch_are_identical_bit_for_bit(any_model):
    E = reversal_rich_field(2000, seed=3)
    batch = RelayHysteresis(any_model).run(E)
    stream = RelayHysteresis(any_model)
    np.testing.assert_array_equal(np.array([stream.step(e) for e in E]), batch)


def test_depoled_start_and_initial_polarization():
    model = lognormal(24)
    hem = RelayHysteresis(model)
    np.testing.assert_array_equal(hem.get_state().delta[:, model.effective_fields < 0], -1)
    np.testing.assert_array_equal(hem.get_state().delta[:, model.effective_fields > 0], 1)
    # Symmetric density, depoled: no net polarization at E = 0.
    assert abs(hem.step(0.0)) < 1e-15


def test_major_loop_amplitude_matches_thesis_fit():
    # docs/model.md section 2: P_R = 1, N = 80, a 2.5e6 V/m sine: a loop of about +-0.37 C/m^2.
    model = lognormal(80)
    t = np.arange(4000) / 2000
    P = RelayHysteresis(model).run(2.5e6 * np.sin(2 * np.pi * t))
    assert P.max() == pytest.approx(0.37, abs=0.01)
    assert P.min() == pytest.approx(-0.37, abs=0.01)


def test_major_loop_is_odd_symmetric_for_symmetric_densities():
    model = lognormal(48)
    n = 1000
    E = 2.5e6 * np.sin(2 * np.pi * np.arange(3 * n) / n)
    P = RelayHysteresis(model).run(E)[n:2 * n]          # a settled cycle
    # E(k + n/2) = -E(k) on the opposite branch: P must be odd.
    np.testing.assert_allclose(P[n // 2:], -P[:n // 2], rtol=0, atol=1e-12)
    assert np.ptp(P) > 0.5


def test_wiping_out_returning_past_an_extremum_erases_the_inner_loop():
    model = lognormal(48)
    with_inner = RelayHysteresis(model)
    with_inner.run(np.array([0.0, 2.0e6, -1.0e6, 1.5e6, -0.5e6, 1.8e6]))
    without = RelayHysteresis(model)
    without.run(np.array([0.0, 2.0e6, -1.0e6, 1.8e6]))
    np.testing.assert_array_equal(with_inner.get_state().delta, without.get_state().delta)
    assert with_inner.polarization == pytest.approx(without.polarization, abs=1e-14)


def test_minor_loops_between_the_same_extrema_are_congruent():
    model = lognormal(48)
    cycle = np.concatenate([np.linspace(-0.4e6, 0.9e6, 200), np.linspace(0.9e6, -0.4e6, 200)])
    loops = []
    for history in ([0.0, 2.5e6, -0.4e6], [0.0, -2.5e6, 1.6e6, -1.1e6, 0.9e6, -0.4e6]):
        hem = RelayHysteresis(model)
        hem.run(np.array(history))
        hem.run(cycle)
        loops.append(hem.run(cycle))
    shift = loops[0] - loops[1]
    assert abs(shift.mean()) > 1e-3               # the histories differ ...
    assert np.ptp(shift) < 1e-12                   # ... but the loops are congruent


def test_state_save_restore_resumes_bit_for_bit(any_model):
    E = reversal_rich_field(3000, seed=7)
    whole = RelayHysteresis(any_model).run(E)
    first = RelayHysteresis(any_model)
    first.run(E[:1234])
    record = json.loads(json.dumps(first.get_state().to_dict()))
    resumed = RelayHysteresis(any_model, HysteresisState.from_dict(record))
    np.testing.assert_array_equal(resumed.run(E[1234:]), whole[1234:])


def test_restoring_a_state_that_contradicts_its_field_is_refused():
    model = lognormal(24)
    hem = RelayHysteresis(model)
    hem.step(3e6)                                   # every kernel switched up
    state = hem.get_state()
    bad = HysteresisState(delta=-state.delta, field=state.field,
                          switched_sum=state.switched_sum)
    with pytest.raises(StateError, match='contradicts its field'):
        RelayHysteresis(model, bad)
    with pytest.raises(StateError, match='shape'):
        RelayHysteresis(lognormal(8), state)
    with pytest.raises(StateError, match='malformed'):
        HysteresisState.from_dict({'kind': 'relay', 'version': 1})


@pytest.mark.parametrize('value', [float('nan'), float('inf'), -float('inf')])
def test_non_finite_fields_are_refused_and_state_kept(value):
    hem = RelayHysteresis(lognormal(8))
    hem.step(1e6)
    before = hem.get_state()
    with pytest.raises(ModelError, match='finite'):
        hem.step(value)
    with pytest.raises(ValueError, match=r'field\[1\]'):
        hem.run([0.0, value])
    np.testing.assert_array_equal(hem.get_state().delta, before.delta)
    assert hem.field == before.field
