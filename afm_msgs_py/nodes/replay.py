"""``replay``: publish a recorded bag into a live graph.

Two ways of pacing (``pace``):

* ``time``: messages go out with their recorded timing (log times), scaled by
  ``rate``, from ``start_offset`` seconds into the bag, optionally looping;
  with ``clock`` on, ``/clock`` carries the bag's timeline (like ``ros2 bag
  play --clock``).
* ``topic``: feed a recorded topic back into a lockstep graph: a recorded
  message stamped ``t`` is published when a message stamped ``t`` arrives on
  ``pace_topic`` (e.g. the recorded ``stage/field_command`` into a stage with
  changed parameters, paced by its ``stage/measurement``; or a recorded
  ``controller/reference`` into another controller).

Messages are published serialized, as recorded (never decoded), with the
contract's QoS (reliable, keep-last 10).  Use
``--ros-args -r old:=new`` to remap a recorded topic.  The node exits 0 at the
end of the bag (unless looping) and 2 with one line on a missing or
unreadable bag or an unknown topic.  Every chunk's CRC is checked before the
first publish: a bag the one verdict (:mod:`afm_msgs_py.bag.verdict`) calls damaged
exits 1 with one line naming the first finding, unless ``allow_damaged``, which plays
around it and logs what it skips.

Run: ``ros2 run afm_stage replay --ros-args -p bag:=bags/pi_model_crcs``.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from typing import Deque, Dict, Iterator, List, NoReturn, Optional

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from afm_msgs_py import convert, topics
from afm_msgs_py.bag import BagReader, RecordedMessage
from afm_msgs_py.bag.reader import stamp_of
from afm_msgs_py.errors import BagError
from afm_msgs_py.parameters import ParameterSpec
from afm_msgs_py.ros.node import (ConfigurationError, RunFinished, declare_schema, schema_values,
                                  spin_node, step_qos)

__all__ = ['ReplayNode', 'REPLAY_PARAMETERS', 'main']

#: Never replayed unless asked for by name: they describe the recording graph itself.
_SKIPPED = ('/parameter_events', '/rosout', '/clock')

REPLAY_PARAMETERS = (
    ParameterSpec('bag', '', 'bag folder (or .mcap file) to play; required'),
    ParameterSpec('allow_damaged', False, 'play a bag with damaged parts (failed CRCs), '
                  'skipping them, instead of refusing it (exit 1)'),
    ParameterSpec('topics', [''], 'recorded topics to publish ([""]: all but '
                  '/parameter_events, /rosout and /clock)'),
    ParameterSpec('rate', 1.0, 'playback speed factor (pace time), dimensionless',
                  low=1e-3, high=1e3),
    ParameterSpec('start_offset', 0.0, 'skip this much of the bag from its first message, s '
                  '(pace time)', low=0.0, high=1e7),
    ParameterSpec('delay', 0.0, 'wall seconds to wait before playing (after '
                  'start.subscribers are matched), s', low=0.0, high=3600.0),
    ParameterSpec('start.subscribers', 0, 'play (pace time) only once every replayed topic '
                  'has this many matched subscriptions (0: at once), so a listener started '
                  'with the replay sees the first message', low=0, high=1000),
    ParameterSpec('loop', False, 'start again at the end (pace time only)'),
    ParameterSpec('clock', False, 'publish /clock with the bag timeline (pace time)'),
    ParameterSpec('clock_frequency', 100.0, '/clock publication rate, Hz of wall time',
                  low=1.0, high=10000.0),
    ParameterSpec('pace', 'time', 'time: recorded timing; topic: one stamp per message '
                  'on pace_topic', choices=('time', 'topic')),
    ParameterSpec('pace_topic', topics.MEASUREMENT.name, 'geometry_msgs/PointStamped topic '
                  'that paces pace=topic (its header.stamp selects the recorded messages)'),
)


class ReplayNode(Node):
    """Publish a bag's messages; see the module docstring."""

    def _check_damage(self, allow: bool) -> None:
        """Verify every CRC before the first publish; refuse damage unless allowed."""
        from afm_msgs_py.bag.verdict import judge
        try:
            verdict = judge(self.reader)      # the verdict every reader gives
        except BagError as err:
            raise ConfigurationError(str(err)) from err
        if verdict.damaged and not allow:
            raise ConfigurationError(verdict.refusal(option='-p allow_damaged:=true'),
                                     exit_status=1)
        for line in verdict.findings():
            self.get_logger().warn(f'damaged, skipped: {line[len("DAMAGED "):]}')

    def __init__(self, **kwargs) -> None:
        super().__init__('replay', **kwargs)
        declare_schema(self, REPLAY_PARAMETERS)
        v = schema_values(self, REPLAY_PARAMETERS)
        if not v['bag']:
            raise ConfigurationError('parameter bag is required: the bag folder to play '
                                     '(e.g. -p bag:=bags/pi_model_crcs)')
        try:
            self.reader = BagReader(str(v['bag']))
        except BagError as err:
            raise ConfigurationError(str(err)) from err
        if self.reader.problem:
            self.get_logger().warn(self.reader.problem)
        self._check_damage(bool(v['allow_damaged']))
        asked = [t for t in v['topics'] if t]  # type: ignore[attr-defined]
        names = asked or [t for t in self.reader.topics if t not in _SKIPPED]
        unknown = [t for t in names if t not in self.reader.topics]
        if unknown:
            raise ConfigurationError(f'bag {v["bag"]} has no topic {", ".join(unknown)}; it '
                                     f'has: {", ".join(sorted(self.reader.topics))}')
        if not names or not any(self.reader.counts[t] for t in names):
            raise ConfigurationError(f'bag {v["bag"]} has no messages on '
                                     f'{", ".join(names) or "any topic"}')
        self.topics = names
        self.rate = float(v['rate'])  # type: ignore[arg-type]
        self.loop = bool(v['loop'])
        self.offset_ns = int(float(v['start_offset']) * 1e9)  # type: ignore[arg-type]
        self._delay_ns = int(float(v['delay']) * 1e9)  # type: ignore[arg-type]
        self._need = int(v['start.subscribers'])  # type: ignore[call-overload]
        self._started = False
        step_pub, qos = step_qos()
        self._pubs = {}
        for t in names:
            try:
                msg_class = topics.message_class(self.reader.topics[t])
            except (ModuleNotFoundError, AttributeError, ValueError) as err:
                raise ConfigurationError(f'cannot publish {t}: its type '
                                         f'{self.reader.topics[t]} is not installed here '
                                         f'({err}); leave it out with -p topics:=[...]') from err
            self._pubs[t] = self.create_publisher(msg_class, t, step_pub)
        self.published = 0
        self._pace = v['pace']
        if self._pace == 'topic':
            self._by_stamp: Dict[int, List[RecordedMessage]] = {}
            try:
                for msg in self.reader.messages(names):
                    self._by_stamp.setdefault(stamp_of(msg.data), []).append(msg)
            except BagError as err:
                raise ConfigurationError(f'pace topic needs stamped messages: {err}') from err
            self._last_stamp = max(self._by_stamp)
            self.create_subscription(topics.MEASUREMENT.message_class(), str(v['pace_topic']),
                                     self._on_pace, qos)
        else:
            self._clock_pub = self.create_publisher(
                topics.CLOCK.message_class(), topics.CLOCK.name,
                QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)) \
                if v['clock'] else None
            self.create_timer(0.001, self._tick)
            if self._clock_pub is not None:
                self.create_timer(1.0 / float(v['clock_frequency']),  # type: ignore[arg-type]
                                  self._publish_clock)
        self.get_logger().info(f'replay ready: {self.reader.path}, {len(names)} topics, '
                               f'pace {self._pace}')

    # -- pace = time ----------------------------------------------------------------------
    def _start(self) -> None:
        self._started = True
        self._stream: Iterator[RecordedMessage] = iter(self.reader.messages(self.topics))
        self._ahead: Deque[RecordedMessage] = deque()
        first = self._peek()
        if first is None:
            raise ConfigurationError('the bag has no messages to replay')
        self._bag_zero = first.log_time + self.offset_ns
        self._wall_zero = time.monotonic_ns() + self._delay_ns
        self._delay_ns = 0                       # a loop starts again at once

    def _peek(self) -> Optional[RecordedMessage]:
        if not self._ahead:
            nxt = next(self._stream, None)
            if nxt is None:
                return None
            self._ahead.append(nxt)
        return self._ahead[0]

    def _bag_now(self) -> int:
        return self._bag_zero + int(max(0, time.monotonic_ns() - self._wall_zero) * self.rate)

    def _tick(self) -> None:
        if not self._started:
            if any(pub.get_subscription_count() < self._need for pub in self._pubs.values()):
                return
            self._start()
        if time.monotonic_ns() < self._wall_zero:       # still in the start delay
            return
        now = self._bag_now()
        while True:
            msg = self._peek()
            if msg is None:
                if self.loop:
                    self._start()
                    return
                self._finish()
            if msg.log_time < self._bag_zero:          # before start_offset
                self._ahead.popleft()
                continue
            if msg.log_time > now:
                return
            self._ahead.popleft()
            self._pubs[msg.topic].publish(msg.data)
            self.published += 1

    def _publish_clock(self) -> None:
        assert self._clock_pub is not None
        if not self._started:
            return
        self._clock_pub.publish(convert.clock(max(0, self._bag_now())))

    # -- pace = topic ---------------------------------------------------------------------
    def _on_pace(self, msg) -> None:
        ns = convert.stamp_ns(msg.header)
        for recorded in self._by_stamp.pop(ns, ()):
            self._pubs[recorded.topic].publish(recorded.data)
            self.published += 1
        if ns >= self._last_stamp:
            self._finish()

    def _finish(self) -> NoReturn:
        # Leave only once every subscriber has the last messages.
        for pub in self._pubs.values():
            pub.wait_for_all_acked(Duration(seconds=2.0))
        self.get_logger().info(f'replay done: {self.published} messages')
        raise RunFinished()


def main(args=None) -> int:
    """Play until the bag ends or SIGINT; exit 2 with a message on a bad bag."""
    return spin_node(ReplayNode, 'replay', args)


if __name__ == '__main__':
    sys.exit(main())
