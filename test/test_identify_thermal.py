"""Identification of the thermally activated model (afm_stage_sim.identification.thermal)."""

import numpy as np
import pytest

from afm_stage_sim.cli import identify as identify_cli
from afm_stage_sim.errors import InputDataError
from afm_stage_sim.hysteresis.hem import RelayHysteresis
from afm_stage_sim.hysteresis.model import HysteresisModel, ThermalParameters
from afm_stage_sim.hysteresis.schema import model_from_parameters
from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
from afm_stage_sim.identification import thermal as identify_thermal
from afm_stage_sim.identification.estimators import IdentificationError, fit_general
from afm_stage_sim.identification.thermal import fit_thermal
from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
from afm_stage_sim.io.samples import write_columns

DT = 2e-4
TRUTH = HysteresisModel.lognormal_normal(
    eta=1.03e7, Ec_bar=7.58e5, c=0.239, b=2.98e10, C=1.42e-12, N_i=12, N_j=12,
    thermal=ThermalParameters(beta=0.01, tau=2e-3))


def triangle(frequency, periods, amplitude):
    t = np.arange(int(round(periods / (frequency * DT)))) * DT
    phase = (t * frequency) % 1.0
    return amplitude * np.where(phase < 0.5, 2.0 * phase, 2.0 - 2.0 * phase)


@pytest.fixture(scope='module')
def two_rates():
    """Return a 1 Hz and a 20 Hz triangle record of the thermal truth, every 4th sample used."""
    E = np.concatenate([triangle(1.0, 2, 3e6), triangle(20.0, 4, 3e6)])
    P = ThermalHysteresis(TRUTH).run(E, DT)
    use = np.zeros(E.size, dtype=bool)
    use[::4] = True
    return E, P, use


@pytest.fixture(scope='module')
def fitted(two_rates):
    E, P, use = two_rates
    return fit_thermal(E, P, DT, N=12, beta=0.02, tau=5e-3, use=use)


def test_fit_explains_both_rates_where_a_rate_independent_model_cannot(fitted):
    assert fitted.converged, fitted.message
    assert fitted.residual < 1e-5 < 1e-3 < fitted.parameters['start_residual']
    # What the data determine: the relaxation time and the thermal field width eta beta.
    assert fitted.parameters['tau'] == pytest.approx(2e-3, rel=0.02)
    width = fitted.parameters['eta'] * fitted.parameters['beta']
    assert width == pytest.approx(1.03e5, rel=0.05)


def test_fitted_model_predicts_a_rate_it_never_saw(two_rates, fitted):
    E, P, use = two_rates
    unseen = triangle(5.0, 3, 2.5e6)
    history = np.r_[E, unseen]
    truth = ThermalHysteresis(TRUTH).run(history, DT)[E.size:]
    thermal = ThermalHysteresis(fitted.model).run(history, DT)[E.size:]
    relay = RelayHysteresis(fit_general(E, P, N=12, use=use).model).run(history)[E.size:]
    thermal_error = np.sqrt(np.mean((thermal - truth) ** 2))
    relay_error = np.sqrt(np.mean((relay - truth) ** 2))
    assert thermal_error < relay_error / 100


@pytest.mark.parametrize('dt, kwargs, error, match', [
    (np.full(3, DT), {}, InputDataError, r'dt must be one sample period > 0 s or \d+ of them'),
    (-DT, {}, InputDataError, 'dt must be one sample period > 0 s'),
    (DT, {'beta': 1.0}, IdentificationError, r'start beta = 1.0 lies outside'),
    (DT, {'tau': 0.0}, IdentificationError, r'start tau = 0.0 lies outside'),
    (DT, {'tau_starts': ()}, IdentificationError, r'tau_starts must be positive factors'),
    (DT, {'tau_starts': (1.0, -3.0)}, IdentificationError, r'tau_starts must be positive'),
    (DT, {'compressed': 'yes'}, IdentificationError, r"compressed must be True, False or None"),
])
def test_bad_input_is_refused_with_the_reason(two_rates, dt, kwargs, error, match):
    E, P, _ = two_rates
    with pytest.raises(error, match=match):
        fit_thermal(E, P, dt, N=12, **kwargs)


def test_command_line_fits_thermal_activation_from_a_csv(tmp_path, capsys):
    t = np.arange(2400) * DT
    E = np.concatenate([triangle(2.0, 1, 3e6), triangle(20.0, 3, 3e6)])[:t.size]
    P = ThermalHysteresis(TRUTH).run(E, DT)
    data = tmp_path / 'data.csv'
    write_columns(str(data), {'t': t, 'E': E, 'P': P})
    out = tmp_path / 'model.yaml'
    code = identify_cli.main(['--input', str(data), '--density', 'general', '--N', '8',
                              '--thermal', '--beta', '0.02', '--tau', '0.004', '--decimate',
                              '3', '--output', str(out)])
    text = capsys.readouterr().out
    assert code in (0, 1), text
    assert 'with thermal activation' in text and 'tau = ' in text
    model = model_from_parameters(select_node(load_parameter_file(str(out)), None))
    assert model.thermal is not None and model.shape == (8, 8)
    prediction = ThermalHysteresis(model).run(E, DT)
    assert np.sqrt(np.mean((prediction - P) ** 2)) < 0.01


@pytest.mark.parametrize('extra, match', [
    (['--density', 'joint', '--thermal'], '--thermal fits general densities'),
    (['--density', 'general', '--beta', '0.01'], '--beta and --tau apply to --thermal only'),
])
def test_command_line_refuses_thermal_options_that_do_not_apply(tmp_path, capsys, extra, match):
    with pytest.raises(SystemExit) as exit_:
        identify_cli.main(['--input', 'x.csv', '--output', str(tmp_path / 'm.yaml')] + extra)
    assert exit_.value.code == 2
    assert match in capsys.readouterr().err


def test_command_line_refuses_a_time_column_that_does_not_increase(tmp_path, capsys):
    data = tmp_path / 'data.csv'
    E = triangle(20.0, 2, 3e6)
    t = np.arange(E.size) * DT
    t[7] = t[6]
    write_columns(str(data), {'t': t, 'E': E, 'P': E * 1e-8})
    code = identify_cli.main(['--input', str(data), '--density', 'general', '--thermal',
                              '--output', str(tmp_path / 'm.yaml')])
    assert code == 2
    assert 'time t must increase from sample to sample; t[7]' in capsys.readouterr().err


def test_the_compressed_inner_problem_is_the_uncompressed_one(two_rates):
    # The inner fit solves the same problem on the QR-compressed kernel outputs: every
    # density's residual norm is the one over all samples, to rounding. (Two fits stopped
    # after three outer evaluations are not compared: their ill-conditioned inner fits
    # magnify rounding into ~1% differences, a property of where a solver stops.)
    E, P, use = two_rates
    keep = np.flatnonzero(use)
    assert 12 <= identify_thermal.COMPRESS_MAX_N              # compressed by default
    unit = HysteresisModel.general(eta=TRUTH.eta, nu_1=np.ones(12), nu_2=np.ones(12), N_i=12,
                                   N_j=12, thermal=TRUTH.thermal)
    rows = ThermalHysteresis(unit).kernel_outputs(E, DT, keep)
    small, small_target = identify_thermal.compress(rows.copy(), P[keep].copy())
    assert small.shape[0] == rows.shape[1] + 1 < rows.shape[0] / 4
    rng = np.random.default_rng(3)
    for _ in range(5):
        weights = TRUTH.kernel_weights.ravel() * rng.uniform(0.0, 2.0, rows.shape[1])
        full = np.linalg.norm(rows @ weights - P[keep])
        assert np.linalg.norm(small @ weights - small_target) == pytest.approx(full, rel=1e-9)
