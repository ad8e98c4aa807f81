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


@pytest.mark.parametrize('script, args', [('launch_closed_loop.sh', ['--no-record']),
                                          ('replay.sh', ['--bag', 'EXISTING'])])
def test_an_exported_domain_id_outside_what_dds_takes_exits_2(tmp_path, script, args):
    args = [str(tmp_path) if a == 'EXISTING' else a for a in args]
    proc = subprocess.run(['bash', str(SCRIPTS / script), *args],
                          env=dict(ENV, ROS_DOMAIN_ID='250'), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert "the exported ROS_DOMAIN_ID must be 0..232, got '250'" in proc.stderr


def _domain_chosen(env):
    """Return the ROS_DOMAIN_ID the launch scripts' helper exports under ``env``."""
    proc = subprocess.run(['bash', '-c', f'source {SCRIPTS / "_graph.sh"}; afm_private_dds; '
                           'echo "$ROS_DOMAIN_ID"'], env=env, capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 0, proc.stderr
    return int(proc.stdout)


def test_the_scripts_use_the_callers_domain_else_a_private_one_ros_calls_safe():
    bare = {k: v for k, v in ENV.items() if k not in ('ROS_DOMAIN_ID', 'AFM_DOMAIN_ID')}
    assert _domain_chosen(dict(bare, ROS_DOMAIN_ID='42')) == 42            # exported
    assert _domain_chosen(dict(bare, ROS_DOMAIN_ID='42', AFM_DOMAIN_ID='7')) == 7
    # Unset: a private id (from the script's PID) within 1..101, the range ROS documents
    # as safe on Linux, and never the default 0 that every other graph shares.
    chosen = {_domain_chosen(bare) for _ in range(12)}
    assert all(1 <= d <= 101 for d in chosen) and len(chosen) > 1


@pytest.mark.parametrize('script', ['launch_closed_loop.sh', 'launch_open_loop.sh',
                                    'replay.sh'])
def test_help_names_the_options(script):
    proc = subprocess.run(['bash', str(SCRIPTS / script), '--help'], capture_output=True,
                          text=True, timeout=30)
    assert proc.returncode == 0 and '--domain-id' in proc.stdout and 'usage:' in proc.stdout
    assert '--discovery localhost|subnet' in proc.stdout
