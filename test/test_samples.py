"""Sample files: CSV and Parquet, exact round trips, the same reader in every tool."""

import numpy as np
import pytest

from afm_stage_sim.errors import InputDataError
from afm_stage_sim.io.samples import read_columns, write_columns


@pytest.mark.parametrize('ext', ['csv', 'parquet'])
def test_doubles_come_back_bit_for_bit(tmp_path, ext):
    rng = np.random.default_rng(3)
    values = {'t': np.arange(5000) * 1e-4,
              'E': rng.normal(0.0, 1e6, 5000) * rng.choice([1e-300, 1e-9, 1.0, 1e200], 5000),
              'P': rng.uniform(-0.4, 0.4, 5000)}
    path = str(tmp_path / f'x.{ext}')
    write_columns(path, values)
    back = read_columns(path, ('t', 'E', 'P'))
    for name, column in values.items():
        assert np.array_equal(back[name], column), name


def test_an_integer_column_is_written_as_integers(tmp_path):
    path = tmp_path / 'status.csv'
    write_columns(str(path), {'t': np.array([0.0, 0.5]), 'status': np.array([0, 2])},
                  formats={'status': 'd'})
    assert path.read_text().splitlines() == ['t,status', '0,0', '0.5,2']


@pytest.mark.parametrize('ext', ['csv', 'parquet'])
def test_refuses_to_overwrite_and_leaves_nothing_half_written(tmp_path, ext):
    path = tmp_path / f'x.{ext}'
    write_columns(str(path), {'a': np.zeros(3)})
    with pytest.raises(FileExistsError, match='use --force'):
        write_columns(str(path), {'a': np.ones(3)})
    assert np.array_equal(read_columns(str(path), ('a',))['a'], np.zeros(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


@pytest.mark.parametrize('text, message', [
    ('t,E\n0,1\n0.1,abc\n', "line 3, column E: 'abc' is not a number"),
    ('t,E\n0,1\n0.1\n', "line 3, column E: '<missing>' is not a number"),
    ('t,E\n0,1\n0.1,nan\n', 'line 3, column E is nan; expected a finite number'),
    ('t,X\n0,1\n', r'missing column\(s\) E; the header has t,X, expected t,E'),
    ('t,E\n', 'no data rows after the header'),
    ('', 'is empty; expected a header row with columns t,E'),
    ('t,E,E\n0,1,2\n', r'column\(s\) E appear more than once in the header \(t,E,E\); name '
     'each column once'),
])
def test_bad_csv_names_what_is_wrong(tmp_path, text, message):
    path = tmp_path / 'bad.csv'
    path.write_text(text)
    with pytest.raises(InputDataError, match=message):
        read_columns(str(path), ('t', 'E'))


def test_a_damaged_parquet_file_is_refused(tmp_path):
    path = tmp_path / 'bad.parquet'
    path.write_bytes(b'PAR1 not really')
    with pytest.raises(InputDataError, match='is not a Parquet file'):
        read_columns(str(path), ('t', 'E'))


def test_afm_hem_reads_and_writes_parquet_as_it_does_csv(tmp_path):
    from afm_stage_sim.cli import hem
    E = 2.5e6 * np.sin(np.linspace(0.0, 4 * np.pi, 801))
    t = np.arange(E.size) * 1e-3
    params = tmp_path / 'model.yaml'
    params.write_text('stage_sim:\n  ros__parameters:\n    hysteresis:\n      N_i: 24\n'
                      '      N_j: 24\n')
    for ext in ('csv', 'parquet'):
        write_columns(str(tmp_path / f'in.{ext}'), {'t': t, 'E': E})
        assert hem.main(['forward', '--params', str(params), '--input',
                         str(tmp_path / f'in.{ext}'), '--output',
                         str(tmp_path / f'out.{ext}')]) == 0
    csv_out = read_columns(str(tmp_path / 'out.csv'), ('t', 'E', 'P'))
    parquet_out = read_columns(str(tmp_path / 'out.parquet'), ('t', 'E', 'P'))
    assert np.array_equal(csv_out['P'], parquet_out['P'])
