"""The virtual scan on the ROS graph: launch_scan.sh as a user runs it, against afm-scan."""

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from afm_controllers.scan.gwyddion import read_gwy
from afm_msgs_py.bag.reader import BagReader
from test_recording_graph import Script, stop_leftover_scripts  # noqa: F401 (autouse)

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parent.parent
AFM_SCAN = str(Path(sys.executable).with_name('afm-scan'))
#: 4 lines of 32 pixels over 10 um at 20 lines/s: 4,000 steps per axis.
SMALL = ['--lines', '4', '--pixels', '32', '--line-rate', '20', '--size', '10e-6',
         '--set', 'scan.lead_in=0.2']
#: A sphere of 50 nm on a 20 degree cone, drifting steadily and at random, a tilted sample.
TIP = ['--set', 'tip.radius=50e-9', '--set', 'tip.half_angle=0.35', '--set', 'drift.x=50e-9',
       '--set', 'drift.z=20e-9', '--set', 'drift.walk=5e-9', '--set', 'drift.walk_z=2e-9',
       '--set', 'tilt.x=2e-3', '--set', 'tilt.y=-1e-3']


def offline(tmp_path, *args):
    """Return the channels afm-scan writes for ``args`` offline."""
    out = tmp_path / 'offline'
    proc = subprocess.run([AFM_SCAN, '--output', str(out), *args], capture_output=True,
                          text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    return read_gwy(str(out / 'scan.gwy'))


# Open loop on the graph (the scanner commanding x and y): the z loop's test below.
def _assert_same_channels(graph, offline_channels, masks=False):
    """Assert the graph's channels are the offline engine's: titles, values (and masks)."""
    assert [c.title for c in graph] == [c.title for c in offline_channels]
    for ours, theirs in zip(graph, offline_channels):
        assert np.array_equal(ours.values, theirs.values), ours.title
        if masks:
            assert (ours.mask is None) == (theirs.mask is None), ours.title
            if ours.mask is not None:
                assert np.array_equal(ours.mask, theirs.mask), ours.title


@pytest.mark.parametrize('controller', ['pi'])
def test_the_graphs_image_equals_the_offline_engines_sample_for_sample(tmp_path, controller):
    bag, out = tmp_path / 'bag', tmp_path / 'out'
    run = Script('launch_scan.sh', '--bag', str(bag), '--output', str(out), '--controller',
                 controller, *SMALL)
    assert run.finish(timeout=400) == 0, run.output
    assert run.orphans() == [], run.output
    graph = read_gwy(str(out / 'scan.gwy'))
    _assert_same_channels(graph, offline(tmp_path, '--controller', controller, *SMALL))
    # The scanner's own last image, as rqt_image_view or Foxglove show it, is the same.
    with open(next(bag.glob('*.mcap')), 'rb') as fh:
        images = [m for _, _, m in make_reader(fh).iter_messages(
            topics=['/scan/image/trace'])]
    assert len(images) == 4                                           # one per line
    last = BagReader(bag)
    decoded = [last.decode(m) for m in last.messages(['/scan/image/trace'])][-1]
    assert (decoded.encoding, decoded.height, decoded.width) == ('32FC1', 4, 32)
    values = np.frombuffer(bytes(decoded.data), dtype='<f4').reshape(4, 32)
    assert np.array_equal(values, graph[0].values.astype(np.float32))
    assert (bag / 'logs' / 'scanner.log').is_file()


def _assert_names_and_a_quiet_end(reader, bag, axes, controlled):
    """Each node's diagnostics name it fully; every stage said its run ended; no ERROR."""
    from diagnostic_msgs.msg import DiagnosticArray    # noqa: F401 (decoded by the reader)
    names = set()
    for message in reader.messages(['/diagnostics']):
        for status in reader.decode(message).status:
            node = {kv.key: kv.value for kv in status.values}.get('node')
            assert status.name == f'{node}: counters', status.name
            names.add(node)
    expected = {f'/{a}/{n}' for a in axes for n in ('stage_sim', 'inverse_filter')}
    expected |= {f'/{a}/controller' for a in axes if controlled or a == 'z'}
    assert expected <= names, sorted(names)
    for axis in axes:
        ends = [reader.decode(m) for m in reader.messages([f'/{axis}/stage/run_end'])]
        assert [e.frame_id for e in ends] == ['complete'], axis
    # A normal end is no stall: no node logs an ERROR, nor rclpy a warning, at the end.
    for log in (bag / 'logs').glob('*.log'):
        text = log.read_text()
        assert '[ERROR]' not in text and 'RuntimeWarning' not in text, (log.name, text[-2000:])


# x and y in feedback with the z loop of contact mode: the composed graph's test below.
@pytest.mark.parametrize('controller', ['none'])
def test_tapping_mode_on_the_graph_equals_the_offline_engines_sample_for_sample(
        tmp_path, controller):
    bag, out = tmp_path / 'bag', tmp_path / 'out'
    # Two lines: each step is a round trip through twelve processes.
    small = [v if v != '4' else '2' for v in SMALL]
    # A tip's shape, drift and tilt too: the scanner feeds the tube, point by point, the
    # height its apex touches at that step.  A 20 nm lever: pinned and free both occur.
    args = ['--mode', 'tapping', '--controller', controller, *small, *TIP,
            '--set', 'tapping.free_amplitude=20e-9']
    run = Script('launch_scan.sh', '--bag', str(bag), '--output', str(out), *args)
    assert run.finish(timeout=400) == 0, run.output
    assert run.orphans() == [], run.output
    # The exported domain is the graph's (conftest's, private to this test run).
    assert f'scan on ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]} ' in run.output
    graph = read_gwy(str(out / 'scan.gwy'))
    _assert_same_channels(graph, offline(tmp_path, *args), masks=True)
    assert graph[6].title == 'Phase (trace)'
    reader = BagReader(bag)
    # The tube's loop ran on the graph: its controller answered every amplitude reading.
    readings = [reader.decode(m) for m in reader.messages(['/z/cantilever/amplitude'])]
    commands = reader.counts.get('/z/controller/command', 0)
    assert len(readings) >= 2000 and commands >= 2000
    assert any(r.point.y == 1.0 for r in readings)           # the lever rang free
    assert any(r.point.z == 1.0 for r in readings)           # the tip was pressed in
    last = [reader.decode(m) for m in reader.messages(['/scan/image/amplitude/trace'])][-1]
    values = np.frombuffer(bytes(last.data), dtype='<f4').reshape(2, 32)
    assert np.array_equal(values, graph[4].values.astype(np.float32))
    assert reader.counts.get('/scan/image/phase/retrace', 0) == 2
    _assert_names_and_a_quiet_end(reader, bag, axes='xyz', controlled=controller != 'none')
    # Imaged in the other mode or without the z loop, its heights would be wrong: refused.
    for other, said in ((['--z-loop'], 'recorded in tapping mode'),
                        ([], 'recorded with the z loop closed (tapping mode)')):
        again = subprocess.run([AFM_SCAN, '--bag', str(bag), '--output',
                                str(tmp_path / 'again'), '--controller', controller, *small,
                                *other], capture_output=True, text=True, timeout=120,
                               cwd=tmp_path)
        assert again.returncode == 2 and said in again.stderr, again.stderr


def test_the_composed_scan_graph_equals_the_offline_engine_z_loop_and_all(tmp_path):
    bag, out = tmp_path / 'bag', tmp_path / 'out'
    small = [v if v != '4' else '2' for v in SMALL]
    args = ['--z-loop', '--controller', 'pi', *small, *TIP]
    run = Script('launch_scan.sh', '--composed', '--bag', str(bag), '--output', str(out),
                 *args)
    assert run.finish(timeout=400) == 0, run.output
    assert run.orphans() == [], run.output
    graph = read_gwy(str(out / 'scan.gwy'))
    _assert_same_channels(graph, offline(tmp_path, *args))
    # One process ran every node, and recorded them from inside.
    logs = sorted(p.name for p in (bag / 'logs').glob('*.log'))
    assert logs == ['scan_graph.log'], logs
    reader = BagReader(bag)
    assert reader.counts.get('/z/cantilever/deflection', 0) >= 2000
    _assert_names_and_a_quiet_end(reader, bag, axes='xyz', controlled=True)


def test_the_scan_graph_started_by_hand_from_scan_yaml_has_one_clock_and_ends(procs):
    import rclpy
    params = ['--ros-args', '--params-file', str(REPO / 'config' / 'scan.yaml')]
    small = ['-p', 'scan.lines:=2', '-p', 'scan.pixels:=16', '-p', 'scan.line_rate:=20.0',
             '-p', 'scan.lead_in:=0.1']
    # As the file's header says: each axis's nodes in its namespace, and the scanner.
    peers = [procs.start(exe, *params, '-r', f'__ns:=/{axis}')
             for axis in 'xy' for exe in ('controller', 'inverse_filter')]
    scanner = procs.start('scanner', *params, *small)
    stages = [procs.start('stage_sim', *params, '-r', f'__ns:=/{axis}') for axis in 'xy']
    rclpy.init()
    try:
        probe = rclpy.create_node('scan_probe')
        deadline = time.monotonic() + 120
        while probe.count_publishers('/y/stage/measurement') < 1 or \
                probe.count_publishers('/clock') < 1:
            assert time.monotonic() < deadline, 'the stages were not discovered'
            rclpy.spin_once(probe, timeout_sec=0.1)
        clocks = probe.count_publishers('/clock')
        probe.destroy_node()
    finally:
        rclpy.shutdown()
    assert clocks == 1                                   # the x stage's alone
    # The scanner told each stage where its raster ends: they end there, status 0.
    for stage in stages:
        out, err = stage.communicate(timeout=300)
        assert stage.returncode == 0, err[-3000:]
        assert 'the scanner ends the run after step' in err and 'run complete' in err, err
    for proc in [scanner, *peers]:
        code, _, err = procs.interrupt(proc)
        assert code == 0, err[-3000:]
        # A normal end is no stall: no ERROR when the stages ended.
        assert '[ERROR]' not in err, err[-3000:]


def test_ctrl_c_keeps_the_lines_done_in_the_image_and_the_bag(tmp_path):
    import rclpy
    bag, out = tmp_path / 'bag', tmp_path / 'out'
    run = Script('launch_scan.sh', '--bag', str(bag), '--output', str(out), '--controller',
                 'pi', '--lines', '400', '--pixels', '16', '--line-rate', '50', '--size',
                 '10e-6', '--set', 'scan.lead_in=0.1')
    run.wait_for('scanning')
    rclpy.init()
    try:
        probe = rclpy.create_node('scan_probe')
        deadline = time.monotonic() + 60

        def clocks():
            return [i.node_namespace for i in probe.get_publishers_info_by_topic('/clock')]

        # Both stages known by name (an endpoint can be seen before its node's name).
        while probe.count_publishers('/y/stage/measurement') < 1 or not clocks() or \
                any(ns.startswith('_NODE') for ns in clocks()):
            assert time.monotonic() < deadline, 'the stages were not discovered'
            rclpy.spin_once(probe, timeout_sec=0.1)
        # One clock for both axes: the y stage does not publish /clock.
        assert clocks() == ['/x']
        probe.destroy_node()
    finally:
        rclpy.shutdown()
    deadline = time.monotonic() + 120
    while not (bag / 'metadata.yaml').exists() or BagReader(bag).counts.get(
            '/scan/image/trace', 0) < 3:
        assert time.monotonic() < deadline, 'the scan did not run'
        time.sleep(0.5)      # polling the bag on disk: the script offers no other signal
    run.proc.send_signal(2)
    assert run.finish(timeout=120) == 130, run.output
    assert 'Traceback' not in run.output and run.orphans() == [], run.output
    assert BagReader(bag).complete
    assert (out / 'scan.gwy').is_file(), run.output
    trace = read_gwy(str(out / 'scan.gwy'))[0].values
    assert 3 <= trace.shape[0] < 400 and np.all(np.isfinite(trace))


def test_ctrl_c_on_the_composed_scan_keeps_the_lines_done_in_the_image_and_the_bag(tmp_path):
    bag, out = tmp_path / 'bag', tmp_path / 'out'
    run = Script('launch_scan.sh', '--composed', '--bag', str(bag), '--output', str(out),
                 '--controller', 'pi', '--lines', '200', '--pixels', '16', '--line-rate', '50',
                 '--size', '10e-6', '--set', 'scan.lead_in=0.1')
    run.wait_for('scanning')
    log = Path(re.search(r'logs in (\S+)', run.output).group(1)) / 'scan_graph.log'
    deadline = time.monotonic() + 120
    while not re.search(r'scan: \d+/200 lines', log.read_text(errors='replace')):
        assert time.monotonic() < deadline, f'the scan did not run:\n{run.output}'
        time.sleep(0.2)      # polling the process's log: the script offers no other signal
    run.proc.send_signal(2)
    assert run.finish(timeout=300) == 130, run.output
    assert 'Traceback' not in run.output and run.orphans() == [], run.output
    assert BagReader(bag).complete
    # The one process formed the lines done from its bag, and said how many.
    done = int(re.search(r'afm-scan: (\d+) of 200 lines', run.output).group(1))
    trace = read_gwy(str(out / 'scan.gwy'))[0].values
    assert 1 <= done == trace.shape[0] < 200 and np.all(np.isfinite(trace)), run.output
    assert f'the recording holds {done} of the scan\'s 200 lines' in run.output


@pytest.mark.parametrize('args, match', [
    (['--lines', '0'], 'scan.lines = 0 is outside'),
    (['--filter', 'none'], 'exists offline only'),
    (['--duration', '3'], 'a scan lasts as long as its raster'),
    (['--size', '40e-6'], 'outside the sample'),
    (['--z-loop', '--set', 'cantilever.setpoint=0'], 'cantilever.setpoint = 0.0 is outside'),
    (['--z-loop', '--z-filter', 'none'], 'exists offline only'),
    (['--feedforward', 'ilc'], 'run in the offline engine (afm-scan) only'),
    (['--z-feedforward', 'line'], 'run in the offline engine (afm-scan) only'),
])
@pytest.mark.parametrize('composed', [[], ['--composed']], ids=['nodes', 'composed'])
def test_bad_scan_arguments_exit_2_before_anything_starts(tmp_path, args, match, composed):
    env = dict(os.environ, AFM_BIN=str(Path(sys.executable).parent))
    proc = subprocess.run(['bash', str(REPO / 'scripts' / 'launch_scan.sh'), *composed,
                           '--bag', str(tmp_path / 'b'), '--output', str(tmp_path / 'o'),
                           *args], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and match in proc.stderr, proc.stderr
    # One line says it, and nothing was made.
    assert len([line for line in proc.stderr.splitlines() if 'error' in line]) == 1, \
        proc.stderr
    assert not (tmp_path / 'b').exists() and not (tmp_path / 'o').exists()
