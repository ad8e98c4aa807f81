"""Walk an MCAP file record by record, checking every CRC it carries, and read around damage.

MCAP frames each record as ``opcode (u8) | length (u64, little endian) | body``
after an 8-byte magic.  Three checksums guard the data (MCAP specification,
"Chunk", "Data End" and "Footer" records):

- each chunk carries ``uncompressed_crc``, the CRC-32 of its decompressed records;
- the Data End record carries ``data_section_crc``, the CRC-32 of every byte from
  the start of the file up to the Data End record (0 when the writer did not
  compute it);
- the footer carries ``summary_crc``, the CRC-32 from the start of the summary
  through the footer's ``summary_offset_start`` field.

:class:`McapWalk` yields the records of the intact parts -- the records inside
each chunk whose CRC holds, and the records between chunks -- and collects a
:class:`Damage` for each part it had to skip: a chunk whose bytes do not
decompress or fail their CRC, bytes that frame no record (the walk then
re-synchronises on the next chunk whose CRC holds), a damaged summary or
data-section CRC.  A file without footer (its writer was killed) ends early;
that is :attr:`McapWalk.cut_short`, not damage; one cut after its Data End record (in
the summary) holds every message (:attr:`McapWalk.data_end`).  A CRC of 0 means "not computed":
what it would guard is unverified, listed by :attr:`McapWalk.missing_crcs`.  What a
damaged chunk held -- its time span and its messages per topic -- comes from the
message-index records that follow it, or from the chunk indexes of an intact summary.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Tuple, Union

from afm_msgs_py.errors import BagError

__all__ = ['Damage', 'McapWalk', 'MAGIC']

MAGIC = b'\x89MCAP0\r\n'
_HEAD = struct.Struct('<BQ')
_CHUNK_HEAD = struct.Struct('<QQQII')      # start, end, uncompressed size, crc, len(compression)
_MESSAGE_HEAD = struct.Struct('<HIQQ')     # channel, sequence, log time, publish time
_FOOTER_LEN = 1 + 8 + 20
_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _MESSAGE_INDEX = 0x03, 0x04, 0x05, 0x06, 0x07
_CHUNK_INDEX, _ATTACHMENT, _METADATA, _DATA_END, _FOOTER = 0x08, 0x09, 0x0C, 0x0F, 0x02
_HEADER = 0x01
#: Records a data section may hold (the summary's kinds end the walk).
_DATA_OPCODES = {_HEADER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _MESSAGE_INDEX, _ATTACHMENT,
                 _METADATA, _DATA_END}
_COMPRESSIONS = ('', 'zstd', 'lz4')


@dataclass
class Damage:
    """One damaged part of an MCAP file: where it is, what it held, why it was skipped.

    Attributes
    ----------
    kind : str
        ``'chunk'`` (a chunk that fails to decompress or its CRC), ``'bytes'``
        (bytes that frame no record), ``'channel'`` (intact messages of a channel
        whose Channel record was lost with damage, and no intact summary names
        it: skipped), ``'summary'`` (summary CRC mismatch: the
        index is not used; no message is lost) or ``'data section'`` (the
        data-section CRC fails although every chunk holds: damage outside the
        chunks, in metadata or message indexes).
    offset, length : int
        Byte range in the file.
    start_ns, end_ns : int or None
        Log-time span of the messages lost (from the chunk's header or index,
        else the neighbouring intact chunks), ns; ``None`` when unknown.
    lost : dict or None
        Messages lost per topic (from the message indexes); ``None`` when unknown.
    reason : str
        What the check found.
    """

    kind: str
    offset: int
    length: int
    reason: str
    start_ns: Optional[int] = None
    end_ns: Optional[int] = None
    lost: Optional[Dict[str, int]] = None

    @property
    def loses_messages(self) -> bool:
        """Whether messages were skipped (summary-only damage loses none)."""
        return self.kind in ('chunk', 'bytes', 'channel')

    @property
    def lost_messages(self) -> Optional[int]:
        """Return the number of messages lost, or ``None`` when unknown."""
        return None if self.lost is None else sum(self.lost.values())

    def describe(self, origin_ns: int = 0, clock: str = 'log time') -> str:
        """Return one line: what, where, the time span (s after ``origin_ns``), what was lost.

        ``clock`` names the time ``start_ns`` and ``end_ns`` are on: the bag's log
        time (a recorder's receive time), or a run's simulated time.
        """
        text = f'{self.kind} at byte {self.offset:,} ({self.length:,} bytes): {self.reason}'
        if not self.loses_messages:
            return text
        if self.start_ns is not None and self.end_ns is not None:
            text += (f'; {clock} t = {(self.start_ns - origin_ns) / 1e9:.3f} .. '
                     f'{(self.end_ns - origin_ns) / 1e9:.3f} s')
        if self.lost is None:
            text += '; messages lost: unknown'
        else:
            per_topic = ', '.join(f'{t} {n:,}' for t, n in sorted(self.lost.items()))
            text += f'; {self.lost_messages:,} messages lost ({per_topic})'
        return text


@dataclass
class _Summary:
    start: int = 0                         # byte offset of the summary section, 0 if none
    intact: bool = False
    chunk_indexes: List[Any] = field(default_factory=list)
    channels: Dict[int, str] = field(default_factory=dict)
    channel_records: Dict[int, Any] = field(default_factory=dict)
    schema_records: Dict[int, Any] = field(default_factory=dict)


class McapWalk:
    r"""One pass over an MCAP file's intact records, collecting what is damaged.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from afm_msgs_py.bag import BagWriter
    >>> tmp = tempfile.TemporaryDirectory()
    >>> folder = pathlib.Path(tmp.name) / 'b'
    >>> with BagWriter(folder) as bag:
    ...     bag.add_topic('/t', 'std_msgs/msg/String')
    ...     bag.write('/t', b'\\x00\\x01\\x00\\x00\\x02\\x00\\x00\\x00a\\x00', 1)
    >>> walk = McapWalk(next(folder.glob('*.mcap')))
    >>> sum(1 for r in walk.records() if type(r).__name__ == 'Message'), walk.damage
    (1, [])
    >>> tmp.cleanup()
    """

    def __init__(self, path: Union[str, Path]) -> None:
        self.path = Path(path)
        self.damage: List[Damage] = []
        self.cut_short = False
        self.cut_at: Optional[int] = None         # where a cut-short file's last record began
        self.has_footer = False
        self.data_end = False                     # the Data End record was met
        self.channels: Dict[int, str] = {}        # channel id -> topic, as met
        self._summary = _Summary()
        self._summary_crc = True                  # the summary carries a CRC (or is absent)
        self._data_crc: Optional[bool] = None     # the Data End's CRC present, once met
        self._chunks = [0, 0]                     # chunks met, of them without a CRC

    @property
    def missing_crcs(self) -> List[str]:
        """Return what the file leaves unverified: each part whose CRC is 0 (not computed).

        Known after :meth:`records` ran to the end.  Without the data-section CRC a
        flipped byte in a stored parameter, a message index or a chunk's times passes
        unseen; without a chunk's, one in its messages.
        """
        missing = []
        if self._data_crc is False:
            missing.append('the data section has no CRC (data_section_crc 0): damage in '
                           'stored parameters, message indexes and chunk times is not seen')
        met, without = self._chunks
        if without:
            missing.append(f'{without:,} of {met:,} chunks have no CRC (uncompressed_crc 0)')
        if not self._summary_crc:
            missing.append('the summary has no CRC (summary_crc 0)')
        return missing

    # -- the pass -------------------------------------------------------------------------
    def records(self) -> Iterator[Any]:
        """Yield the intact records in file order, chunks opened (``mcap.records`` objects).

        Raises
        ------
        BagError
            The file does not start with the MCAP magic.
        """
        self.damage = []
        self.cut_short = False
        self.data_end = False
        self._data_crc, self._chunks = None, [0, 0]
        with open(self.path, 'rb') as f:
            size = f.seek(0, 2)
            if size < len(MAGIC):
                # A writer killed before its first record: cut short, holding nothing.
                f.seek(0)
                if MAGIC.startswith(f.read()):
                    self.cut_short, self.cut_at = True, 0
                    return
                raise BagError(f'{self.path} is not an MCAP file (no MCAP magic); expected '
                               'a bag written by the recorder, afm-sim or rosbag2 (mcap '
                               'storage)')
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
                if data[:8] != MAGIC:
                    raise BagError(f'{self.path} is not an MCAP file (no MCAP magic); expected '
                                   'a bag written by the recorder, afm-sim or rosbag2 (mcap '
                                   'storage)')
                view = memoryview(data)
                try:
                    self._read_footer(view)
                    yield from self._walk(view)
                finally:
                    view.release()

    def _read_footer(self, data: memoryview) -> None:
        self._summary = _Summary()
        self._summary_crc = True
        self.has_footer = False
        size = len(data)
        if size < 8 + _FOOTER_LEN + 8 or bytes(data[size - 8:]) != MAGIC:
            return
        at = size - 8 - _FOOTER_LEN
        opcode, length = _HEAD.unpack_from(data, at)
        if opcode != _FOOTER or length != 20:
            return
        self.has_footer = True
        start, _, crc = struct.unpack_from('<QQI', data, at + 9)
        if start == 0:
            return
        if not 8 <= start <= at:
            self.damage.append(Damage('summary', at, _FOOTER_LEN, 'the footer points outside '
                                      'the file; the summary is not used'))
            return
        self._summary.start = start
        self._summary_crc = crc != 0
        if crc and zlib.crc32(data[start:size - 8 - 4]) != crc:
            self.damage.append(Damage('summary', start, size - start, 'summary CRC mismatch; '
                                      'the summary is not used and the messages are counted '
                                      'from the data'))
            return
        try:
            self._read_summary_records(data, start, at)
        except Exception as err:  # noqa: B902 - a summary without CRC may hold anything
            self.damage.append(Damage('summary', start, size - start, 'the summary does not '
                                      f'parse ({type(err).__name__}); it is not used'))
            self._summary = _Summary(start=start)
            return
        self._summary.intact = True

    def summary_intact(self) -> bool:
        """Check the footer and the summary's CRC only (no pass over the data)."""
        self.damage = []
        with open(self.path, 'rb') as f:
            if f.seek(0, 2) < len(MAGIC):
                return False
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
                view = memoryview(data)
                try:
                    self._read_footer(view)
                finally:
                    view.release()
        return self._summary.intact

    def summary_channel(self, channel_id: int) -> Optional[Tuple[Any, Any]]:
        """Return ``(Channel, Schema or None)`` of ``channel_id`` from an intact summary.

        The summary repeats the Channel and Schema records, which a writer put in
        the first chunk: with that chunk damaged, they are known from here only.
        """
        if not self._summary.intact or channel_id not in self._summary.channel_records:
            return None
        channel = self._summary.channel_records[channel_id]
        return channel, self._summary.schema_records.get(channel.schema_id)

    def _read_summary_records(self, data: memoryview, start: int, end: int) -> None:
        from mcap.records import Channel, ChunkIndex, Schema
        pos = start
        while pos + 9 <= end:
            opcode, length = _HEAD.unpack_from(data, pos)
            body = data[pos + 9:pos + 9 + length]
            if opcode == _CHUNK_INDEX:
                self._summary.chunk_indexes.append(ChunkIndex.read(_stream(body)))
            elif opcode == _CHANNEL:
                channel = Channel.read(_stream(body))
                self._summary.channels[channel.id] = channel.topic
                self._summary.channel_records[channel.id] = channel
            elif opcode == _SCHEMA:
                schema = Schema.read(_stream(body))
                self._summary.schema_records[schema.id] = schema
            pos += 9 + length

    def _walk(self, data: memoryview) -> Iterator[Any]:
        from mcap.records import DataEnd
        end = self._summary.start or (len(data) - 8 - _FOOTER_LEN if self.has_footer else
                                      len(data))
        pos = 8
        last_good_end: Optional[int] = None      # log time ending the last intact chunk
        open_damage: List[Damage] = []           # damage awaiting the next intact chunk's start
        counting: Optional[Damage] = None        # damaged chunk whose message indexes follow
        while pos < end:
            if end - pos < 9:
                self._ends_early(pos)
                return
            opcode, length = _HEAD.unpack_from(data, pos)
            stop = pos + 9 + length
            if opcode not in _DATA_OPCODES or stop > end:
                if stop > end and opcode in _DATA_OPCODES and not self.has_footer:
                    self._ends_early(pos)
                    return
                pos = self._resync(data, pos, end, 'bytes that frame no MCAP record',
                                   last_good_end, open_damage)
                counting = None
                continue
            body = data[pos + 9:stop]
            if opcode == _CHUNK:
                opened = _open_chunk(body)
                if isinstance(opened, str):
                    if self._plausible(data, stop, end):
                        head = _chunk_times(body)
                        damage = Damage('chunk', pos, stop - pos, opened)
                        if head is not None and (last_good_end is None or
                                                 head[0] >= last_good_end) and \
                                head[0] <= head[1]:
                            damage.start_ns, damage.end_ns = head
                        else:
                            damage.start_ns = last_good_end
                            open_damage.append(damage)
                        damage.lost = self._indexed_count(pos, stop)
                        self.damage.append(damage)
                        # Without an intact summary, the message indexes that follow count it.
                        counting = damage if damage.lost is None else None
                        pos = stop
                    else:
                        pos = self._resync(data, pos, end, opened, last_good_end,
                                           open_damage)
                        counting = None
                    continue
                counting = None
                self._chunks[0] += 1
                self._chunks[1] += _CHUNK_HEAD.unpack_from(body)[3] == 0
                start_ns, end_ns, records = opened
                for damage in open_damage:
                    damage.end_ns = start_ns
                open_damage = []
                last_good_end = end_ns
                for record in _inner_records(records):
                    if type(record).__name__ == 'Channel':
                        self.channels[record.id] = record.topic
                    yield record
            elif opcode == _MESSAGE_INDEX:
                if counting is not None and len(body) >= 6:
                    channel, nbytes = struct.unpack_from('<HI', body)
                    topic = self._topic(channel)
                    counting.lost = counting.lost or {}
                    counting.lost[topic] = counting.lost.get(topic, 0) + nbytes // 16
            elif opcode == _DATA_END:
                counting = None
                crc, = struct.unpack_from('<I', body) if len(body) >= 4 else (0,)
                self._data_crc = crc != 0
                if crc and zlib.crc32(data[:pos]) != crc and not any(
                        d.loses_messages for d in self.damage):
                    self.damage.append(Damage('data section', 8, pos - 8, 'data-section CRC '
                                              'mismatch although every chunk holds: damage '
                                              'in metadata or message indexes'))
                self.data_end = True
                yield DataEnd(crc)
                # The data section ends here: what follows, even with the footer gone (a
                # file cut in its summary), is the summary, which holds no message.
                return
            else:
                counting = None
                record = _plain_record(opcode, body)
                if record is None:
                    pos = self._resync(data, pos, end, f'a record (opcode 0x{opcode:02x}) that '
                                       'does not parse', last_good_end, open_damage)
                    continue
                if type(record).__name__ == 'Channel':
                    self.channels[record.id] = record.topic
                yield record
            pos = stop

    def _ends_early(self, pos: int) -> None:
        # A writer killed mid-record: the partial record is dropped, the rest is intact.
        self.cut_short = True
        self.cut_at = pos

    def _plausible(self, data: memoryview, pos: int, end: int) -> bool:
        """Whether a record starts at ``pos`` (a damaged chunk's length can be trusted)."""
        if pos == end:
            return True
        if end - pos < 9:
            return False
        opcode, length = _HEAD.unpack_from(data, pos)
        return opcode in _DATA_OPCODES and pos + 9 + length <= end

    def _resync(self, data: memoryview, pos: int, end: int, reason: str,
                last_good_end: Optional[int], open_damage: List[Damage]) -> int:
        """Skip to the next chunk whose CRC holds (or the end); record what was skipped."""
        found = end
        raw = data.obj if isinstance(data.obj, (bytes, mmap.mmap)) else bytes(data)
        at = pos + 1
        while True:
            at = raw.find(b'\x06', at, end - 9)
            if at < 0:
                break
            length, = struct.unpack_from('<Q', data, at + 1)
            if at + 9 + length <= end and not isinstance(
                    _open_chunk(data[at + 9:at + 9 + length]), str):
                found = at
                break
            at += 1
        damage = Damage('bytes', pos, found - pos, f'{reason}; skipped to '
                        f'{"the next intact chunk" if found < end else "the end of the data"}',
                        start_ns=last_good_end, lost=self._indexed_count(pos, found))
        if damage.lost is not None:
            times = [(c.message_start_time, c.message_end_time)
                     for c in self._summary.chunk_indexes if pos <= c.chunk_start_offset < found]
            if times:
                damage.start_ns = min(t[0] for t in times)
                damage.end_ns = max(t[1] for t in times)
        if damage.end_ns is None:
            open_damage.append(damage)
        self.damage.append(damage)
        return found

    def _indexed_count(self, start: int, stop: int) -> Optional[Dict[str, int]]:
        """Messages per topic of the chunks in ``[start, stop)``, from an intact summary."""
        if not self._summary.intact:
            return None
        lost: Dict[str, int] = {}
        with open(self.path, 'rb') as f:
            for index in self._summary.chunk_indexes:
                if not start <= index.chunk_start_offset < stop:
                    continue
                # Each message-index entry is 16 bytes (log time, offset).
                for channel, offset in index.message_index_offsets.items():
                    f.seek(offset)
                    head = f.read(9 + 6)
                    if len(head) < 15 or head[0] != _MESSAGE_INDEX:
                        return None
                    _, nbytes = struct.unpack_from('<HI', head, 9)
                    topic = self._topic(channel)
                    lost[topic] = lost.get(topic, 0) + nbytes // 16
        return lost

    def _topic(self, channel: int) -> str:
        return self.channels.get(channel) or self._summary.channels.get(channel) or \
            f'channel {channel}'


def _stream(body: memoryview) -> Any:
    from mcap.data_stream import ReadDataStream
    return ReadDataStream(BytesIO(body))


def _chunk_times(body: memoryview) -> Optional[Tuple[int, int]]:
    if len(body) < _CHUNK_HEAD.size:
        return None
    start, end, _, _, _ = _CHUNK_HEAD.unpack_from(body)
    return start, end


def _open_chunk(body: memoryview) -> Union[str, Tuple[int, int, bytes]]:
    """Return ``(start_ns, end_ns, records)`` of an intact chunk, or why it is damaged."""
    if len(body) < _CHUNK_HEAD.size:
        return 'a chunk too short for its header'
    start, end, size, crc, name_len = _CHUNK_HEAD.unpack_from(body)
    at = _CHUNK_HEAD.size
    if name_len > 16 or at + name_len + 8 > len(body):
        return 'a chunk whose header does not parse'
    compression = bytes(body[at:at + name_len]).decode('ascii', 'replace')
    at += name_len
    n, = struct.unpack_from('<Q', body, at)
    at += 8
    if compression not in _COMPRESSIONS or at + n != len(body):
        return 'a chunk whose header does not parse'
    payload = body[at:]
    try:
        if compression == 'zstd':
            import zstandard
            records = zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
        elif compression == 'lz4':
            import lz4.frame
            records = lz4.frame.decompress(payload)
        else:
            records = bytes(payload)
    except Exception as err:  # noqa: B902 - each codec raises its own error types
        return f'a chunk that does not decompress ({type(err).__name__})'
    if len(records) != size:
        return f'a chunk of {len(records)} bytes where its header says {size}'
    if crc and zlib.crc32(records) != crc:
        return 'chunk CRC mismatch'
    return start, end, records


def _message_class() -> Any:
    """Return mcap's ``Message`` with a positional constructor (built once)."""
    global _MESSAGE_CLASS
    if _MESSAGE_CLASS is None:
        from mcap.records import Message as McapMessage

        class Message(McapMessage):
            # An mcap Message (isinstance and the type's name hold) built without the
            # dataclass's keyword __init__: a third of the time per message of reading a
            # scan's bag.
            __slots__ = ()

            def __init__(self, channel_id: int, sequence: int, log_time: int,
                         publish_time: int, data: bytes) -> None:
                self.channel_id, self.sequence = channel_id, sequence
                self.log_time, self.publish_time, self.data = log_time, publish_time, data

        _MESSAGE_CLASS = Message
    return _MESSAGE_CLASS


_MESSAGE_CLASS: Any = None


def _inner_records(records: bytes) -> Iterator[Any]:
    message = _message_class()
    unpack_head, unpack_message = _HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    first = _MESSAGE_HEAD.size
    view = memoryview(records)
    pos, end = 0, len(records)
    while pos + 9 <= end:
        opcode, length = unpack_head(view, pos)
        if opcode == _MESSAGE and length >= first:
            start = pos + 9
            yield message(*unpack_message(view, start),
                          bytes(view[start + first:start + length]))
            pos = start + length
            continue
        body = view[pos + 9:pos + 9 + length]
        if opcode == _MESSAGE:
            channel, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body)
            yield message(channel, sequence, log_time, publish_time,
                          bytes(body[_MESSAGE_HEAD.size:]))
        else:
            record = _plain_record(opcode, body)
            if record is not None:
                yield record
        pos += 9 + length


def _plain_record(opcode: int, body: memoryview) -> Any:
    from mcap.records import Attachment, Channel, Header, Message, MessageIndex, Metadata, Schema
    readers = {_HEADER: Header.read, _SCHEMA: Schema.read, _CHANNEL: Channel.read,
               _METADATA: Metadata.read, _ATTACHMENT: Attachment.read,
               _MESSAGE_INDEX: MessageIndex.read}
    try:
        if opcode == _MESSAGE:
            return Message.read(_stream(body), len(body))
        read = readers.get(opcode)
        return None if read is None else read(_stream(body))
    except Exception:  # noqa: B902 - a damaged record raises whatever its bytes provoke
        return None
