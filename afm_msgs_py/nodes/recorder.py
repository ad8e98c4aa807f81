"""``recorder``: record the graph's topics into a rosbag2 MCAP bag, losslessly.

Subscribes with ``raw=True`` (messages arrive serialized and go into the bag
as they are, never decoded), stamps each with its wall receive time like
``ros2 bag record``, and stores every discovered node's effective parameters
(as a params-file YAML, through the nodes' parameter services) so a run can be
reproduced from its bag alone; live changes are in the recorded
``/parameter_events``.

Stopping: SIGINT or SIGTERM drains what has already arrived, then writes the
summary and footer (nothing recorded is lost).  Chunks are flushed every
``flush_period`` wall seconds, so a SIGKILL loses at most that much and leaves
a bag :class:`afm_msgs_py.bag.BagReader` reads (``afm-bag reindex`` makes it
whole for readers that need the footer).

Run: ``ros2 run afm_stage recorder --ros-args -p output:=bags/run1``.
"""

from __future__ import annotations

import re
import signal
import sys
import time
from typing import Dict, List, Optional, Set, Tuple

from rclpy.client import Client
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription

from afm_msgs_py import topics
from afm_msgs_py.bag import BagWriter, qos as bag_qos
from afm_msgs_py.bag.writer import COMPRESSIONS
from afm_msgs_py.errors import BagError
from afm_msgs_py.parameters import ParameterSpec, format_parameter_file
from afm_msgs_py.ros.node import (ConfigurationError, close_executor, declare_schema, lean_events,
                                  quiet_lost_replies, schema_values)

__all__ = ['RecorderNode', 'RECORDER_PARAMETERS', 'DEFAULT_TOPICS', 'main']

#: Recorded by default: the topic contract (but /clock: its stamps are the measurement's,
#: and replay makes /clock from the bag) plus parameter events.
DEFAULT_TOPICS = tuple(t.name for t in topics.ALL_TOPICS if t is not topics.CLOCK) + (
    topics.RUN_END.name, '/parameter_events')
_KNOWN_TYPES = {t.name: t.type for t in topics.ALL_TOPICS}
_KNOWN_TYPES['/parameter_events'] = 'rcl_interfaces/msg/ParameterEvent'

RECORDER_PARAMETERS: Tuple[ParameterSpec, ...] = (
    ParameterSpec('output', '', 'bag folder to create (must not exist); empty: '
                  'bags/run_<UTC date>_<time>'),
    ParameterSpec('topics', list(DEFAULT_TOPICS), 'topics to record (relative names resolve '
                  'in the node namespace); types of unknown topics are discovered'),
    ParameterSpec('topics_regex', '', 'also record every discovered topic whose full name '
                  'matches this regular expression (empty: none)'),
    ParameterSpec('compression', 'zstd', 'MCAP chunk compression', choices=COMPRESSIONS),
    ParameterSpec('flush_period', 0.5, 'longest wall time between chunk flushes, s (bounds '
                  'what a SIGKILL loses)', low=0.01, high=10.0),
    ParameterSpec('depth', 1000, 'subscription history depth, messages', low=1, high=100000),
    ParameterSpec('batch_period', 0.02, 'wall seconds a woken recorder lets messages '
                  'collect before taking them all (fewer wake-ups, less CPU taken from the '
                  'loop; 0: take each at once)', low=0.0, high=0.1),
    ParameterSpec('discovery_period', 0.5, 'wall seconds between graph scans for topics and '
                  'nodes', low=0.05, high=10.0),
    ParameterSpec('parameters.nodes', [''], 'nodes whose parameters are stored ([""]: every '
                  'node discovered)'),
)


class _Stop(Exception):
    """Raised out of the executor's spin when a stop signal arrived."""


def _parameter_value(value) -> object:
    """Return the Python value of an ``rcl_interfaces/ParameterValue``."""
    from rcl_interfaces.msg import ParameterType as T
    kind = value.type
    return {T.PARAMETER_BOOL: lambda: bool(value.bool_value),
            T.PARAMETER_INTEGER: lambda: int(value.integer_value),
            T.PARAMETER_DOUBLE: lambda: float(value.double_value),
            T.PARAMETER_STRING: lambda: str(value.string_value),
            T.PARAMETER_BYTE_ARRAY: lambda: [int(b) for b in value.byte_array_value],
            T.PARAMETER_BOOL_ARRAY: lambda: [bool(b) for b in value.bool_array_value],
            T.PARAMETER_INTEGER_ARRAY: lambda: [int(b) for b in value.integer_array_value],
            T.PARAMETER_DOUBLE_ARRAY: lambda: [float(b) for b in value.double_array_value],
            T.PARAMETER_STRING_ARRAY: lambda: [str(b) for b in value.string_array_value],
            }.get(kind, lambda: None)()


def parameters_yaml(node_name: str, values: Dict[str, object]) -> str:
    """Return a ROS params-file text of one node (unset parameters left out)."""
    return format_parameter_file(node_name, {k: v for k, v in values.items() if v is not None})


class RecorderNode(Node):
    """Record topics into a bag; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('recorder', **kwargs)
        declare_schema(self, RECORDER_PARAMETERS)
        values = schema_values(self, RECORDER_PARAMETERS)
        if values['compression'] not in COMPRESSIONS:
            raise ConfigurationError(f"compression must be one of {', '.join(COMPRESSIONS)}, "
                                     f"got {values['compression']!r}")
        pattern = str(values['topics_regex'])
        try:
            self._regex: Optional[re.Pattern] = re.compile(pattern) if pattern else None
        except re.error as err:
            raise ConfigurationError(f'topics_regex {pattern!r} is not a regular expression: '
                                     f'{err}') from err
        output = str(values['output']) or time.strftime('bags/run_%Y%m%d_%H%M%S', time.gmtime())
        try:
            self.bag = BagWriter(output, compression=str(values['compression']),
                                 flush_period=float(values['flush_period']))  # type: ignore
        except BagError as err:
            raise ConfigurationError(str(err)) from err
        self._depth = int(values['depth'])  # type: ignore[call-overload]
        self._batch_period = float(values['batch_period'])  # type: ignore[arg-type]
        wanted_nodes = [n for n in values['parameters.nodes'] if n]  # type: ignore[attr-defined]
        self._wanted_nodes: Optional[Set[str]] = set(wanted_nodes) if wanted_nodes else None
        self._pending: Dict[str, str] = {}        # topic -> type still waiting for a subscription
        self._subscribed: Set[str] = set()
        # node -> (when asked, clients) until its parameters are stored
        self._asked: Dict[str, Tuple[float, Client, Client]] = {}
        self._stored: Set[str] = set()
        self._seen_publishers: Set[str] = set()
        self._raw_subs: List[Tuple[str, Subscription]] = []
        self.received = 0
        for name in values['topics']:  # type: ignore[attr-defined]
            full = self.resolve_topic_name(name)
            self._pending[full] = _KNOWN_TYPES.get(full, '')
        self._discover()
        self.create_timer(float(values['discovery_period']), self._discover)  # type: ignore
        self.create_timer(0.1, self.bag.flush_if_due)
        self.get_logger().info(f'recorder ready: writing {self.bag.path} '
                               f'({len(self._pending) + len(self._subscribed)} topics)')

    # -- topics ---------------------------------------------------------------------------
    def _offered_qos(self, topic: str) -> List[Dict[str, object]]:
        profiles = []
        for info in self.get_publishers_info_by_topic(topic):
            q = info.qos_profile
            profiles.append(bag_qos.profile(
                reliability=q.reliability.name.lower(), durability=q.durability.name.lower(),
                history=q.history.name.lower(), depth=q.depth,
                liveliness=q.liveliness.name.lower()))
        return profiles

    def _subscribe(self, topic: str, type_name: str) -> None:
        try:
            msg_class = topics.message_class(type_name)
            self.bag.add_topic(topic, type_name, self._offered_qos(topic) or None)
        except (BagError, AttributeError, ModuleNotFoundError, ValueError) as err:
            self.get_logger().warn(f'not recording {topic}: {err}')
            self._subscribed.add(topic)
            return
        reliability = ReliabilityPolicy.RELIABLE
        offered = self._offered_qos(topic)
        if offered and all(p['reliability'] == 'best_effort' for p in offered):
            reliability = ReliabilityPolicy.BEST_EFFORT

        def on_message(data: bytes, topic: str = topic) -> None:
            self.received += 1
            self.bag.write(topic, data, time.time_ns())
            if self._batch_period > 0.0:
                time.sleep(self._batch_period)
            self._drain()

        sub = self.create_subscription(msg_class, topic, on_message,
                                       QoSProfile(depth=self._depth, reliability=reliability),
                                       raw=True, event_callbacks=lean_events()[1])
        self._raw_subs.append((topic, sub))
        self._subscribed.add(topic)

    def _drain(self, limit: int = 5000) -> None:
        # Take everything queued on every topic in this one wake-up (after letting
        # batch_period of messages collect): the executor's per-message wake-up is
        # what a recorder spends most of its time on, and it competes for
        # the cores with the loop it records.  DDS keeps queueing meanwhile (depth).
        taken = 0
        while taken < limit:
            before = taken
            for topic, sub in self._raw_subs:
                with sub.handle:
                    info = sub.handle.take_message(sub.msg_type, True)
                if info is not None:
                    self.received += 1
                    taken += 1
                    self.bag.write(topic, info[0], time.time_ns())
            if taken == before:
                return

    def _discover(self) -> None:
        graph = dict((name, types) for name, types in self.get_topic_names_and_types())
        if self._regex is not None:
            for name, types in graph.items():
                if name not in self._subscribed and name not in self._pending and \
                        self._regex.search(name) and types:
                    self._pending[name] = ''
        for topic, type_name in list(self._pending.items()):
            known = type_name or (graph.get(topic) or [''])[0]
            # A known type subscribes at once (nothing is missed while the publisher
            # appears); an unknown one waits until discovery tells its type.
            if known:
                del self._pending[topic]
                self._subscribe(topic, known)
        # Say once per topic that a publisher is there (the launch scripts wait for it).
        for topic in sorted(self._subscribed - self._seen_publishers):
            if self.count_publishers(topic):
                self._seen_publishers.add(topic)
                self.get_logger().info(f'publishers on {topic}')
        self._snapshot_parameters()

    # -- parameters -----------------------------------------------------------------------
    def _snapshot_parameters(self) -> None:
        from rcl_interfaces.srv import GetParameters, ListParameters
        me = self.get_fully_qualified_name()
        for name, namespace in self.get_node_names_and_namespaces():
            fqn = (namespace.rstrip('/') + '/' + name) if namespace != '/' else '/' + name
            if fqn == me or fqn in self._stored or name.startswith('_'):
                continue
            asked = self._asked.get(fqn)
            if asked is not None:
                # A request sent while the response path was still being matched can be
                # lost (a DDS race): ask again after a while, with fresh clients.
                if time.monotonic() - asked[0] < 3.0:
                    continue
                for client in asked[1:]:
                    self.destroy_client(client)
            if self._wanted_nodes is not None and fqn not in self._wanted_nodes and \
                    name not in self._wanted_nodes:
                continue
            lister = self.create_client(ListParameters, f'{fqn}/list_parameters')
            if not lister.service_is_ready():
                self.destroy_client(lister)
                continue
            getter = self.create_client(GetParameters, f'{fqn}/get_parameters')
            self._asked[fqn] = (time.monotonic(), lister, getter)
            future = lister.call_async(ListParameters.Request())
            future.add_done_callback(lambda f, fqn=fqn, name=name, getter=getter:
                                     self._on_list(f, fqn, name, getter))

    def _on_list(self, future, fqn: str, name: str, getter) -> None:
        from rcl_interfaces.srv import GetParameters
        names = list(future.result().result.names)
        request = GetParameters.Request(names=names)
        getter.call_async(request).add_done_callback(
            lambda f: self._on_get(f, fqn, name, names))

    def _on_get(self, future, fqn: str, name: str, names: List[str]) -> None:
        if fqn in self._stored:          # an answer to a repeated request
            return
        self._stored.add(fqn)
        values = {n: _parameter_value(v) for n, v in zip(names, future.result().values)}
        self.bag.set_parameters(fqn, parameters_yaml(name, values))
        self.get_logger().info(f'stored the parameters of {fqn} ({len(values)})')

    # -- stopping -------------------------------------------------------------------------
    def drain_and_close(self, executor, limit: float = 2.0) -> None:
        """Take what has already arrived (at most ``limit`` s), then finalize the bag."""
        deadline = time.monotonic() + limit
        idle = 0
        while idle < 3 and time.monotonic() < deadline:
            before = self.received
            executor.spin_once(timeout_sec=0.05)
            idle = idle + 1 if self.received == before else 0
        self.bag.close()
        self.get_logger().info(f'recorder closed {self.bag.path}: {self.bag.message_count} '
                               'messages')


def main(args=None) -> int:
    """Record until SIGINT/SIGTERM; exit 2 with a message on unusable parameters."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    # Handlers first: a signal during start-up must still finalize the bag.  They
    # only set a flag; a timer raises out of spin (works on any executor).
    stopping: List[bool] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.append(True))
    quiet_lost_replies()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = RecorderNode()
    except ConfigurationError as err:
        print(f'recorder: error: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def check_stop() -> None:
        if stopping:
            stop_timer.cancel()         # the drain below must not stop again
            raise _Stop()

    stop_timer = node.create_timer(0.05, check_stop)
    try:
        executor.spin()
    except _Stop:
        pass
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        node.drain_and_close(executor)
        close_executor(executor)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
