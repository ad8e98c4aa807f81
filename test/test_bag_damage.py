"""Damaged bags: every CRC is checked, damage is reported as it was made, never read as good.

Each case damages a copy of a bag in a known way, works out independently (with
the ``mcap`` library's own indexed reader on the intact original) which chunks
and messages that touched, and compares with what ``BagReader``, ``afm-bag``
and ``afm-compare`` report and read.
"""

import io
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from afm_msgs_py.bag import BagReader, BagWriter
from afm_msgs_py.cli import bag as bag_cli
from afm_msgs_py.bag.runs import read_run
from afm_msgs_py.errors import BagError, DamagedBagError

REPO = Path(__file__).resolve().parent.parent
REFERENCE = REPO / 'bags' / 'pi_model_crcs'
BIN = Path(sys.executable).parent


def mcap_of(folder):
    return next(Path(folder).glob('*.mcap'))


def chunks_of(file):
    """Return the chunk indexes of an intact file with its channel topics (mcap's reader)."""
    from mcap.reader import make_reader
    with open(file, 'rb') as f:
        summary = make_reader(f).get_summary()
    channels = {cid: c.topic for cid, c in summary.channels.items()}
    return [(index, channels) for index in summary.chunk_indexes]


def messages_in(file, index, channels):
    """(topic, log_time, data) of the messages in the chunk at ``index`` (mcap's reader)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk
    from mcap.stream_reader import breakup_chunk
    with open(file, 'rb') as f:
        f.seek(index.chunk_start_offset + 9)
        chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(index.chunk_length - 9))))
    return [(channels[r.channel_id], r.log_time, r.data)
            for r in breakup_chunk(chunk, validate_crc=True) if type(r).__name__ == 'Message']


def all_messages(reader):
    return [(m.topic, m.log_time, m.data) for m in reader.messages()]


def flip(file, start, length):
    data = bytearray(file.read_bytes())
    for i in range(start, start + length):
        data[i] ^= 0xFF
    file.write_bytes(bytes(data))


@pytest.fixture
def copy(tmp_path):
    """Copy the reference PI bag (complete, intact)."""
    folder = tmp_path / 'bag'
    shutil.copytree(REFERENCE, folder)
    return folder


@pytest.mark.parametrize('bag', sorted((REPO / 'bags').glob('*_crcs')), ids=lambda p: p.name)
def test_every_reference_bag_verifies_intact_with_every_crc(bag):
    reader = BagReader(bag)
    assert reader.verify() == [] and reader.complete
    assert reader.missing_crcs() == []
    assert bag_cli.main(['check', str(bag)]) == 0


def test_flipped_bytes_in_a_chunk_are_reported_with_that_chunks_span_and_messages(copy):
    file = mcap_of(copy)
    original = all_messages(BagReader(REFERENCE))
    size = file.stat().st_size
    start, length = int(0.3 * size), 4096
    flip(file, start, length)
    hit = [(i, ch) for i, ch in chunks_of(mcap_of(REFERENCE))
           if i.chunk_start_offset < start + length and
           start < i.chunk_start_offset + i.chunk_length]
    assert hit, 'the damage must fall in a chunk'
    lost = [m for i, ch in hit for m in messages_in(mcap_of(REFERENCE), i, ch)]
    reader = BagReader(copy)
    damage = reader.verify()
    assert [d.kind for d in damage] == ['chunk'] * len(hit)
    for d, (index, _) in zip(damage, hit):
        assert d.offset == index.chunk_start_offset and d.length == index.chunk_length
        assert (d.start_ns, d.end_ns) == (index.message_start_time, index.message_end_time)
    assert sum(d.lost_messages for d in damage) == len(lost)
    by_topic = {}
    for topic, _, _ in lost:
        by_topic[topic] = by_topic.get(topic, 0) + 1
    assert damage[0].lost == by_topic
    # What is read is exactly the original minus the damaged chunk's messages.
    gone = set(lost)
    assert all_messages(reader) == [m for m in original if m not in gone]
    info = reader.describe()
    assert 'DAMAGED' in info and f'{len(lost):,} messages lost' in info
    assert f'messages: {len(original) - len(lost)}' in info
    assert bag_cli.main(['check', str(copy)]) == 1


def test_compare_refuses_a_damaged_bag_and_reads_around_it_when_allowed(copy, tmp_path):
    file = mcap_of(copy)
    flip(file, int(0.3 * file.stat().st_size), 4096)
    with pytest.raises(DamagedBagError, match=r'is damaged: chunk at byte [\d,]+ .* t = '
                       r'[\d.]+ \.\. [\d.]+ s; [\d,]+ messages lost .*--allow-damaged'):
        read_run(copy)
    proc = subprocess.run([str(BIN / 'afm-compare'), str(copy), '--after', '0'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.count('\n') == 1 and 'is damaged' in proc.stderr
    intact = read_run(REFERENCE)
    run = read_run(copy, allow_damaged=True)
    (first, last, missing), = run.gaps
    assert missing == len(intact.time) - len(run.time) > 0
    gone = sorted(set(intact.time) - set(run.time))
    assert (first, last) == pytest.approx((gone[0], gone[-1]), abs=1e-9)
    out = tmp_path / 'report'
    proc = subprocess.run([str(BIN / 'afm-compare'), str(copy), '--after', '0',
                           '--allow-damaged', '--output', str(out), '--quiet'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    header, row = proc.stdout.splitlines()[1:3]
    assert header.split()[-1] == 'skipped' and row.split()[-1] == str(missing)
    report = (out / 'report.md').read_text()
    assert f'{missing} steps missing' in report and 'damaged chunk at byte' in report


def test_flipped_bytes_in_the_summary_lose_nothing_but_are_reported(copy):
    file = mcap_of(copy)
    summary_start, = struct.unpack_from('<Q', file.read_bytes(), file.stat().st_size - 8 - 20)
    flip(file, summary_start + 40, 16)
    reader = BagReader(copy)
    damage = reader.verify()
    assert [d.kind for d in damage] == ['summary'] and not damage[0].loses_messages
    assert 'summary CRC mismatch' in damage[0].reason
    assert all_messages(reader) == all_messages(BagReader(REFERENCE))
    assert reader.message_count == BagReader(REFERENCE).message_count
    assert bag_cli.main(['check', str(copy)]) == 1
    # One verdict: what afm-bag check calls damaged, every run reader refuses ...
    with pytest.raises(DamagedBagError, match='summary CRC mismatch.*--allow-damaged reads'):
        read_run(copy)
    # ... and reads whole when asked, saying what it found.
    run = read_run(copy, allow_damaged=True)
    assert len(run.time) == len(read_run(REFERENCE).time) and run.skipped_steps == 0
    assert any('summary CRC mismatch' in line for line in run.damage)


def test_a_damaged_chunk_length_is_skipped_by_resynchronising_on_the_next_chunk(copy):
    file = mcap_of(copy)
    chunks = chunks_of(mcap_of(REFERENCE))
    index, channels = chunks[1]
    # The chunk's length field now points past the file: the framing is lost there.
    data = bytearray(file.read_bytes())
    struct.pack_into('<Q', data, index.chunk_start_offset + 1, 1 << 40)
    file.write_bytes(bytes(data))
    lost = messages_in(mcap_of(REFERENCE), index, channels)
    reader = BagReader(copy)
    damage = [d for d in reader.verify() if d.loses_messages]
    assert len(damage) == 1 and damage[0].kind == 'bytes'
    assert damage[0].offset == index.chunk_start_offset
    assert damage[0].offset + damage[0].length == chunks[2][0].chunk_start_offset
    assert damage[0].lost_messages == len(lost)
    original = all_messages(BagReader(REFERENCE))
    gone = set(lost)
    assert all_messages(reader) == [m for m in original if m not in gone]


def test_a_truncated_bag_is_cut_short_not_damaged_and_keeps_its_complete_chunks(copy):
    file = mcap_of(copy)
    chunks = chunks_of(mcap_of(REFERENCE))
    index = chunks[len(chunks) // 2][0]
    cut = index.chunk_start_offset + index.chunk_length // 2
    file.write_bytes(file.read_bytes()[:cut])
    reader = BagReader(copy)
    assert not reader.complete and reader.verify() == []
    assert f'byte {index.chunk_start_offset:,}' in reader.problem
    kept = [m for i, ch in chunks if i.chunk_start_offset < index.chunk_start_offset
            for m in messages_in(mcap_of(REFERENCE), i, ch)]
    assert [m for m in all_messages(reader) if m[0] != '/diagnostics'] == \
        [m for m in kept if m[0] != '/diagnostics']
    assert bag_cli.main(['check', str(copy)]) == 1
    assert 'CUT SHORT' in reader.describe()


def small_bag(folder, n=600):
    """Write a fresh bag of ours (data-section CRC on), many small chunks, two topics."""
    with BagWriter(folder, chunk_size=2048) as bag:
        bag.add_topic('/a', 'std_msgs/msg/String')
        bag.add_topic('/b', 'std_msgs/msg/String')
        bag.set_parameters('/node', 'node:\n  ros__parameters:\n    x: 1.0\n')
        for k in range(n):
            text = f'message {k:05d}'.encode() + b'\x00'
            data = b'\x00\x01\x00\x00' + struct.pack('<I', len(text)) + text
            bag.write('/a' if k % 3 else '/b', data, k * 1_000_000)
    return mcap_of(folder)


def test_a_bag_truncated_by_half_is_refused_and_read_with_every_missing_step_counted(copy):
    # Its metadata.yaml lists the whole run: the file lost what it once held.
    file = mcap_of(copy)
    file.write_bytes(file.read_bytes()[:file.stat().st_size // 2])
    with pytest.raises(DamagedBagError, match=r"holds [\d,]+ of the 8,000 /[\w/]+ "
                       r'messages its metadata.yaml lists: truncated \(and \d more damaged'):
        read_run(copy)
    intact = read_run(REFERENCE)
    run = read_run(copy, allow_damaged=True)
    assert run.skipped_steps == len(intact.time) - len(run.time) > 3000
    first, last, _ = run.gaps[-1]
    assert (first, last) == pytest.approx((run.time[-1] + 5e-4, intact.time[-1]), abs=1e-9)


@pytest.mark.parametrize('where', ['records', 'crc field'])
def test_damage_in_the_first_chunk_reads_the_rest_on_the_summarys_channels(copy, where):
    # The first chunk holds every Schema and Channel record; the summary repeats them.
    file = mcap_of(copy)
    index, channels = chunks_of(file)[0]
    at = index.chunk_start_offset + (9 + 24 if where == 'crc field' else 2000)
    flip(file, at, 1 if where == 'crc field' else 100)
    lost = messages_in(mcap_of(REFERENCE), index, channels)
    reader = BagReader(copy)
    assert [d.kind for d in reader.verify()] == ['chunk']
    assert len(all_messages(reader)) == 40001 - len(lost)
    intact = read_run(REFERENCE)
    run = read_run(copy, allow_damaged=True)
    (first, last, missing), = run.gaps
    assert first == 0.0 and missing == len(intact.time) - len(run.time) > 0
    assert 'simulated time t = 0.000 .. ' in run.damage[0], run.damage


def test_without_the_summarys_channels_messages_of_unknown_channels_are_damage(copy):
    file = mcap_of(copy)
    index, _ = chunks_of(file)[0]
    flip(file, index.chunk_start_offset + 2000, 100)
    flip(file, file.stat().st_size - 100, 1)              # and the summary
    reader = BagReader(copy)
    damage = reader.verify()
    assert [d.kind for d in damage] == ['summary', 'chunk', 'channel']
    assert all_messages(reader) == []                     # no message without its topic
    assert damage[2].lost_messages == 40001 - damage[1].lost_messages
    assert bag_cli.main(['check', str(copy)]) == 1


def test_damage_spans_and_missing_steps_read_on_one_clock(tmp_path):
    # A recorder's log time is its wall receive time, not the run's simulated time.
    reference = BagReader(REFERENCE)
    shifted = tmp_path / 'shifted'
    offset = 1_700_000_000 * 10**9
    with BagWriter(shifted, chunk_size=64 * 1024) as bag:
        for topic, type_name in reference.topics.items():
            bag.add_topic(topic, type_name)
        for m in reference.messages():
            bag.write(m.topic, m.data, m.log_time + offset + 7 * (m.log_time // 10**6))
    file = mcap_of(shifted)
    index, _ = chunks_of(file)[len(chunks_of(file)) // 2]
    flip(file, index.chunk_start_offset + index.chunk_length // 2, 64)
    run = read_run(shifted, allow_damaged=True)
    (first, last, _), = run.gaps
    import re
    span = re.search(r'simulated time t = ([\d.]+) \.\. ([\d.]+) s', run.damage[0])
    assert span, run.damage
    assert (float(span[1]), float(span[2])) == pytest.approx((first, last), abs=1e-3)


def test_without_a_summary_a_damaged_chunk_is_counted_from_its_message_indexes(tmp_path):
    file = small_bag(tmp_path / 'bag')
    chunks = chunks_of(file)
    index, channels = chunks[2]
    lost = messages_in(file, index, channels)
    data = bytearray(file.read_bytes())
    data[index.chunk_start_offset + index.chunk_length - 5] ^= 0x55   # in its records
    cut = chunks[-1][0].chunk_start_offset + 20            # and the recorder was killed
    file.write_bytes(bytes(data[:cut]))
    reader = BagReader(tmp_path / 'bag')
    damage = reader.verify()
    assert not reader.complete and [d.kind for d in damage] == ['chunk']
    per_topic = {}
    for topic, _, _ in lost:
        per_topic[topic] = per_topic.get(topic, 0) + 1
    assert damage[0].lost == per_topic
    assert (damage[0].start_ns, damage[0].end_ns) == (index.message_start_time,
                                                      index.message_end_time)


def test_damage_outside_the_chunks_fails_the_data_section_crc(tmp_path):
    file = small_bag(tmp_path / 'bag')
    data = bytearray(file.read_bytes())
    at = data.index(b'x: 1.0')                   # the parameters' metadata record
    data[at + 3] = ord('7')
    file.write_bytes(bytes(data))
    reader = BagReader(tmp_path / 'bag')
    damage = reader.verify()
    assert [d.kind for d in damage] == ['data section']
    assert bag_cli.main(['check', str(tmp_path / 'bag')]) == 1


def _zero_data_section_crc(data):
    summary_start, = struct.unpack_from('<Q', data, len(data) - 8 - 20)
    data[summary_start - 4:summary_start] = bytes(4)       # the Data End record's CRC


def _zero_a_chunk_crc(data):
    from mcap.reader import make_reader
    index = make_reader(io.BytesIO(bytes(data))).get_summary().chunk_indexes[1]
    at = index.chunk_start_offset + 9 + 24      # start, end, uncompressed size: then the CRC
    data[at:at + 4] = bytes(4)
    _zero_data_section_crc(data)                # (that CRC covers the chunk's header)


def _zero_summary_crc(data):
    data[len(data) - 12:len(data) - 8] = bytes(4)


@pytest.mark.parametrize('zero, unverified', [
    (_zero_data_section_crc, ['the data section has no CRC']),
    (_zero_a_chunk_crc, ['the data section has no CRC', '1 of 16 chunks have no CRC']),
    (_zero_summary_crc, ['the summary has no CRC']),
], ids=['data section', 'a chunk', 'summary'])
def test_a_part_without_crc_is_reported_and_fails_the_check_unless_allowed(
        tmp_path, capsys, zero, unverified):
    # A CRC of 0 is one the writer did not compute: that part is unverified, not intact.
    file = small_bag(tmp_path / 'bag')
    data = bytearray(file.read_bytes())
    zero(data)
    file.write_bytes(bytes(data))
    reader = BagReader(tmp_path / 'bag')
    assert reader.verify() == [] and reader.complete
    missing = reader.missing_crcs()
    assert len(missing) == len(unverified)
    assert all(m.startswith(u) for m, u in zip(missing, unverified)), missing
    assert 'NO CRC:   ' + missing[0] in reader.describe()
    assert bag_cli.main(['check', str(tmp_path / 'bag')]) == 1
    out = capsys.readouterr().out
    assert 'NOT VERIFIED ' + missing[0] in out and '--allow-missing-crc' in out, out
    assert bag_cli.main(['check', '--allow-missing-crc', str(tmp_path / 'bag')]) == 0
    assert 'intact and complete (600 messages, every CRC it has holds)' in \
        capsys.readouterr().out


def _stored_parameter(file):
    return file.read_bytes().index(b'c: 0.239') + 7         # 0.239 -> 0.23? (one byte)


def _message_index(file):
    index, _ = chunks_of(file)[1]
    return next(iter(index.message_index_offsets.values())) + 9 + 6 + 1   # an entry's time


def _chunk_start_time(file):
    index, _ = chunks_of(file)[1]
    return index.chunk_start_offset + 9 + 1                   # its message_start_time


@pytest.mark.parametrize('where', [_stored_parameter, _message_index, _chunk_start_time],
                         ids=['stored parameter', 'message index', 'chunk start time'])
def test_a_flipped_byte_outside_the_messages_of_a_reference_bag_is_damage(copy, capsys, where):
    # Outside every chunk's own CRC: only the data-section CRC sees these.
    file = mcap_of(copy)
    at = where(file)
    data = bytearray(file.read_bytes())
    data[at] ^= 0x01
    file.write_bytes(bytes(data))
    assert [d.kind for d in BagReader(copy).verify()] == ['data section']
    assert bag_cli.main(['check', str(copy)]) == 1
    assert 'DAMAGED data section' in capsys.readouterr().out


def _count_off_by_one(text):
    return text.replace('message_count: 40001', 'message_count: 40002')


@pytest.mark.parametrize('damage, problem', [
    (None, 'metadata.yaml is missing'),
    (lambda text: '', 'metadata.yaml is empty'),
    (lambda text: '\0' * 300, 'metadata.yaml does not parse as YAML (unacceptable character'),
    (lambda text: 'a: 1\n', 'metadata.yaml holds no rosbag2_bagfile_information mapping'),
    (lambda text: 'rosbag2_bagfile_information: {version: 9}\n',
     'metadata.yaml lacks storage_identifier, relative_file_paths, message_count'),
    (_count_off_by_one, 'metadata.yaml says 40002 messages, pi_model_crcs_0.mcap holds 40,001'),
], ids=['missing', 'empty', 'zero-filled', 'not rosbag2', 'incomplete', 'wrong count'])
def test_a_bad_metadata_yaml_fails_the_check_and_reindex_rewrites_it(
        copy, capsys, damage, problem):
    # rosbag2 opens a bag folder through metadata.yaml: the folder is not intact without it.
    from rosbags.rosbag2 import Reader
    metadata = copy / 'metadata.yaml'
    if damage is None:
        metadata.unlink()
    else:
        metadata.write_text(damage(metadata.read_text()))
    reader = BagReader(copy)
    assert reader.message_count == 40001 and reader.verify() == []    # the .mcap holds
    assert reader.metadata_problem.startswith(problem), reader.metadata_problem
    assert bag_cli.main(['check', str(copy)]) == 1
    assert f'DAMAGED {problem}' in capsys.readouterr().out
    assert bag_cli.main(['reindex', str(copy)]) == 0
    assert bag_cli.main(['check', str(copy)]) == 0
    with Reader(copy) as rosbag2:                   # an independent reader opens it again
        assert rosbag2.message_count == 40001


@pytest.mark.parametrize('seed', range(6))
def test_random_damage_never_yields_a_message_that_was_not_recorded(tmp_path, seed):
    import random
    file = small_bag(tmp_path / 'bag')
    original = set(all_messages(BagReader(tmp_path / 'bag')))
    data = bytearray(file.read_bytes())
    rng = random.Random(seed)
    for _ in range(rng.randint(1, 5)):
        at = rng.randrange(8, len(data))
        for i in range(at, min(len(data), at + rng.choice([1, 8, 300]))):
            data[i] = rng.randrange(256)
    if seed % 2:
        data = data[:rng.randrange(len(data) // 2, len(data))]
    file.write_bytes(bytes(data))
    reader = BagReader(tmp_path / 'bag')
    read = all_messages(reader)
    assert set(read) <= original
    assert reader.verify() or not reader.complete or len(read) == len(original)


def _passes_as_intact(file):
    try:
        reader = BagReader(file)
        return reader.verify() == [] and reader.complete and reader.missing_crcs() == []
    except BagError:                     # refused outright (its magic flipped): not intact
        return False


def test_no_single_flipped_bit_passes_as_intact(tmp_path):
    # 200 seeds over the four reference bags and 200 over a fresh bag of ours: one bit
    # anywhere in the file, the verdict must never be "intact".
    import random
    fresh = small_bag(tmp_path / 'fresh')
    sources = [mcap_of(b) for b in sorted((REPO / 'bags').glob('*_crcs'))]
    target = tmp_path / 'flipped.mcap'
    passed = []
    for seed in range(400):
        source = fresh if seed >= 200 else sources[seed % len(sources)]
        data = bytearray(source.read_bytes())
        rng = random.Random(seed)
        at = rng.randrange(len(data))
        data[at] ^= 1 << rng.randrange(8)
        target.write_bytes(bytes(data))
        if _passes_as_intact(target):
            passed.append((source.name, at))
    assert passed == []


def test_reindex_of_a_cut_short_bag_then_verifies_intact(tmp_path):
    file = small_bag(tmp_path / 'bag')
    file.write_bytes(file.read_bytes()[:file.stat().st_size * 2 // 3])
    assert bag_cli.main(['reindex', str(tmp_path / 'bag')]) == 0
    assert bag_cli.main(['check', str(tmp_path / 'bag')]) == 0


@pytest.mark.parametrize('content', [b'', b'\x89MCA'])
def test_a_file_killed_before_its_first_record_is_cut_short_and_empty(tmp_path, content):
    folder = tmp_path / 'bag'
    folder.mkdir()
    (folder / 'bag_0.mcap').write_bytes(content)
    reader = BagReader(folder)
    assert not reader.complete and reader.message_count == 0 and reader.verify() == []


def test_a_file_that_is_not_mcap_is_refused_with_what_is_expected(tmp_path):
    (tmp_path / 'x.mcap').write_bytes(b'PK\x03\x04 not a bag at all')
    with pytest.raises(BagError, match='is not an MCAP file .*expected a bag written by'):
        BagReader(tmp_path / 'x.mcap')
