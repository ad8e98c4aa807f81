"""``afm-scan-demo``: the figure and table of what each scheme leaves, as ``make`` runs it."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO = str(Path(sys.executable).with_name('afm-scan-demo'))


def test_the_demo_writes_a_row_per_scheme_and_refuses_to_overwrite(tmp_path):
    args = [DEMO, '--params', str(ROOT / 'config' / 'scan.yaml'), '--output', str(tmp_path),
            '--rates', '20', '--lines', '4', '--pixels', '32']
    proc = subprocess.run(args, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert '5 scans' in proc.stdout
    table = (tmp_path / 'scan_demo.md').read_text()
    rows = [line for line in table.splitlines() if line.startswith('| ') and ' 20 |' in line]
    assert [r.split(' | ')[0][2:] for r in rows] == [
        'open loop, calibrated linear drive', 'open loop, model inverse', 'PI, linear filter',
        'H-infinity, model inverse',
        'H-infinity, model inverse; tip, drift, tilt']
    # Every row says whether its features were measured.
    assert all(r.rstrip().endswith(('| yes |', '| no |')) for r in rows)
    assert (tmp_path / 'scan_demo.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    again = subprocess.run(args, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert again.returncode == 2 and 'refusing to overwrite it (use --force)' in again.stderr
    assert again.stderr.count('\n') == 1
