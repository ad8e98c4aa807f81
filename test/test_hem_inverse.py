"""Exact inverse (Algorithms 5-7): round trip, jump rule, limits and refusal."""

import numpy as np
import pytest

from afm_stage_sim.errors import ModelError, OutOfRangeError
from afm_stage_sim.hysteresis.hem import InverseStatus, RelayHysteresis
from conftest import lognormal, reversal_rich_field


def test_forward_of_inverse_reproduces_reachable_targets(any_model):
    E = reversal_rich_field(3000, seed=11, scale=3e6)
    P = RelayHysteresis(any_model).run(E)
    inverse = RelayHysteresis(any_model).inverse(P)
    exact = inverse.status == InverseStatus.EXACT
    assert exact.mean() > 0.95
    again = RelayHysteresis(any_model).run(inverse.field)
    span = np.ptp(P)
    np.testing.assert_allclose(again[exact], P[exact], rtol=0, atol=1e-9 * span)


def test_streaming_inverse_equals_batch_inverse():
    model = lognormal(24)
    # Scaled past the reachable range, so the clamped statuses are compared too.
    P = 1.3 * RelayHysteresis(model).run(reversal_rich_field(1500, seed=2, scale=3e6))
    batched = RelayHysteresis(model)
    batch = batched.inverse(P)
    stream = RelayHysteresis(model)
    pairs = [stream.inverse_step(p) for p in P]
    np.testing.assert_array_equal([f for f, _ in pairs], batch.field)
    np.testing.assert_array_equal([int(s) for _, s in pairs], batch.status)
    assert {InverseStatus.EXACT, InverseStatus.CLAMPED_LOW,
            InverseStatus.CLAMPED_HIGH} <= set(batch.status.tolist())
    np.testing.assert_array_equal(stream.get_state().delta, batched.get_state().delta)
    assert stream.field == batched.field and stream.polarization == batched.polarization


def test_inverse_leaves_the_state_the_forward_model_would_have():
    model = lognormal(24)
    targets = np.array([0.1, -0.2, 0.25, -0.05, 0.3])
    inv = RelayHysteresis(model)
    fields = inv.inverse(targets).field
    fwd = RelayHysteresis(model)
    fwd.run(fields)
    np.testing.assert_array_equal(inv.get_state().delta, fwd.get_state().delta)


def test_target_inside_a_jump_returns_the_switching_field():
    # One kernel, Ec = 1e6, Ee = 2e5, W = 0.1: switches up at 8e5 V/m with a
    # jump of 2 P_R W = 0.2 C/m^2 from -0.09 to 0.11.
    from afm_stage_sim.hysteresis.model import HysteresisModel
    model = HysteresisModel(eta=1e7, P_R=1.0, coercive_fields=np.array([1e6]),
                            effective_fields=np.array([2e5]), kernel_weights=np.array([[0.1]]))
    hem = RelayHysteresis(model)
    hem.step(-2e6)                                  # switch the kernel down
    field, status = hem.inverse_step(-0.095)        # on the lower branch: exact
    assert status == InverseStatus.EXACT
    assert field == pytest.approx(3e5, rel=1e-12)
    field, status = hem.inverse_step(0.0)           # inside the jump
    assert (field, status) == (8e5, InverseStatus.SWITCHING_FIELD)
    assert hem.polarization == pytest.approx(0.11, abs=1e-15)
    field, status = hem.inverse_step(0.111)         # past it: exact again
    assert status == InverseStatus.EXACT
    assert field == pytest.approx(9e5, rel=1e-12)


@pytest.mark.parametrize('target, status', [(5.0, InverseStatus.CLAMPED_HIGH),
                                            (-5.0, InverseStatus.CLAMPED_LOW)])
def test_unreachable_targets_are_clamped_and_reported(target, status):
    hem = RelayHysteresis(lognormal(24), field_limits=(-2e6, 2.5e6))
    field, got = hem.inverse_step(target)
    assert got == status
    assert field == (2.5e6 if target > 0 else -2e6)


def test_unreachable_targets_can_be_refused_without_touching_the_state():
    hem = RelayHysteresis(lognormal(24), field_limits=(-2e6, 2e6))
    hem.inverse([0.1, -0.1])
    before = hem.get_state()
    with pytest.raises(OutOfRangeError, match=r'polarization\[1\] = 5\.0.*not reachable'):
        hem.inverse([0.2, 5.0], out_of_range='raise')
    after = hem.get_state()
    np.testing.assert_array_equal(after.delta, before.delta)
    assert (after.field, after.switched_sum) == (before.field, before.switched_sum)
    with pytest.raises(OutOfRangeError):
        hem.inverse_step(-5.0, out_of_range='raise')


@pytest.mark.parametrize('kwargs, match', [
    ({'out_of_range': 'wrap'}, "'clamp' or 'raise'"),
])
def test_bad_inverse_options_are_refused(kwargs, match):
    with pytest.raises(ModelError, match=match):
        RelayHysteresis(lognormal(8)).inverse([0.1], **kwargs)


def test_bad_field_limits_are_refused():
    with pytest.raises(ModelError, match='E_min < E_max'):
        RelayHysteresis(lognormal(8), field_limits=(1e6, -1e6))
