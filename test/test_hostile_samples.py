"""Hostile sample files: refused in one line, before anything is allocated, in bounded memory.

Every file here is made by the test: a header that declares more than its bytes hold or
more pixels than ``sample.max_pixels``, data that are not real heights, a file cut to
nothing.  ``afm-scan`` must exit 2 with one line naming the file and what was wrong, within
5 s and 500 MB, under an address-space limit (``ulimit -v``) that a 40 GB allocation
would break; the good files beside them must still read.
"""

import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.errors import ScanError
from afm_controllers.scan.gwyddion import read_sample, write_gsf, write_gwy, Channel
from childpeak import run_measured

BIN = Path(sys.executable).parent
PIXEL = ['--set', 'sample.pixel=1e-7', '--set', 'sample.height_range=1e-7']
#: The address space ``afm-scan`` may have (kB): its own imports take about 1 GB of it.
ADDRESS_SPACE_KB = 2_000_000


def _gwy(tmp_path, values=None, patch=None):
    values = np.zeros((4, 4)) if values is None else values
    path = tmp_path / 'sample.gwy'
    rows, columns = values.shape
    write_gwy(str(path), [Channel('Height', values)], xreal=columns * 1e-6, yreal=rows * 1e-6)
    if patch:
        raw = path.read_bytes()
        for old, new in patch:
            assert raw.count(old) == 1, old
            raw = raw.replace(old, new)
        path.write_bytes(raw)
    return path


def _gsf(tmp_path, header, data=b''):
    path = tmp_path / 'sample.gsf'
    text = 'Gwyddion Simple Field 1.0\n' + ''.join(f'{k} = {v}\n' for k, v in header.items())
    raw = text.encode()
    path.write_bytes(raw + b'\0' * (4 - len(raw) % 4) + data)
    return path


def _png(tmp_path, width, height, bit_depth=16):
    """Write a PNG whose IHDR declares ``width x height``, with a token IDAT."""
    def chunk(kind, body):
        return (struct.pack('>I', len(body)) + kind + body
                + struct.pack('>I', zlib.crc32(kind + body) & 0xffffffff))
    path = tmp_path / 'sample.png'
    ihdr = struct.pack('>IIBBBBB', width, height, bit_depth, 0, 0, 0, 0)
    path.write_bytes(b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', ihdr)
                     + chunk(b'IDAT', zlib.compress(b'\0' * 64)) + chunk(b'IEND', b''))
    return path


def _npy(tmp_path, array=None, header=None, raw=None, **save):
    path = tmp_path / 'sample.npy'
    if raw is not None:
        path.write_bytes(raw)
    elif header is not None:
        with open(path, 'wb') as fh:
            np.lib.format.write_array_header_1_0(fh, header)
    else:
        np.save(path, array, **save)
    return path


def _i32(n):
    return struct.pack('<i', n)


HOSTILE = [
    ('gwy of 40 bytes', lambda t: _raw(t, 'sample.gwy', b'GWYP' + b'GwyContainer\0'
                                       + struct.pack('<I', 10 ** 6) + b'\1' * 19),
     'not a readable Gwyddion .gwy file (a GwyContainer declares 1,000,000 bytes'),
    ('gwy declaring 2^31-1 squared', lambda t: _gwy(t, patch=[
        (b'xres\0i' + _i32(4), b'xres\0i' + _i32(2 ** 31 - 1)),
        (b'yres\0i' + _i32(4), b'yres\0i' + _i32(2 ** 31 - 1))]),
     'declares 2147483647 x 2147483647 pixels but holds 16 values'),
    ('gwy declaring 100000 squared with its data', lambda t: _gwy(t, patch=[
        (b'xres\0i' + _i32(4), b'xres\0i' + _i32(100000)),
        (b'yres\0i' + _i32(4), b'yres\0i' + _i32(100000)),
        (b'data\0D' + struct.pack('<I', 16), b'data\0D' + struct.pack('<I', 10 ** 10 % 2 ** 32))]),
     'declares more bytes than the file holds'),
    ('gwy of negative size', lambda t: _gwy(t, patch=[
        (b'xres\0i' + _i32(4), b'xres\0i' + _i32(-4))]), 'declares -4 x 4 pixels'),
    ('gwy over the pixel limit', lambda t: _gwy(t, values=np.zeros((64, 80))),
     '80 x 64 pixels (5,120) is more than sample.max_pixels = 4,096'),
    ('gwy of heights in nm', lambda t: _gwy(t, values=np.full((4, 4), 100.0)),
     'heights up to 100 m; a sample\'s heights lie within +-0.001 m (are they in metres?)'),
    ('gwy of 1e300', lambda t: _gwy(t, values=np.full((4, 4), 1e300)), 'heights up to 1e+300 m'),
    ('gsf of 100000 squared', lambda t: _gsf(t, {'XRes': 100000, 'YRes': 100000, 'XReal': 1e-5,
                                                 'YReal': 1e-5}, b'\0' * 64),
     '100000 x 100000 pixels (10,000,000,000) is more than sample.max_pixels'),
    ('gsf of 0 x 0', lambda t: _gsf(t, {'XRes': 0, 'YRes': 0, 'XReal': 1e-5, 'YReal': 1e-5}),
     '0 x 0 pixels; a sample needs a height map of at least 2 x 2 pixels'),
    ('gsf cut short', lambda t: _gsf(t, {'XRes': 8, 'YRes': 8, 'XReal': 1e-5, 'YReal': 1e-5,
                                         'XYUnits': 'm', 'ZUnits': 'm'}, b'\0' * 100),
     'declares 256 bytes of data but the file holds 100'),
    ('gsf without a size', lambda t: _gsf(t, {'XReal': 1e-5}),
     'the .gsf header needs whole numbers XRes and YRes'),
    ('gsf header without an end', lambda t: _raw(t, 'sample.gsf', b'Gwyddion Simple Field 1.0\n'
                                                 + b'X' * 70000),
     'no end of the .gsf header'),
    ('png of 60000 squared', lambda t: _png(t, 60000, 60000),
     '60000 x 60000 pixels (3,600,000,000) is more than sample.max_pixels'),
    ('png of 13000 squared', lambda t: _png(t, 13000, 13000), 'is more than sample.max_pixels'),
    ('png declaring more than its data', lambda t: _png(t, 64, 64), 'not a readable PNG'),
    ('png that is not one', lambda t: _raw(t, 'sample.png', b'GIF89a' + b'\0' * 40),
     'not a PNG (no PNG signature'),
    ('npy of strings', lambda t: _npy(t, np.array([['a', 'b'], ['c', 'd']])),
     'the array holds strings; a .npy sample holds real heights'),
    ('npy of objects', lambda t: _npy(t, np.array([[{}, 1], [2, 3]], dtype=object),
                                      allow_pickle=True),
     'the array holds Python objects; a .npy sample holds real heights in m (float or integer '
     'dtype); objects are never unpickled'),
    ('npy of complex', lambda t: _npy(t, np.ones((4, 4)) * (1 + 1j)),
     'the array holds complex numbers'),
    ('npy of booleans', lambda t: _npy(t, np.ones((4, 4), bool)), 'the array holds booleans'),
    ('npy header of 100000 squared', lambda t: _npy(t, header={
        'shape': (100000, 100000), 'fortran_order': False, 'descr': '<f8'}),
     '100000 x 100000 pixels (10,000,000,000) is more than sample.max_pixels'),
    ('npy cut short', lambda t: _npy(t, header={'shape': (8, 8), 'fortran_order': False,
                                                'descr': '<f8'}),
     'declares 512 bytes of data but the file holds 0'),
    ('npy of 0 bytes', lambda t: _npy(t, raw=b''), 'sample.npy: empty; a .npy sample is a 2-D'),
    ('npy of 3 dimensions', lambda t: _npy(t, np.zeros((2, 2, 2))),
     'an array of shape (2, 2, 2); a sample is a 2-D height map'),
    ('npy of NaN', lambda t: _npy(t, np.full((4, 4), np.nan)),
     'the height map has NaN or infinite values (16 of 16)'),
    ('npy of 1e300', lambda t: _npy(t, np.full((4, 4), 1e300)), 'heights up to 1e+300 m'),
]
IDS = [h[0] for h in HOSTILE]


def _raw(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    return path


def _scan(path, tmp_path, *extra):
    """Run ``afm-scan`` on ``path``; return (exit status, stderr, wall s, peak RSS in MB)."""
    cmd = [str(BIN / 'afm-scan'), '--sample', str(path), *PIXEL, '--set',
           'sample.max_pixels=4096', *extra, '--output', str(tmp_path / 'out')]
    return run_measured(cmd, tmp_path, address_space_kb=ADDRESS_SPACE_KB)


@pytest.mark.parametrize('name, make, message', HOSTILE, ids=IDS)
def test_afm_scan_refuses_it_in_one_line_in_bounded_time_and_memory(
        tmp_path, name, make, message):
    path = make(tmp_path)
    status, stderr, wall, peak_mb = _scan(path, tmp_path)
    assert status == 2, stderr
    assert stderr.count('\n') == 1 and 'Traceback' not in stderr, stderr
    assert stderr.startswith('afm-scan: error: ') and message in stderr, stderr
    assert str(path) in stderr or path.name in stderr
    assert wall < 5.0 and peak_mb < 500, (wall, peak_mb)
    assert not (tmp_path / 'out').exists()


@pytest.mark.parametrize('name, make, message', HOSTILE, ids=IDS)
def test_the_reader_refuses_it_with_the_same_words(tmp_path, name, make, message):
    with pytest.raises(ScanError) as err:
        read_sample(str(make(tmp_path)), pixel=1e-7, height_range=1e-7, max_pixels=4096)
    assert message in str(err.value)


def test_the_good_files_beside_them_still_read(tmp_path):
    heights = np.random.default_rng(3).uniform(0, 1e-7, (6, 8))
    write_gsf(str(tmp_path / 'g.gsf'), heights, xreal=8e-6, yreal=6e-6)
    np.save(tmp_path / 'g.npy', heights)
    gwy = _gwy(tmp_path, values=heights)
    files = ((gwy, 0.0), (tmp_path / "g.npy", 0.0), (tmp_path / "g.gsf", 1e-7 * 2 ** -23))
    for path, tol in files:
        sample = read_sample(str(path), pixel=1e-6, max_pixels=48)
        np.testing.assert_allclose(sample.values, heights, rtol=0, atol=tol)
        assert sample.width == pytest.approx(8e-6) and sample.length == pytest.approx(6e-6)
    with pytest.raises(ScanError, match=r'8 x 6 pixels \(48\) is more than sample.max_pixels '
                       '= 47'):
        read_sample(str(gwy), max_pixels=47)


def test_the_pixel_limit_is_a_scanner_parameter_with_its_default(tmp_path):
    from afm_controllers.scan.sample_limits import MAX_PIXELS
    from afm_controllers.scan.schema import SCANNER_PARAMETERS
    spec = {s.name: s for s in SCANNER_PARAMETERS}['sample.max_pixels']
    assert spec.default == MAX_PIXELS == 4096 * 4096 and 'pixels' in spec.description


@pytest.mark.ros
@pytest.mark.parametrize('name', ['gsf of 100000 squared', 'npy of objects'])
def test_the_scanner_node_exits_2_with_the_same_line(tmp_path, name):
    from rosenv import ros_env
    make, message = {h[0]: h[1:] for h in HOSTILE}[name]
    path = make(tmp_path)
    proc = subprocess.run([str(BIN / 'scanner'), '--ros-args', '-p', 'sample.kind:=file',
                           '-p', f'sample.file:={path}', '-p', 'sample.pixel:=1e-7',
                           '-p', 'sample.max_pixels:=4096'],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path,
                          env=ros_env())
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count('\n') == 1 and message in proc.stderr, proc.stderr


def test_the_peak_measured_is_the_commands_own_not_the_test_process(tmp_path):
    """A large test process does not inflate its child's peak, and a large child shows."""
    ballast = bytearray(600 * 1024 * 1024)       # resident: every page written
    ballast[::4096] = b'x' * len(ballast[::4096])
    _, _, _, small = run_measured([sys.executable, '-c', 'pass'], tmp_path)
    _, _, _, large = run_measured([sys.executable, '-c',
                                   'b = bytearray(300 * 2 ** 20); b[::4096] = '
                                   'b"x" * len(b[::4096])'], tmp_path)
    del ballast
    assert small < 100 and 300 < large < 400, (small, large)
