"""Hostile and broken parameter files: every reader refuses them alike, at once, in one line.

The offline tools (``load_parameter_file``, so ``afm-sim``) and the nodes (before rcl
reads the file) screen it the same way (``afm_msgs_py/param_screen.py``): the same
verdict, exit 2, one line, no traceback, and no file expanded or parsed at length.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from afm_stage_sim.errors import ParameterFileError
from afm_stage_sim.io.parameter_file import load_parameter_file
from childpeak import run_measured

BIN = Path(sys.executable).parent
HEAD = 'stage_sim:\n  ros__parameters:\n'

#: (id, file bytes, what the one line says)
HOSTILE = [
    ('alias bomb', (HEAD + '    a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol"]\n'
                    + ''.join(f'    {chr(98 + i)}: &{chr(98 + i)} [' + ', '.join(
                        [f'*{chr(97 + i)}'] * 9) + ']\n' for i in range(9))).encode(),
     'line 3: a YAML anchor (&a); rcl refuses anchors and aliases'),
    ('harmless alias', (HEAD + '    mode: &m lockstep\n    other: *m\n').encode(),
     'line 3: a YAML anchor (&m); rcl refuses anchors and aliases'),
    ('200 levels', (HEAD + ''.join('  ' * (i + 2) + f'k{i}:\n' for i in range(200))
                    + '  ' * 202 + 'v: 1\n').encode(),
     'nested more than 64 levels deep'),
    ('10000 brackets', (HEAD + '    x: ' + '[' * 10000 + ']' * 10000 + '\n').encode(),
     'is not valid YAML at line 3'),
    ('binary junk', bytes(range(256)) * 8, 'is not UTF-8 text (byte 0x80 at offset 128)'),
    ('zero-filled', bytes(4096), 'is not valid YAML'),
    ('empty', b'', 'is empty; expected "node_name: ros__parameters: {name: value}"'),
    ('comments only', b'# a file\n', 'is empty; expected'),
    ('just over 1 MiB', (HEAD + '    junk: "' + 'x' * (1 << 20) + '"\n').encode(),
     'a parameter file of this suite is at most 1,048,576'),
    ('tab', (HEAD + '\tmode: lockstep\n').encode(),
     'is not valid YAML at line 3, column 1: found character that cannot start any token '
     '(indent with spaces, not tabs'),
    ('two documents', (HEAD + '    mode: lockstep\n---\n' + HEAD + '    mode: realtime\n'
                       ).encode(), 'line 4: a second YAML document (---); rcl reads'),
    ('mixed array', (HEAD + '    sensor.line_harmonics: [1.0, 2, true]\n').encode(),
     'line 3: the array sensor.line_harmonics mixes types double and integer'),
    ('nested namespaces mixed', (HEAD + '    sensor:\n      line_harmonics: [1.0, "a"]\n'
                                 ).encode(),
     'the array sensor.line_harmonics mixes types double and string'),
    ('a bare number', b'42\n', "line 1: the file holds 42, not node sections"),
    ('a section that is a number', b'stage_sim: 5\n',
     'stage_sim is 5, not a node section'),
    ('a list of sections', b'- stage_sim\n', 'the file holds a list, not node sections'),
    ('no ros__parameters', b'stage_sim:\n  other: {}\n',
     'has no "ros__parameters" section'),
    ('240k items under 1 MiB', (HEAD + '    x: [' + ','.join(['1'] * 240000) + ']\n').encode(),
     'the array x has more than 65,536 items'),
    ('40k names', (HEAD + ''.join(f'    k{i}: 1\n' for i in range(40000))).encode(),
     'line 4097: more than 4,096 names'),
    ('a megabyte key', (HEAD + '    ' + 'k' * 1000000 + ': 1\n').encode(),
     'line 3: ros__parameters is kkkkkkkkkk'),
]
IDS = [h[0] for h in HOSTILE]


def _write(tmp_path, content):
    path = tmp_path / 'hostile.yaml'
    path.write_bytes(content)
    return path


@pytest.mark.parametrize('name, content, message', HOSTILE, ids=IDS)
def test_the_offline_reader_refuses_it_naming_what_is_wrong(tmp_path, name, content, message):
    path = _write(tmp_path, content)
    with pytest.raises(ParameterFileError, match='parameter file .*hostile.yaml') as err:
        load_parameter_file(str(path))
    assert message in str(err.value)
    assert len(str(err.value)) < 600, 'an error line quotes at most ~200 characters of a value'


def test_a_long_value_is_quoted_cut_short(tmp_path):
    path = _write(tmp_path, (HEAD + '    mode: "' + 'x' * 300000 + '"\n').encode())
    with pytest.raises(ParameterFileError, match='mode must be one of') as err:
        from afm_stage_sim.plant.schema import stage_from_parameters
        stage_from_parameters(load_parameter_file(str(path))['/stage_sim'])
    assert len(str(err.value)) < 600 and '(300,002 characters)' in str(err.value)


@pytest.mark.parametrize('name, content, message', HOSTILE, ids=IDS)
def test_afm_sim_exits_2_with_that_one_line(tmp_path, name, content, message):
    path = _write(tmp_path, content)
    status, stderr, wall, peak_mb = _measured([str(BIN / 'afm-sim'), '--params', str(path),
                                               '--bag', str(tmp_path / 'out')], tmp_path)
    assert status == 2, stderr
    assert stderr.count('\n') == 1 and message in stderr, stderr
    assert wall < 5.0 and peak_mb < 500, (wall, peak_mb)
    assert not (tmp_path / 'out').exists()


def _measured(cmd, cwd):
    """Run ``cmd``; return (exit status, stderr, wall s, peak RSS in MB) of that process."""
    return run_measured(cmd, cwd)


@pytest.mark.ros
@pytest.mark.parametrize('name, content, message', HOSTILE, ids=IDS)
def test_a_node_exits_2_with_the_same_line_before_rcl_reads_it(
        tmp_path, name, content, message):
    path = _write(tmp_path, content)
    proc = subprocess.run([str(BIN / 'stage_sim'), '--ros-args', '--params-file', str(path)],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count('\n') == 1 and message in proc.stderr, proc.stderr
    assert proc.stderr.startswith('stage_sim: error: parameter file ')


def _special(tmp_path, kind):
    """Return a parameter-file path that is not a regular file."""
    path = tmp_path / f'{kind}.yaml'
    if kind == 'fifo':
        os.mkfifo(path)             # a reader that opened it would wait for a writer forever
    elif kind == 'directory':
        path.mkdir()
    else:
        path.symlink_to(f'/dev/{kind}')
    return path


SPECIAL = [('fifo', 'is a FIFO'), ('zero', 'is a device'), ('urandom', 'is a device'),
           ('directory', 'is a directory')]


@pytest.mark.parametrize('kind, message', SPECIAL)
def test_a_file_that_is_not_a_regular_file_is_refused_unread(tmp_path, kind, message):
    path = _special(tmp_path, kind)
    with pytest.raises(ParameterFileError, match=f'{kind}.yaml {message}; a parameter file is '
                       'a regular YAML file'):
        load_parameter_file(str(path))
    proc = subprocess.run([str(BIN / 'afm-sim'), '--params', str(path), '--bag',
                           str(tmp_path / 'out')], capture_output=True, text=True, timeout=30,
                          cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count('\n') == 1 and message in proc.stderr


@pytest.mark.ros
@pytest.mark.parametrize('kind, message', SPECIAL[:2])
def test_a_node_refuses_a_fifo_or_device_before_rcl_opens_it(tmp_path, kind, message):
    path = _special(tmp_path, kind)
    proc = subprocess.run([str(BIN / 'scanner'), '--ros-args', '--params-file', str(path)],
                          capture_output=True, text=True, timeout=30, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count('\n') == 1 and message in proc.stderr, proc.stderr
