"""Read a bag folder (or a bare ``.mcap``), complete or cut short by a kill.

The reader streams the MCAP file record by record with the ``mcap`` library's
:class:`mcap.stream_reader.StreamReader`, so a file without summary and footer
(its recorder was killed) reads up to its last complete chunk, and
:attr:`BagReader.complete` says which case it is.  Messages come in file order
(the order they were recorded).  Decoding uses the ``rosbags`` CDR
deserializer of the Jazzy type store.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, NamedTuple, Optional, Tuple, Union

from afm_msgs_py.bag import metadata as meta
from afm_msgs_py.bag.schemas import typestore
from afm_msgs_py.bag.verify import Damage, McapWalk
from afm_msgs_py.bag.writer import PARAMETERS_METADATA
from afm_msgs_py.errors import BagError

__all__ = ['BagReader', 'RecordedMessage', 'stamp_of', 'x_after_header', 'x_offset',
           'names_block', 'positions_named', 'positions_layout']

_STAMP = struct.Struct('<iI')


class RecordedMessage(NamedTuple):
    """One recorded message: topic, type, log and publish times (ns), CDR bytes."""

    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes


def stamp_of(data: bytes) -> int:
    """Return ``header.stamp`` (ns) of a CDR message whose first field is a Header.

    Every stamped type of the contract (``*Stamped``, ``JointState``,
    ``rosgraph_msgs/Clock``) starts with the stamp right after the 4-byte CDR
    encapsulation, so it is read without decoding the message.
    """
    if len(data) < 12 or data[1] not in (0, 1):
        raise BagError('message is too short or not CDR-encoded; expected a stamped message')
    fmt = _STAMP if data[1] == 1 else struct.Struct('>iI')
    sec, nsec = fmt.unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


_DOUBLE = {1: struct.Struct('<d'), 0: struct.Struct('>d')}
_UINT = {1: struct.Struct('<I'), 0: struct.Struct('>I')}


def x_after_header(data: bytes) -> float:
    """Return the first float64 after the Header of a CDR message (``point.x``, ``vector.x``).

    ``PointStamped`` and ``Vector3Stamped`` are ``Header`` (stamp, ``frame_id``
    string) followed by three doubles; CDR aligns the first double to 8 bytes of
    the payload after the string.  Reading it directly is much faster than a
    full decode, which dominated ``afm-compare`` (docs/benchmarks.md); the
    tests check it against the ``rosbags`` deserializer.
    """
    little = data[1]
    if len(data) < 24 or little not in (0, 1):
        raise BagError('message is too short or not CDR-encoded; expected a stamped message')
    offset = x_offset(data)
    if offset + 8 > len(data):
        raise BagError('message is too short for a stamped 3-vector')
    return _DOUBLE[little].unpack_from(data, offset)[0]


def x_offset(data: bytes) -> int:
    """Return where the first float64 after the Header of a CDR message starts."""
    length, = _UINT[data[1]].unpack_from(data, 12)
    return 4 + ((12 + length + 7) // 8) * 8        # payload offset after the string, 8-aligned


def names_block(names: Iterable[str]) -> bytes:
    """Return the little-endian CDR of a string sequence (as it follows a 4-aligned offset)."""
    # Count, then each string as length (with its NUL), bytes, NUL, padded to 4.
    names = list(names)
    out = bytearray(struct.pack('<I', len(names)))
    for name in names:
        raw = name.encode() + b'\x00'
        out += struct.pack('<I', len(raw)) + raw
        out += b'\x00' * (-len(out) % 4)
    return bytes(out)


def positions_named(data: bytes, block: bytes, count: int) -> Optional[tuple]:
    """Return ``position`` of a CDR ``sensor_msgs/JointState`` if its names are ``block``.

    ``block`` is :func:`names_block` of the expected names (``count`` of
    them).  The truth topic's names are fixed by the contract, so a
    recorded sample is its header, that block and ``count`` doubles; this reads
    them without a full decode (a large part of :func:`read_run`'s time,
    docs/benchmarks.md).  Anything else -- other names or order, big endian, another
    length -- returns ``None`` and the caller decodes.  Tested against the
    ``rosbags`` deserializer.
    """
    layout = positions_layout(data, block)
    if layout is None:
        return None
    at_count, first = layout
    if _UINT[1].unpack_from(data, at_count)[0] != count or first + 8 * count > len(data):
        return None
    return struct.unpack_from(f'<{count}d', data, first)


def positions_layout(data: bytes, block: bytes) -> Optional[Tuple[int, int]]:
    """Return offsets ``(count, first double)`` of ``position`` in a CDR ``JointState``.

    ``None`` unless it is little endian and the names after the header are
    exactly ``block`` (:func:`names_block`).
    """
    if len(data) < 16 or data[1] != 1:
        return None
    length, = _UINT[1].unpack_from(data, 12)
    start = 4 + ((12 + length + 3) // 4) * 4          # names: 4-aligned after frame_id
    end = start + len(block)
    if data[start:end] != block or end + 4 > len(data):
        return None
    return end, 4 + ((end + 7) // 8) * 8      # doubles: 8-aligned after the count (payload)


class BagReader:
    """A recorded bag.

    Parameters
    ----------
    path : str or Path
        A rosbag2 bag folder (``metadata.yaml`` + ``.mcap``) or an ``.mcap`` file.

    Raises
    ------
    BagError
        The path is missing, holds no MCAP file, or the file is not MCAP.
    """

    def __init__(self, path: Union[str, Path]) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f'bag {self.path} does not exist')
        if self.path.is_dir():
            self.metadata, self._metadata_problem = meta.load_metadata(self.path)
            listed = (self.metadata or {}).get('relative_file_paths')
            files = [self.path / str(f) for f in (listed if isinstance(listed, list) else [])]
            files = [f for f in files if f.exists()] or sorted(self.path.glob('*.mcap'))
            if not files:
                raise BagError(f'bag folder {self.path} holds no .mcap file; expected a rosbag2 '
                               'bag folder with metadata.yaml and <name>_0.mcap')
            self.file = files[0]
        else:
            self.metadata, self._metadata_problem = None, None
            self.file = self.path
        self.topics: Dict[str, str] = {}
        self.counts: Dict[str, int] = {}
        self.qos: Dict[str, str] = {}
        self.records: Dict[str, List[Dict[str, str]]] = {}
        self.profile = ''
        self.complete = False
        self.problem: Optional[str] = None
        self._damage: Optional[List[Damage]] = None
        self._missing_crcs: List[str] = []
        self._origin: Optional[int] = None
        self._read_from_summary = self._read_summary()
        if not self._read_from_summary:
            for _ in self._scan(None, with_data=False):
                pass

    def _read_summary(self) -> bool:
        """Take topics, counts and metadata from a complete file's summary; False if none."""
        from mcap.exceptions import McapError
        from mcap.reader import SeekingReader
        check = McapWalk(self.file)
        try:
            intact = check.summary_intact()
        except OSError:
            return False
        if not intact:
            return False
        try:
            with open(self.file, 'rb') as f:
                reader = SeekingReader(f)
                summary = reader.get_summary()
                if summary is None or summary.statistics is None:
                    return False
                self.profile = reader.get_header().profile
                for channel_id, channel in summary.channels.items():
                    schema = summary.schemas.get(channel.schema_id)
                    self.topics.setdefault(channel.topic, schema.name if schema else '')
                    self.counts[channel.topic] = self.counts.get(channel.topic, 0) + \
                        summary.statistics.channel_message_counts.get(channel_id, 0)
                    self.qos.setdefault(channel.topic,
                                        channel.metadata.get('offered_qos_profiles', ''))
                for record in reader.iter_metadata():
                    self.records.setdefault(record.name, []).append(dict(record.metadata))
        except (McapError, struct.error, EOFError, ValueError, OSError):
            self.topics.clear()
            self.counts.clear()
            self.qos.clear()
            self.records.clear()
            return False
        self.complete = True
        return True

    # -- scanning -------------------------------------------------------------------------
    def _scan(self, wanted: Optional[Iterable[str]],
              with_data: bool = True) -> Iterator[RecordedMessage]:
        from mcap.records import Channel, Header, Message, Metadata, Schema

        wanted_set = set(wanted) if wanted is not None else None
        schemas: Dict[int, str] = {}
        channels: Dict[int, tuple] = {}
        first = not with_data
        walk = McapWalk(self.file)
        unknown: Dict[int, int] = {}             # messages per channel no record names
        for record in walk.records():
            if isinstance(record, Message):
                if record.channel_id not in channels:
                    # Its Channel record went with a damaged chunk: the summary's, if any.
                    known = walk.summary_channel(record.channel_id)
                    if known is None:
                        unknown[record.channel_id] = unknown.get(record.channel_id, 0) + 1
                        continue
                    schema_name = known[1].name if known[1] is not None else ''
                    channels[record.channel_id] = (known[0].topic, schema_name)
                    if first:
                        self.topics.setdefault(known[0].topic, schema_name)
                        self.counts.setdefault(known[0].topic, 0)
                        self.qos.setdefault(known[0].topic, known[0].metadata.get(
                            'offered_qos_profiles', ''))
                topic, type_name = channels[record.channel_id]
                if first:
                    self.counts[topic] = self.counts.get(topic, 0) + 1
                elif wanted_set is None or topic in wanted_set:
                    yield RecordedMessage(topic, type_name, record.log_time,
                                          record.publish_time, record.data)
            elif isinstance(record, Channel):
                type_name = schemas.get(record.schema_id, '')
                channels[record.id] = (record.topic, type_name)
                if first:
                    self.topics.setdefault(record.topic, type_name)
                    self.counts.setdefault(record.topic, 0)
                    self.qos.setdefault(record.topic, record.metadata.get(
                        'offered_qos_profiles', ''))
            elif isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Metadata) and first:
                self.records.setdefault(record.name, []).append(dict(record.metadata))
            elif isinstance(record, Header) and first:
                self.profile = record.profile
        # Only a pass that ran to the end knows all the damage.
        self._damage = list(walk.damage)
        if unknown:
            at = min((d.offset for d in self._damage), default=0)
            self._damage.append(Damage(
                'channel', at, 0, f'messages of channel {", ".join(map(str, sorted(unknown)))} '
                'whose Channel record was lost with the damage above and no intact summary '
                'names: skipped', lost={f'channel {c}': n for c, n in unknown.items()}))
        self._missing_crcs = walk.missing_crcs
        if first:
            self.complete = walk.has_footer and not walk.cut_short
            if walk.cut_short:
                self.problem = (f'{self.file.name} ends early (byte {walk.cut_at:,} of '
                                f'{self.file.stat().st_size:,} begins a partial record): the '
                                'recording was cut short; messages up to the last complete '
                                'chunk are read')
            elif not walk.has_footer and walk.data_end:
                self.problem = (f'{self.file.name} ends in its summary (after the Data End '
                                'record): every message is there, the index is not')
            elif not walk.has_footer:
                self.problem = f'{self.file.name} has no footer: the recording was cut short'

    def verify(self) -> List[Damage]:
        """Check every CRC of the file (one pass); return the damaged parts found.

        A bag cut short by a killed recorder is not damaged (:attr:`complete` is
        False and :attr:`problem` says so); damage is what lies *between*
        readable parts, or a summary that fails its CRC.
        """
        if self._damage is None:
            for _ in self._scan([]):
                pass
        return list(self._damage or [])

    @property
    def metadata_problem(self) -> Optional[str]:
        """Return why a bag folder's ``metadata.yaml`` fails rosbag2, or ``None``.

        Missing, empty, not YAML, not the rosbag2 layout, or (a complete bag whose
        summary holds) counts that disagree with the ``.mcap``'s.  The messages are
        read from the ``.mcap`` either way; ``afm-bag reindex`` rewrites the file.
        """
        if self._metadata_problem or self.metadata is None or not self._read_from_summary:
            return self._metadata_problem
        listed = self.metadata.get('relative_file_paths')
        if not isinstance(listed, list) or self.file.name not in [str(f) for f in listed]:
            return f'metadata.yaml does not list {self.file.name} in relative_file_paths'
        said = self.metadata.get('message_count')
        if said != self.message_count:
            return (f'metadata.yaml says {said} messages, {self.file.name} holds '
                    f'{self.message_count:,}')
        entries = self.metadata.get('topics_with_message_count')
        named: Dict[str, Tuple[object, object]] = {}
        for entry in entries if isinstance(entries, list) else []:
            topic = entry.get('topic_metadata') if isinstance(entry, dict) else None
            if not isinstance(topic, dict):
                return 'metadata.yaml has a topics_with_message_count entry without topic_metadata'
            named[str(topic.get('name'))] = (topic.get('type'), entry.get('message_count'))
        held = {t: (self.topics[t], self.counts.get(t, 0)) for t in self.topics}
        for topic in sorted(set(named) | set(held)):
            if named.get(topic) != held.get(topic):
                return (f'metadata.yaml lists {topic} as {named.get(topic, "absent")}, '
                        f'{self.file.name} holds {held.get(topic, "none")} (type, messages)')
        return None

    def missing_crcs(self) -> List[str]:
        """Return the parts of the file without a CRC (unverified), one line each."""
        self.verify()
        return list(self._missing_crcs)

    def origin_ns(self) -> int:
        """Return the log time the bag begins at (0 if empty): the report's t = 0.

        The first intact message's, or a damaged part's before it (damage in the
        first chunk does not move the bag's start).
        """
        if self._origin is None:
            first = next((m.log_time for m in self._scan(None)), None)
            starts = [d.start_ns for d in self.verify() if d.start_ns is not None]
            self._origin = min(starts + ([first] if first is not None else []), default=0)
        return self._origin

    def messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[RecordedMessage]:
        """Yield the recorded messages, all or those of some topics, in file order."""
        if topics is not None:
            topics = list(topics)
            missing = [t for t in topics if t not in self.topics]
            if missing:
                raise BagError(f'bag {self.path} has no topic {", ".join(missing)}; it has: '
                               f'{", ".join(sorted(self.topics)) or "none"}')
        return self._scan(topics)

    def decode(self, message: RecordedMessage) -> Any:
        """Return the message decoded (a ``rosbags`` dataclass with the ROS field names)."""
        try:
            return typestore().deserialize_cdr(message.data, message.type)
        except Exception as err:  # rosbags raises several types for bad bytes
            raise BagError(f'cannot decode a {message.type} message on {message.topic}: '
                           f'{err}') from err

    @property
    def message_count(self) -> int:
        """Return the number of readable messages."""
        return sum(self.counts.values())

    def parameters(self) -> Dict[str, str]:
        """Return ``{node: params-file YAML}`` of the run, as the recorder stored it."""
        out: Dict[str, str] = {}
        for record in self.records.get(PARAMETERS_METADATA, []):
            out.update(record)
        return out

    def describe(self) -> str:
        """Return a ``ros2 bag info``-like summary."""
        state = 'complete' if self.complete else 'CUT SHORT'
        if self.verify():
            state += ', DAMAGED'
        lines = [f'bag:      {self.path}', f'file:     {self.file.name} (profile '
                 f'{self.profile or "?"}, {state})',
                 'messages: {}']
        if self.problem:
            lines.append(f'note:     {self.problem}')
        damage = self.verify()
        for d in damage:
            lines.append(f'DAMAGED:  {d.describe(self.origin_ns())}')
        for missing in self.missing_crcs():
            lines.append(f'NO CRC:   {missing}')
        if self.metadata_problem:
            lines.append(f'DAMAGED:  {self.metadata_problem} (afm-bag reindex rewrites it)')
        if damage:
            lines.append('          (counts below: the intact messages)')
        counts = dict(self.counts)
        if self._read_from_summary:
            for d in damage:
                for topic, n in (d.lost or {}).items():
                    counts[topic] = counts.get(topic, 0) - n
        lines[2] = lines[2].format(sum(counts.values()))
        for topic in sorted(self.topics):
            lines.append(f'  {topic:<28} {self.topics[topic]:<38} {counts[topic]:>8}')
        params = self.parameters()
        if params:
            lines.append(f'parameters of: {", ".join(sorted(params))}')
        return '\n'.join(lines)
