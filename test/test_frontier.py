"""``afm-scan-frontier``: every scheme against line rate, its refusals said, not plotted."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from afm_controllers.cli.frontier import SCHEMES, main

ROOT = Path(__file__).resolve().parents[1]
FRONTIER = str(Path(sys.executable).with_name('afm-scan-frontier'))


def _rows(table):
    """Return {scheme: cells} of the table's rows."""
    out = {}
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip('|').split('|')]
        if len(cells) > 2 and cells[1] == '20':
            out[cells[0]] = cells[2:]
    return out


def test_the_frontier_tables_every_scheme_and_says_why_a_learning_law_is_refused(tmp_path):
    # A user's file whose learning gain the design model takes (rho = 0.9) but the stage
    # does not, and that the gain-only law's verdict refuses: the table says both.
    config = tmp_path / 'config'
    shutil.copytree(ROOT / 'config', config)
    params = yaml.safe_load((config / 'scan.yaml').read_text())
    params['scanner']['ros__parameters']['feedforward'] = {'alpha': 1.9}
    mine = config / 'mine.yaml'
    mine.write_text(yaml.safe_dump(params))
    args = [FRONTIER, '--params', str(mine), '--output', str(tmp_path / 'out'), '--rates', '20',
            '--lines', '10', '--pixels', '64', '--settle', '3', '--quiet']
    proc = subprocess.run(args, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert f'{len(SCHEMES)} scans (1 refused)' in proc.stdout
    table = (tmp_path / 'out' / 'frontier.md').read_text()
    rows = _rows(table)
    assert list(rows) == [label for label, *_ in SCHEMES]
    refused = 'H-infinity, model inverse, ILC (gain)'
    assert set(rows[refused][:6]) == {'refused'}
    assert (f'- {refused} at 20 lines/s: refused: feedforward refused: the gain learning law '
            'with alpha 1.9') in table
    # The model-based law diverged on the stage: withdrawn, and its true x error after the
    # settling lines is really above the scheme's without it.
    learned = 'H-infinity, model inverse, ILC (model)'
    assert rows[learned][6].startswith('x withdrawn after line ')
    nm = {k: float(v[3].split()[0]) for k, v in rows.items() if v[3] != 'refused'}
    assert nm[learned] > nm['H-infinity, model inverse']
    assert rows['PI, linear filter'][6] == '-'
    # Only the z row has z figures; the others say '-' and no reason is invented for them.
    assert rows['the last with the z loop (contact)'][4] != '-'
    assert rows['PI, linear filter'][4] == '-' and 'no z loop' not in table
    for name in ('frontier.png', 'frontier_images.png'):
        assert (tmp_path / 'out' / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


@pytest.mark.parametrize('extra, match', [
    (['--image-rate', '5'], r'--image-rate 5 must be one of --rates 20'),
    (['--lines', '3'], r'--lines \(3\) must exceed --settle \(8\)'),
    (['--rates', '20', '-1', '--image-rate', '20'], r'--rates must be positive numbers'),
    (['--pixels', '1'], r'--pixels must be at least 2'),
])
def test_bad_frontier_arguments_exit_2_with_one_line(tmp_path, capsys, extra, match):
    argv = ['--params', str(ROOT / 'config' / 'scan.yaml'), '--output', str(tmp_path),
            '--rates', '20', '--quiet', *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and re.search(match, err), err


def test_the_frontier_refuses_to_overwrite_what_it_wrote(tmp_path, capsys):
    (tmp_path / 'frontier.md').write_text('kept')
    assert main(['--output', str(tmp_path), '--rates', '20', '--quiet']) == 2
    assert 'refusing to overwrite it (use --force)' in capsys.readouterr().err
    assert (tmp_path / 'frontier.md').read_text() == 'kept'
