"""A ring of relay processes: the floor under a lockstep loop's rate on this machine.

A lockstep step of the closed loop is a chain of three cross-process hops
(stage -> controller -> inverse filter -> stage).  This ring has the same
chain with no work in it: ``size`` processes, process ``i`` subscribing
``relay_ring/hop<i>`` and publishing ``relay_ring/hop<(i + 1) % size>``, with the
control path's message type (``geometry_msgs/PointStamped``), QoS (reliable,
keep-last 10) and :class:`~afm_msgs_py.ros.hotpath.HotPath` thread.
Process 0 sends a token round and counts laps; what a lap costs is what the
middleware, rclpy and the scheduler charge for the hops alone, so no node of
the loop can make a step cheaper than it.

Process 0 prints ``laps_per_second <rate>`` after ``--seconds`` of laps and
exits 0; the others run until SIGINT.  A token that does not come back within
0.5 s (a peer not matched yet) is sent again with the next generation number
in ``point.y``, and tokens of an older generation are dropped, so exactly one
circulates.

Used by ``afm-loop-bench``; run by hand as ``python -m
afm_stage_sim.bench.relay_ring --index I --size N``.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import List, Optional

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from afm_msgs_py import topics
from afm_msgs_py.ros.hotpath import StepGroup
from afm_msgs_py.ros.node import RunFinished, lean_events, spin_node

__all__ = ['RelayNode', 'main']

#: Laps before the timed ones (DDS matching and caches settle).
WARMUP_LAPS = 200


class RelayNode(Node):
    """One process of the ring; index 0 starts the token and times the laps."""

    def __init__(self, index: int, size: int, seconds: float) -> None:
        super().__init__(f'relay_ring_{index}')
        from geometry_msgs.msg import PointStamped
        self._msg_type = PointStamped
        self.step_group = StepGroup()
        self._index, self._seconds = index, seconds
        qos = QoSProfile(depth=topics.CONTROL_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        pub_events, sub_events = lean_events()
        self._pub = self.create_publisher(PointStamped, f'relay_ring/hop{(index + 1) % size}', qos,
                                          event_callbacks=pub_events)
        self.create_subscription(PointStamped, f'relay_ring/hop{index}', self._on_token, qos,
                                 event_callbacks=sub_events, callback_group=self.step_group)
        self._generation = 0.0
        self._laps = 0
        self._t0: Optional[float] = None
        if index == 0:
            self.create_timer(0.5, self._restart_if_lost)

    def _send(self, laps: float) -> None:
        msg = self._msg_type()
        msg.point.x, msg.point.y = laps, self._generation
        self._pub.publish(msg)

    def _restart_if_lost(self) -> None:
        if self._laps == 0:
            self._generation += 1.0
            self._send(0.0)

    def _on_token(self, msg) -> None:
        if self._index != 0:
            self._pub.publish(msg)
            return
        if msg.point.y != self._generation:
            return                                          # an older token: drop it
        self._laps += 1
        if self._laps == WARMUP_LAPS:
            self._t0 = time.monotonic()
        elif self._t0 is not None and time.monotonic() - self._t0 >= self._seconds:
            rate = (self._laps - WARMUP_LAPS) / (time.monotonic() - self._t0)
            print(f'laps_per_second {rate:.1f}', flush=True)
            raise RunFinished()
        self._send(float(self._laps))


def main(argv: Optional[List[str]] = None) -> int:
    """Run one process of the ring."""
    parser = argparse.ArgumentParser(prog='relay_ring', description=__doc__.split('\n')[0])
    parser.add_argument('--index', type=int, required=True, help='this process, 0 .. size-1')
    parser.add_argument('--size', type=int, required=True, help='processes in the ring, >= 2')
    parser.add_argument('--seconds', type=float, default=4.0, help='timed laps, s (index 0)')
    args = parser.parse_args(argv)
    if args.size < 2 or not 0 <= args.index < args.size or args.seconds <= 0:
        parser.error(f'need size >= 2, 0 <= index < size and seconds > 0; got size '
                     f'{args.size}, index {args.index}, seconds {args.seconds}')
    return spin_node(lambda: RelayNode(args.index, args.size, args.seconds), 'relay_ring')


if __name__ == '__main__':
    sys.exit(main())
