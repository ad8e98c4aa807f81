"""``afm-closed-loop``: stage, reference, controller and inverse filter in one process.

The four nodes of the closed loop composed on one ``SingleThreadedExecutor``,
each reading its own section of the parameter file.  rclpy has no
intra-process transport, so by default (``--local-bus``, on) the control-path
topics between the four nodes are delivered by direct calls: the local
subscriptions are served from a queue that one guard-condition callback drains
in batches, instead of one executor wake-up per message (profiled: the wake-up
dominates a lockstep step).  Every per-step message still goes out on DDS
whenever something outside the process subscribes to its topic (recorders and
observers see the same topics), and only then (:func:`publish_when_heard`).
``--no-local-bus`` composes them on DDS only.  With the bus the stage takes no
commands from outside the process.

``--record BAG`` records the loop's topics (the contract but ``/clock``) from
inside the process: each publish hands its fields to a
:class:`afm_msgs_py.bag.spool.BagSpool`, whose writer process serializes and
writes them, so recording costs the loop little (``afm-record-bench``); the
nodes' parameters are stored as well.  The bag is finalized on SIGINT and at
the end of ``run.duration``.

Run: ``afm-closed-loop [--no-local-bus] [--record BAG] --ros-args --params-file
config/closed_loop.yaml``.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections import defaultdict, deque
from typing import Callable, Deque, Dict, List, Optional, Tuple

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from afm_controllers.nodes.controller import ControllerNode
from afm_controllers.nodes.inverse_filter import InverseFilterNode
from afm_controllers.nodes.reference import ReferenceNode
from afm_msgs_py import topics
from afm_msgs_py.bag.spool import BagSpool, fields_of
from afm_msgs_py.parameters import format_parameter_file
from afm_msgs_py.ros.node import (ConfigurationError, RunFinished, close_executor,
                                  ignore_stop_signals, quiet_lost_replies, shared_overrides)
from afm_stage_sim.nodes.stage_sim import StageSimNode

__all__ = ['LocalBus', 'publish_when_heard', 'attach_spool', 'run_composed', 'take_option',
           'main']

#: Topics between the composed nodes (fully qualified, default namespace).
LOCAL_TOPICS = ('/stage/measurement', '/controller/reference', '/controller/command',
                '/stage/field_command')


class LocalBus:
    """Deliver in-process messages of ``topics`` by direct calls, drained in batches."""

    def __init__(self, node: Node, topics=LOCAL_TOPICS, batch: int = 500) -> None:
        self.topics = set(topics)
        self.batch = batch
        self.handlers: Dict[str, List[Callable]] = defaultdict(list)
        self.queue: Deque[Tuple[str, object]] = deque()
        self._scheduled = False
        self._guard = node.create_guard_condition(self._drain)

    def attach(self, nodes: List[Node]) -> None:
        """Move the nodes' local subscriptions onto the bus and wrap their publishers."""
        for node in nodes:
            for sub in list(node.subscriptions):
                if sub.topic_name in self.topics:
                    self.handlers[sub.topic_name].append(sub.callback)
                    node.destroy_subscription(sub)
        for node in nodes:
            for pub in list(node.publishers):
                if pub.topic_name in self.topics:
                    self._wrap(pub)

    def _wrap(self, pub) -> None:
        dds_publish = pub.publish
        name = pub.topic_name

        def publish(msg) -> None:
            dds_publish(msg)
            self.queue.append((name, msg))
            if not self._scheduled:
                self._scheduled = True
                self._guard.trigger()
        pub.publish = publish

    def _drain(self) -> None:
        self._scheduled = False
        for _ in range(self.batch):
            if not self.queue:
                return
            name, msg = self.queue.popleft()
            for handler in self.handlers[name]:
                handler(msg)
        if self.queue:
            # Give timers and parameter services a turn, then continue.
            self._scheduled = True
            self._guard.trigger()


#: Published every step by the composed nodes (fully qualified): each goes out on
#: DDS only while something outside is subscribed (:func:`publish_when_heard`).
PER_STEP_TOPICS = LOCAL_TOPICS + ('/clock', '/stage/truth')


def publish_when_heard(nodes: List[Node], names=PER_STEP_TOPICS) -> None:
    """Let the nodes' publishers of ``names`` skip DDS while no subscription is matched.

    Why: in one process the loop's messages reach the nodes by the local bus, so
    a DDS publish with nobody matched is pure cost, several times the matched-count
    check, six a step (docs/benchmarks.md, choices in the code).  The matched count is
    asked again every :data:`MATCH_REFRESH` s, not at every publish.  The topics are
    volatile, so a subscriber that has not matched yet would get nothing from that publish
    anyway; one that matches gets every message from at most :data:`MATCH_REFRESH` s
    after its match on (one matched before the run starts, every message).  Applied
    before the bus and the spool wrap the publishers, so local delivery and
    ``--record`` see every message.
    """
    for node in nodes:
        for pub in list(node.publishers):
            if pub.topic_name in names:
                _gate(pub)


#: How often (s) a gated publisher asks rmw again how many subscriptions it has.
MATCH_REFRESH = 0.02


def _gate(pub) -> None:
    dds_publish = pub.publish
    matched = pub.get_subscription_count
    # [count, when to ask again]: asking on every publish was a tenth of a composed scan's
    # step (docs/benchmarks.md, choices in the code); a subscriber matched mid-run misses
    # at most MATCH_REFRESH of messages, as a later discovery would have.
    known = [0, -math.inf]

    def publish(msg) -> None:
        now = time.monotonic()
        if now >= known[1]:
            known[0], known[1] = matched(), now + MATCH_REFRESH
        if known[0]:
            dds_publish(msg)
    pub.publish = publish


#: Recorded by ``--record``: the contract but /clock (its stamps are the measurement's).
RECORDED_TOPICS = {t.name if t.name.startswith('/') else '/' + t.name: t.type
                   for t in topics.ALL_TOPICS if t is not topics.CLOCK}


def attach_spool(nodes: List[Node], path: str,
                 recorded: Optional[Dict[str, str]] = None) -> BagSpool:
    """Record the composed nodes' published topics into ``path`` through a spool.

    ``recorded`` maps each topic to record to its type (default :data:`RECORDED_TOPICS`).
    """
    recorded = RECORDED_TOPICS if recorded is None else recorded
    parameters = {}
    for node in nodes:
        # Parameter objects (typed as values in rclpy's stubs).
        values = {name: getattr(p, 'value', p)
                  for name, p in node.get_parameters_by_prefix('').items()}
        parameters[node.get_fully_qualified_name()] = format_parameter_file(
            node.get_name(), {k: v for k, v in values.items() if v is not None})
    spool = BagSpool(path, recorded, parameters)
    for node in nodes:
        for pub in list(node.publishers):
            if pub.topic_name in recorded:
                _record_publisher(pub, spool, recorded[pub.topic_name])
    nodes[0].create_timer(0.5, spool.flush)
    return spool


def _record_publisher(pub, spool: BagSpool, type_name: str) -> None:
    publish = pub.publish
    name = pub.topic_name

    def recorded(msg) -> None:
        publish(msg)
        spool.capture(name, time.time_ns(), fields_of(msg, type_name))
    pub.publish = recorded


def take_option(argv: List[str], flag: str) -> Optional[str]:
    """Remove ``flag VALUE`` from ``argv``; return ``VALUE`` (``None`` without the flag)."""
    if flag not in argv:
        return None
    i = argv.index(flag)
    if i + 1 >= len(argv) or argv[i + 1].startswith('-'):
        raise ConfigurationError(f'{flag} needs a bag folder')
    value = argv[i + 1]
    del argv[i:i + 2]
    return value


def run_composed(prog: str, argv: List[str], build: Callable[[], List[Node]],
                 wire: Callable[[List[Node]], None], *, record: Optional[str],
                 recorded: Optional[Callable[[List[Node]], Dict[str, str]]] = None,
                 finished: Optional[Callable[[List[Node]], bool]] = None) -> int:
    """Build nodes in one process, wire them, spin; record and finalize; return the status.

    ``build()`` makes the nodes (after ``rclpy.init`` with ``argv``), ``wire(nodes)``
    puts the local bus on them; ``record``: the bag folder of a spool recording
    ``recorded(nodes)`` (default :data:`RECORDED_TOPICS`); ``finished(nodes)`` says,
    after a node ends its run (:class:`RunFinished`), whether the whole process is
    done (default: at the first).  Exit 2 with one line on unusable parameters; the
    bag is finalized however the process ends.
    """
    if record and os.path.exists(record):
        print(f'{prog}: error: bag {record} exists already; choose a new folder',
              file=sys.stderr)
        return 2
    quiet_lost_replies()
    rclpy.init(args=[prog] + argv)
    nodes: List[Node] = []
    spool: Optional[BagSpool] = None
    executor: Optional[SingleThreadedExecutor] = None
    try:
        nodes = build()
        wire(nodes)
        if record:
            spool = attach_spool(nodes, record, recorded(nodes) if recorded else None)
        executor = SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        while True:
            try:
                executor.spin()
                break
            except RunFinished:
                if finished is None or finished(nodes):
                    break
    except ConfigurationError as err:
        print(f'{prog}: error: {err}', file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():          # else: SIGINT shut the context down under a callback
            raise
    finally:
        ignore_stop_signals()           # a second Ctrl-C must not cut the bag short
        if spool is not None:
            spool.close()
            print(f'{prog}: recorded {spool.captured} messages to {record}', file=sys.stderr)
        close_executor(executor)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        ignore_stop_signals()
    return 0


def main(args=None) -> int:
    """Run the composed loop until SIGINT; exit 2 on unusable parameters."""
    argv = list(sys.argv[1:] if args is None else args)
    local = '--no-local-bus' not in argv
    argv = [a for a in argv if a not in ('--local-bus', '--no-local-bus')]
    try:
        record = take_option(argv, '--record')
    except ConfigurationError as err:
        print(f'afm-closed-loop: error: {err}', file=sys.stderr)
        return 2

    def build() -> List[Node]:
        # Downstream nodes first, so the stage's first measurement finds them.
        with shared_overrides():          # one command line for the four nodes
            factories = (InverseFilterNode, ControllerNode, ReferenceNode, StageSimNode)
            return [factory() for factory in factories]

    def wire(nodes: List[Node]) -> None:
        if local:
            publish_when_heard(nodes)
            LocalBus(nodes[0]).attach(nodes)
    return run_composed('afm-closed-loop', argv, build, wire, record=record)


if __name__ == '__main__':
    sys.exit(main())
