"""The adaptive model inverse inside the closed loop: weight updates and bumpless swaps."""

import numpy as np
import pytest

from afm_controllers.loop.adaptive_loop import OnlineInverse, kernel_rows, update_weights
from afm_controllers.errors import ControllerError
from afm_controllers.filters.inverse_filter import InverseFilter
from afm_stage_sim.hysteresis.model import HysteresisModel, ThermalParameters

PERIOD = 1e-4


def pzt_model(thermal: bool, N: int = 12) -> HysteresisModel:
    return HysteresisModel.lognormal_normal(
        eta=1.03e7, Ec_bar=7.58e5, c=0.239, b=2.98e10, C=1.42e-12, N_i=N, N_j=N,
        thermal=ThermalParameters(beta=0.005, tau=1e-3) if thermal else None)


def scaled(model: HysteresisModel, factor: np.ndarray) -> HysteresisModel:
    return HysteresisModel(eta=model.eta, P_R=model.P_R, coercive_fields=model.coercive_fields,
                           effective_fields=model.effective_fields,
                           kernel_weights=model.kernel_weights * factor, thermal=model.thermal)


def history(seconds: float, frequency: float = 5.0) -> np.ndarray:
    t = np.arange(int(round(seconds / PERIOD))) * PERIOD
    return 1.5e6 * (1.0 - np.cos(2 * np.pi * frequency * t)) * np.minimum(1.0, t / 0.1)


@pytest.mark.parametrize('thermal', [False, True], ids=['relay', 'thermal'])
def test_new_weights_go_in_with_the_kernel_states_a_full_replay_would_give(thermal):
    model = pzt_model(thermal)
    factor = 1.0 + 0.2 * np.random.default_rng(3).random(model.shape)
    fields = history(0.3)
    swapped = InverseFilter('model', model, E_min=-3e6, E_max=3e6, period=PERIOD)
    swapped.follow(fields)
    swapped.set_kernel_weights(model.kernel_weights * factor)
    replayed = InverseFilter('model', scaled(model, factor), E_min=-3e6, E_max=3e6,
                             period=PERIOD)
    replayed.follow(fields)
    assert swapped.model_polarization == pytest.approx(replayed.model_polarization, rel=1e-12)
    # ... and they stay together on the next commands.
    for u in np.linspace(replayed.model_polarization, 0.05, 20):
        assert swapped.step(u) == pytest.approx(replayed.step(u), rel=1e-9, abs=1e-3)


@pytest.mark.parametrize('thermal', [False, True], ids=['relay', 'thermal'])
def test_kernel_rows_times_the_weights_is_the_models_polarization(thermal):
    model = pzt_model(thermal)
    fields = history(0.2)
    start = InverseFilter('model', model, period=PERIOD)
    start.follow(fields[:500])
    keep = np.arange(0, fields.size - 500, 7)
    rows = kernel_rows(model, start.kernel_state(), fields[500:], keep, PERIOD)
    for q, k in enumerate(keep[:4]):
        forward = InverseFilter('model', model, period=PERIOD)
        forward.follow(fields[:501 + k])
        assert rows[q] @ model.kernel_weights.ravel() == \
            pytest.approx(forward.model_polarization, rel=1e-10)


@pytest.mark.parametrize('thermal', [False, True], ids=['relay', 'thermal'])
def test_one_window_recovers_a_drift_of_the_drive(thermal):
    model = pzt_model(thermal)
    truth = scaled(model, 1.04)                  # P (1 + kappa theta), 4 %
    fields = history(0.5)
    measured = InverseFilter('model', truth, period=PERIOD)
    P = np.array([measured.follow([e]) or measured.model_polarization for e in fields])
    noise = np.random.default_rng(0).normal(0.0, 2e-4, P.size)    # 0.02 um at 1e-4 m/(C/m^2)
    start = InverseFilter('model', model, period=PERIOD).kernel_state()
    update = update_weights(model, start, fields, P + noise, PERIOD)
    assert update.reason == '' and update.weights is None      # nothing to validate yet
    assert update.old_residual > 0.01 and update.fit_residual < 3e-4
    ratio = update.candidate.sum() / model.kernel_weights.sum()
    assert ratio == pytest.approx(1.04, abs=0.005)
    # The candidate goes in once a window it has not seen confirms it.
    later = InverseFilter('model', model, period=PERIOD)
    later.follow(fields)
    more = history(0.8)[fields.size:]
    P_more = np.array([measured.follow([e]) or measured.model_polarization for e in more])
    check = update_weights(model, later.kernel_state(), more, P_more, PERIOD,
                           candidate=update.candidate)
    assert check.weights is not None and check.new_residual < 0.1 * check.old_residual


def test_a_candidate_that_does_not_predict_the_next_window_is_refused():
    model = pzt_model(False)
    fields = history(0.2)
    forward = InverseFilter('model', model)
    P = np.array([forward.follow([e]) or forward.model_polarization for e in fields])
    start = InverseFilter('model', model).kernel_state()
    wrong = model.kernel_weights * 2.0
    update = update_weights(model, start, fields, P, PERIOD, candidate=wrong)
    assert update.weights is None and update.reason.startswith('refused: held-out misfit')


def test_an_update_with_bad_data_is_refused_with_the_reason():
    model = pzt_model(False)
    start = InverseFilter('model', model).kernel_state()
    fields = history(0.05)
    bad = np.full(fields.size, np.nan)
    update = update_weights(model, start, fields, bad, PERIOD)
    assert update.weights is None and '0 usable samples' in update.reason
    with pytest.raises(ControllerError, match='must be 1-D of one length'):
        update_weights(model, start, fields, bad[:-1], PERIOD)


def test_the_swap_is_bumpless_and_the_update_runs_off_the_control_path():
    model = pzt_model(True)
    truth = InverseFilter('model', scaled(model, 1.05), period=PERIOD)
    gain = 1e-4
    online = OnlineInverse(model, gain=gain, E_min=-3e6, E_max=3e6, period=PERIOD, window=0.05,
                           blend=0.01)
    u = 0.15 * (1.0 - np.cos(2 * np.pi * 5.0 * np.arange(3000) * PERIOD))
    fields = []
    try:
        for k, target in enumerate(u):
            fields.append(online.step(target))
            truth.follow([fields[-1]])
            online.observe(truth.model_polarization * gain)
            if k in (499, 999):
                online.wait()       # window 1: a candidate; window 2 confirms it: swapped in
    finally:
        online.close()
    second = online.updates[1]
    assert online.swap_steps[0] == 1000 and second.reason == ''
    assert second.new_residual < 1e-6 < second.old_residual
    # Swapping without the blend would step the field by the models' difference.
    abrupt = InverseFilter('model', scaled(model, second.weights / model.kernel_weights),
                           E_min=-3e6, E_max=3e6, period=PERIOD)
    abrupt.follow(fields[:1000])
    jump = abrupt.step(u[1000]) - fields[999]
    assert abs(fields[1000] - fields[999]) < 0.02 * abs(jump)
    # After the blend the model's P is the command, and the truth follows it.
    assert truth.model_polarization == pytest.approx(u[-1], abs=2e-3)


def test_a_measurement_taken_after_the_next_command_is_paired_with_its_own_field():
    # On the graph the command for t_{k+1} can reach the filter before y_{k+1};
    # observe(y, lag=1) must give the same windows, hence the same updates.
    model = pzt_model(True)
    u = 0.15 * (1.0 - np.cos(2 * np.pi * 5.0 * np.arange(1500) * PERIOD))
    runs = []
    for late in (False, True):
        truth = InverseFilter('model', scaled(model, 1.05), period=PERIOD)
        online = OnlineInverse(model, gain=1e-4, E_min=-3e6, E_max=3e6, period=PERIOD,
                               window=0.05, blend=0.01, synchronous=True)
        pending = None
        try:
            for target in u:
                field = online.step(target)
                if late and pending is not None:
                    online.observe(pending, lag=1)
                truth.follow([field])
                pending = truth.model_polarization * 1e-4
                if not late:
                    online.observe(pending)
        finally:
            online.close()
        runs.append(online.updates)
    in_order, late = runs
    assert len(in_order) == len(late) == 3 and in_order[1].weights is not None
    for a, b in zip(in_order, late):
        np.testing.assert_equal((a.reason, a.fit_residual, a.old_residual, a.new_residual),
                                (b.reason, b.fit_residual, b.old_residual, b.new_residual))
    np.testing.assert_array_equal(in_order[1].weights, late[1].weights)
    online = OnlineInverse(model, gain=1e-4, E_min=-3e6, E_max=3e6, period=PERIOD)
    online.observe(1e-6, lag=3)                # nothing stepped yet: ignored, no error
    online.close()


@pytest.mark.parametrize('kwargs, match', [
    ({'gain': 0.0}, 'gain must be a number > 0'),
    ({'window': float('nan')}, 'window must be a number > 0'),
    ({'blend': -1.0}, 'blend must be a number > 0'),
    ({'decimate': 0}, 'decimate must be an integer >= 1'),
])
def test_the_online_inverse_refuses_bad_settings(kwargs, match):
    settings = dict(gain=1e-4, E_min=-3e6, E_max=3e6, period=PERIOD)
    settings.update(kwargs)
    with pytest.raises(ControllerError, match=match):
        OnlineInverse(pzt_model(False), **settings)


def drifting_loop_sections(heating: float = 1e-4):
    from afm_controllers.loop.engine import load_closed_loop
    sections = load_closed_loop('config/closed_loop.yaml')
    sections['stage_sim'].update({'drift.enabled': True, 'drift.heating': heating})
    return sections


@pytest.mark.slow
def test_inside_the_hinf_loop_the_online_inverse_keeps_the_accuracy_drift_takes_from_the_fixed():
    from afm_controllers.loop.adaptive_loop import run_adaptive_loop
    from afm_controllers.schema import make_controller, make_filter
    from afm_controllers.filters.reference import Reference
    from afm_stage_sim.plant.schema import stage_from_parameters
    sec = drifting_loop_sections()
    controller = dict(sec['controller'], control_period=PERIOD)
    model = make_filter(dict(sec['inverse_filter'], control_period=PERIOD)).model
    reference = Reference('crcs', r0=0.0, r1=15e-6, t1=0.05, t2=0.15, t3=0.2, amplitude=10e-6,
                          frequency=10.0)
    result = run_adaptive_loop(lambda: stage_from_parameters(sec['stage_sim']),
                               lambda: make_controller(controller)[0], model, reference,
                               duration=2.0, window=0.5, after=0.5)
    assert result.temperature[-1] > result.temperature[0] + 3.0          # the stack heats
    assert result.fixed_d_rms[-1] > 1.05 * result.fixed_d_rms[0]         # the fixed one drifts
    assert result.adaptive_d_rms[-1] < 0.2 * result.fixed_d_rms[-1]      # the online one not
    accepted = [u for u in result.updates if u.weights is not None]
    assert len(accepted) >= 2 and all(u.new_residual < u.old_residual for u in accepted)
    # The loop stays within the 10 Hz H-infinity goal with either inverse.
    assert max(result.adaptive_max) < 1e-6 and max(result.fixed_max) < 1e-6


def test_afm_adaptive_closed_loop_writes_its_table_once(tmp_path, capsys):
    from afm_controllers.cli import adaptive as adaptive_cli
    from afm_msgs_py.parameters import format_parameter_file
    params = tmp_path / 'loop.yaml'
    sec = drifting_loop_sections()
    params.write_text('\n'.join(format_parameter_file(n, p) for n, p in sec.items()))
    out = tmp_path / 'out'
    argv = ['--closed-loop', '--params', str(params), '--output', str(out), '--duration', '1.0',
            '--window', '0.5']
    assert adaptive_cli.main(argv) == 0
    table = (out / 'table.md').read_text()
    assert 'inside the hinf loop' in table and '| 1.0 |' in table and 'online updates' in table
    assert (out / 'adaptive_loop.png').stat().st_size > 1000
    capsys.readouterr()
    assert adaptive_cli.main(argv) == 2                 # refuses to overwrite
    assert 'refusing to overwrite' in capsys.readouterr().err
    sec['inverse_filter']['filter.type'] = 'linear'
    params.write_text('\n'.join(format_parameter_file(n, p) for n, p in sec.items()))
    assert adaptive_cli.main(argv + ['--force']) == 2
    assert 'needs filter.type model' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        adaptive_cli.main(argv[:-1] + ['2.0'])
    assert '--window must lie in (0, --duration)' in capsys.readouterr().err
