"""The ROS graph across two hosts: two network namespaces joined by a veth pair.

The stage runs in one namespace, controller, inverse filter, reference and the
recorder in the other, with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and Fast
DDS on UDP only (so nothing takes shared memory between the namespaces): every
message crosses the veth.  Addresses are from the benchmarking range
198.18.0.0/15; the only routes are the link's own and multicast onto the
veth, so nothing is routed outside.  The test makes and deletes the namespaces
itself and is skipped, with the reason, where they cannot be made.
"""

import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.loop.engine import load_closed_loop
from afm_controllers.loop.loop import run_closed_loop
from afm_controllers.schema import make_controller, make_filter, make_reference
from afm_msgs_py.bag.runs import read_run
from afm_stage_sim.plant.schema import stage_from_parameters
from test_closed_loop_graph import CONFIG

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
# The closed loop of the four-process tests, on two hosts.
STEPS = 500


def _ip(*args):
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30)


def _why_no_namespaces():
    if shutil.which('ip') is None:
        return 'the ip command (iproute2) is not installed'
    if os.geteuid() != 0:
        return 'network namespaces need root (CAP_NET_ADMIN and CAP_SYS_ADMIN)'
    probe = f'afm_probe_{os.getpid()}'
    made = _ip('netns', 'add', probe)
    if made.returncode != 0:
        return f'ip netns add failed: {made.stderr.strip()}'
    _ip('netns', 'del', probe)
    return None


class TwoHosts:
    """Two namespaces ``a`` and ``b`` joined by a veth pair; processes started in them."""

    def __init__(self, tmp_path):
        """Make the namespaces, the veth pair, addresses and routes."""
        tag = uuid.uuid4().hex[:6]
        self.names = {'a': f'afm_a_{tag}', 'b': f'afm_b_{tag}'}
        self.links = {'a': f'afva{tag}', 'b': f'afvb{tag}'}
        third = os.getpid() % 256
        self.addresses = {'a': f'198.18.{third}.1', 'b': f'198.18.{third}.2'}
        self.tmp = tmp_path
        self.procs = []
        self.made = []
        for side in 'ab':
            self._run('netns', 'add', self.names[side])
            self.made.append(self.names[side])
        self._run('link', 'add', self.links['a'], 'type', 'veth', 'peer', 'name', self.links['b'])
        for side in 'ab':
            ns, link = self.names[side], self.links[side]
            self._run('link', 'set', link, 'netns', ns)
            self._run('-n', ns, 'addr', 'add', f'{self.addresses[side]}/30', 'dev', link)
            self._run('-n', ns, 'link', 'set', 'lo', 'up')
            self._run('-n', ns, 'link', 'set', link, 'up')
            # SPDP discovery is multicast: onto the veth, and nowhere else.
            self._run('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', link)
        self.env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET',
                        FASTDDS_BUILTIN_TRANSPORTS='UDPv4')

    def _run(self, *args):
        done = _ip(*args)
        if done.returncode != 0:
            raise RuntimeError(f'ip {" ".join(args)}: {done.stderr.strip()}')

    def start(self, side, name, *argv):
        """Start ``BIN/argv[0]`` in namespace ``side``; its output goes to ``name.log``."""
        log = open(self.tmp / f'{name}.log', 'w')
        proc = subprocess.Popen(['ip', 'netns', 'exec', self.names[side], str(BIN / argv[0]),
                                 *argv[1:]], stdout=log, stderr=subprocess.STDOUT,
                                env=self.env, cwd=str(self.tmp))
        log.close()
        proc.log = self.tmp / f'{name}.log'
        self.procs.append(proc)
        return proc

    def wait_line(self, proc, text, timeout=60.0):
        """Wait until ``proc``'s log has ``text``; fail if it exits first."""
        deadline = time.monotonic() + timeout
        while text not in proc.log.read_text():
            assert proc.poll() is None, proc.log.read_text()
            assert time.monotonic() < deadline, f'no {text!r} in {proc.log.read_text()}'
            time.sleep(0.05)      # polling the node's log: it offers no other signal

    def rx_bytes(self, side):
        """Return the bytes received on ``side``'s end of the veth."""
        out = _ip('-n', self.names[side], '-s', 'link', 'show', self.links[side]).stdout
        lines = out.splitlines()
        row = next(i for i, line in enumerate(lines) if line.strip().startswith('RX:'))
        return int(lines[row + 1].split()[0])

    def close(self):
        """Stop every process started here (SIGINT by PID, then SIGKILL); delete both."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.procs:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for ns in self.made:
            _ip('netns', 'del', ns)        # deleting a namespace deletes its veth end


@pytest.fixture
def two_hosts(tmp_path):
    """Make two namespaces joined by a veth pair, or skip with the reason."""
    reason = _why_no_namespaces()
    if reason:
        pytest.skip(f'two-host graph test skipped: {reason}')
    hosts = TwoHosts(tmp_path)
    try:
        yield hosts
    finally:
        hosts.close()
    assert not any(ns in _ip('netns', 'list').stdout for ns in hosts.names.values())


def test_stage_and_controller_on_two_hosts_equal_the_offline_engine(two_hosts, tmp_path):
    config = tmp_path / 'loop.yaml'
    config.write_text(CONFIG.format(root=ROOT))
    bag = tmp_path / 'bag'
    P = ['--ros-args', '--params-file', str(config)]
    recorder = two_hosts.start('b', 'recorder', 'recorder', '--ros-args', '-p', f'output:={bag}')
    two_hosts.wait_line(recorder, 'recorder ready')
    # The controller is told the lockstep delay; its first design is judged with the
    # stage's hysteresis, so it waits for the stage (on the other host) for that.
    lockstep = {'controller': ['-p', 'design.delay_steps:=0']}
    nodes = [two_hosts.start('b', exe, exe, *P, *lockstep.get(exe, []))
             for exe in ('controller', 'inverse_filter', 'reference')]
    for proc, said in zip(nodes, ('waiting for stage', 'inverse_filter ready',
                                  'reference ready')):
        two_hosts.wait_line(proc, said)
    # As the launch scripts do: the stage waits only for its own subscribers, so the
    # recorder must have found the loop's publishers before the run starts.
    for topic in ('/controller/command', '/stage/field_command', '/controller/reference'):
        two_hosts.wait_line(recorder, f'publishers on {topic}')
    received = two_hosts.rx_bytes('a')
    stage = two_hosts.start('a', 'stage_sim', 'stage_sim', *P, '-p',
                            f'run.duration:={STEPS * 1e-4}', '-p',
                            'start.measurement_subscribers:=3', '-p',
                            'start.truth_subscribers:=1', '-p', 'start.unique_wait:=0.0')
    assert stage.wait(timeout=120) == 0, stage.log.read_text()
    assert f'run complete: {STEPS} steps' in stage.log.read_text()
    for proc in [recorder, *nodes]:
        proc.send_signal(signal.SIGINT)
    for proc in [recorder, *nodes]:
        assert proc.wait(timeout=30) == 0, proc.log.read_text()
    # The commands reached the stage over the veth: a step's command is ~100 bytes.
    assert two_hosts.rx_bytes('a') - received > STEPS * 100
    recorded = read_run(bag)
    sec = load_closed_loop(str(config))
    stage_model = stage_from_parameters(sec['stage_sim'])
    controller, _ = make_controller(dict(sec['controller'], control_period=stage_model.period))
    offline = run_closed_loop(stage_model, controller, make_filter(sec['inverse_filter']),
                              make_reference(sec['reference']), STEPS)
    np.testing.assert_allclose(recorded.displacement[:STEPS], offline.displacement, rtol=0,
                               atol=1e-12 * 40e-6)
    np.testing.assert_allclose(recorded.measurement[:STEPS], offline.measurement, rtol=0,
                               atol=1e-12 * 40e-6)
    assert np.ptp(recorded.displacement[:STEPS]) > 5e-6
