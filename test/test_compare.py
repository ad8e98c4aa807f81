"""afm-compare and the run metrics: the figures an engineer compares runs by."""

import numpy as np
import pytest

from afm_controllers.cli import compare, sim
from afm_controllers.errors import ControllerError
from afm_controllers.loop.metrics import run_metrics
from afm_msgs_py.bag.runs import read_run
from afm_stage_sim.io.samples import read_columns

PARAMS = 'config/closed_loop.yaml'


@pytest.fixture(scope='module')
def pi_bags(tmp_path_factory):
    """Two offline runs (PI with the model and the linear filter), as bag and CSV."""
    root = tmp_path_factory.mktemp('runs')
    out = {}
    for filt in ('model', 'linear'):
        bag, csv = root / f'pi_{filt}', root / f'pi_{filt}.csv'
        assert sim.main(['--params', PARAMS, '--controller', 'pi', '--filter', filt,
                         '--duration', '0.6', '--after', '0.3', '--bag', str(bag),
                         '--output', str(csv)]) == 0
        out[filt] = (bag, csv)
    return out


def test_the_bag_of_the_offline_engine_holds_the_same_samples_as_its_csv(pi_bags):
    bag, csv = pi_bags['model']
    run, cols = read_run(bag), read_columns(str(csv), ('t', 'r', 'y', 'u_true', 'field'))
    np.testing.assert_array_equal(run.reference, cols['r'])
    np.testing.assert_array_equal(run.displacement, cols['u_true'])
    np.testing.assert_array_equal(run.measurement, cols['y'])
    np.testing.assert_array_equal(run.field, cols['field'])
    assert run.counters['stage_sim']['engine'] == 'offline'
    assert {'/stage_sim', '/controller', '/inverse_filter', '/reference'} <= set(run.parameters)
    assert compare.label_of(run) == 'pi_model (pi / model)'


def test_compare_prints_the_tracking_errors_of_each_run(pi_bags, capsys):
    bags = [str(pi_bags[f][0]) for f in ('model', 'linear')]
    assert compare.main(bags + ['--after', '0.3']) == 0
    out = capsys.readouterr().out
    cols = read_columns(str(pi_bags['model'][1]), ('t', 'r', 'u_true'))
    sel = cols['t'] >= 0.3
    err = cols['r'][sel] - cols['u_true'][sel]
    row = next(line for line in out.splitlines() if line.startswith('pi_model'))
    fields = row.split()
    assert f'{np.sqrt(np.mean(err ** 2)) * 1e6:.3f}' in fields
    assert f'{np.max(np.abs(err)) * 1e6:.3f}' in fields
    assert any(line.startswith('pi_linear (pi / linear)') for line in out.splitlines())


def test_compare_writes_plots_and_a_report_and_never_overwrites_it(pi_bags, tmp_path, capsys):
    bags = [str(pi_bags[f][0]) for f in ('model', 'linear')]
    out = tmp_path / 'cmp'
    assert compare.main(bags + ['--after', '0.3', '--output', str(out)]) == 0
    for name in ('tracking.png', 'error.png', 'field.png'):
        assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    report = (out / 'report.md').read_text()
    assert '| pi_model (pi / model) |' in report and '![tracking.png](tracking.png)' in report
    assert compare.main(bags + ['--output', str(out)]) == 2
    assert 'holds report.md, tracking.png, error.png, field.png already' in \
        capsys.readouterr().err
    (out / 'report.md').unlink()            # the plots alone are not replaced unasked either
    before = (out / 'error.png').read_bytes()
    assert compare.main(bags + ['--output', str(out), '--after', '0.1']) == 2
    assert 'holds tracking.png, error.png, field.png already' in capsys.readouterr().err
    assert (out / 'error.png').read_bytes() == before and not (out / 'report.md').exists()
    assert compare.main(bags + ['--output', str(out), '--force', '--after', '0.3']) == 0


@pytest.mark.parametrize('args, match', [
    (['nowhere'], 'does not exist'),
    (['BAG', '--after', '5'], 'window after = 5.0 s'),
])
def test_compare_refuses_unusable_input_with_one_line(pi_bags, capsys, args, match):
    args = [str(pi_bags['model'][0]) if a == 'BAG' else a for a in args]
    assert compare.main(args) == 2
    err = capsys.readouterr().err
    assert match in err and err.count('\n') == 1


def test_labels_must_match_the_bags(pi_bags):
    with pytest.raises(SystemExit) as exc:
        compare.main([str(pi_bags['model'][0]), '--labels', 'a', 'b'])
    assert exc.value.code == 2


def test_saturation_and_clamps_count_the_steps_outside_the_amplifier_limits():
    t = np.arange(10) * 1e-4
    field = np.zeros(10)
    field[3:6] = 4e6
    m = run_metrics(t, np.zeros(10), np.zeros(10), np.zeros(10), field, np.zeros(10),
                    limits=(-3e6, 3e6))
    assert m.clamps == 3 and m.saturation_time == pytest.approx(3e-4)
    m = run_metrics(t, np.zeros(10), np.zeros(10), np.zeros(10), field, np.zeros(10),
                    counters={'stage_sim': {'clamped': '7', 'late_commands': '2',
                                            'rejected_stale': '1', 'watchdog_trips': '1'}})
    assert (m.clamps, m.late_commands, m.rejected_commands, m.watchdog_trips) == (7, 2, 1, 1)


@pytest.mark.parametrize('kwargs, match', [
    (dict(reference=np.zeros(3)), 'reference must be a 1-D array of 10 samples'),
    (dict(after=1.0), 'window after = 1.0 s'),
])
def test_run_metrics_names_what_is_wrong(kwargs, match):
    arrays = dict(time=np.arange(10) * 1e-4, reference=np.zeros(10), displacement=np.zeros(10),
                  measurement=np.zeros(10), field=np.zeros(10), command=np.zeros(10))
    after = kwargs.pop('after', 0.0)
    arrays.update(kwargs)
    with pytest.raises(ControllerError, match=match):
        run_metrics(**arrays, after=after)


def test_afm_sim_refuses_a_window_outside_the_run(tmp_path, capsys):
    assert sim.main(['--params', PARAMS, '--controller', 'pi', '--duration', '0.1',
                     '--after', '0.2', '--bag', str(tmp_path / 'b')]) == 2
    assert '--after = 0.2 s must lie in [0, --duration = 0.1 s)' in capsys.readouterr().err
    assert not (tmp_path / 'b').exists()


def test_compare_reads_roles_from_other_topics_and_refuses_bad_roles(pi_bags, capsys):
    bag = str(pi_bags['model'][0])
    assert compare.main([bag, '--after', '0.3', '--topic', 'truth=/stage/truth']) == 0
    assert compare.main([bag, '--after', '0.3', '--topic', 'reference=/nope']) == 2
    assert 'has no messages on /nope' in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        compare.main([bag, '--topic', 'pose=/x'])
    assert exc.value.code == 2


def test_a_sweep_row_and_afm_compare_count_the_same_saturated_steps(tmp_path):
    # One definition of saturation: a step where the stage clamped the field or the
    # controller's output sat at its limit.  A PI whose output limit is below what the
    # reference needs saturates; the sweep's figures of the run (in memory) and
    # afm-compare's (from its bag) must say the same time.
    from afm_controllers.loop.engine import build_loop, load_closed_loop, loop_steps, simulate
    from afm_controllers.loop.metrics import loop_figures
    from afm_msgs_py.parameters import format_parameter_file
    sections = load_closed_loop(PARAMS)
    sections['controller']['controller.u_max'] = 0.005     # C/m^2: the ramp needs 0.013
    params = tmp_path / 'saturating.yaml'
    params.write_text('\n'.join(format_parameter_file(f'/{name}', values)
                                for name, values in sections.items() if values))
    bag = tmp_path / 'run'
    # afm-sim refuses a reference beyond the travel; the run is written as it writes one.
    assert sim.main(['--params', str(params), '--controller', 'pi', '--duration', '0.6',
                     '--after', '0.3', '--bag', str(tmp_path / 'refused')]) == 2
    parts = build_loop(load_closed_loop(str(params)), controller='pi')
    run = simulate(parts, loop_steps(0.6, 0.3, parts.stage.period))
    sim._write_bag(str(bag), run, load_closed_loop(str(params)), parts.controller_params,
                   parts.filter_params, 1)
    swept = loop_figures(run, parts.controller, parts.stage.period, 0.3)['saturated_s']
    recorded = read_run(bag)
    compared = run_metrics(recorded.time, recorded.reference, recorded.displacement,
                           recorded.measurement, recorded.field, recorded.command,
                           limits=compare._limits(recorded),
                           controller_limits=compare._controller_limits(recorded))
    assert swept > 0.03                                     # s of the 0.6 s run
    assert compared.saturation_time == pytest.approx(swept, abs=1e-9)
