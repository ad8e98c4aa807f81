"""Hostile and broken parameter files: every reader refuses them alike, at once, in one line.

The offline tools (``load_parameter_file``, so ``afm-sim``) and the nodes (before rcl
reads the file) screen it the same way (``afm_msgs_py/param_screen.py``): the same
verdict, exit 2, one line, no traceback, and no file expanded or parsed at length.
"""

import subprocess
import sys
from pathlib import Path

import pytest

from afm_stage_sim.errors import ParameterFileError
from afm_stage_sim.io.parameter_file import load_parameter_file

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


@pytest.mark.parametrize('name, content, message', HOSTILE, ids=IDS)
def test_afm_sim_exits_2_with_that_one_line(tmp_path, name, content, message):
    path = _write(tmp_path, content)
    proc = subprocess.run([str(BIN / 'afm-sim'), '--params', str(path), '--bag',
                           str(tmp_path / 'out')], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count('\n') == 1 and message in proc.stderr, proc.stderr
    assert not (tmp_path / 'out').exists()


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
