"""Shared modules: cloud and image conversion, TUM sequences, transforms, the local server,
and the built package's message interface."""
import os
import subprocess

import numpy as np
import pymongo
import pytest
from sensor_msgs.msg import Image, PointCloud2, PointField

from helpers import shared_data
from yolo_store.conversions import cloud
from yolo_store.conversions import image
from yolo_store.conversions import transforms
from yolo_store.conversions import tum
from yolo_store.storage.local_server import LocalServer


# ---- cloud -------------------------------------------------------------------------------

def _random_arrays(h=4, w=5, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(h, w, 3)).astype(np.float32)
    xyz[1, 2] = np.nan
    rgb = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    return xyz, rgb


def test_cloud_round_trip_keeps_points_colours_and_nan():
    xyz, rgb = _random_arrays()
    msg = cloud.arrays_to_cloud(xyz, rgb)
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (4, 5, 16, 80)
    xyz2, rgb2 = cloud.cloud_to_arrays(msg)
    np.testing.assert_array_equal(np.isnan(xyz2), np.isnan(xyz))
    np.testing.assert_array_equal(np.nan_to_num(xyz2), np.nan_to_num(xyz))
    np.testing.assert_array_equal(rgb2, rgb)


def test_cloud_packed_rgb_matches_pcl_convention():
    xyz = np.zeros((2, 2, 3), np.float32)
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[0, 1] = (255, 128, 1)
    msg = cloud.arrays_to_cloud(xyz, rgb)
    packed = np.frombuffer(msg.data, np.uint32).reshape(2, 2, 4)[0, 1, 3]
    assert packed == (255 << 16) | (128 << 8) | 1


def test_cloud_with_padding_and_rgba_field_in_other_order():
    # A driver layout with padding: rgba first, then x y z, 32-byte points, row padding.
    h, w, step = 3, 4, 32
    row_step = w * step + 8
    buf = np.zeros((h, row_step), np.uint8)
    pts = buf[:, :w * step].reshape(h, w, step)
    xyz = np.arange(h * w * 3, dtype=np.float32).reshape(h, w, 3)
    pts[:, :, 16:28] = xyz.view(np.uint8).reshape(h, w, 12)
    pts[:, :, 0:4] = np.full((h, w), 0x00102030, np.uint32).view(np.uint8).reshape(h, w, 4)
    msg = PointCloud2(height=h, width=w, point_step=step, row_step=row_step, data=buf.tobytes(),
                      fields=[PointField('rgba', 0, PointField.UINT32, 1), PointField('x', 16, PointField.FLOAT32, 1),
                              PointField('y', 20, PointField.FLOAT32, 1), PointField('z', 24, PointField.FLOAT32, 1)])
    xyz2, rgb2 = cloud.cloud_to_arrays(msg)
    np.testing.assert_array_equal(xyz2, xyz)
    assert tuple(rgb2[2, 3]) == (0x10, 0x20, 0x30)


@pytest.mark.parametrize('change, message', [
    (dict(height=1, width=20), 'unorganized'),
    (dict(point_step=8), 'point_step'),
    (dict(data=b'\0' * 10), 'data has 10 bytes'),
])
def test_cloud_errors_name_the_problem(change, message):
    xyz, rgb = _random_arrays()
    msg = cloud.arrays_to_cloud(xyz, rgb)
    for k, v in change.items():
        setattr(msg, k, v)
    with pytest.raises(cloud.CloudError, match=message):
        cloud.cloud_to_arrays(msg)


def test_cloud_without_rgb_field_is_rejected_by_name():
    xyz, rgb = _random_arrays()
    msg = cloud.arrays_to_cloud(xyz, rgb)
    msg.fields = msg.fields[:3]
    with pytest.raises(cloud.CloudError, match='no "rgb" or "rgba" field'):
        cloud.cloud_to_arrays(msg)
    xyz2, rgb2 = cloud.cloud_to_arrays(msg, need_color=False)
    assert rgb2 is None and xyz2.shape == (4, 5, 3)


def test_depth_to_xyz_back_projects_with_pinhole_model():
    depth = np.full((480, 640), 2.0, np.float32)
    depth[0, 0] = 0
    xyz = cloud.depth_to_xyz(depth, 525.0, 525.0, 319.5, 239.5)
    assert np.isnan(xyz[0, 0]).all()
    np.testing.assert_allclose(xyz[100, 400], [(400 - 319.5) / 525 * 2, (100 - 239.5) / 525 * 2, 2.0], rtol=1e-6)


# ---- image -------------------------------------------------------------------------------

@pytest.mark.parametrize('encoding', ['rgb8', 'bgr8', 'rgba8', 'bgra8'])
def test_image_to_rgb_handles_colour_encodings(encoding):
    rgb = np.random.default_rng(1).integers(0, 256, (6, 7, 3), dtype=np.uint8)
    channels = {'rgb8': rgb, 'bgr8': rgb[:, :, ::-1],
                'rgba8': np.dstack([rgb, np.full((6, 7), 9, np.uint8)]),
                'bgra8': np.dstack([rgb[:, :, ::-1], np.full((6, 7), 9, np.uint8)])}[encoding]
    step = channels.shape[1] * channels.shape[2] + 3      # row padding
    data = np.zeros((6, step), np.uint8)
    data[:, :channels.shape[1] * channels.shape[2]] = channels.reshape(6, -1)
    msg = Image(height=6, width=7, encoding=encoding, step=step, data=data.tobytes())
    np.testing.assert_array_equal(image.image_to_rgb(msg), rgb)


def test_image_errors_name_encoding_and_size():
    with pytest.raises(image.ImageError, match='unsupported image encoding "mono8"'):
        image.image_to_rgb(Image(height=2, width=2, encoding='mono8', step=2, data=b'\0' * 4))
    with pytest.raises(image.ImageError, match='data has 3 bytes'):
        image.image_to_rgb(Image(height=2, width=2, encoding='rgb8', step=6, data=b'\0' * 3))


def test_rgb_and_depth_images_round_trip():
    rgb = np.random.default_rng(2).integers(0, 256, (5, 4, 3), dtype=np.uint8)
    np.testing.assert_array_equal(image.image_to_rgb(image.rgb_to_image(rgb, encoding='bgr8')), rgb)
    depth = np.array([[1.5, np.nan], [0.25, 3.0]], np.float32)
    back = image.image_to_depth(image.depth_to_image(depth))
    np.testing.assert_array_equal(np.isnan(back), np.isnan(depth))
    mm = Image(height=1, width=2, encoding='16UC1', step=4, data=np.array([1500, 0], np.uint16).tobytes())
    d = image.image_to_depth(mm)
    assert d[0, 0] == pytest.approx(1.5) and np.isnan(d[0, 1])


# ---- transforms --------------------------------------------------------------------------

def test_quaternion_matrix_round_trip_and_slerp():
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q2 = transforms.matrix_to_quaternion(transforms.quaternion_to_matrix(q))
        assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-9
    qz90 = [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    half = transforms.slerp([0, 0, 0, 1], qz90, 0.5)
    np.testing.assert_allclose(half, [0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)], atol=1e-12)
    m = transforms.pose_to_matrix([1, 2, 3], qz90)
    np.testing.assert_allclose(transforms.apply(m, [1, 0, 0]), [1, 3, 3], atol=1e-12)


# ---- TUM ----------------------------------------------------------------------------------

def test_tum_sequence_frames_and_ground_truth():
    folder = os.path.dirname(shared_data('tum_fr1_desk', 'associations.txt'))
    frames = tum.read_frames(folder)
    assert len(frames) == 573
    assert all(a.stamp < b.stamp for a, b in zip(frames, frames[1:]))
    traj = tum.Trajectory.load(os.path.join(folder, 'groundtruth.txt'))
    p, q = traj.pose_at(frames[0].stamp)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    # Interpolation lies between the neighbouring ground-truth samples.
    i = np.searchsorted(traj.stamps, frames[0].stamp)
    lo, hi = np.minimum(traj.positions[i - 1], traj.positions[i]), np.maximum(traj.positions[i - 1], traj.positions[i])
    assert np.all(p >= lo - 1e-12) and np.all(p <= hi + 1e-12)
    assert traj.pose_at(traj.stamps[0] - 10) is None
    depth = tum.load_depth(frames[0].depth_path)
    rgb = tum.load_rgb(frames[0].rgb_path)
    assert depth.shape == (480, 640) and rgb.shape == (480, 640, 3)
    valid = depth[np.isfinite(depth)]
    assert 0.3 < np.median(valid) < 4.0          # a desk seen from a hand-held Kinect


def test_tum_associate_matches_rgb_txt_and_depth_txt(tmp_path):
    folder = os.path.dirname(shared_data('tum_fr1_desk', 'rgb.txt'))
    pairs = tum.associate(tum._read_list(os.path.join(folder, 'rgb.txt')),
                          tum._read_list(os.path.join(folder, 'depth.txt')))
    given = tum._read_list(os.path.join(folder, 'associations.txt'))
    ours = {(round(p[0], 6), p[1]) for p in pairs}
    theirs = {(round(float(r[0]), 6), r[1]) for r in given}
    assert len(ours & theirs) >= 0.95 * len(theirs)


# ---- local server ----------------------------------------------------------------------------

@pytest.mark.db      # a LocalServer of its own
def test_local_server_keeps_acknowledged_writes_across_kill(tmp_path):
    with LocalServer(data_dir=str(tmp_path / 'db')) as server:
        client = pymongo.MongoClient(server.uri)
        client.t.c.insert_many([{'i': i} for i in range(50)])
        client.close()
        server.kill()
        server.start()
        client = pymongo.MongoClient(server.uri)
        assert sorted(d['i'] for d in client.t.c.find({}, {'i': 1})) == list(range(50))
        client.close()


# ---- built package -----------------------------------------------------------------------------

def test_rosmsg_and_rossrv_show_the_interface():
    out = subprocess.run(['rosmsg', 'show', 'yolo_store/pom_Array'], capture_output=True, text=True, check=True).stdout
    for field in ['int32 message_id', 'yolo_store/pom_msg[] msgs', 'uint32 element_id', 'yolo_store/Label label',
                  'string name', 'float64 confidence', 'float64 lx']:
        assert field in out
    out = subprocess.run(['rossrv', 'show', 'yolo_store/GetMaxIndex'], capture_output=True, text=True, check=True).stdout
    assert out.split() == ['---', 'int32', 'max_index']
    out = subprocess.run(['rosmsg', 'show', 'yolo_store/BoundingBox'], capture_output=True, text=True, check=True).stdout
    assert set(out.split('\n')) >= {'float64 probability', 'int64 xmin', 'int64 ymax', 'int16 id', 'string Class'}
