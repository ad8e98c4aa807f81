"""The public API is typed (py.typed) and mypy-clean."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.linter
def test_mypy_is_clean():
    proc = subprocess.run([sys.executable, '-m', 'mypy', 'afm_stage_sim', 'afm_msgs_py',
                           'afm_controllers'], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
