"""The afm-hem console script, run as a user runs it (a subprocess)."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afm_stage_sim.hysteresis.hem import RelayHysteresis
from afm_stage_sim.hysteresis.schema import model_from_parameters
from afm_stage_sim.io.parameter_file import load_parameter_file, select_node

ROOT = Path(__file__).resolve().parents[1]
PARAMS = str(ROOT / 'config' / 'pzt5h_lognormal.yaml')
AFM_HEM = str(Path(sys.executable).with_name('afm-hem'))


def run(*args, cwd=None):
    """Run afm-hem; return the completed process."""
    return subprocess.run([AFM_HEM, *args], capture_output=True, text=True, cwd=cwd, timeout=120)


def write_csv(path, header, rows):
    """Write a CSV file with a header row; return its path."""
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return str(path)


def read_csv(path):
    """Header and float rows."""
    with open(path, newline='') as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def test_forward_then_inverse_round_trip(tmp_path):
    t = np.arange(400) * 1e-3
    E = 2.5e6 * np.sin(2 * np.pi * 5 * t)
    src = write_csv(tmp_path / 'in.csv', ['t', 'E'], zip(t, E))
    out = tmp_path / 'out.csv'
    proc = run('forward', '--params', PARAMS, '--input', src, '--output', str(out))
    assert proc.returncode == 0, proc.stderr
    header, data = read_csv(out)
    assert header == ['t', 'E', 'P']
    model = model_from_parameters(select_node(load_parameter_file(PARAMS)))
    np.testing.assert_array_equal(data[:, 2], RelayHysteresis(model).run(E))

    targets = write_csv(tmp_path / 'p.csv', ['t', 'P'], zip(t, data[:, 2]))
    inv = tmp_path / 'inv.csv'
    proc = run('inverse', '--params', PARAMS, '--input', targets, '--output', str(inv))
    assert proc.returncode == 0, proc.stderr
    header, back = read_csv(inv)
    assert header == ['t', 'P', 'E', 'status']
    again = RelayHysteresis(model).run(back[:, 2])
    np.testing.assert_allclose(again, data[:, 2], rtol=0, atol=1e-9)


def test_forward_with_thermal_activation_uses_the_time_column(tmp_path):
    t = np.arange(200) * 1e-3
    src = write_csv(tmp_path / 'in.csv', ['t', 'E'], zip(t, 2e6 * np.sin(2 * np.pi * 20 * t)))
    out = tmp_path / 'out.csv'
    proc = run('forward', '--params', str(ROOT / 'config' / 'pzt5h_thermal.yaml'), '--input',
               src, '--output', str(out))
    assert proc.returncode == 0, proc.stderr
    assert np.all(np.isfinite(read_csv(out)[1]))


def test_loops_writes_a_png(tmp_path):
    out = tmp_path / 'loops.png'
    proc = run('loops', '--params', PARAMS, '--output', str(out))
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


BAD_PARAMS = {
    'unknown_density': ('stage_sim:\n  ros__parameters:\n    hysteresis:\n      density: x\n',
                        'choose one of lognormal_normal, general, joint'),
    'negative_density': ('stage_sim:\n  ros__parameters:\n    hysteresis:\n      density: joint\n'
                         '      N_i: 4\n      N_j: 4\n      nu: [' + ', '.join(['-1.0'] * 16)
                         + ']\n', 'is negative'),
    'n_not_multiple_of_4': ('stage_sim:\n  ros__parameters:\n    hysteresis:\n      N_i: 42\n',
                            'multiple of 4, got 42'),
    'malformed_yaml': ('stage_sim:\n  ros__parameters: {eta: [\n', 'is not valid YAML at line 3'),
}


@pytest.mark.parametrize('case', sorted(BAD_PARAMS))
def test_bad_parameter_files_exit_2_and_write_nothing(tmp_path, case):
    text, message = BAD_PARAMS[case]
    params = tmp_path / 'p.yaml'
    params.write_text(text)
    src = write_csv(tmp_path / 'in.csv', ['t', 'E'], [(0.0, 0.0), (1.0, 1e6)])
    out = tmp_path / 'out.csv'
    proc = run('forward', '--params', str(params), '--input', src, '--output', str(out))
    assert proc.returncode == 2
    assert message in proc.stderr
    assert 'Traceback' not in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize('rows, header, message', [
    ([(0.0, 0.0), (1.0, float('nan'))], ['t', 'E'], 'line 3, column E is nan'),
    ([(0.0, 0.0), (1.0, 'abc')], ['t', 'E'], "line 3, column E: 'abc' is not a number"),
    ([(0.0, 0.0)], ['t', 'X'], 'missing column(s) E'),
    ([], ['t', 'E'], 'no data rows'),
])
def test_bad_input_data_exit_2_and_write_nothing(tmp_path, rows, header, message):
    src = write_csv(tmp_path / 'in.csv', header, rows)
    out = tmp_path / 'out.csv'
    proc = run('forward', '--params', PARAMS, '--input', src, '--output', str(out))
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert not out.exists()
    assert os.listdir(tmp_path) == ['in.csv']       # no temporary file left behind


def test_missing_parameter_file_and_existing_output(tmp_path):
    src = write_csv(tmp_path / 'in.csv', ['t', 'E'], [(0.0, 0.0)])
    proc = run('forward', '--params', str(tmp_path / 'none.yaml'), '--input', src,
               '--output', str(tmp_path / 'o.csv'))
    assert proc.returncode == 2 and 'cannot read parameter file' in proc.stderr
    existing = tmp_path / 'o.csv'
    existing.write_text('keep me')
    proc = run('forward', '--params', PARAMS, '--input', src, '--output', str(existing))
    assert proc.returncode == 2 and 'refusing to overwrite' in proc.stderr
    assert existing.read_text() == 'keep me'


def test_unreachable_targets_refused_on_request(tmp_path):
    src = write_csv(tmp_path / 'p.csv', ['t', 'P'], [(0.0, 0.1), (1.0, 9.0)])
    out = tmp_path / 'o.csv'
    proc = run('inverse', '--params', PARAMS, '--input', src, '--output', str(out),
               '--field-limits', '-3e6', '3e6', '--out-of-range', 'raise')
    assert proc.returncode == 2
    assert 'polarization[1] = 9.0' in proc.stderr
    assert not out.exists()
    proc = run('inverse', '--params', PARAMS, '--input', src, '--output', str(out),
               '--field-limits', '-3e6', '3e6')
    assert proc.returncode == 0
    assert 'clamped_high=1' in proc.stdout
