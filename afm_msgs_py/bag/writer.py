"""Write a rosbag2 bag folder with one MCAP file, through the ``mcap`` library.

Serialized (CDR) messages go in as they are: the writer never decodes.  Chunks
are closed and flushed to the file at least every ``flush_period`` seconds of
wall time, so a writer killed with SIGKILL loses at most that much; a clean
:meth:`BagWriter.close` writes the summary and footer that seeking readers use.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable, Dict, Mapping, Optional, Sequence, Union

from afm_msgs_py.bag import metadata as meta
from afm_msgs_py.bag.qos import dump_profiles, profile
from afm_msgs_py.bag.schemas import definition
from afm_msgs_py.errors import BagError, BagExistsError

__all__ = ['BagWriter', 'PARAMETERS_METADATA', 'COMPRESSIONS']

#: MCAP metadata record (and ``custom_data`` key) holding the run's parameters.
PARAMETERS_METADATA = 'afm_stage.parameters'
COMPRESSIONS = ('zstd', 'lz4', 'none')


class BagWriter:
    r"""A bag folder being written.

    Parameters
    ----------
    path : str or Path
        The bag folder to create; it must not exist (bags are never overwritten).
    compression : {'zstd', 'lz4', 'none'}
        MCAP chunk compression.
    flush_period : float
        Longest wall time, s, between chunk flushes (bounds what a SIGKILL loses).
    chunk_size : int
        A chunk is also closed when it holds this many bytes.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     folder = pathlib.Path(tmp) / 'run'
    ...     with BagWriter(folder) as bag:
    ...         bag.add_topic('/chatter', 'std_msgs/msg/String')
    ...         bag.write('/chatter', b'\x00\x01\x00\x00\x03\x00\x00\x00hi\x00', 1000)
    ...     sorted(p.name for p in folder.iterdir())
    ['metadata.yaml', 'run_0.mcap']
    """

    def __init__(self, path: Union[str, Path], *, compression: str = 'zstd',
                 flush_period: float = 0.5, chunk_size: int = 1 << 20,
                 clock: Callable[[], float] = time.monotonic) -> None:
        from mcap.writer import CompressionType, Writer

        if compression not in COMPRESSIONS:
            raise BagError(f'compression {compression!r} is not one of {", ".join(COMPRESSIONS)}')
        if not flush_period > 0.0:
            raise BagError(f'flush_period = {flush_period} s must be > 0')
        self.path = Path(path)
        if self.path.exists():
            raise BagExistsError(f'bag {self.path} exists already; choose a new folder '
                                 '(bags are never overwritten)')
        try:
            self.path.mkdir(parents=True)
        except OSError as err:
            raise BagError(f'cannot create bag folder {self.path}: {err}') from err
        self.file_name = f'{self.path.name}_0.mcap'
        self._file = open(self.path / self.file_name, 'wb')
        kind = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}[compression]
        # The data-section CRC lets a reader tell damage outside the chunks (metadata) too.
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=kind,
                            enable_data_crcs=True)
        self._mcap.start(profile='ros2', library='afm_stage')
        self._topics: Dict[str, meta.TopicRecord] = {}
        self._channels: Dict[str, int] = {}
        self._schemas: Dict[str, int] = {}
        self._custom: Dict[str, str] = {}
        self._start_ns: Optional[int] = None
        self._end_ns = 0
        self._clock = clock
        self._flush_period = float(flush_period)
        self._last_flush = clock()
        self._dirty = False
        self.closed = False
        self._write_metadata()

    # -- set-up ---------------------------------------------------------------------------
    def add_topic(self, name: str, type_name: str,
                  qos_profiles: Optional[Sequence[Mapping[str, object]]] = None) -> None:
        """Register a topic (``type_name`` as ``pkg/msg/Type``) with its offered QoS."""
        self._check_open()
        if name in self._channels:
            if self._topics[name].type != type_name:
                raise BagError(f'topic {name} is already recorded as {self._topics[name].type}, '
                               f'not {type_name}')
            return
        text, rihs = definition(type_name)
        if type_name not in self._schemas:
            self._schemas[type_name] = self._mcap.register_schema(
                name=type_name, encoding='ros2msg', data=text.encode())
        qos_yaml = dump_profiles(qos_profiles if qos_profiles is not None else [profile()])
        self._channels[name] = self._mcap.register_channel(
            topic=name, message_encoding='cdr', schema_id=self._schemas[type_name],
            metadata={'offered_qos_profiles': qos_yaml, 'topic_type_hash': rihs})
        self._topics[name] = meta.TopicRecord(name, type_name, qos_yaml, rihs)

    def set_parameters(self, node: str, parameters_yaml: str) -> None:
        """Store one node's effective parameters (a ROS params-file YAML) in the bag."""
        self._check_open()
        self._mcap.add_metadata(PARAMETERS_METADATA, {node: parameters_yaml})
        self._custom[f'{PARAMETERS_METADATA}.{node}'] = parameters_yaml
        self._dirty = True

    # -- data -----------------------------------------------------------------------------
    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """Append one serialized message received at ``log_time_ns``."""
        self._check_open()
        try:
            channel = self._channels[topic]
        except KeyError:
            raise BagError(f'topic {topic} was not added to the bag (add_topic first)') from None
        self._mcap.add_message(channel_id=channel, log_time=log_time_ns, data=data,
                               publish_time=log_time_ns if publish_time_ns is None
                               else publish_time_ns)
        self._topics[topic].count += 1
        if self._start_ns is None or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if log_time_ns > self._end_ns:
            self._end_ns = log_time_ns
        self._dirty = True
        self.flush_if_due()

    @property
    def message_count(self) -> int:
        """Return the number of messages written so far."""
        return sum(t.count for t in self._topics.values())

    def counts(self) -> Dict[str, int]:
        """Return ``{topic: messages written}``."""
        return {name: t.count for name, t in self._topics.items()}

    def flush_if_due(self) -> bool:
        """Flush if ``flush_period`` has passed since the last flush; return whether it did."""
        if self._dirty and self._clock() - self._last_flush >= self._flush_period:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk, write it out and refresh ``metadata.yaml``."""
        self._check_open()
        self._mcap.flush()
        self._write_metadata()
        self._last_flush = self._clock()
        self._dirty = False

    def close(self) -> None:
        """Write summary, footer and final ``metadata.yaml``; idempotent."""
        if self.closed:
            return
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': json.dumps(
            self._information(), sort_keys=False)})
        self._mcap.finish()
        self._file.close()
        self._write_metadata()
        self.closed = True

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- helpers --------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f'bag {self.path} is closed')

    def _information(self) -> Dict[str, object]:
        start = self._start_ns or 0
        return meta.bag_information(self.file_name, list(self._topics.values()), start,
                                    self._end_ns, self._custom)

    def _write_metadata(self) -> None:
        meta.write_metadata(self.path, self._information())
