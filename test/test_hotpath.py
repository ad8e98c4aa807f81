"""HotPath: per-step subscriptions served off the executor, errors raised back on it."""

import threading
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64

from afm_msgs_py.ros.hotpath import HotPath, StepGroup

pytestmark = pytest.mark.ros

QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


class Ticks(Node):
    """Counts Int64 messages in a StepGroup; raises on a negative one."""

    def __init__(self, context):
        super().__init__('hotpath_ticks', context=context)
        self.step_group = StepGroup()
        self.seen = []
        self.threads = set()
        self.create_subscription(Int64, 'hotpath_ticks', self._on_tick, QOS,
                                 callback_group=self.step_group)

    def _on_tick(self, msg):
        if msg.data < 0:
            raise RuntimeError(f'negative tick {msg.data}')
        self.threads.add(threading.get_ident())
        self.seen.append(msg.data)


@pytest.fixture
def graph():
    """Yield a Ticks node, a publisher in the same context and the node's executor."""
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Ticks(context)
    sender = Node('hotpath_sender', context=context)
    pub = sender.create_publisher(Int64, 'hotpath_ticks', QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield node, pub, executor
    executor.shutdown()
    node.destroy_node()
    sender.destroy_node()
    rclpy.shutdown(context=context)


def spin_until(executor, predicate, timeout=20.0):
    """Spin the executor until ``predicate()``; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, 'condition not met in time'
        executor.spin_once(timeout_sec=0.05)


def wait_matched(executor, pub):
    """Spin until ``pub`` is matched with the Ticks subscription."""
    spin_until(executor, lambda: pub.get_subscription_count() >= 1)


def test_the_executor_runs_a_step_group_until_a_hot_path_takes_it_over(graph):
    node, pub, executor = graph
    wait_matched(executor, pub)
    pub.publish(Int64(data=1))
    spin_until(executor, lambda: node.seen == [1])
    assert node.threads == {threading.get_ident()}        # composed: on the executor
    hot = HotPath(node, node.step_group)
    try:
        for k in range(2, 52):
            pub.publish(Int64(data=k))
        spin_until(executor, lambda: len(node.seen) == 51)
        assert node.seen == list(range(1, 52))              # none lost, in order
        assert len(node.threads) == 2                       # ... on the hot path's thread
    finally:
        hot.close()
    assert not node.step_group.dedicated                    # the executor has it back
    pub.publish(Int64(data=52))
    spin_until(executor, lambda: node.seen[-1] == 52)


def test_an_error_in_a_hot_path_callback_is_raised_on_the_executor(graph):
    node, pub, executor = graph
    wait_matched(executor, pub)
    hot = HotPath(node, node.step_group)
    try:
        pub.publish(Int64(data=-3))
        with pytest.raises(RuntimeError, match='negative tick -3'):
            spin_until(executor, lambda: False, timeout=20.0)
    finally:
        hot.close()


def test_a_relay_ring_of_three_processes_times_its_laps_and_refuses_a_bad_size():
    # The floor under a lockstep step (afm-loop-bench): the token comes back round
    # the ring however late the peers match (it is re-sent until it does).
    import subprocess
    import sys

    from afm_stage_sim.bench.stage import measure_ring
    from rosenv import ros_env
    assert measure_ring(3, 0.5, ros_env()) > 10.0
    proc = subprocess.run([sys.executable, '-m', 'afm_stage_sim.bench.relay_ring', '--index', '2',
                           '--size', '2'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and 'need size >= 2, 0 <= index < size' in proc.stderr


def test_the_benches_steal_meter_reads_the_hosts_steal_share(monkeypatch, tmp_path):
    # afm-stage-bench, afm-loop-bench and afm-record-bench print it beside every
    # lockstep figure.
    from afm_stage_sim.bench import stage as stage_bench
    stat = tmp_path / 'stat'
    stat.write_text('cpu  100 0 50 800 10 0 5 20 0 0\n')
    real_open = open
    monkeypatch.setattr('builtins.open',
                        lambda path, *a, **k: real_open(stat if path == '/proc/stat' else path,
                                                        *a, **k))
    with stage_bench.StealMeter() as meter:
        stat.write_text('cpu  130 0 60 840 10 0 5 40 0 0\n')   # 100 more jiffies, 20 stolen
    assert meter.percent == pytest.approx(20.0) and str(meter) == '20.0%'
    stat.unlink()
    with stage_bench.StealMeter() as missing:
        pass
    assert missing.percent is None and str(missing) == 'n/a'
