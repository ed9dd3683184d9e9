"""PCD reader: LZF, the three DATA encodings, organized arrays, errors."""
import struct

import numpy as np
import pytest

from helpers import shared_data
from yolo_store.conversions import pcd


def test_lzf_literals_and_back_references():
    # literal "abc", then a back reference of 6 bytes 3 back (overlaps itself)
    assert pcd.lzf_decompress(bytes([2]) + b'abc' + bytes([(4 << 5), 2]), 9) == b'abcabcabc'
    # run of one byte: reference 1 back
    assert pcd.lzf_decompress(bytes([0]) + b'x' + bytes([(3 << 5), 0]), 6) == b'xxxxxx'
    # long reference: length code 7 + extra byte 10 -> 7 + 10 + 2 = 19 bytes
    out = pcd.lzf_decompress(bytes([1]) + b'ab' + bytes([(7 << 5), 10, 1]), 21)
    assert out == b'ab' * 10 + b'a'
    with pytest.raises(pcd.PcdError, match='back reference'):
        pcd.lzf_decompress(bytes([0]) + b'a' + bytes([(1 << 5), 5]), 4)
    with pytest.raises(pcd.PcdError, match='header says'):
        pcd.lzf_decompress(bytes([2]) + b'abc', 5)


HEADER = """# .PCD v0.7 - Point Cloud Data file format
VERSION 0.7
FIELDS x y z rgb
SIZE 4 4 4 4
TYPE F F F U
COUNT 1 1 1 1
WIDTH 3
HEIGHT 2
VIEWPOINT 0 0 0 1 0 0 0
POINTS 6
DATA {data}
"""


def _points():
    xyz = np.arange(18, dtype=np.float32).reshape(6, 3) / 10
    xyz[4] = np.nan
    rgb = np.array([0x102030 * (i + 1) & 0xFFFFFF for i in range(6)], np.uint32)
    return xyz, rgb


def _expect(path, xyz, rgb):
    got_xyz, got_rgb = pcd.pcd_to_arrays(str(path))
    assert got_xyz.shape == (2, 3, 3) and got_rgb.shape == (2, 3, 3)
    assert np.array_equal(got_xyz.reshape(6, 3), xyz, equal_nan=True)
    expect = np.stack([(rgb >> 16) & 255, (rgb >> 8) & 255, rgb & 255], -1).astype(np.uint8)
    assert np.array_equal(got_rgb.reshape(6, 3), expect)


def test_binary_ascii_and_compressed_files(tmp_path):
    xyz, rgb = _points()
    rec = np.empty(6, [('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('rgb', '<u4')])
    rec['x'], rec['y'], rec['z'], rec['rgb'] = xyz[:, 0], xyz[:, 1], xyz[:, 2], rgb
    (tmp_path / 'b.pcd').write_bytes(HEADER.format(data='binary').encode() + rec.tobytes())
    _expect(tmp_path / 'b.pcd', xyz, rgb)

    lines = ['%r %r %r %d' % (float(a), float(b), float(c), int(d)) for (a, b, c), d in zip(xyz, rgb)]
    (tmp_path / 'a.pcd').write_text(HEADER.format(data='ascii') + '\n'.join(lines) + '\n')
    _expect(tmp_path / 'a.pcd', xyz, rgb)

    # binary_compressed: field-major, stored as LZF literal runs (valid LZF)
    raw = b''.join(rec[name].tobytes() for name in ('x', 'y', 'z', 'rgb'))
    lzf = b''.join(bytes([len(raw[i:i + 32]) - 1]) + raw[i:i + 32] for i in range(0, len(raw), 32))
    body = struct.pack('<II', len(lzf), len(raw)) + lzf
    (tmp_path / 'c.pcd').write_bytes(HEADER.format(data='binary_compressed').encode() + body)
    _expect(tmp_path / 'c.pcd', xyz, rgb)


def test_errors_name_the_problem(tmp_path):
    (tmp_path / 'short.pcd').write_bytes(HEADER.format(data='binary').encode() + b'\0' * 10)
    with pytest.raises(pcd.PcdError, match='binary data has 10 bytes'):
        pcd.read_pcd(str(tmp_path / 'short.pcd'))
    (tmp_path / 'flat.pcd').write_bytes(HEADER.replace('WIDTH 3', 'WIDTH 6').replace('HEIGHT 2', 'HEIGHT 1')
                                        .format(data='binary').encode() + b'\0' * 96)
    with pytest.raises(pcd.PcdError, match='unorganized'):
        pcd.pcd_to_arrays(str(tmp_path / 'flat.pcd'))
    (tmp_path / 'odd.pcd').write_bytes(HEADER.format(data='binary_lz4').encode())
    with pytest.raises(pcd.PcdError, match='not supported'):
        pcd.read_pcd(str(tmp_path / 'odd.pcd'))


def test_recorded_kinect_clouds_are_organized_with_nan_holes():
    for name in ('table_scene_mug_stereo_textured.pcd', 'milk_cartoon_all_small_clorox.pcd'):
        header, _ = pcd.read_pcd(shared_data('pcl_organized', name))
        assert header.data == 'binary_compressed' and (header.width, header.height) == (640, 480)
        xyz, rgb = pcd.pcd_to_arrays(shared_data('pcl_organized', name))
        valid = np.isfinite(xyz[..., 2])
        assert 0.5 < valid.mean() < 0.95                  # Kinect holes are NaN
        assert 0.4 < np.nanmedian(xyz[..., 2]) < 1.5       # a table scene about a metre away
        # neighbouring pixels are neighbouring points: organized, not shuffled
        d = np.linalg.norm(xyz[240, 1:] - xyz[240, :-1], axis=-1)
        assert np.nanmedian(d) < 0.005
