"""Launch scripts refuse bad arguments before starting anything."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parent.parent / 'scripts'
ENV = dict(os.environ, AFM_BIN=str(Path(sys.executable).parent))


def run(script, *args):
    """Run a script; return (status, stderr)."""
    proc = subprocess.run(['bash', str(SCRIPTS / script), *args], env=ENV, capture_output=True,
                          text=True, timeout=60)
    return proc.returncode, proc.stderr


@pytest.mark.parametrize('script, args, match', [
    ('launch_closed_loop.sh', [], '--bag DIR (or --no-record) is required'),
    ('launch_closed_loop.sh', ['--bag', 'EXISTING'], 'exists already'),
    ('launch_closed_loop.sh', ['--no-record', '--controller', 'lqr'], 'must be pi, p, onoff'),
    ('launch_closed_loop.sh', ['--no-record', '--filter', 'exact'], 'must be model, linear'),
    ('launch_closed_loop.sh', ['--no-record', '--duration', '-1'], 'positive number'),
    ('launch_closed_loop.sh', ['--no-record', '--duration', 'abc'], 'positive number'),
    ('launch_closed_loop.sh', ['--no-record', '--params', '/no/file.yaml'], 'not found'),
    ('launch_closed_loop.sh', ['--no-record', '--domain-id', '999'], 'must be 0..232'),
    ('launch_closed_loop.sh', ['--frobnicate'], "unknown argument '--frobnicate'"),
    ('launch_closed_loop.sh', ['--no-record', '--discovery', 'internet'],
     "--discovery must be localhost or subnet, got 'internet'"),
    ('launch_open_loop.sh', ['--no-record', '--discovery'], '--discovery must be localhost'),
    ('replay.sh', ['--bag', 'EXISTING', '--discovery', 'lan'], '--discovery must be localhost'),
    ('launch_open_loop.sh', ['--no-record', '--amplitude', 'big'], 'must be a number'),
    ('replay.sh', [], '--bag BAG is required'),
    ('replay.sh', ['--bag', '/no/such/bag'], 'does not exist'),
    ('replay.sh', ['--bag', 'EXISTING', '--into-stage', 'config/stage.yaml'],
     '--into-stage needs --record OUT'),
    ('replay.sh', ['--bag', 'EXISTING', '--rate', 'fast'], 'must be numbers'),
])
def test_bad_arguments_exit_2_with_the_reason(tmp_path, script, args, match):
    args = [str(tmp_path) if a == 'EXISTING' else a for a in args]
    status, err = run(script, *args)
    assert status == 2
    assert match in err


@pytest.mark.parametrize('script', ['launch_closed_loop.sh', 'launch_open_loop.sh',
                                    'replay.sh'])
def test_help_names_the_options(script):
    proc = subprocess.run(['bash', str(SCRIPTS / script), '--help'], capture_output=True,
                          text=True, timeout=30)
    assert proc.returncode == 0 and '--domain-id' in proc.stdout and 'usage:' in proc.stdout
    assert '--discovery localhost|subnet' in proc.stdout
