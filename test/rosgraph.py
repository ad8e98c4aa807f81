"""Helpers for tests that run real ROS 2 processes: start, drive, stop by PID."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

from afm_msgs_py import convert, topics

BIN = Path(sys.executable).parent
#: History kept by the Driver's subscriptions, messages (longer than any test's run).
OBSERVER_DEPTH = 20000


class Processes:
    """Processes started by a test; stopped by their own PIDs (SIGINT, then SIGKILL)."""

    def __init__(self, cwd):
        """Start with none; processes run in ``cwd``, not the source tree (as a user's do)."""
        self.procs = []
        self.cwd = str(cwd)

    def start(self, executable, *args):
        """Start ``BIN/executable`` with ``args``; stdout/stderr captured."""
        proc = subprocess.Popen([str(BIN / executable), *args], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=dict(os.environ),
                                cwd=self.cwd)
        self.procs.append(proc)
        return proc

    def interrupt(self, proc, timeout=15.0):
        """SIGINT ``proc``; return (returncode, stdout, stderr)."""
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=timeout)
        return proc.returncode, out, err

    def stop_all(self):
        """Stop whatever is still running."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.communicate(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.communicate()


class Driver:
    """An in-process node that answers measurements with field commands and records."""

    def __init__(self, answer=None, name='test_driver'):
        """``answer(k, stamp_ns) -> field or None``; None leaves the step unanswered."""
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        qos = QoSProfile(depth=topics.CONTROL_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.node.create_publisher(topics.FIELD_COMMAND.message_class(),
                                              topics.FIELD_COMMAND.name, qos)
        # A passive observer of a free-running loop falls behind whenever the test
        # process is busy; a keep-last reader of depth 10 then drops steps (seen in
        # CI), so the observer keeps a backlog as long as any test's run.
        qos = QoSProfile(depth=OBSERVER_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        self.measurements = {}
        self.truth = {}
        self.diagnostics = []
        self.node_status = {}         # the latest values of every node's status, by name
        self.node_level = {}          # ... and its (level, message)
        self.answer = answer
        self.period_ns = None
        self.node.create_subscription(topics.MEASUREMENT.message_class(),
                                      topics.MEASUREMENT.name, self._on_measurement, qos)
        self.node.create_subscription(topics.TRUTH.message_class(), topics.TRUTH.name,
                                      self._on_truth, qos)
        self.node.create_subscription(topics.DIAGNOSTICS.message_class(),
                                      topics.DIAGNOSTICS.name, self._on_diag, qos)

    def _on_measurement(self, msg):
        ns, y = convert.read_measurement(msg)
        self.measurements[ns] = y
        if self.answer is not None and self.period_ns:
            field = self.answer(ns // self.period_ns, ns)
            if field is not None:
                self.pub.publish(convert.field_command(ns, field))

    def _on_truth(self, msg):
        ns, values = convert.read_truth(msg)
        self.truth[ns] = values

    def _on_diag(self, msg):
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            self.node_status[status.name] = values
            level = status.level
            self.node_level[status.name] = (level if isinstance(level, int) else ord(level),
                                            status.message)
            if status.name.split(':')[0].rsplit('/', 1)[-1] == 'stage_sim':
                self.diagnostics.append(values)

    def spin_until(self, predicate, timeout=30.0):
        """Spin until ``predicate()`` is true; fail after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise TimeoutError('condition not met in time')
            self.executor.spin_once(timeout_sec=0.05)

    def send(self, stamp_ns, field, y=0.0):
        """Publish one raw field command."""
        msg = convert.field_command(stamp_ns, 0.0)
        msg.vector.x = field
        msg.vector.y = y
        self.pub.publish(msg)

    def set_parameters(self, node_name, **values):
        """Call ``/<node>/set_parameters``; return the results (successful, reason)."""
        from rcl_interfaces.srv import SetParameters
        client = self.node.create_client(SetParameters, f'/{node_name}/set_parameters')
        self.spin_until(lambda: client.service_is_ready(), 20)
        req = SetParameters.Request()
        req.parameters = [Parameter(k.replace('__', '.'), value=v).to_parameter_msg()
                          for k, v in values.items()]
        future = self._call(client, req)
        self.node.destroy_client(client)
        return future.result().results

    def _call(self, client, request, attempts=5, wait=5.0):
        """Call a service, re-sending if unanswered."""
        return self.answered(lambda: client.call_async(request), attempts, wait,
                             what=getattr(client, 'srv_name', 'service'),
                             forget=client.remove_pending_request)

    def answered(self, send, attempts=5, wait=5.0, *, what='service', forget=None):
        """Return the done future of ``send()``, sent again if unanswered in ``wait`` s.

        A request sent while the response path is still being matched can be
        lost (a known DDS race): found the service, but its reply never comes.
        ``forget(future)`` drops an unanswered one.
        """
        for _ in range(attempts):
            future = send()
            try:
                self.spin_until(future.done, wait)
                return future
            except TimeoutError:
                if forget is not None:
                    forget(future)
        raise TimeoutError(f'{what} did not answer {attempts} requests')

    def call(self, node_name, service, srv_type, request):
        """Call ``/<node>/<service>`` with ``request``; return the response."""
        client = self.node.create_client(srv_type, f'/{node_name}/{service}')
        self.spin_until(lambda: client.service_is_ready(), 30)
        future = self._call(client, request)
        self.node.destroy_client(client)
        return future.result()

    def get_parameters(self, node_name, *names):
        """Call ``/<node>/get_parameters``; return the values."""
        from rcl_interfaces.srv import GetParameters
        client = self.node.create_client(GetParameters, f'/{node_name}/get_parameters')
        self.spin_until(lambda: client.service_is_ready(), 30)
        future = self._call(client, GetParameters.Request(names=list(names)))
        self.node.destroy_client(client)
        return [Parameter.from_parameter_msg(
            type('P', (), {'name': n, 'value': v})()).value
            for n, v in zip(names, future.result().values)]

    def close(self):
        """Destroy the node and its context."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
