"""The command-line tools at their limits: absurd durations, unwritable outputs, closed pipes.

Each case once crashed with a traceback, allocated tens of GB or lost a result
after the run; each must now end with one line naming what was wrong (exit 2),
before any work, or finish its work quietly.
"""

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.loop.engine import MAX_LOOP_STEPS, loop_steps
from afm_controllers.errors import ControllerError
from afm_stage_sim.errors import OutputError
from afm_stage_sim.io.output import check_output_file
from afm_stage_sim.io.samples import write_columns

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
CONFIG = REPO / 'config' / 'closed_loop.yaml'


@pytest.mark.parametrize('duration, after, match', [
    (math.inf, 0.0, r'--duration = inf s: expected a finite number of seconds above 0'),
    (math.nan, 0.0, r'--duration = nan s: expected a finite number'),
    (-1.0, 0.0, r'--duration = -1.0 s: expected a finite number of seconds above 0'),
    (0.0, 0.0, r'--duration = 0.0 s'),
    (1e6, 0.0, r'is 1e\+10 steps of 0.0001 s; an offline run keeps every step in memory, at '
     r'most 5e\+07 steps \(5000 s at this period\)'),
    (1.0, 3.0, r'--after = 3.0 s must lie in \[0, --duration = 1.0 s\)'),
    (1.0, math.nan, r'--after = nan s must lie in'),
])
def test_a_run_length_outside_what_a_run_can_hold_is_refused_naming_it(duration, after, match):
    with pytest.raises(ControllerError, match=match):
        loop_steps(duration, after, 1e-4)


def test_the_longest_run_accepted_is_the_stated_limit():
    assert loop_steps(MAX_LOOP_STEPS * 1e-4, 0.0, 1e-4) == MAX_LOOP_STEPS


def test_afm_sim_refuses_a_huge_duration_in_one_line_without_allocating(tmp_path):
    proc = subprocess.run([str(BIN / 'afm-sim'), '--params', str(CONFIG), '--duration', '1e6',
                           '--after', '0', '--output', str(tmp_path / 'x.csv')],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count('\n') == 1, proc.stderr
    assert 'split it into shorter runs' in proc.stderr and not (tmp_path / 'x.csv').exists()


def test_an_output_in_a_missing_folder_is_refused_before_the_run(tmp_path):
    target = tmp_path / 'missing' / 'run.csv'
    proc = subprocess.run([str(BIN / 'afm-sim'), '--params', str(CONFIG), '--duration', '0.01',
                           '--after', '0', '--output', str(target)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count('\n') == 1, proc.stderr
    assert f'cannot write {target}: its folder {target.parent} does not exist' in proc.stderr
    assert 'hinf: gamma' not in proc.stdout          # refused before the design and the run


@pytest.mark.parametrize('case, match', [
    ('missing folder', 'does not exist'),
    ('file as folder', 'is not a folder'),
    ('read-only folder', 'is not writable by this user'),
    ('existing file', 'exists; refusing to overwrite it'),
])
def test_write_columns_refuses_an_output_it_cannot_or_must_not_write(tmp_path, monkeypatch,
                                                                     case, match):
    target = {'missing folder': tmp_path / 'no' / 'x.csv',
              'file as folder': tmp_path / 'f' / 'x.csv',
              'read-only folder': tmp_path / 'x.csv',
              'existing file': tmp_path / 'x.csv'}[case]
    if case == 'file as folder':
        (tmp_path / 'f').write_text('a file')
    if case == 'existing file':
        target.write_text('recorded')
    if case == 'read-only folder':     # as root every folder is writable: ask as a user would
        monkeypatch.setattr(os, 'access', lambda path, mode: False)
    with pytest.raises((OutputError, FileExistsError), match=match):
        write_columns(str(target), {'t': np.zeros(2)})
    assert case != 'existing file' or target.read_text() == 'recorded'
    assert sorted(p.name for p in tmp_path.iterdir()) in ([], ['f'], ['x.csv'])


def test_an_output_error_is_an_os_error_and_names_the_path():
    with pytest.raises(OSError, match='cannot write /no/such/x.png'):
        check_output_file('/no/such/x.png')


def _with_stdout_closed(args):
    """Run ``args`` with a stdout pipe whose reader is gone (``| true``)."""
    read, write = os.pipe()
    os.close(read)
    try:
        proc = subprocess.run(args, stdout=write, stderr=subprocess.PIPE, text=True,
                              timeout=300, env=dict(os.environ, PYTHONUNBUFFERED='1'))
    finally:
        os.close(write)
    return proc


def test_afm_compare_into_a_closed_pipe_still_writes_its_report(tmp_path):
    out = tmp_path / 'cmp'
    proc = _with_stdout_closed([str(BIN / 'afm-compare'), str(REPO / 'bags' / 'pi_model_crcs'),
                                str(REPO / 'bags' / 'h2_model_crcs'), '--output', str(out),
                                '--quiet'])
    assert proc.returncode == 0 and 'Traceback' not in proc.stderr, proc.stderr
    assert '| h2_model_crcs (h2 / model) |' in (out / 'report.md').read_text()


def test_afm_bag_info_into_a_closed_pipe_exits_0_quietly():
    proc = _with_stdout_closed([str(BIN / 'afm-bag'), 'info',
                                str(REPO / 'bags' / 'pi_model_crcs')])
    assert proc.returncode == 0 and proc.stderr == '', proc.stderr
