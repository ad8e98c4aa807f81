"""``afm-z-demo``: contact beside tapping, and the speed study's line rate at the limit."""

import subprocess
import sys
from pathlib import Path

import pytest

from afm_controllers.cli.z_demo import rate_at_limit

ROOT = Path(__file__).resolve().parents[1]
DEMO = str(Path(sys.executable).with_name('afm-z-demo'))


@pytest.mark.parametrize('rates, errors, want', [
    ([1.0, 2.0, 4.0], [1.0, -4.0, -16.0], 2.0 * 2.0 ** 0.5),     # |-4| -> |-16|: halfway
    ([1.0, 2.0], [12.0, 20.0], 1.0),                             # reached at the first
    ([1.0, 2.0, 4.0], [1.0, float('nan'), 30.0], 2.0),           # no step left: reached
    ([1.0, 2.0], [1.0, 9.9], None),                              # never
])
def test_the_rate_at_the_limit_is_where_the_error_first_reaches_it(rates, errors, want):
    got = rate_at_limit(rates, errors, 10.0)
    assert got == (pytest.approx(want) if want is not None else None)


def test_the_demo_writes_both_modes_and_the_study_and_refuses_to_overwrite(tmp_path):
    args = [DEMO, '--params', str(ROOT / 'config' / 'scan.yaml'), '--output', str(tmp_path),
            '--rates', '20', '--lines', '4', '--pixels', '32', '--q', '100',
            '--study-rates', '2', '40', '--study-lines', '3', '--quiet']
    proc = subprocess.run(args, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert '4 scans' in proc.stdout
    table = (tmp_path / 'z_demo.md').read_text()
    rows = [line.split(' | ')[0][2:] for line in table.splitlines() if ' | 20 | ' in line]
    assert rows == ['contact', 'tapping']
    # At 40 lines/s no loop follows 100 nm steps: the study says where the limit falls.
    study = [line for line in table.splitlines() if line.startswith('| 100 |')]
    assert len(study) == 1 and ' lines/s |' in study[0] and 'beyond' not in study[0], table
    assert (tmp_path / 'z_demo.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    again = subprocess.run(args, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert again.returncode == 2 and 'refusing to overwrite it (use --force)' in again.stderr
    bad = subprocess.run([*args[:-1], '--study-rates', '5', '2'], capture_output=True,
                         text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode == 2 and '--study-rates must ascend' in bad.stderr
