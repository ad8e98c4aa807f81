"""Runs as experiments: launch scripts, the recorder, replay -- real processes on DDS."""

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from afm_msgs_py.bag import BagReader, BagWriter
from afm_msgs_py.bag.reader import stamp_of
from afm_msgs_py.bag.runs import read_run
from afm_msgs_py.bag.schemas import typestore
from afm_stage_sim.io.parameter_file import load_parameter_file, parse_parameters, select_node

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parent.parent
SCRIPTS = REPO / 'scripts'
# The run's ROS_DOMAIN_ID (conftest) is exported: the scripts use it, as a user's would.
ENV = dict(os.environ, AFM_BIN=str(Path(sys.executable).parent))


def _stats():
    """Yield ``(pid, fields after the command name)`` of every process in /proc."""
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            try:
                with open(f'/proc/{entry}/stat') as f:
                    yield int(entry), f.read().rsplit(')', 1)[1].split()
            except OSError:
                continue


def children_of(pid):
    """Return the process ids whose parent is ``pid``."""
    return [p for p, fields in _stats() if int(fields[1]) == pid]


def session_members(sid):
    """Return the live processes of session ``sid`` (a script started in its own session)."""
    return [p for p, fields in _stats() if int(fields[3]) == sid and fields[0] != 'Z']


def alive(pid):
    """Whether ``pid`` runs (and is no zombie)."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


class Script:
    """A launch script run as a user would, with its node PIDs collected.

    It starts in a session of its own with SIGINT at its default, as from a
    terminal: a test runner started in the background (as CI may be) has SIGINT
    ignored, and bash cannot trap a signal ignored at its start.  Whatever a
    failed test leaves running is killed by :func:`stop_leftover_scripts`.
    """

    running: list = []

    def __init__(self, name, *args):
        """Start ``scripts/name args``."""
        self.proc = subprocess.Popen(['bash', str(SCRIPTS / name), *args], env=ENV,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True, preexec_fn=_default_sigint)
        Script.running.append(self)
        self.lines = queue.Queue()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()
        self.output = ''
        self.nodes = set()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def _take(self, timeout):
        try:
            line = self.lines.get(timeout=timeout)
        except queue.Empty:
            return True
        if line is None:
            return False
        self.output += line
        return True

    def wait_for(self, text, timeout=240):
        """Read output until ``text``; collect the script's children meanwhile."""
        deadline = time.monotonic() + timeout
        while text not in self.output:
            left = deadline - time.monotonic()
            assert left > 0, f'no {text!r} within {timeout} s:\n{self.output}'
            assert self._take(min(left, 1.0)), self.output
        self.nodes |= {p for p in children_of(self.proc.pid)}

    def finish(self, timeout=300):
        """Wait for the end; return the exit status."""
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            while self._take(0.1):
                pass
            raise AssertionError(f'still running after {timeout} s:\n{self.output}') from None
        while self._take(10.0):
            pass
        return self.proc.returncode

    def orphans(self):
        """Node processes of this script still running after it ended."""
        return [p for p in self.nodes if alive(p)]

    def kill(self):
        """Kill the script and every node of its session (a failed test's leftovers)."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(autouse=True)
def stop_leftover_scripts():
    """Kill what a test's scripts left running, so it cannot disturb the next test."""
    yield
    while Script.running:
        script = Script.running.pop()
        if script.proc.poll() is None or any(alive(p) for p in script.nodes):
            script.kill()


@pytest.fixture(scope='module')
def open_loop_bag(tmp_path_factory):
    """Record a 0.3 s triangle run with the open-loop launch script."""
    bag = tmp_path_factory.mktemp('ol') / 'triangle'
    run = Script('launch_open_loop.sh', '--bag', str(bag), '--duration', '0.3',
                 '--amplitude', '2.5e6', '--frequency', '2.79',
                 '--params', str(REPO / 'config' / 'stage.yaml'))
    run.wait_for('running')
    assert run.finish() == 0, run.output
    assert run.orphans() == [], run.output
    return bag


def test_open_loop_script_records_every_step_read_back_by_two_independent_readers(
        open_loop_bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader
    ours = BagReader(open_loop_bag)
    assert ours.complete
    with Reader(open_loop_bag) as rb:
        theirs = [(c.topic, t, bytes(d)) for c, t, d in rb.messages()]
    with open(ours.file, 'rb') as f:
        decoded = [(c.topic, m.log_time, m.data, obj) for _, c, m, obj in
                   make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    mine = [(m.topic, m.log_time, m.data) for m in ours.messages()]
    assert sorted(mine) == sorted(theirs) == sorted(d[:3] for d in decoded)
    stamps = sorted({obj.header.stamp.sec * 10**9 + obj.header.stamp.nanosec
                     for topic, _, _, obj in decoded if topic == '/stage/truth'})
    assert stamps == [k * 100_000 for k in range(3001)], 'a step was not recorded'


def test_the_recorded_open_loop_run_equals_the_offline_engine(open_loop_bag):
    from afm_stage_sim.plant.stage import run_open_loop
    from afm_stage_sim.plant.schema import stage_from_parameters
    from afm_stage_sim.plant.waveforms import FieldWaveform
    reader = BagReader(open_loop_bag)
    truth = {}
    for msg in reader.messages(['/stage/truth']):
        d = reader.decode(msg)
        truth.setdefault(stamp_of(msg.data), dict(zip(d.name, d.position))['displacement'])
    params = select_node(load_parameter_file(str(REPO / 'config' / 'stage.yaml')), 'stage_sim')
    wave = FieldWaveform('triangle', amplitude=2.5e6, frequency=2.79)
    offline = run_open_loop(stage_from_parameters(params),
                            [wave(k * 1e-4) for k in range(3000)])
    recorded = np.array([truth[k * 100_000] for k in range(3001)])
    np.testing.assert_allclose(recorded, offline.displacement, rtol=0, atol=1e-18)


def test_the_bag_holds_each_nodes_parameters_and_reproduces_the_run(open_loop_bag):
    params = BagReader(open_loop_bag).parameters()
    assert {'/stage_sim', '/field_source'} <= set(params)
    stage = parse_parameters(params['/stage_sim'])['/stage_sim']
    assert stage['control_period'] == 1e-4 and stage['run.duration'] == 0.3
    assert parse_parameters(params['/field_source'])['/field_source'][
        'waveform.frequency'] == 2.79


def test_replay_feeds_the_recorded_commands_into_a_new_stage(open_loop_bag, tmp_path):
    out = tmp_path / 'again'
    run = Script('replay.sh', '--bag', str(open_loop_bag), '--into-stage',
                 str(REPO / 'config' / 'stage.yaml'), '--record', str(out))
    run.wait_for('feeding')
    assert run.finish() == 0, run.output
    assert run.orphans() == []
    first, again = (BagReader(b) for b in (open_loop_bag, out))

    def displacement(reader):
        values = {}
        for msg in reader.messages(['/stage/truth']):
            d = reader.decode(msg)
            values.setdefault(stamp_of(msg.data), d.position[0])
        return values
    a, b = displacement(first), displacement(again)
    assert len(b) >= 3001
    assert all(a[k] == b[k] for k in a), 'the same commands into the same stage differ'


def test_closed_loop_script_recording_equals_the_offline_engine(tmp_path):
    from afm_controllers.loop.engine import load_closed_loop
    from afm_controllers.loop.loop import run_closed_loop
    from afm_controllers.schema import make_controller, make_filter, make_reference
    from afm_stage_sim.plant.schema import stage_from_parameters
    bag = tmp_path / 'pi'
    run = Script('launch_closed_loop.sh', '--bag', str(bag), '--controller', 'pi',
                 '--duration', '0.1')
    run.wait_for('running')
    assert run.finish() == 0, run.output
    assert run.orphans() == []
    assert 'run complete: 1000 steps' in run.output
    recorded = read_run(bag)
    sec = load_closed_loop(str(REPO / 'config' / 'closed_loop.yaml'))
    stage = stage_from_parameters(sec['stage_sim'])
    controller, _ = make_controller(dict(sec['controller'], control_period=stage.period,
                                         **{'controller.type': 'pi'}))
    offline = run_closed_loop(stage, controller, make_filter(sec['inverse_filter']),
                              make_reference(sec['reference']), 1000)
    n = 1000
    np.testing.assert_allclose(recorded.displacement[:n], offline.displacement, rtol=0,
                               atol=1e-12 * 40e-6)
    np.testing.assert_array_equal(recorded.reference[:n], offline.reference)
    assert np.all(np.isfinite(recorded.command[:n])) and np.all(np.isfinite(recorded.field[:n]))
    params = BagReader(bag).parameters()
    assert {'/stage_sim', '/controller', '/inverse_filter', '/reference'} <= set(params)
    assert "type: 'pi'" in params['/controller']


def test_closed_loop_script_runs_the_shell_config_designed_for_the_shell(tmp_path):
    from afm_controllers.loop.engine import load_closed_loop
    from afm_controllers.loop.loop import run_closed_loop
    from afm_controllers.schema import make_controller, make_filter, make_reference
    from afm_stage_sim.plant.schema import stage_from_parameters
    bag = tmp_path / 'shell'
    config = REPO / 'config' / 'closed_loop_shell.yaml'
    # --discovery subnet: the nodes would also find a stage on another machine.
    run = Script('launch_closed_loop.sh', '--bag', str(bag), '--params', str(config),
                 '--duration', '0.05', '--discovery', 'subnet')
    assert run.finish() == 0, run.output
    assert run.orphans() == []
    assert '(SUBNET)' in run.output
    log = (bag / 'logs' / 'controller.log').read_text()
    assert "designing for stage 'stage_sim': shell, 8 splines" in log
    recorded = read_run(bag)
    sec = load_closed_loop(str(config))
    stage = stage_from_parameters(sec['stage_sim'])
    controller, _ = make_controller(dict(sec['controller'], control_period=stage.period),
                                    actuator=stage.actuator)
    n = 500
    offline = run_closed_loop(stage, controller, make_filter(sec['inverse_filter']),
                              make_reference(sec['reference']), n)
    np.testing.assert_allclose(recorded.displacement[:n], offline.displacement, rtol=0,
                               atol=1e-12 * 40e-6)
    assert "actuator: 'shell'" in BagReader(bag).parameters()['/stage_sim']


def test_the_launched_graph_keeps_every_socket_on_the_loopback(tmp_path):
    import psutil
    run = Script('launch_closed_loop.sh', '--no-record', '--controller', 'pi',
                 '--duration', '100')
    run.wait_for('running')
    assert '(loopback only)' in run.output
    sockets = []
    for pid in session_members(run.proc.pid):
        # The script's own helpers (sleep, grep) come and go: only what lives is asked.
        try:
            node = psutil.Process(pid)
            if pid != run.proc.pid:
                sockets += [(node.name(), c.laddr) for c in node.net_connections(kind='inet')]
        except psutil.NoSuchProcess:
            continue
    run.proc.send_signal(signal.SIGINT)
    assert run.finish(timeout=90) == 130, run.output
    # Each of the four nodes opens its DDS sockets: discovery, user data, the SHM port lock.
    assert len({name for name, _ in sockets}) >= 4 and len(sockets) >= 12, sockets
    assert [s for s in sockets if s[1].ip != '127.0.0.1'] == [], sockets


@pytest.mark.parametrize('signals', [(signal.SIGINT,), (signal.SIGINT, signal.SIGINT),
                                     (signal.SIGTERM,)],
                         ids=['Ctrl-C', 'double Ctrl-C', 'SIGTERM'])
def test_ctrl_c_stops_the_whole_graph_and_keeps_the_recording(tmp_path, signals):
    bag = tmp_path / 'stopped'
    run = Script('launch_closed_loop.sh', '--bag', str(bag), '--controller', 'pi',
                 '--duration', '100')
    run.wait_for('running')
    reader_deadline = time.monotonic() + 60
    while not (bag / 'metadata.yaml').exists() or BagReader(bag).counts.get(
            '/stage/truth', 0) < 200:
        assert time.monotonic() < reader_deadline, 'the loop did not run'
        time.sleep(0.5)      # polling the bag on disk: the script offers no other signal
    for k, sig in enumerate(signals):
        if k:
            time.sleep(0.05)            # the stimulus: a second signal 50 ms later
        run.proc.send_signal(sig)
    assert run.finish(timeout=90) == 130, run.output
    assert 'Traceback' not in run.output
    assert 'interrupted: stopping the graph' in run.output
    assert run.orphans() == [], run.output
    reader = BagReader(bag)
    assert reader.complete, 'the recorder did not finalize its bag on Ctrl-C'
    assert reader.counts['/stage/truth'] >= 200
    assert (bag / 'logs' / 'stage_sim.log').is_file(), 'the node logs were not kept'
    # The stage's last step reached the bag: its measurement and its truth.
    log = (bag / 'logs' / 'stage_sim.log').read_text()
    last_step = int(log.split('stopped at step ')[1].split()[0])
    period_ns = 100_000                                  # closed_loop.yaml's control_period
    for topic in ('/stage/measurement', '/stage/truth'):
        last = max(stamp_of(m.data) for m in reader.messages([topic]))
        assert last == last_step * period_ns, f'{topic}: last {last}, stage stopped at ' \
            f'{last_step * period_ns}'


def test_a_graph_that_fails_to_start_leaves_no_node_running(tmp_path):
    # One second is too short for some node to come up: the script must stop the others
    # (the scan's script: the most nodes, and the stop every launch script shares).
    run = Script('launch_scan.sh', '--bag', str(tmp_path / 'bag'), '--timeout', '1',
                 '--output', str(tmp_path / 'out'), '--lines', '4', '--pixels', '16')
    assert run.finish(timeout=120) == 1, run.output
    assert 'within 1 s' in run.output or 'exited before' in run.output, run.output
    assert session_members(run.proc.pid) == [], run.output


def test_a_killed_recorder_loses_at_most_about_a_second(procs, tmp_path):
    bag = tmp_path / 'killed'
    recorder = procs.start('recorder', '--ros-args', '-p', f'output:={bag}')
    procs.start('field_source', '--ros-args', '-p', 'waveform.type:=sine')
    procs.start('stage_sim', '--ros-args', '-p', 'start.measurement_subscribers:=2',
                '-p', 'start.truth_subscribers:=1')
    deadline = time.monotonic() + 120
    while not (bag / 'metadata.yaml').exists() or BagReader(bag).counts.get(
            '/stage/truth', 0) < 500:
        assert time.monotonic() < deadline and recorder.poll() is None, 'no recording'
        time.sleep(0.5)      # polling the bag on disk, as above
    time.sleep(2.0)          # a recording that runs on for a while before the kill
    killed_at = time.time_ns()
    recorder.send_signal(signal.SIGKILL)
    recorder.wait()
    reader = BagReader(bag)
    assert not reader.complete and 'cut short' in reader.describe().lower()
    times = [m.log_time for m in reader.messages(['/stage/truth'])]
    assert killed_at - times[-1] < 1.2e9, f'{(killed_at - times[-1]) / 1e9:.2f} s were lost'
    stamps = sorted({stamp_of(m.data) for m in reader.messages(['/stage/truth'])})
    assert stamps == [k * 100_000 for k in range(len(stamps))]


def test_sigterm_finalizes_the_bag(procs, tmp_path):
    bag = tmp_path / 'termed'
    recorder = procs.start('recorder', '--ros-args', '-p', f'output:={bag}')
    deadline = time.monotonic() + 60
    while not (bag / 'metadata.yaml').exists():
        assert time.monotonic() < deadline
        time.sleep(0.2)
    recorder.send_signal(signal.SIGTERM)
    recorder.communicate(timeout=30)
    assert recorder.returncode == 0
    assert BagReader(bag).complete


def timed_bag(folder):
    """Eleven references 0.1 s apart (bag time)."""
    store = typestore()
    T = store.types
    with BagWriter(folder) as bag:
        bag.add_topic('/controller/reference', 'geometry_msgs/msg/PointStamped')
        for k in range(11):
            msg = T['geometry_msgs/msg/PointStamped'](
                header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
                    sec=0, nanosec=k * 1000), frame_id=''),
                point=T['geometry_msgs/msg/Point'](x=float(k), y=0.0, z=0.0))
            bag.write('/controller/reference', bytes(store.serialize_cdr(
                msg, 'geometry_msgs/msg/PointStamped')), 5 * 10**9 + k * 10**8)


def listen(proc, want_clock=False, timeout=60.0):
    """Receive references (and /clock) until ``proc`` ends; return arrivals."""
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from geometry_msgs.msg import PointStamped
    from rosgraph_msgs.msg import Clock
    context = rclpy.Context()
    rclpy.init(context=context)
    got, clock = [], []
    try:
        node = Node('replay_listener', context=context)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(PointStamped, '/controller/reference',
                                 lambda m: got.append((time.monotonic(), m.point.x)), qos)
        node.create_subscription(Clock, '/clock', lambda m: clock.append(
            m.clock.sec * 10**9 + m.clock.nanosec), QoSProfile(depth=10))
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(node)
        deadline = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.02)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    return got, clock


def test_replay_keeps_the_recorded_timing_scaled_by_the_rate(procs, tmp_path):
    timed_bag(tmp_path / 't')
    # start.subscribers: play once the listener is matched, so it gets the first message.
    proc = procs.start('replay', '--ros-args', '-p', f'bag:={tmp_path / "t"}',
                       '-p', 'rate:=0.5', '-p', 'clock:=true', '-p', 'start.subscribers:=1')
    got, clock = listen(proc)
    assert proc.returncode == 0
    assert [x for _, x in got] == [float(k) for k in range(11)]
    # 0.1 s of bag time between messages at rate 0.5: 0.2 s of wall time each.
    span = got[-1][0] - got[0][0]
    assert 1.6 < span < 2.6, span
    assert clock and all(5 * 10**9 <= c <= 6.1 * 10**9 for c in clock)


def test_replay_start_offset_skips_the_beginning(procs, tmp_path):
    timed_bag(tmp_path / 't')
    proc = procs.start('replay', '--ros-args', '-p', f'bag:={tmp_path / "t"}',
                       '-p', 'start_offset:=0.55', '-p', 'start.subscribers:=1')
    got, _ = listen(proc)
    assert proc.returncode == 0
    assert [x for _, x in got] == [6.0, 7.0, 8.0, 9.0, 10.0]


@pytest.mark.parametrize('args, match', [
    (['-p', 'bag:=/nonexistent/bag'], 'does not exist'),
    (['-p', 'bag:=BAG', '-p', "topics:=['/stage/truth']"], 'has no topic /stage/truth'),
    ([], 'parameter bag is required'),
])
def test_replay_refuses_a_bad_bag_with_one_line(procs, tmp_path, args, match):
    timed_bag(tmp_path / 't')
    proc = procs.start('replay', '--ros-args',
                       *[a.replace('BAG', str(tmp_path / 't')) for a in args])
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert match in err and err.strip().count('\n') == 0, err


def test_replay_refuses_a_damaged_bag_naming_the_span_and_plays_around_it_if_allowed(
        procs, tmp_path):
    import shutil
    bag = tmp_path / 'damaged'
    shutil.copytree(REPO / 'bags' / 'pi_model_crcs', bag)
    file = next(bag.glob('*.mcap'))
    data = bytearray(file.read_bytes())
    at = int(0.3 * len(data))
    data[at:at + 4096] = bytes(b ^ 0xFF for b in data[at:at + 4096])
    file.write_bytes(bytes(data))
    proc = procs.start('replay', '--ros-args', '-p', f'bag:={bag}')
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert err.strip().count('\n') == 0, err
    assert 'is damaged: chunk at byte' in err and 'messages lost' in err and 'allow_damaged' in err
    proc = procs.start('replay', '--ros-args', '-p', f'bag:={bag}', '-p', 'allow_damaged:=true',
                       '-p', 'rate:=50.0', '-p', "topics:=['/controller/reference']")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert 'damaged, skipped: chunk at byte' in err + out


def test_the_composed_loop_records_in_process_and_equals_the_offline_engine(procs, tmp_path):
    from afm_controllers.loop.engine import load_closed_loop
    from afm_controllers.loop.loop import run_closed_loop
    from afm_controllers.schema import make_controller, make_filter, make_reference
    from afm_stage_sim.plant.schema import stage_from_parameters
    bag = tmp_path / 'composed'
    config = str(REPO / 'config' / 'closed_loop.yaml')
    proc = procs.start('afm-closed-loop', '--record', str(bag), '--ros-args', '--params-file',
                       config, '-p', 'controller.type:=pi', '-p', 'run.duration:=0.1')
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert f'to {bag}' in err
    reader = BagReader(bag)
    assert reader.complete and reader.profile == 'ros2'
    assert "type: 'pi'" in reader.parameters()['/controller']
    recorded = read_run(bag)
    sec = load_closed_loop(config)
    stage = stage_from_parameters(sec['stage_sim'])
    controller, _ = make_controller(dict(sec['controller'], control_period=stage.period,
                                         **{'controller.type': 'pi'}))
    offline = run_closed_loop(stage, controller, make_filter(sec['inverse_filter']),
                              make_reference(sec['reference']), 1000)
    np.testing.assert_allclose(recorded.displacement[:1000], offline.displacement, rtol=0,
                               atol=1e-12 * 40e-6)
    np.testing.assert_array_equal(recorded.field[:1000], offline.field)
    assert len(recorded.time) == 1001


def test_the_composed_loop_refuses_an_existing_bag(procs, tmp_path):
    proc = procs.start('afm-closed-loop', '--record', str(tmp_path))
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and 'exists already' in err


def test_the_recorder_takes_topics_by_name_and_by_regex(procs, tmp_path):
    bag = tmp_path / 'selected'
    recorder = procs.start('recorder', '--ros-args', '-p', f'output:={bag}',
                           '-p', "topics:=['stage/measurement']",
                           '-p', 'topics_regex:=^/stage/tru', '-p', 'discovery_period:=0.1')
    procs.start('field_source', '--ros-args', '-p', 'waveform.type:=sine')
    stage = procs.start('stage_sim', '--ros-args', '-p', 'start.measurement_subscribers:=2',
                        '-p', 'run.duration:=0.2')
    stage.communicate(timeout=120)
    assert stage.returncode == 0
    recorder.send_signal(signal.SIGINT)
    recorder.communicate(timeout=60)
    reader = BagReader(bag)
    assert reader.complete
    assert set(reader.topics) == {'/stage/measurement', '/stage/truth'}
    assert reader.counts['/stage/measurement'] >= 2001
    assert reader.counts['/stage/truth'] > 0      # subscribed once discovered


def test_replay_loops_until_stopped(procs, tmp_path):
    timed_bag(tmp_path / 't')
    proc = procs.start('replay', '--ros-args', '-p', f'bag:={tmp_path / "t"}',
                       '-p', 'rate:=5.0', '-p', 'loop:=true', '-p', 'start.subscribers:=1')
    import threading
    stopper = threading.Timer(7.0, proc.send_signal, args=(signal.SIGINT,))
    stopper.start()             # a wall-time stop: looping has no end of its own
    got, _ = listen(proc, timeout=30.0)
    stopper.cancel()
    assert proc.returncode == 0
    values = [x for _, x in got]
    assert values.count(0.0) >= 2 and values.count(10.0) >= 2, values


def test_replay_refuses_a_type_this_installation_lacks(procs, tmp_path):
    with BagWriter(tmp_path / 'odom') as bag:      # nav_msgs is not among the installed types
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
        bag.write('/odom', b'\x00\x01\x00\x00', 1)   # never published: refused at start-up
    proc = procs.start('replay', '--ros-args', '-p', f'bag:={tmp_path / "odom"}')
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert 'nav_msgs/msg/Odometry is not installed' in err and 'Traceback' not in err


@pytest.mark.parametrize('asked', [True, False], ids=['AFM_PROGRESS=1', 'piped'])
def test_the_launch_scripts_show_the_stages_progress_only_when_asked(tmp_path, asked):
    proc = subprocess.run(['bash', str(SCRIPTS / 'launch_open_loop.sh'), '--bag',
                           str(tmp_path / 'run'), '--duration', '0.5', '--params',
                           str(REPO / 'config' / 'stage.yaml')],
                          env=dict(ENV, AFM_PROGRESS='1' if asked else '0'),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert ('progress:' in proc.stderr) is asked, proc.stderr
    assert 'progress:' not in proc.stdout and 'run complete' in proc.stdout
