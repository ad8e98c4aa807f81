"""Controllers of Chapters 5-6: laws, design checks, inverse filter, closed loop offline."""

from dataclasses import replace

import numpy as np
import pytest

from afm_controllers.loop import loop
from afm_controllers.errors import AssumptionError, ControllerError, DesignError, SynthesisTimeout
from afm_controllers.filters.inverse_filter import InverseFilter
from afm_controllers.loop.loop import run_closed_loop
from afm_controllers.loop.metrics import tracking_errors
from afm_controllers.design.pi import PIController, PIGains
from afm_controllers.filters.reference import Reference
from afm_controllers.design.robust import Butterworth, Weights, design, generalized_plant
from afm_controllers.design.robust import PlantParameters, check_assumptions
from afm_controllers.schema import make_controller
from afm_stage_sim.hysteresis.hem import InverseStatus, RelayHysteresis
from afm_stage_sim.hysteresis.schema import model_from_parameters
from afm_stage_sim.plant.schema import stage_from_parameters

DT = 1e-4
FILTER_MODEL = model_from_parameters({'hysteresis.N_i': 24, 'hysteresis.N_j': 24})

#: How close SB10AD's bisection gets to a singular H-infinity optimum (see below).
GAMMA_TOL = 1e-3
#: The thesis's W_d (gain 1 in the design's units): the H-infinity optimum is then the
#: infimum W_u W_d(0) = W_u that no controller attains.
THESIS_WD = Weights(Wd=Butterworth(2, 10.0, 'lowpass', 1.0))


def noisy_stage():
    """Build the default truth stage (N = 80) with 60 Hz and high-frequency noise."""
    return stage_from_parameters({'sensor.line_amplitude': 2e-8, 'sensor.noise_rms': 1e-8})


def crcs(frequency, t1=0.05, t2=0.15, t3=0.2):
    """Build the constant-ramp-constant-sine reference of Sections 5.2 / 6.2 (m)."""
    return Reference('crcs', r0=0.0, r1=15e-6, t1=t1, t2=t2, t3=t3, amplitude=10e-6,
                     frequency=frequency)


@pytest.mark.parametrize('law, error, expected', [
    ('onoff', 1e-9, 0.37), ('onoff', -1e-9, -0.37),
    ('p', 2e-5, 0.1 + 300 * 2e-5), ('p', 5e-4, 0.37), ('p', -5e-4, -0.37),
])
def test_on_off_and_proportional_laws(law, error, expected):
    ctl = PIController(PIGains(law=law, u0=0.1), DT)
    assert ctl.step(error) == pytest.approx(expected)


def test_pi_integrates_and_does_not_wind_up_while_saturated():
    ctl = PIController(PIGains(Kc=300.0, Ti=1e-4), DT)
    for _ in range(10000):
        ctl.step(5e-5)                       # a large persistent error: saturates high
    assert ctl.output == 0.37
    assert ctl.integral < 0.37 + 1e-12       # the integral stopped at the limit
    # The error reverses: the output leaves the limit at once, not after unwinding.
    assert ctl.step(-1e-5) < 0.37


def test_gain_changes_are_bumpless():
    ctl = PIController(PIGains(), DT)
    for _ in range(50):
        last = ctl.step(2e-6)
    ctl.set_gains(PIGains(Kc=150.0, Ti=2e-4))
    assert ctl.step(2e-6) == pytest.approx(last, rel=0.01)


@pytest.mark.parametrize('kwargs, match', [
    ({'law': 'pid'}, "unknown controller law 'pid'; choose one of pi, p, onoff"),
    ({'Kc': -1.0}, 'Kc must be a finite number > 0'),
    ({'u_min': 0.5}, 'u_min = 0.5 must be below u_max'),
])
def test_bad_gains_are_refused(kwargs, match):
    with pytest.raises(ControllerError, match=match):
        PIGains(**kwargs)


def test_references():
    r = crcs(1.0)
    assert [r(t) for t in (0.0, 0.1, 0.18)] == pytest.approx([0.0, 7.5e-6, 15e-6])
    assert r(0.2 + 0.25) == pytest.approx(25e-6)
    tri = Reference('triangle', amplitude=20e-6, frequency=2.0)
    assert tri(0.25) == pytest.approx(20e-6) and tri(0.5) == pytest.approx(0.0)
    with pytest.raises(ControllerError, match='choose one of crcs'):
        Reference('square')


def test_model_inverse_filter_makes_the_model_linear():
    filt = InverseFilter('model', FILTER_MODEL)
    model = RelayHysteresis(FILTER_MODEL)
    targets = 0.3 * np.sin(np.linspace(0, 6 * np.pi, 500))
    achieved = [model.step(filt.step(u)) for u in targets]
    # Exact between switches; inside a jump the switching field overshoots by at
    # most one kernel's jump 2 P_R W (the inversion error d of Figure 5.3(b)).
    jump = 2 * FILTER_MODEL.P_R * FILTER_MODEL.kernel_weights.max()
    assert np.max(np.abs(np.array(achieved) - targets)) <= jump + 1e-12
    with pytest.raises(ControllerError, match="filter.type 'model' needs"):
        InverseFilter('model')
    lin = InverseFilter('linear', E_max=3e6, P_max=0.375)
    assert lin.step(1.0) == 3e6 and lin.clamp_count == 1


def test_thermal_model_inverse_filter_meets_every_command_of_its_rate_dependent_model(tmp_path):
    from afm_controllers.schema import make_filter
    from afm_stage_sim.hysteresis.model import ThermalParameters
    from afm_msgs_py.parameters import format_parameter_file
    from afm_stage_sim.hysteresis.schema import model_to_parameters
    from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
    thermal_model = FILTER_MODEL.with_thermal(ThermalParameters(beta=0.005, tau=1e-3))
    path = tmp_path / 'thermal_filter.yaml'
    path.write_text(format_parameter_file('inverse_filter', model_to_parameters(thermal_model)))
    # The model's thermal part is honoured, stepped with the loop period.
    filt = make_filter({'filter.type': 'model', 'filter.model_params': str(path),
                        'control_period': 1e-4})
    assert filt.rate_dependent and filt.period == 1e-4
    model = ThermalHysteresis(thermal_model)
    targets = 0.3 * np.sin(np.linspace(0, 6 * np.pi, 800))
    achieved = np.array([model.step(filt.step(u), 1e-4) for u in targets])
    # Met to rounding but inside a rate jump (2.9): at most 2 P_R W min(1, dt/tau).
    miss = np.abs(achieved - targets)
    jump = 2 * FILTER_MODEL.P_R * FILTER_MODEL.kernel_weights.max() * min(1.0, 1e-4 / 1e-3)
    assert miss.max() <= jump
    assert np.mean(miss < 1e-12) > 0.5, np.mean(miss < 1e-12)
    assert filt.model_polarization == pytest.approx(achieved[-1], abs=1e-3)
    assert filt.step(5.0) == 3e6 and filt.clamp_count == 1
    with pytest.raises(ControllerError, match='filter period must be > 0 s'):
        InverseFilter('model', thermal_model, period=0.0)


def test_a_command_inside_a_jump_holds_the_switching_field_and_backs_out_smoothly():
    filt, raw = InverseFilter('model', FILTER_MODEL), RelayHysteresis(FILTER_MODEL)
    jump = 2 * FILTER_MODEL.P_R * FILTER_MODEL.kernel_weights.max()
    # Ramp up until the model answers a command with a switching field.
    for u in np.linspace(0.0, 0.4, 4000):
        e = filt.step(u)
        e_raw, status = raw.inverse_step(u)
        assert e == e_raw
        if status == InverseStatus.SWITCHING_FIELD:
            break
    else:
        pytest.fail('the ramp met no jump')
    e_star = e
    # Inside the jump the field stays at E* ...
    assert filt.step(u + 1e-9) == e_star and filt.hold_steps == 1
    # ... and a command a little below the jump is a small step down, where the
    # bare inverse reverses through the whole jump (eta times its height).
    below = u - 1e-4
    e_raw, _ = raw.inverse_step(below)
    e_filt = filt.step(below)
    eta = FILTER_MODEL.eta
    assert e_star - e_filt <= eta * 2e-4
    assert e_star - e_raw > 0.5 * eta * min(jump, 0.01)
    # Leaving on the far side continues the ascending branch.
    assert filt.step(u + jump + 1e-3) > e_star


def test_standing_assumptions_are_checked_by_name():
    with pytest.raises(AssumptionError, match=r'\(ii\) D12'):
        check_assumptions(generalized_plant(PlantParameters(), Weights(Wu=0.0)), 'hinf')
    quiet = Weights(Wn=Butterworth(2, 150.0, 'lowpass'))      # no feedthrough in W_n, W_s
    with pytest.raises(AssumptionError, match=r'\(iii\) D21'):
        check_assumptions(generalized_plant(PlantParameters(), quiet), 'hinf')


def test_synthesis_has_a_time_limit():
    with pytest.raises(SynthesisTimeout, match='did not return within'):
        design('hinf', weights=Weights(gamma_e=11.0), timeout=1e-3)


def test_h2_design_reports_the_finite_norm_its_near_axis_weight_pole_hides():
    from dataclasses import replace
    from afm_controllers.design.robust import h2_norm_by_quadrature
    import control
    d = design('h2')                        # W_e pole at -1e-8 rad/s: Lyapunov is singular
    assert np.isfinite(d.performance) and f'H2 norm = {d.performance:.4g}' in d.summary()
    assert any('frequency-domain quadrature' in note for note in d.notes)
    # The pole moved off the axis gives the same norm the ordinary way.
    moved = design('h2', weights=replace(Weights(), eps_e=1e-2))
    assert not any('quadrature' in note for note in moved.notes)
    assert d.performance == pytest.approx(moved.performance, rel=1e-4)
    # And the quadrature agrees with the Lyapunov solution where both work.
    G = generalized_plant(PlantParameters(), replace(Weights(), eps_e=1.0))
    CL = G.lft(control.h2syn(G, 1, 1))
    assert h2_norm_by_quadrature(CL) == pytest.approx(float(control.norm(CL, 2)), rel=1e-4)


@pytest.mark.slow
def test_hinf_backs_off_from_the_optimum_to_a_well_conditioned_riccati_solution():
    # With the thesis's weights gamma_opt = 1 is an infimum (d -> u_hat at DC);
    # at it SB10AD's X-Riccati estimate is ~1e-22, 10 % above it ~1e-5.
    optimum = design('hinf', weights=THESIS_WD, gamma_backoff=1.0)
    backed = design('hinf', weights=THESIS_WD)
    assert optimum.performance == pytest.approx(1.0, rel=GAMMA_TOL)
    assert not optimum.well_conditioned and 'ill-conditioned' in optimum.summary()
    assert backed.performance == pytest.approx(1.1 * optimum.performance, rel=1e-9)
    assert backed.well_conditioned and backed.rcond[2] > 1e-6     # X; Y ~3e-8 from W_r
    assert np.all(np.real(backed.closed_loop_poles) < 0)
    assert any('1.1 x the optimum' in note for note in backed.notes)
    _, report = make_controller({'controller.type': 'hinf', 'weights.Wd.gain': 1.0})
    assert 'gamma = 1.1' in report and 'x the optimum' in report
    with pytest.raises(DesignError, match='gamma_backoff must be between 1 and 100'):
        design('hinf', gamma_backoff=0.5)


@pytest.mark.parametrize('Wu, start', [(1.0, 1e1), (50.0, 1e2), (2e3, 1e4)])
def test_hinf_bisection_starts_at_an_admissible_bracket_and_finds_the_optimum(Wu, start):
    # d -> u_hat at DC has gain W_u W_d(0) = W_u: no controller gets gamma below it, and
    # the optimum is that infimum.  Near it the Riccati solutions are singular and the
    # closed loop keeps W_e's pole at -1e-8 rad/s, so SB10AD's admissibility test there
    # decides on rounding: its bisection stopped 2.4e-8 and 3.5e-5 above W_u under two
    # OpenBLAS kernels.  GAMMA_TOL bounds that, far inside the bracket's decade.
    from afm_controllers.design._synth import admissible_gamma
    weights = replace(THESIS_WD, Wu=Wu)
    G = generalized_plant(PlantParameters(), weights)
    n, m, p = G.nstates, G.ninputs, G.noutputs
    assert admissible_gamma(n, m, p, G.A, G.B, G.C, G.D) == start
    d = design('hinf', weights=weights, gamma_backoff=1.0)
    assert d.performance == pytest.approx(Wu, rel=GAMMA_TOL)


def test_h2_design_reports_slicots_riccati_condition_estimates():
    d = design('h2')
    assert len(d.rcond) == 4 and d.well_conditioned          # TU, TY, X, Y of SB10HD
    assert f'min rcond {min(d.rcond):.2g}' in d.summary()


@pytest.mark.slow
@pytest.mark.parametrize('kind', ['hinf', 'h2'])
def test_designs_are_stable_reported_and_track_on_the_nonlinear_stage(kind):
    d = design(kind)
    assert np.all(np.real(d.closed_loop_poles) < 0)
    assert d.order == 19 and d.notes and kind in d.summary()
    assert design(kind) is d                                    # cached
    ctl = d.discretize(DT)
    ref = crcs(0.25, t1=0.5, t2=1.5, t3=2.0)
    run = run_closed_loop(noisy_stage(), ctl, InverseFilter('model', FILTER_MODEL), ref,
                          int(6.0 / DT))
    rms, worst = tracking_errors(run, after=3.0)
    # The worst error is set by the filter model's largest kernel jump (the
    # inversion error d): 3.4 um at N = 24 in displacement.
    jump = 2 * FILTER_MODEL.kernel_weights.max() * noisy_stage().actuator.static_gain
    assert rms < 0.5e-6 and worst < jump + 1e-6 and ctl.saturated_steps == 0


@pytest.mark.parametrize('kind', ['model', None])
def test_closed_loop_run_is_the_same_whatever_its_buffering(monkeypatch, kind):
    # The engine buffers steps in lists and copies them out per chunk; a chunk
    # boundary (here every 7 steps, 40 not a multiple) must not show in the run.
    def run(steps):
        filt = InverseFilter(kind, FILTER_MODEL) if kind else None
        return run_closed_loop(noisy_stage(), PIController(PIGains(), DT), filt, crcs(1.0), steps)

    whole = run(40)
    monkeypatch.setattr(loop, '_CHUNK', 7)
    for got, want, name in zip(run(40), whole, whole._fields):
        np.testing.assert_array_equal(got, want, err_msg=name)
    assert np.all(np.isnan(whole.field)) == (kind is None)
    assert all(a.shape == (0,) for a in run(0))


def test_pi_tracks_at_1_hz_and_lags_at_10_hz_with_both_filters():
    for kind in ('model', 'linear'):
        results = []
        for f in (1.0, 10.0):
            run = run_closed_loop(noisy_stage(), PIController(PIGains(), DT),
                                  InverseFilter(kind, FILTER_MODEL), crcs(f), int(1.4 / DT))
            results.append(tracking_errors(run, after=0.4))
        assert results[0][0] < 0.5e-6, (kind, results)         # 1 Hz: well under 1 um RMS
        assert results[1][0] > 3 * results[0][0], (kind, results)   # 10 Hz: visible lag


def test_afm_sim_runs_the_shipped_closed_loop_and_refuses_bad_input(tmp_path):
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    exe = str(Path(sys.executable).with_name('afm-sim'))
    out = tmp_path / 'run.csv'
    proc = subprocess.run([exe, '--params', 'config/closed_loop.yaml', '--controller', 'pi',
                           '--duration', '0.3', '--after', '0.25', '--output', str(out)],
                          capture_output=True, text=True, cwd=root, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert 'tracking error after 0.25 s' in proc.stdout
    assert out.read_text().startswith('t,r,y,u_true,command,field')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('controller:\n  ros__parameters:\n    controller:\n      type: pid\n')
    proc = subprocess.run([exe, '--params', str(bad), '--output', str(tmp_path / 'x.csv')],
                          capture_output=True, text=True, cwd=root, timeout=120)
    assert proc.returncode == 2
    assert "unknown controller.type 'pid'; choose one of pi, p, onoff, h2, hinf" in proc.stderr
    assert not (tmp_path / 'x.csv').exists()


@pytest.mark.parametrize('u, error', [(0.13, 2e-6), (-0.05, -1e-6), (0.0, 0.0)])
def test_a_matched_pi_continues_from_the_given_output(u, error):
    # Bumpless switch-in (a live redesign, a restarted controller): the first output is u.
    pi = PIController(PIGains(Kc=300.0, Ti=1e-4), dt=1e-4)
    pi.match_output(u, error)
    assert pi.step(error) == pytest.approx(u, rel=1e-12, abs=1e-15)
    assert pi.step(0.0) == pytest.approx(u - 300.0 * error, rel=1e-12, abs=1e-15)
