"""One verdict on a damaged bag: ``afm-bag check``, ``afm-compare`` and ``afm-scan --bag`` agree.

A real two-axis scan bag is written from the offline engine (each axis's run with
``write_run`` under ``/x`` and ``/y``, merged into one rosbag2 folder, as the recorder
records the graph); each case damages a copy in one way and runs the three readers.
What ``afm-bag check`` calls damaged every reader refuses with exit 1 and the same words,
and reads around with ``--allow-damaged``, saying what it found; a file cut only in its
summary loses nothing: read whole, reindexable.
"""

import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.cli import compare as compare_cli
from afm_controllers.cli import scan as scan_cli
from afm_controllers.scan.engine import AxisLoop, run_scan
from afm_controllers.scan.gwyddion import read_gwy
from afm_controllers.scan.schema import load_scan
from afm_msgs_py.bag import BagReader, BagWriter
from afm_msgs_py.bag.runs import RUN_ARRAYS, write_run
from afm_msgs_py.cli import bag as bag_cli

ROOT = Path(__file__).resolve().parent.parent
SCAN = str(ROOT / 'config' / 'scan.yaml')
SMALL = {'scan.lines': 4, 'scan.pixels': 32, 'scan.line_rate': 20.0, 'scan.size_x': 10e-6,
         'scan.size_y': 10e-6, 'scan.lead_in': 0.2}
ARGS = ['--params', SCAN, '--controller', 'pi', '--lines', '4', '--pixels', '32',
        '--line-rate', '20', '--size', '10e-6', '--set', 'scan.lead_in=0.2']


@pytest.fixture(scope='module')
def scan_bag(tmp_path_factory):
    """Record a scan of 4 lines as the graph records it; return it and its offline image."""
    tmp = tmp_path_factory.mktemp('scan_bag')
    setup = load_scan(SCAN, overrides=SMALL, controller='pi')
    r = setup.raster
    k = np.arange(r.steps)
    refs = r.references(k)
    parts = []
    for i, axis in enumerate(('x', 'y')):
        run = AxisLoop(axis, setup, refs[i]).run(r.steps)
        arrays = {name: np.zeros(r.steps) for name in RUN_ARRAYS}
        arrays.update(time=k * r.period_ns * 1e-9, reference=refs[i],
                      measurement=run['measurement'], displacement=run['displacement'],
                      field=run['field'])
        write_run(tmp / axis, arrays, counters={'stage_sim': {'steps': r.steps}},
                  namespace=f'/{axis}')
        parts.append(BagReader(tmp / axis))
    bag = tmp / 'scan'
    with BagWriter(bag) as out:
        for part in parts:
            for topic, type_name in part.topics.items():
                out.add_topic(topic, type_name)
        # Both axes' messages in time order, as one recorder receives them.
        for msg in sorted((m for part in parts for m in part.messages()),
                          key=lambda m: m.log_time):
            out.write(msg.topic, msg.data, msg.log_time, msg.publish_time)
    return bag, run_scan(setup, workers=1).images


@pytest.fixture
def copy(scan_bag, tmp_path):
    bag = tmp_path / 'bag'
    shutil.copytree(scan_bag[0], bag)
    return bag


def _mcap(bag):
    return next(bag.glob('*.mcap'))


def _flip_summary(bag):
    file = _mcap(bag)
    raw = bytearray(file.read_bytes())
    start, = struct.unpack_from('<Q', raw, len(raw) - 8 - 20)
    raw[start + 40] ^= 0xFF
    file.write_bytes(bytes(raw))


def _cut_in_summary(bag):
    file = _mcap(bag)
    raw = file.read_bytes()
    start, = struct.unpack_from('<Q', raw, len(raw) - 8 - 20)
    file.write_bytes(raw[:start + 30])


def _flip_chunk_at(bag, t):
    """Flip a byte in the chunk holding simulated time ``t`` (s; log time = stamp)."""
    from mcap.reader import make_reader
    file = _mcap(bag)
    with open(file, 'rb') as fh:
        # How the writer cuts chunks varies from run to run: find one by its time.
        ns = round(t * 1e9)            # a step's stamp: a message at exactly this time
        index = next(c for c in make_reader(fh).get_summary().chunk_indexes
                     if c.message_start_time <= ns <= c.message_end_time)
    raw = bytearray(file.read_bytes())
    raw[index.chunk_start_offset + index.chunk_length // 2] ^= 0xFF
    file.write_bytes(bytes(raw))


def _flip_chunk(bag):
    _flip_chunk_at(bag, 0.36)          # in the last line (lead-in 0.2 s, 0.05 s a line)


def _truncate(bag):
    file = _mcap(bag)
    file.write_bytes(file.read_bytes()[:file.stat().st_size * 3 // 4])


#: (id, damage, what every reader's line says, whether --allow-damaged reads every step)
DAMAGED = [
    ('metadata.yaml deleted', lambda b: (b / 'metadata.yaml').unlink(),
     'metadata.yaml is missing', True),
    ('metadata.yaml emptied', lambda b: (b / 'metadata.yaml').write_text(''),
     'metadata.yaml is empty', True),
    ('metadata.yaml garbage', lambda b: (b / 'metadata.yaml').write_bytes(b'\x07\x00{[:'),
     'metadata.yaml does not parse as YAML', True),
    ('summary flipped', _flip_summary, 'summary CRC mismatch', True),
    # A flipped byte fails the chunk's CRC or its decompression, as it falls.
    ('chunk flipped', _flip_chunk, 'chunk at byte', False),
    ('truncated', _truncate, 'its metadata.yaml lists: truncated', False),
]


def _readers(bag, tmp_path, capsys, *extra):
    """Run the three readers on ``bag``; return {reader: (exit status, what it printed)}."""
    out = {}
    out['check'] = (bag_cli.main(['check', str(bag)]), capsys.readouterr())
    out['compare'] = (compare_cli.main([str(bag), '--namespace', '/x', '--after', '0.1',
                                        '--quiet', *extra]), capsys.readouterr())
    out['scan'] = (scan_cli.main(['--bag', str(bag), '--output', str(tmp_path / 'img'),
                                  '--quiet', *ARGS, *extra]), capsys.readouterr())
    return out


def test_an_intact_scan_bag_is_intact_to_every_reader_and_images_as_offline(
        copy, scan_bag, tmp_path, capsys):
    result = _readers(copy, tmp_path, capsys)
    assert {name: status for name, (status, _) in result.items()} == \
        {'check': 0, 'compare': 0, 'scan': 0}, result
    assert 'WARNING' not in result['scan'][1].err
    image = read_gwy(str(tmp_path / 'img' / 'scan.gwy'))[0]
    assert np.array_equal(image.values, scan_bag[1].height_trace)


@pytest.mark.parametrize('name, damage, words, whole', DAMAGED, ids=[d[0] for d in DAMAGED])
def test_every_reader_refuses_the_damage_afm_bag_check_finds_in_the_same_words(
        copy, tmp_path, capsys, name, damage, words, whole):
    damage(copy)
    result = _readers(copy, tmp_path, capsys)
    assert result['check'][0] == 1 and 'DAMAGED' in result['check'][1].out, result['check']
    assert words in result['check'][1].out
    for reader in ('compare', 'scan'):
        status, printed = result[reader]
        assert status == 1, (reader, printed)
        assert printed.err.count('\n') == 1 and words in printed.err, (reader, printed.err)
        assert 'is damaged' in printed.err and '--allow-damaged reads around it' in printed.err
    assert not (tmp_path / 'img' / 'scan.gwy').exists()


@pytest.mark.parametrize('name, damage, words, whole', DAMAGED, ids=[d[0] for d in DAMAGED])
def test_allow_damaged_reads_around_it_and_says_what_it_found(
        copy, scan_bag, tmp_path, capsys, name, damage, words, whole):
    damage(copy)
    result = _readers(copy, tmp_path, capsys, '--allow-damaged')
    status, printed = result['scan']
    assert status == 0, printed.err                  # not 130: nothing was interrupted
    warnings = [line for line in printed.err.splitlines() if 'WARNING: read around damage' in line]
    assert any(words in line for line in warnings), printed.err
    report = (tmp_path / 'img' / 'report.md').read_text()
    assert 'WARNING' in report
    image = read_gwy(str(tmp_path / 'img' / 'scan.gwy'))[0]
    if whole:                                        # nothing lost: the whole image
        assert np.array_equal(image.values, scan_bag[1].height_trace)
    else:                                            # the lines before the damage
        assert 1 <= image.values.shape[0] < 4 and 'the recording holds' in printed.err
        assert np.array_equal(image.values, scan_bag[1].height_trace[:image.values.shape[0]])
    assert result['compare'][0] == 0, result['compare']
    assert words in result['compare'][1].out


def test_a_bag_cut_only_in_its_summary_is_read_whole_and_reindexable(
        copy, scan_bag, tmp_path, capsys):
    _cut_in_summary(copy)
    reader = BagReader(copy)
    assert reader.verify() == [] and not reader.complete
    assert 'ends in its summary' in reader.problem
    assert reader.message_count == BagReader(scan_bag[0]).message_count
    result = _readers(copy, tmp_path, capsys)
    assert result['check'][0] == 1 and 'afm-bag reindex makes it complete' in \
        result['check'][1].out
    assert result['compare'][0] == 0, result['compare']
    assert 'messages lost' not in result['compare'][1].out + result['compare'][1].err
    assert result['scan'][0] == 0 and 'is cut short' in result['scan'][1].err
    image = read_gwy(str(tmp_path / 'img' / 'scan.gwy'))[0]
    assert np.array_equal(image.values, scan_bag[1].height_trace)
    assert bag_cli.main(['reindex', str(copy)]) == 0
    capsys.readouterr()
    assert bag_cli.main(['check', str(copy)]) == 0


def test_allow_damaged_without_a_bag_is_refused(capsys, tmp_path):
    with pytest.raises(SystemExit) as err:
        scan_cli.main(['--allow-damaged', '--output', str(tmp_path / 'x')])
    assert err.value.code == 2 and '--allow-damaged reads a recorded scan' in \
        capsys.readouterr().err


def test_damage_that_leaves_no_whole_line_exits_1_even_when_allowed(copy, tmp_path, capsys):
    _flip_chunk_at(copy, 0.22)         # in the first line: damage in the lead-in is not imaged
    status = scan_cli.main(['--bag', str(copy), '--output', str(tmp_path / 'img'), '--quiet',
                            '--allow-damaged', *ARGS])
    err = capsys.readouterr().err
    assert status == 1 and 'the damage leaves no complete line' in err, err
