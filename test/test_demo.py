"""The demo's pure parts, and tools/demo.sh run twice on a few frames (fresh, then from the
persisted map; with another detector model, then the default one)."""
import glob
import os
import re
import subprocess

import numpy as np
import pytest

from helpers import REPO, shared_data
from yolo_store.conversions import tum
from yolo_store.evaluation.demo_report import compare_maps, floor_cloud, object_table
from yolo_store.evaluation.map_quality import MapEntry, load_entries
from yolo_store.conversions.transforms import apply, pose_to_matrix


def E(label, x, y, z, **extra):
    return MapEntry(label, x, y, z, 0.1, 0.2, 0.3, extra=extra)


def test_object_table_and_map_comparison():
    a = [E('cup', 1, 2, 0.8, shape='cylinder', weight=3.0, times_seen=3), E('book', 0, 0, 0.75)]
    text = object_table(a).splitlines()
    assert text[0].split()[:2] == ['label', 'x']
    assert text[1].split() == ['book', '0.00', '0.00', '0.75', '0.10x0.20x0.30', '0.0']
    assert text[2].split() == ['cup', '1.00', '2.00', '0.80', '0.10x0.20x0.30', 'cylinder', '3.0', '3']
    same, now, before, diff = compare_maps([E('cup', 1, 2, 0.8005), E('tv', 5, 5, 1)], a)
    assert same == 1 and [e.label for e in now] == ['tv'] and [e.label for e in before] == ['book']
    assert diff == pytest.approx(0.0005)


def test_floor_cloud_is_the_depth_in_the_map_frame():
    data = shared_data('tum_fr1_desk')
    points, colors = floor_cloud(data, every=1, stride=8, max_frames=1)
    f = tum.read_frames(data)[0]
    depth = tum.load_depth(f.depth_path)
    v, u = np.argwhere(np.isfinite(depth[::8, ::8]))[100] * 8      # a pixel of the subsampled grid
    z = depth[v, u]
    cam = [(u - 319.5) * z / 525.0, (v - 239.5) * z / 525.0, z]
    expected = apply(pose_to_matrix(*tum.Trajectory.load(os.path.join(data, 'groundtruth.txt')).pose_at(f.stamp)),
                     np.array([cam]))[0]
    assert np.min(np.linalg.norm(points - expected, axis=1)) < 1e-5
    assert points.shape[0] == colors.shape[0] == np.isfinite(depth[::8, ::8]).sum()


def _run_demo(out, frames, rviz='headless', **settings):
    env = dict(os.environ, DEMO_OUT=str(out), MAX_FRAMES=str(frames), DEMO_RVIZ=rviz, **settings)
    env.pop('DISPLAY', None)
    if 'MODEL' not in settings:
        env.pop('MODEL', None)
    r = subprocess.run(['bash', os.path.join(REPO, 'tools', 'demo.sh'), shared_data('tum_fr1_desk')],
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r.stdout


@pytest.mark.e2e     # tools/demo.sh
def test_demo_twice_fresh_then_persisted(tmp_path):
    import matplotlib.image
    out = tmp_path / 'demo_out'
    first = _run_demo(out, 15)
    assert '[demo] fresh map (first run)' in first
    assert 'sequence done: 15 frames through the mapping node' in first
    objects = load_entries(str(out / 'objects.csv'))
    assert objects and all(e.label in first for e in objects)
    assert 'detector' in first and '2D->3D' in first          # the timing table
    for name in ('map_topdown.png', 'timing.png', 'rviz.png'):
        assert (out / name).exists(), first[-3000:]     # the demo says why a file is missing
        img = matplotlib.image.imread(str(out / name))
        colours = np.unique((img[:, :, :3] * 255).astype(int).reshape(-1, 3), axis=0)
        assert img.shape[0] > 400 and len(colours) > 100, name     # a picture, not a blank canvas
    second = _run_demo(out, 15)
    assert '[demo] starting from the map persisted by the previous run' in second
    assert 'restored %d objects' % len(objects) in second
    assert 'same objects as at the end of the previous run: all %d match' % len(objects) in second


def _yolo_log(out):
    logs = glob.glob(str(out / 'ros_home' / 'log' / 'latest' / '*yolo*.log'))
    assert logs, 'no yolo node log in %s' % out
    with open(logs[0]) as f:
        return f.read()


@pytest.mark.e2e     # tools/demo.sh
def test_demo_with_another_model_runs_it_and_starts_a_fresh_map(tmp_path):
    out = tmp_path / 'demo_out'
    bad = subprocess.run(['bash', os.path.join(REPO, 'tools', 'demo.sh'), shared_data('tum_fr1_desk')],
                         env=dict(os.environ, DEMO_OUT=str(out), MODEL='yolov9.onnx'), capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and 'demo: MODEL=yolov9.onnx: no such model file; looked in' in bad.stderr
    first = _run_demo(out, 8, rviz='off', MODEL='yolov4-tiny.onnx')
    assert 'model yolov4-tiny.onnx' in first and 'sequence done: 8 frames through the mapping node' in first
    assert re.search(r'yolo: darknet model \S*/yolov4-tiny\.onnx, 80 classes', _yolo_log(out))
    second = _run_demo(out, 8, rviz='off')          # back to the default model
    assert '[demo] fresh map (another detector model than last time)' in second
    assert re.search(r'yolo: darknet model \S*/yolov3-tiny\.onnx, 80 classes', _yolo_log(out))
