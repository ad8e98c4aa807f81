"""Thermal activation (2.8)-(2.14) per docs/model.md section 3."""

import json

import numpy as np
import pytest

from afm_stage_sim.errors import ModelError, OutOfRangeError
from afm_stage_sim.hysteresis.hem import InverseStatus, RelayHysteresis
from afm_stage_sim.hysteresis.model import ThermalParameters
from afm_stage_sim.hysteresis.thermal import (ThermalHysteresis, ThermalState, forward_reference,
                                              rate_fraction, well_mean_correction)
from conftest import lognormal, reversal_rich_field

THERMAL = ThermalParameters(beta=0.005, tau=2e-3, eps=0.1)


def test_tabulated_kernels_match_direct_scipy_evaluation():
    model = lognormal(24, thermal=THERMAL)
    t = np.arange(1500) * 1e-3
    E = 2.5e6 * np.sin(2 * np.pi * 1.0 * t)
    reference, x_ref = forward_reference(model, E, 1e-3)
    th = ThermalHysteresis(model)
    np.testing.assert_allclose(th.run(E, 1e-3), reference, rtol=0, atol=1e-8)
    # x_+ carries the table's interpolation error of the rates (< 1e-6).
    np.testing.assert_allclose(th.get_state().positive_fraction, x_ref, rtol=0, atol=1e-6)


def test_reduces_to_the_relay_model_as_beta_and_tau_vanish():
    E = reversal_rich_field(2000, seed=4, scale=3e6)
    relay = RelayHysteresis(lognormal(24)).run(E)
    errors = []
    for beta, tau in [(1e-4, 1e-6), (1e-6, 1e-8), (1e-8, 1e-10), (1e-12, 1e-13)]:
        th = ThermalHysteresis(lognormal(24, thermal=ThermalParameters(beta=beta, tau=tau)))
        errors.append(np.abs(th.run(E, 1e-3) - relay).max())
    assert all(later < earlier for earlier, later in zip(errors, errors[1:])), errors
    assert errors[-1] < 1e-9


def test_is_rate_dependent():
    model = lognormal(24, thermal=THERMAL)
    areas = []
    for f in (0.5, 50.0):
        t = np.arange(4000) / (2000 * f)
        E = 2.5e6 * np.sin(2 * np.pi * f * t)
        P = ThermalHysteresis(model).run(E, t[1])
        cycle = slice(2000, 4000)
        areas.append(abs(np.trapezoid(P[cycle], E[cycle])))
    assert areas[1] > 1.05 * areas[0]         # faster drive, wider loop (relaxation lags)


def test_sparse_loop_equals_the_dense_loop_and_skips_frozen_kernels():
    model = lognormal(48, thermal=THERMAL)
    E = np.concatenate([reversal_rich_field(1500, seed=8, scale=3e6),
                        2.5e6 * np.sin(2 * np.pi * np.arange(3000) / 1000)])
    sparse = ThermalHysteresis(model)
    dense = ThermalHysteresis(model)
    np.testing.assert_allclose(sparse.run(E, 1e-4), dense.run_dense(E, 1e-4), rtol=0,
                               atol=1e-13)
    np.testing.assert_allclose(sparse.get_state().positive_fraction,
                               dense.get_state().positive_fraction, rtol=0, atol=1e-15)
    assert sparse.active_kernels < 0.5 * 48 * 48


@pytest.mark.parametrize('tau_steps', [10, 100])
def test_switched_kernels_reach_their_bound_and_freeze(monkeypatch, tau_steps):
    # Backward Euler alone stalls at 1 - x_+ ~ 1e-16 tau/dt, so a kernel switched
    # past its coercive field would never freeze (measured before X_SNAP: a
    # triangle drive kept 1,058 of 6,400 kernels active, 162 with it).
    import afm_stage_sim.hysteresis.thermal as thermal
    model = lognormal(24, thermal=ThermalParameters(beta=0.005, tau=tau_steps * 1e-4))
    E = np.concatenate([np.linspace(0.0, 3e6, 200), np.full(40 * tau_steps, 3e6)])
    runs = []
    for snap in (thermal.X_SNAP, 0.0):
        monkeypatch.setattr(thermal, 'X_SNAP', snap)
        th = ThermalHysteresis(model)
        runs.append((th.run(E, 1e-4), th.active_kernels))
    (P, active), (P_plain, active_plain) = runs
    assert active_plain > 100
    assert active < 0.2 * active_plain, (active, active_plain)
    # The snap moves P by about 1e-12 of its range, as X_SNAP documents.
    assert np.abs(P - P_plain).max() < 2e-12 * model.P_R


def test_barriers_past_mu_quiet_contribute_nothing():
    from afm_stage_sim.hysteresis.thermal import MU_QUIET
    assert rate_fraction(np.array([MU_QUIET]), THERMAL.eps)[0] == 0.0
    assert well_mean_correction([MU_QUIET])[0] < 1e-16


def test_extreme_fields_and_huge_steps_stay_finite_and_stable():
    model = lognormal(24, thermal=THERMAL)
    th = ThermalHysteresis(model)
    P = th.run([1e15, -1e15, 3e7, -3e7, 0.0, 1e9], 1e6)
    assert np.all(np.isfinite(P))
    x = th.get_state().positive_fraction
    assert np.all((x >= 0) & (x <= 1))
    assert np.all(np.isfinite(well_mean_correction([-1e300, -50, 0, 50, 1e300])))
    assert np.all(np.isfinite(rate_fraction([-1e300, 0, 50, 1e300], 0.1)))


def test_state_save_restore_resumes_bit_for_bit():
    model = lognormal(24, thermal=THERMAL)
    E = reversal_rich_field(1000, seed=9, scale=3e6)
    whole = ThermalHysteresis(model).run(E, 1e-4)
    part = ThermalHysteresis(model)
    part.run(E[:400], 1e-4)
    record = json.loads(json.dumps(part.get_state().to_dict()))
    resumed = ThermalHysteresis(model, ThermalState.from_dict(record))
    np.testing.assert_array_equal(resumed.run(E[400:], 1e-4), whole[400:])


@pytest.mark.parametrize('kwargs, match', [
    ({'beta': 0.0, 'tau': 1e-3}, 'beta must be a finite number > 0'),
    ({'beta': 1e-3, 'tau': -1.0}, 'tau must be a finite number > 0'),
    ({'beta': 1e-3, 'tau': 1e-3, 'eps': float('nan')}, 'eps'),
])
def test_bad_thermal_parameters_are_refused(kwargs, match):
    with pytest.raises(ModelError, match=match):
        ThermalParameters(**kwargs)


def test_bad_time_steps_and_models_are_refused():
    th = ThermalHysteresis(lognormal(8, thermal=THERMAL))
    with pytest.raises(ModelError, match='dt must be a finite number > 0'):
        th.step(0.0, 0.0)
    with pytest.raises(ModelError, match='needs a model with thermal parameters'):
        ThermalHysteresis(lognormal(8))


def test_polarization_of_the_start_state_matches_the_relay_model():
    from conftest import joint
    relay = joint(24)                         # asymmetric: P(0) of the depoled state is not 0
    thermal = relay.with_thermal(ThermalParameters(beta=1e-9, tau=1e-9))
    expected = RelayHysteresis(relay).polarization
    assert abs(expected) > 1e-3
    assert ThermalHysteresis(thermal).polarization == pytest.approx(expected, abs=1e-9)


def test_inverse_recovers_the_field_of_every_step_and_meets_every_target():
    model = lognormal(24, thermal=THERMAL)
    E = np.clip(reversal_rich_field(3000, seed=8, scale=2.5e6), -3e6, 3e6)
    P = ThermalHysteresis(model).run(E, 1e-4)
    inverse = ThermalHysteresis(model, field_limits=(-3e6, 3e6))
    result = inverse.inverse(P, 1e-4)
    assert np.all(result.status == InverseStatus.EXACT)
    np.testing.assert_allclose(result.field, E, rtol=0, atol=1e-3)   # V/m
    # The state advanced as the forward model under those fields would.
    np.testing.assert_allclose(ThermalHysteresis(model).run(result.field, 1e-4), P,
                               rtol=0, atol=1e-12)
    assert 1 < inverse.trials.mean() < 10


def test_inverse_step_equals_the_batch_inverse():
    model = lognormal(16, thermal=THERMAL)
    E = 1e6 * np.sin(np.linspace(0, 9, 400)) + 5e5
    P = ThermalHysteresis(model).run(E, 1e-3)
    batch = ThermalHysteresis(model).inverse(P, 1e-3).field
    stream = ThermalHysteresis(model)
    fields = [stream.inverse_step(p, 1e-3)[0] for p in P]
    np.testing.assert_array_equal(fields, batch)


def test_the_inverse_first_guess_changes_the_path_not_the_answer():
    # The inverse starts each search from the last step's slope and creep; a state
    # set in between starts it without.  Both must give the same fields to the
    # method's tolerance and meet every target as tightly, past the limits too.
    model = lognormal(24, thermal=THERMAL)
    E = np.clip(reversal_rich_field(1200, seed=3, scale=2.5e6), -3e6, 3e6)
    P = ThermalHysteresis(model).run(E, 1e-4)
    P[400:420] = 10.0                       # unreachable: clamped, then back in range
    limits = (-3e6, 3e6)
    guided = ThermalHysteresis(model, field_limits=limits).inverse(P, 1e-4)
    fresh = ThermalHysteresis(model, field_limits=limits)
    fields, status = [], []
    for p in P:
        fresh.set_state(fresh.get_state())
        field, st = fresh.inverse_step(p, 1e-4)
        fields.append(field)
        status.append(st)
    np.testing.assert_array_equal(status, guided.status)
    assert np.all(guided.status[400:420] == InverseStatus.CLAMPED_HIGH)
    np.testing.assert_allclose(fields, guided.field, rtol=0, atol=1e-3)   # V/m
    exact = guided.status == InverseStatus.EXACT
    replay = ThermalHysteresis(model).run(guided.field, 1e-4)
    assert np.max(np.abs(replay - P)[exact]) <= 1e-12


def test_inverse_clamps_unreachable_targets_or_raises_and_keeps_the_state():
    model = lognormal(16, thermal=THERMAL)
    th = ThermalHysteresis(model, field_limits=(0.0, 1e6))
    field, status = th.inverse_step(10.0, 1e-3)
    assert (field, status) == (1e6, InverseStatus.CLAMPED_HIGH)
    field, status = th.inverse_step(-10.0, 1e-3)
    assert (field, status) == (0.0, InverseStatus.CLAMPED_LOW)
    before = th.get_state()
    with pytest.raises(OutOfRangeError, match=r'polarization\[1\] = 10.0 C/m\^2 is not reach'):
        th.inverse([th.polarization, 10.0], 1e-3, out_of_range='raise')
    np.testing.assert_array_equal(th.get_state().positive_fraction, before.positive_fraction)
    assert th.field == before.field
    with pytest.raises(ModelError, match="out_of_range must be 'clamp' or 'raise'"):
        th.inverse([0.0], 1e-3, out_of_range='ignore')
    with pytest.raises(ModelError, match='polarization must be finite'):
        th.inverse_step(float('nan'), 1e-3)
    with pytest.raises(ModelError, match='E_min < E_max'):
        ThermalHysteresis(model, field_limits=(1.0, 0.0))


def test_kernel_outputs_are_the_regressors_of_the_model():
    model = lognormal(16, thermal=THERMAL)
    E = reversal_rich_field(1500, seed=2, scale=2.5e6)
    keep = np.arange(3, 1500, 7)
    rows = ThermalHysteresis(model).kernel_outputs(E, 1e-3, keep)
    P = ThermalHysteresis(model).run(E, 1e-3)
    assert rows.shape == (keep.size, 256)
    np.testing.assert_allclose(rows @ model.kernel_weights.ravel(), P[keep], rtol=0, atol=1e-12)
    with pytest.raises(ModelError, match='keep must be ascending sample indices'):
        ThermalHysteresis(model).kernel_outputs(E, 1e-3, [5, 3])
    with pytest.raises(ModelError, match=r'in \[0, 1500\)'):
        ThermalHysteresis(model).kernel_outputs(E, 1e-3, [1500])
