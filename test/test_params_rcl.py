"""The offline reader types parameter files exactly as rcl does for a real node."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
from rosenv import ros_env

ROOT = Path(__file__).resolve().parents[1]

# Run in a child process: rclpy.init parses --params-file with rcl_yaml_param_parser.
PROBE = r'''
import json, sys, rclpy
from rclpy.node import Node
rclpy.init(args=['--ros-args', '--params-file', sys.argv[1]])
node = Node('stage_sim', automatically_declare_parameters_from_overrides=True)
names = node.list_parameters([], 0).names
out = {}
for p in node.get_parameters(names):
    v = p.value
    out[p.name] = [type(v).__name__ if not isinstance(v, (list, tuple)) else 'list',
                   list(v) if not isinstance(v, (str, bool, int, float)) else v]
print(json.dumps(out))
node.destroy_node()
rclpy.shutdown()
'''

TRICKY = '''stage_sim:
  ros__parameters:
    a_float: 1.03e7
    b_float: 1.03e+7
    c_small: 1e-5
    d_octal: 010
    e_hex: 0x1F
    f_bool: yes
    g_quoted: '1.0'
    h_list: [1.0, 2.5e3, -4e-2]
    i_str: abc
    m_under: 1e-400
    n_over: 1e400
    o_zero: 0.0e-400
    j_ints: [1, 2, 3]
    ns:
      k_inf: .inf
      l_bools: [true, Off]
'''


def rcl_view(path):
    """Parameters (name -> value) as a real rclpy node received them."""
    proc = subprocess.run([sys.executable, '-c', PROBE, str(path)], capture_output=True,
                          text=True, env=ros_env(), timeout=60)
    assert proc.returncode == 0, proc.stderr
    raw = json.loads(proc.stdout.strip().splitlines()[-1])
    for builtin in ('use_sim_time', 'start_type_description_service'):
        raw.pop(builtin, None)
    return {k: v[1] for k, v in raw.items()}, {k: v[0] for k, v in raw.items()}


@pytest.mark.ros
@pytest.mark.parametrize('name', ['tricky', 'pzt5h_lognormal.yaml', 'pzt5h_thermal.yaml'])
def test_offline_reader_agrees_with_rcl(tmp_path, name):
    if name == 'tricky':
        path = tmp_path / 'tricky.yaml'
        path.write_text(TRICKY)
    else:
        path = ROOT / 'config' / name
    values, types = rcl_view(path)
    ours = select_node(load_parameter_file(str(path)), 'stage_sim')
    assert set(ours) == set(values)
    for key, value in ours.items():
        assert value == values[key], key
        expected = 'list' if isinstance(value, list) else type(value).__name__
        assert types[key] == expected, key
