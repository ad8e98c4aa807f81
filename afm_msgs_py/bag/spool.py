"""Write a bag from a separate process, fed with values captured on the hot path.

For a loop composed in one process (``afm-closed-loop --record``): the loop's
publishers hand each message's fields (numbers and strings, no serialization)
to :meth:`BagSpool.capture`; every ``flush_period`` the batch goes through a
queue to a writer process (started with ``spawn``: no inherited DDS or BLAS
threads) that builds the CDR messages with the ``rosbags`` type store and
writes them with :class:`afm_msgs_py.bag.BagWriter`.  The serialization cost
(docs/benchmarks.md, choices in the code) is paid on the other core, not on the loop's.
"""

from __future__ import annotations

import multiprocessing
import os
import queue as queue_mod
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Tuple, Union

from afm_msgs_py.errors import BagError, BagExistsError

__all__ = ['BagSpool', 'fields_of']

_NS = 1_000_000_000


def fields_of(msg: Any, type_name: str) -> Tuple:
    """Return a message's fields as plain values (the spool's payload).

    ``PointStamped``/``Vector3Stamped``/``JointState`` by field; anything else
    serialized here (rare topics such as diagnostics).
    """
    h: Any = getattr(msg, 'header', None)
    if type_name == 'geometry_msgs/msg/PointStamped':
        return ('point', h.stamp.sec, h.stamp.nanosec, h.frame_id, msg.point.x, msg.point.y,
                msg.point.z)
    if type_name == 'geometry_msgs/msg/Vector3Stamped':
        return ('vector', h.stamp.sec, h.stamp.nanosec, h.frame_id, msg.vector.x, msg.vector.y,
                msg.vector.z)
    if type_name == 'sensor_msgs/msg/JointState':
        return ('joints', h.stamp.sec, h.stamp.nanosec, h.frame_id, tuple(msg.name),
                tuple(msg.position), tuple(msg.velocity), tuple(msg.effort))
    from rclpy.serialization import serialize_message
    return ('cdr', bytes(serialize_message(msg)))


def _cdr(store: Any, type_name: str, payload: Tuple) -> bytes:
    import numpy as np
    kind = payload[0]
    if kind == 'cdr':
        return payload[1]
    T = store.types
    header = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
        sec=payload[1], nanosec=payload[2]), frame_id=payload[3])
    if kind == 'point':
        msg = T[type_name](header=header, point=T['geometry_msgs/msg/Point'](
            x=payload[4], y=payload[5], z=payload[6]))
    elif kind == 'vector':
        msg = T[type_name](header=header, vector=T['geometry_msgs/msg/Vector3'](
            x=payload[4], y=payload[5], z=payload[6]))
    else:
        msg = T[type_name](header=header, name=list(payload[4]),
                           position=np.array(payload[5], dtype=float),
                           velocity=np.array(payload[6], dtype=float),
                           effort=np.array(payload[7], dtype=float))
    return bytes(store.serialize_cdr(msg, type_name))


def _writer_main(path: str, topics: Dict[str, str], parameters: Dict[str, str],
                 batches: Any, parent: int) -> None:
    """Body of the writer process: write batches until ``None`` or the parent is gone."""
    from afm_msgs_py.bag.schemas import typestore
    from afm_msgs_py.bag.writer import BagWriter
    store = typestore()
    with BagWriter(path) as bag:
        for name, type_name in topics.items():
            bag.add_topic(name, type_name)
        for node, text in parameters.items():
            bag.set_parameters(node, text)
        while True:
            try:
                batch = batches.get(timeout=1.0)
            except queue_mod.Empty:
                if os.getppid() != parent:      # the loop died: close what we have
                    return
                bag.flush_if_due()
                continue
            if batch is None:
                return
            for topic, log_ns, payload in batch:
                bag.write(topic, _cdr(store, topics[topic], payload), log_ns)
            bag.flush_if_due()


class BagSpool:
    """A bag written by a separate process from captured message fields.

    Parameters
    ----------
    path : str or Path
        Bag folder to create (must not exist).
    topics : mapping
        ``{topic: 'pkg/msg/Type'}`` of everything that will be captured.
    parameters : mapping, optional
        ``{node: params-file YAML}`` stored in the bag.
    """

    def __init__(self, path: Union[str, Path], topics: Mapping[str, str],
                 parameters: Optional[Mapping[str, str]] = None) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagExistsError(f'bag {self.path} exists already; choose a new folder '
                                 '(bags are never overwritten)')
        self.topics = dict(topics)
        self._batch: List[Tuple[str, int, Tuple]] = []
        self.captured = 0
        ctx = multiprocessing.get_context('spawn')
        self._queue = ctx.Queue(maxsize=256)
        self._proc = ctx.Process(target=_writer_main, name='afm-bag-spool', daemon=True,
                                 args=(str(self.path), self.topics, dict(parameters or {}),
                                       self._queue, os.getpid()))
        self._proc.start()

    def capture(self, topic: str, log_ns: int, payload: Tuple) -> None:
        """Queue one message (``payload`` from :func:`fields_of`) received at ``log_ns``."""
        self._batch.append((topic, log_ns, payload))
        self.captured += 1

    def flush(self) -> None:
        """Hand the captured batch to the writer process."""
        if self._batch:
            if not self._proc.is_alive():
                raise BagError(f'the writer process of bag {self.path} has stopped '
                               f'(exit code {self._proc.exitcode})')
            self._queue.put(self._batch)
            self._batch = []

    def close(self, timeout: float = 120.0) -> None:
        """Flush, let the writer finish the bag (summary, footer) and wait for it."""
        if self._proc.is_alive():
            self.flush()
            self._queue.put(None)
        self._proc.join(timeout)
        if self._proc.is_alive():
            self._proc.kill()
            raise BagError(f'the writer of bag {self.path} did not finish within {timeout} s')
        if self._proc.exitcode != 0:
            raise BagError(f'the writer of bag {self.path} failed (exit code '
                           f'{self._proc.exitcode})')
