"""Table 4.1 (thesis Section 4.1): the shipped data set and the fits of its rows."""

from pathlib import Path

import numpy as np
import pytest

from afm_stage_sim.cli import table41 as table41_cli
from afm_stage_sim.identification import table41
from afm_stage_sim.io.samples import read_columns, write_columns

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / 'data' / 'pzt5h_seven_loops.csv'


@pytest.fixture(scope='module')
def data():
    return table41.seven_loop_data()


def test_the_shipped_data_set_is_what_the_documented_truth_makes(data):
    shipped = read_columns(str(SHIPPED), ('t', 'E', 'P', 'loop'))
    for name in ('E', 'P', 'loop'):
        # Not bit for bit: another numpy/libm build moved one sample by 3e-13 (measured).
        np.testing.assert_allclose(shipped[name], data[name], rtol=1e-12, atol=0)
    np.testing.assert_allclose(shipped['t'], data['t'], atol=1e-6)
    # Figure 4.1's shape: seven loops, the minor loops biased (their mean field is not 0).
    means = [np.mean(data['E'][data['loop'] == n]) for n in range(1, 8)]
    assert abs(means[0]) < 1e3 and abs(means[1]) < 1e3 and min(means[3:]) > 1e5


def test_no_product_of_densities_represents_the_truth_but_the_joint_density_does(data):
    rows = {r.label: r for r in table41.fit_table(
        data['E'], data['P'], data['loop'],
        labels=['lognormal/normal, N = 80', 'joint nu, N = 24'])}
    lognormal, joint = rows['lognormal/normal, N = 80'], rows['joint nu, N = 24']
    noise = table41.TRUTH['noise']
    assert lognormal.converged and joint.converged
    assert lognormal.residuals[3] > 4 * noise              # two populations: not one lognormal
    assert joint.residuals[3] < 0.5 * lognormal.residuals[3]
    for row in (lognormal, joint):                          # predicting unseen loops is harder
        assert row.residuals[1] > row.residuals[0]


@pytest.mark.slow
def test_the_thesis_ordering_holds_general_beats_lognormal_in_every_column(data):
    rows = {r.label: r for r in table41.fit_table(
        data['E'], data['P'], data['loop'],
        labels=['lognormal/normal, N = 80', 'general nu_1, nu_2, N = 80'])}
    general, lognormal = rows['general nu_1, nu_2, N = 80'], rows['lognormal/normal, N = 80']
    assert all(g < ln for g, ln in zip(general.residuals, lognormal.residuals))


@pytest.mark.slow
def test_tikhonov_rescues_the_joint_density_at_n48_predicting_unseen_loops(data):
    # Column (b): identified on the history up to the Rayleigh loop's end, predicting all
    # seven loops -- where ill-posedness shows.  The rows' own fits, without the (c)/(d)
    # identification on the whole record that fit_table adds (half the time).
    E, P, loop = data['E'], data['P'], data['loop']
    end = int(np.flatnonzero(loop == 2)[-1]) + 1
    seven = loop > 0

    def column_b(label):
        fit = table41.ROWS[label](E[:end], P[:end])
        return fit, table41._loop_residual(fit.model, E, P, seven)

    # The unregularized fit is ill-posed: where its eta search stops (inside the bounds
    # or at one) depends on the solver's version, so only its prediction is used.
    _, plain = column_b('joint nu, N = 48')
    fit, tikhonov = column_b('joint nu regularized, N = 48')
    assert fit.converged, fit.message
    noise = table41.TRUTH['noise']
    # Regularized, the unseen loops are predicted to within twice the data's noise, and
    # better than without regularization.
    assert tikhonov < 2.0 * noise
    assert tikhonov < plain


def test_afm_table41_writes_the_table_beside_the_thesis_and_refuses_to_overwrite(
        tmp_path, capsys):
    out = tmp_path / 'table'
    argv = ['fit', '--input', str(SHIPPED), '--output', str(out), '--rows', 'joint nu, N = 24']
    assert table41_cli.main(argv) == 0
    text = (out / 'table.md').read_text()
    assert '| joint nu, N = 24 |' in text and '(0.0028)' in text   # the thesis's (d)
    assert (out / 'joint_nu_n_24.png').stat().st_size > 10_000
    assert table41_cli.main(argv) == 2
    assert 'exists; refusing to overwrite' in capsys.readouterr().err


@pytest.mark.parametrize('args, match', [
    (['fit', '--rows', 'joint, N = 7'], 'unknown row joint, N = 7; the rows are: lognormal'),
    (['fit', '--no-loop'], r'missing column\(s\) loop'),
    (['data'], 'exists; refusing to overwrite'),
])
def test_afm_table41_refuses_bad_input_with_one_line(tmp_path, capsys, args, match):
    if args[0] == 'data':
        argv = ['data', '--output', str(SHIPPED)]
    elif '--no-loop' in args:
        csv = tmp_path / 'noloop.csv'
        write_columns(str(csv), {'t': np.arange(50.0), 'E': np.sin(np.arange(50.0)),
                                 'P': np.zeros(50)})
        argv = ['fit', '--input', str(csv), '--output', str(tmp_path / 'o')]
    else:
        argv = ['fit', '--input', str(SHIPPED), '--output', str(tmp_path / 'o')] + args[1:]
    assert table41_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith('afm-table41: error: ') and err.count('\n') == 1
    assert __import__('re').search(match, err)
