"""Progress on a terminal, none in a pipe; pictures of a run."""

import os
import pty
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from afm_controllers.plots import SEPARATE_ABOVE, error_panels_needed

ROOT = Path(__file__).resolve().parents[1]
AFM_SIM = str(Path(sys.executable).with_name('afm-sim'))


def _run(args, tmp_path, *, terminal):
    """Run afm-sim; stderr on a pseudo-terminal or a pipe; return (stdout, stderr)."""
    out = tmp_path / f'run_{terminal}_{len(list(tmp_path.iterdir()))}.csv'
    cmd = [AFM_SIM, '--params', str(ROOT / 'config' / 'closed_loop.yaml'), '--duration', '0.3',
           '--after', '0.1', '--output', str(out), *args]
    if not terminal:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout.replace(str(out), 'OUT'), proc.stderr
    master, slave = pty.openpty()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, text=True, cwd=tmp_path)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:                    # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    stdout = proc.stdout.read()
    proc.wait(timeout=120)
    os.close(master)
    assert proc.returncode == 0
    return stdout.replace(str(out), 'OUT'), b''.join(chunks).decode(errors='replace')


@pytest.mark.slow
def test_a_terminal_shows_progress_and_a_pipe_stays_clean(tmp_path):
    tty_out, tty_err = _run([], tmp_path, terminal=True)
    pipe_out, pipe_err = _run([], tmp_path, terminal=False)
    assert 'afm-sim' in tty_err and '3.00k/3.00k' in tty_err       # steps done / total
    assert 'afm-sim:' not in pipe_err and '%|' not in pipe_err       # no bar in a pipe
    assert tty_out == pipe_out and 'tracking error after 0.1 s' in pipe_out
    forced_out, forced_err = _run(['--progress'], tmp_path, terminal=False)
    assert '%|' in forced_err and forced_out == pipe_out
    _, quiet_err = _run(['--quiet'], tmp_path, terminal=True)
    assert '%|' not in quiet_err


def test_afm_sim_plots_the_run_and_refuses_to_overwrite_it(tmp_path):
    png = tmp_path / 'run.png'
    cmd = [AFM_SIM, '--params', str(ROOT / 'config' / 'closed_loop.yaml'), '--duration', '0.2',
           '--after', '0.1', '--plot', str(png)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 20_000
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert again.returncode == 2 and 'use --force' in again.stderr


def _run_with_error(peak):
    t = np.linspace(0.0, 1.0, 101)
    return SimpleNamespace(time=t, reference=np.zeros_like(t),
                           displacement=-peak * np.sin(2 * np.pi * t))


@pytest.mark.parametrize('peaks, separate', [
    ((0.03e-6, 0.03e-6 * SEPARATE_ABOVE * 0.9), False),
    ((0.03e-6, 28e-6), True),
    ((0.03e-6,), False),
])
def test_error_panels_separate_runs_that_differ_by_orders_of_magnitude(peaks, separate):
    assert error_panels_needed([_run_with_error(p) for p in peaks]) is separate
