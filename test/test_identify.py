"""Identification (thesis Section 3.3): the fits recover models from their own data."""

import numpy as np
import pytest

from afm_stage_sim.cli import identify as identify_cli
from afm_stage_sim.errors import InputDataError
from afm_stage_sim.hysteresis.hem import RelayHysteresis
from afm_stage_sim.hysteresis.model import HysteresisModel
from afm_stage_sim.hysteresis.schema import model_from_parameters
from afm_stage_sim.identification import estimators as identify
from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
from afm_stage_sim.io.samples import write_columns
from conftest import PZT5H, reversal_rich_field


def loops(n=1200):
    """Major loop with biased minor loops inside (a reversal-rich field), V/m."""
    t = np.linspace(0.0, 1.0, n)
    return 3.0e6 * np.sin(2 * np.pi * 3 * t) * (0.4 + 0.6 * np.abs(np.sin(2 * np.pi * 0.7 * t)))


def test_the_reused_kernel_states_predict_exactly_what_the_fast_model_computes(any_model):
    E = reversal_rich_field(1500)
    grid = identify._grid(24, 24, 4.0e6, 6.0e5, any_model.P_R)
    reg = identify._Regressor(grid, E)
    direct = RelayHysteresis(any_model).run(E)
    np.testing.assert_allclose(reg.predict(any_model.kernel_weights.ravel(), any_model.eta),
                               direct, rtol=1e-12, atol=1e-13)


def test_lognormal_normal_fit_recovers_the_parameters_from_a_distant_guess():
    truth = HysteresisModel.lognormal_normal(N_i=16, N_j=16, **PZT5H)
    E = loops()
    P = RelayHysteresis(truth).run(E)
    guess = dict(eta=8e6, Ec_bar=6.5e5, c=0.3, b=4e10, C=1e-12)
    fit = identify.fit_lognormal_normal(E, P, N=16, guess=guess)
    assert fit.converged and fit.residual < 1e-10
    for name, value in PZT5H.items():
        assert fit.parameters[name] == pytest.approx(value, rel=1e-6), name


def test_lognormal_normal_fit_on_noisy_data_leaves_the_noise_as_residual():
    truth = HysteresisModel.lognormal_normal(N_i=16, N_j=16, **PZT5H)
    E = loops()
    noise = 1e-3 * np.random.default_rng(0).standard_normal(E.size)
    fit = identify.fit_lognormal_normal(E, RelayHysteresis(truth).run(E) + noise, N=16)
    assert fit.converged
    assert fit.residual == pytest.approx(np.sqrt(np.mean(noise ** 2)), rel=0.05)
    assert fit.parameters['Ec_bar'] == pytest.approx(PZT5H['Ec_bar'], rel=0.02)


def test_general_fit_matches_its_data_with_nonnegative_symmetric_densities():
    truth = HysteresisModel.lognormal_normal(N_i=12, N_j=12, **PZT5H)
    E = loops(900)
    P = RelayHysteresis(truth).run(E)
    fit = identify.fit_general(E, P, N=12)
    assert fit.converged and fit.residual < 1e-6 * np.ptp(P)
    nu_1, nu_2 = fit.parameters['nu_1'], fit.parameters['nu_2']
    assert np.all(nu_1 >= 0) and np.all(nu_2 >= 0)
    np.testing.assert_array_equal(nu_2, nu_2[::-1])
    assert identify.residual(fit.model, E, P) == pytest.approx(fit.residual, abs=1e-12)


def test_joint_fit_and_its_tikhonov_variant():
    truth = HysteresisModel.lognormal_normal(N_i=8, N_j=8, **PZT5H)
    E = loops(600)
    P = RelayHysteresis(truth).run(E)
    plain = identify.fit_joint(E, P, N=8)
    assert plain.converged and plain.residual < 1e-9
    assert np.all(plain.parameters['nu'] >= 0)
    tik = identify.fit_joint(E, P, N=8, regularize=True)
    assert tik.converged and tik.parameters['alpha'] > 0
    assert tik.residual < 1e-3 * np.ptp(P)
    assert identify.residual(tik.model, E, P) == pytest.approx(tik.residual, rel=1e-6)


@pytest.mark.parametrize('E, P, match', [
    (np.arange(30.0), np.arange(29.0), 'field E has 30 samples but polarization P has 29'),
    (np.sin(np.arange(5.0)), np.zeros(5), '5 samples are too few'),
    (np.linspace(0, 1, 40), np.zeros(40), 'the field has no reversal'),
    (np.r_[np.sin(np.arange(39.0)), np.nan], np.zeros(40), 'field E'),
])
def test_unusable_data_is_refused_with_the_reason(E, P, match):
    with pytest.raises(InputDataError, match=match):
        identify.check_data(E, P)


def test_joint_fit_refuses_a_problem_too_large_to_form(monkeypatch):
    monkeypatch.setattr(identify, 'JOINT_MAX_ELEMENTS', 1000)
    with pytest.raises(identify.IdentificationError,
                       match='distinct kernel states x 64 kernels exceed the joint fit'):
        identify.fit_joint(loops(600), np.zeros(600), N=8)


def test_afm_identify_writes_a_file_the_inverse_filter_reads(tmp_path, capsys):
    from afm_controllers.schema import make_filter
    truth = HysteresisModel.lognormal_normal(N_i=16, N_j=16, **PZT5H)
    E = loops()
    csv = tmp_path / 'data.csv'
    write_columns(str(csv), {'t': np.arange(E.size) * 1e-3, 'E': E,
                             'P': RelayHysteresis(truth).run(E)})
    out = tmp_path / 'fit.yaml'
    assert identify_cli.main(['--input', str(csv), '--density', 'lognormal_normal', '--N', '16',
                              '--output', str(out), '--plot', str(tmp_path / 'fit.png')]) == 0
    assert 'converged' in capsys.readouterr().out
    text = out.read_text()
    assert text.startswith('# identified by afm-identify') and 'residual (4.1)' in text
    model = model_from_parameters(select_node(load_parameter_file(str(out))))
    assert model.eta == pytest.approx(PZT5H['eta'], rel=1e-6)
    filt = make_filter({'filter.type': 'model', 'filter.model_params': str(out)})
    assert np.isfinite(filt.step(0.1))
    assert (tmp_path / 'fit.png').read_bytes()[:4] == b'\x89PNG'
    assert identify_cli.main(['--input', str(csv), '--density', 'joint', '--output',
                              str(out)]) == 2                      # exists: no overwrite
    assert 'exists' in capsys.readouterr().err


@pytest.mark.parametrize('args, match', [
    (['--input', 'NOFILE', '--density', 'joint'], 'cannot read'),
    (['--bag', 'NOBAG', '--density', 'joint'], 'does not exist'),
])
def test_afm_identify_refuses_missing_input_with_one_line(tmp_path, capsys, args, match):
    args = [a.replace('NOFILE', str(tmp_path / 'none.csv')).replace('NOBAG', str(tmp_path / 'b'))
            for a in args]
    assert identify_cli.main(args + ['--output', str(tmp_path / 'x.yaml')]) == 2
    err = capsys.readouterr().err
    assert match in err and err.count('\n') == 1
    assert not (tmp_path / 'x.yaml').exists()


@pytest.mark.parametrize('args, match', [
    (['--input', 'd.csv', '--density', 'general', '--signal', 'displacement'],
     '--signal displacement and --dynamic apply to --bag input'),
    (['--bag', 'b', '--density', 'general', '--dynamic'], '--dynamic needs --signal displacement'),
    (['--input', 'd.csv', '--density', 'general', '--eta', '1e7'],
     '--eta apply to --density joint only'),
])
def test_afm_identify_refuses_options_that_do_not_go_together(tmp_path, capsys, args, match):
    with pytest.raises(SystemExit) as exit_info:
        identify_cli.main(args + ['--output', str(tmp_path / 'x.yaml')])
    assert exit_info.value.code == 2 and match in capsys.readouterr().err


def test_afm_identify_reads_the_truth_of_a_bag(tmp_path):
    from afm_msgs_py.bag.runs import RUN_ARRAYS, write_run
    truth = HysteresisModel.lognormal_normal(N_i=16, N_j=16, **PZT5H)
    E = loops(800)
    P = RelayHysteresis(truth).run(E)
    # The truth at t_k carries the field applied over the step that ended at t_k.
    arrays = {name: np.zeros(E.size + 1) for name in RUN_ARRAYS}
    arrays['time'] = np.arange(E.size + 1) * 1e-4
    arrays['field'][1:], arrays['polarization'][1:] = E, P
    write_run(tmp_path / 'run', arrays)
    got_E, got_P = identify_cli.load_bag(str(tmp_path / 'run'))
    np.testing.assert_array_equal(got_E, E)
    np.testing.assert_array_equal(got_P, P)


def test_the_compressed_data_give_the_same_sum_of_squares_as_the_samples():
    E = loops(900)
    P = np.random.default_rng(3).standard_normal(E.size) * 0.1
    reg = identify._Regressor(identify._grid(16, 16, 4.0e6, 6.0e5, 1.0), E, P)
    assert reg.D.shape[0] < E.size                   # samples share states: fewer rows
    W = np.random.default_rng(4).random(256) * 1e-3
    r = reg.compressed(W, 1.1e7) - reg.h
    assert r @ r + reg.const == pytest.approx(np.sum((reg.predict(W, 1.1e7) - P) ** 2),
                                              rel=1e-10)


def test_the_svd_reduction_keeps_the_objective_for_every_eta():
    E = loops(900)
    P = RelayHysteresis(HysteresisModel.lognormal_normal(N_i=16, N_j=16, **PZT5H)).run(E)
    reg = identify._Regressor(identify._grid(16, 16, 4.0e6, 6.0e5, 1.0), E, P)
    scale = reg.quad * 1e-12
    reduced = identify._ReducedJoint(reg, scale, rcond=1e-9)
    assert reduced.rank < 256
    lost = reg.h @ reg.h - reduced.g @ reduced.g
    theta = np.random.default_rng(5).random(256)
    for eta in (3e6, 1e7, 5e7):
        full = reg.rows(eta) @ (scale * theta) - reg.h
        part = reduced.matrix(eta) @ theta - reduced.g
        assert part @ part + lost == pytest.approx(full @ full, rel=1e-8)


def test_the_dual_tikhonov_solver_finds_the_nonnegative_ridge_solution():
    from scipy.optimize import nnls
    rng = np.random.default_rng(6)
    K, h, alpha = rng.standard_normal((30, 50)), rng.standard_normal(30), 0.3
    theta, z = identify._tikhonov_nonnegative(K, h, alpha)
    expected = nnls(np.vstack([K, np.sqrt(alpha) * np.eye(50)]), np.r_[h, np.zeros(50)])[0]
    np.testing.assert_allclose(theta, expected, atol=1e-8)
    np.testing.assert_allclose(z, h - K @ theta, atol=1e-8)   # the dual variable is the residual


def test_joint_fit_with_eta_given_keeps_it_and_reports_progress():
    truth = HysteresisModel.lognormal_normal(N_i=8, N_j=8, **PZT5H)
    E = loops(600)
    calls = []
    fit = identify.fit_joint(E, RelayHysteresis(truth).run(E), N=8, eta=PZT5H['eta'],
                             progress=lambda done, total, what: calls.append(what))
    assert fit.model.eta == PZT5H['eta'] and fit.message == 'eta fixed'
    assert fit.residual < 1e-9 and fit.parameters['rank'] <= 64
    assert calls and 'joint N=8' in calls[0]


@pytest.mark.parametrize('kwargs, match', [
    ({'alpha': -1.0}, 'alpha must be a finite number >= 0'),
    ({'eta': 0.0}, r'eta must be a finite number > 0 \(V m/C\)'),
    ({'rcond': 2.0}, r'rcond must lie in \(0, 1\)'),
])
def test_joint_fit_refuses_bad_settings(kwargs, match):
    with pytest.raises(identify.IdentificationError, match=match):
        identify.fit_joint(loops(600), np.zeros(600), N=8, **kwargs)


def test_a_fit_on_part_of_a_record_keeps_the_history_of_the_whole():
    truth = HysteresisModel.lognormal_normal(N_i=16, N_j=16, **PZT5H)
    E = loops(900)
    P = RelayHysteresis(truth).run(E)
    use = np.arange(E.size) >= 450                  # only the second half enters the objective
    P_spoiled = np.where(use, P, 0.0)               # the first half's data are not used at all
    fit = identify.fit_joint(E, P_spoiled, N=16, eta=PZT5H['eta'], use=use)
    assert fit.residual < 1e-8                      # exact: the states came from the whole history
    with pytest.raises(InputDataError, match='use must be a boolean mask of the 900 samples'):
        identify.fit_general(E, P, N=8, use=np.ones(10, dtype=bool))


def test_the_dynamic_data_path_recovers_the_polarization_that_drove_the_rod():
    from afm_stage_sim.plant.rod import Rod, RodParameters
    params, period = RodParameters(), 1e-5
    rod = Rod(params, period, substeps=10)
    t = np.arange(4000) * period
    P = 0.3 * np.sin(2 * np.pi * 1000.0 * t)          # 1 kHz: a quarter of the resonance
    u = np.array([rod.step(p) for p in P])
    # u[k] is the displacement after P[k] was held over [t_k, t_k+1): the hold acts as
    # a half-period delay, so the polarization that explains u[k] is the sine at t_k + dt/2.
    held = 0.3 * np.sin(2 * np.pi * 1000.0 * (t + period / 2))
    dynamic = identify.polarization_from_displacement(u, period, rod=params.lumped)
    quasi_static = u / params.static_gain
    inner = slice(1000, 3000)
    err_dynamic = np.sqrt(np.mean((dynamic[inner] - held[inner]) ** 2))
    err_static = np.sqrt(np.mean((quasi_static[inner] - held[inner]) ** 2))
    assert err_dynamic < 0.1 * err_static           # measured: 0.001 against 0.016 C/m^2
    with pytest.raises(InputDataError, match='rod must be'):
        identify.polarization_from_displacement(u, period, rod=(1.0, 0.0, -1.0, 1.0))


def test_afm_identify_fits_the_measured_displacement_through_the_recorded_rod(tmp_path, capsys):
    from afm_controllers.loop.open_loop import drive, triangle
    from afm_msgs_py.bag.runs import write_run
    from afm_msgs_py.parameters import format_parameter_file
    from afm_stage_sim.plant.schema import stage_from_parameters
    params = {'hysteresis.N_i': 32, 'hysteresis.N_j': 32, 'hysteresis.Ec_bar': 5.0e5,
              'hysteresis.b': 1.5e11, 'hysteresis.Ee_max': 1.1e6, 'hysteresis.C': 3.2e-12,
              'amplifier.E_min': 0.0, 'amplifier.E_max': 3.0e6}
    stage = stage_from_parameters(params)
    arrays = drive(stage, triangle(2.79, 3.0e6, 3, stage.period))
    write_run(tmp_path / 'run', arrays, {'/stage_sim': format_parameter_file('stage_sim', params)})
    write_run(tmp_path / 'bare', arrays)
    out = tmp_path / 'fit.yaml'
    assert identify_cli.main(['--bag', str(tmp_path / 'run'), '--signal', 'displacement',
                              '--density', 'lognormal_normal', '--N', '32', '--Ee-max', '1.2e6',
                              '--output', str(out)]) == 0
    fitted = model_from_parameters(select_node(load_parameter_file(str(out)), 'inverse_filter'))
    assert fitted.extra['Ec_bar'] == pytest.approx(5.0e5, rel=0.05)
    assert identify_cli.main(['--bag', str(tmp_path / 'bare'), '--signal', 'displacement',
                              '--density', 'general', '--output', str(tmp_path / 'x.yaml')]) == 2
    assert 'holds no stage_sim parameters' in capsys.readouterr().err


def test_afm_identify_reports_the_residual_of_each_loop_the_csv_numbers(tmp_path, capsys):
    from pathlib import Path
    shipped = Path(__file__).resolve().parents[1] / 'data' / 'pzt5h_seven_loops.csv'
    out = tmp_path / 'fit.yaml'
    assert identify_cli.main(['--input', str(shipped), '--density', 'lognormal_normal',
                              '--N', '24', '--output', str(out)]) == 0
    header = out.read_text().split('inverse_filter:')[0]
    line = next(x for x in header.splitlines() if 'residual (4.1) per loop' in x)
    values = [float(part.split(': ')[1]) for part in line.split('C/m^2): ')[1].split(', ')]
    assert len(values) == 7 and all(0.0 < v < 0.05 for v in values)


def _quadratic(centre):
    return (lambda x: (x - centre) ** 2), (lambda x: 2.0 * (x - centre))


def _jumping_slope(centre):
    # V has its minimum at centre, but the slope the solver reports jumps and never
    # brackets it (positive far below, negative everywhere else): NNLS's envelope
    # slope where the active set changes.
    return (lambda x: (x - centre) ** 2), (lambda x: 1.0 if x < centre - 0.4 else -1.0)


@pytest.mark.parametrize('functions, centre, bounds, found, at, words', [
    (_quadratic(16.52), 16.5, (13.8, 18.4), True, 16.52, 'changed sign'),
    (_jumping_slope(16.62), 16.5, (13.8, 18.4), True, 16.62,
     'a bounded search on V over .* found its minimum'),
    (_quadratic(19.0), 18.3, (13.8, 18.4), False, 18.4,
     'V still falls at the upper search bound eta = 9.795e[+]07'),
    (_quadratic(13.0), 13.9, (13.8, 18.4), False, 13.8,
     'V still falls at the lower search bound'),
], ids=['slope root', 'slope jumps: search on V', 'upper bound', 'lower bound'])
def test_the_eta_refinement_finds_the_minimum_or_says_truly_why_not(functions, centre, bounds,
                                                                    found, at, words):
    import re
    value, slope = functions
    log_eta, converged, how = identify._refine_log_eta(value, slope, centre, bounds)
    assert converged is found
    assert log_eta == pytest.approx(at, abs=5e-3)
    assert re.search(words, how), how


def test_afm_identify_writes_an_unconverged_fit_only_when_asked(tmp_path, capsys):
    # A truth whose eta lies beyond the joint fit's search bounds (1e6-1e8 V m/C): the
    # value still falls at the upper bound, so the fit cannot converge.
    truth = HysteresisModel.lognormal_normal(N_i=8, N_j=8, **dict(PZT5H, eta=3.0e8))
    E = 3.0e6 * np.sin(np.linspace(0.0, 6.0 * np.pi, 600))
    csv = tmp_path / 'beyond.csv'
    write_columns(str(csv), {'t': np.arange(E.size) * 1e-3, 'E': E,
                             'P': RelayHysteresis(truth).run(E)})
    out = tmp_path / 'fit.yaml'
    argv = ['--input', str(csv), '--density', 'joint', '--N', '8', '--output', str(out)]
    assert identify_cli.main(argv) == 1
    captured = capsys.readouterr()
    assert 'NOT CONVERGED' in captured.out
    assert 'nothing written to' in captured.err and 'search bound' in captured.err
    assert not out.exists()
    assert identify_cli.main(argv + ['--write-unconverged']) == 1
    assert 'NOT CONVERGED' in out.read_text()
    assert '(NOT CONVERGED)' in capsys.readouterr().out
