"""Lifting on recorded RGB-D data: PCL's organized Kinect clouds (mug, milk carton and
bottles) and the TUM fr1/desk sequence with ground-truth poses."""
import functools

import cv2
import numpy as np
import pytest

from helpers import shared_data
from yolo_store.mapping import lifting
from yolo_store.conversions.transforms import apply
from yolo_store.evaluation import lifting_spread
from yolo_store.conversions import pcd
from yolo_store.detection.detector import Detector

# 2D boxes (xmin, ymin, xmax, ymax) of the objects in the clouds' RGB images.
# The bottles are the boxes the project's detector (yolov3-tiny, COCO "bottle")
# gives on these images; the mug and the milk carton are not detected by it, so
# their boxes were read off the cloud's RGB/depth image rendered with a 20-pixel
# grid (the tight box around the object, handle included).
OBJECTS = {
    'mug': ('table_scene_mug_stereo_textured.pcd', (312, 226, 498, 380)),
    'milk_carton': ('milk_cartoon_all_small_clorox.pcd', (232, 56, 327, 233)),
    'detergent_bottle': ('milk_cartoon_all_small_clorox.pcd', (94, 147, 192, 301)),   # detector: bottle 0.25
    'bleach_bottle': ('milk_cartoon_all_small_clorox.pcd', (403, 52, 492, 269)),      # detector: bottle 0.98
}


@functools.lru_cache(maxsize=None)
def load(name):
    return pcd.pcd_to_arrays(shared_data('pcl_organized', name))


def fit_support_plane(xyz, seed=0, tol=0.01):
    """(n, d) of the dominant plane (table / floor) with n pointing up (optical -y)."""
    pts = xyz[np.isfinite(xyz).all(-1)].astype(np.float64)
    rng = np.random.default_rng(seed)
    sub = pts[rng.choice(len(pts), 20000, replace=False)]
    best, plane = 0, None
    for _ in range(200):
        a, b, c = sub[rng.choice(len(sub), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        k = int((np.abs(sub @ n - n @ a) < tol).sum())
        if k > best:
            best, plane = k, (n, -n @ a)
    n, d = plane
    inliers = pts[np.abs(pts @ n + d) < tol]
    centre = inliers.mean(0)
    n = np.linalg.svd(inliers - centre, full_matrices=False)[2][2]
    if n[1] > 0:
        n = -n
    return n, -n @ centre


def object_frame(xyz, box):
    """(map_from_camera, object points in map) for one object.

    The map frame is gravity-aligned from the support plane (z up, z = 0 on the
    plane) and turned so that y is the horizontal viewing direction to the object
    (x across it); the object's points are those more than 1.5 cm above the plane
    in its box, the largest 8-connected blob.
    """
    n, d = fit_support_plane(xyz)
    height = xyz @ n + d
    x0, y0, x1, y1 = box
    mask = np.zeros(xyz.shape[:2], np.uint8)
    sub = np.nan_to_num(height[y0:y1, x0:x1], nan=-1.0)
    mask[y0:y1, x0:x1] = (sub > 0.015) & (sub < 0.6)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    blob = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    pts = xyz[blob].astype(np.float64)
    toward = np.median(pts, axis=0)
    forward = toward - (toward @ n) * n
    forward /= np.linalg.norm(forward)
    m = np.eye(4)
    m[:3, :3] = np.stack([np.cross(forward, n), forward, n])
    m[:3, 3] = [0.0, 0.0, d]
    return m, apply(m, pts)


def check_on_object(result, obj):
    """The box lands on the object: centre inside its points, sizes within 30 %."""
    assert result.ok, result.reason
    x_lo, x_hi = np.percentile(obj[:, 0], [2, 98])
    y_front = np.percentile(obj[:, 1], 2)
    width = x_hi - x_lo
    height = np.percentile(obj[:, 2], 98)
    cx, cy, cz = result.centre
    assert x_lo <= cx <= x_hi, 'centre x %.3f outside the object %.3f..%.3f' % (cx, x_lo, x_hi)
    assert 0 <= cz <= height, 'centre z %.3f outside the object 0..%.3f' % (cz, height)
    # only the front is seen: the centre is behind it, by less than the object's width
    assert y_front <= cy <= y_front + width, 'centre y %.3f not within %.3f + %.3f' % (cy, y_front, width)
    assert result.size[0] == pytest.approx(width, rel=0.3), 'width'
    assert result.size[2] == pytest.approx(height, rel=0.3), 'height'


@pytest.mark.parametrize('name', sorted(OBJECTS))
def test_cluster_estimator_lands_on_the_object(name):
    file, box = OBJECTS[name]
    xyz, _ = load(file)
    m, obj = object_frame(xyz, box)
    r = lifting.lift_boxes(xyz, [box], m, estimator='cluster')[0]
    assert not r.lying
    check_on_object(r, obj)


@pytest.mark.parametrize('name', ['milk_carton', 'bleach_bottle'])
def test_thesis_estimator_lands_on_the_upright_objects(name):
    file, box = OBJECTS[name]
    xyz, _ = load(file)
    m, obj = object_frame(xyz, box)
    check_on_object(lifting.lift_boxes(xyz, [box], m, estimator='thesis')[0], obj)


def test_thesis_estimator_takes_the_mug_seen_from_above_for_lying():
    # Its cross's up and down points fall on the mug's rim and its inside: their
    # height difference is small, so the thesis rule calls it lying.
    file, box = OBJECTS['mug']
    xyz, _ = load(file)
    m, obj = object_frame(xyz, box)
    r = lifting.lift_boxes(xyz, [box], m, estimator='thesis')[0]
    assert r.ok and r.lying and r.size[2] == LiftParamsDefault.lying_height


LiftParamsDefault = lifting.LiftParams()


def test_pcd_rgb_matches_the_points():
    # rgb of the reader is the colour of the points: the bleach bottle is white and blue
    xyz, rgb = load('milk_cartoon_all_small_clorox.pcd')
    assert xyz.shape == (480, 640, 3) and rgb.shape == (480, 640, 3)
    cap = rgb[75:95, 430:465].reshape(-1, 3).mean(0)       # the blue cap
    assert cap[2] > cap[0] + 40


# ------------------------------------------------------------- TUM fr1/desk

@functools.lru_cache(maxsize=None)
def fr1_desk_observations(step=4):
    detector = Detector(conf_threshold=0.35)
    return lifting_spread.observe_sequence(shared_data('tum_fr1_desk'), detector, step=step,
                                         labels={'keyboard', 'tvmonitor', 'laptop', 'cup', 'mouse', 'chair'})


@pytest.mark.slow     # about 14 s, 7 s of it fr1_desk_observations()
def test_fr1_desk_static_objects_agree_over_the_sequence():
    obs = fr1_desk_observations()
    groups = lifting_spread.group_objects(obs, min_count=8)
    rows = lifting_spread.spread_table(obs, groups)
    for label, n, row in rows:
        print('%-10s %3d common  ' % (label, n) + '  '.join(
            '%s: %.1f cm (common) %.1f cm (own, %d)' % (e, v[0] * 100, v[1] * 100, v[2]) for e, v in row.items()))
    labels = [r[0] for r in rows]
    assert 'keyboard' in labels and 'tvmonitor' in labels
    for label, n, row in rows:
        if label in ('keyboard', 'tvmonitor'):
            # the same static object from different viewpoints: centres within 12 cm
            assert row['cluster'][0] < 0.12, (label, row)
            assert row['thesis'][0] < 0.12, (label, row)


@pytest.mark.slow     # fr1_desk_observations(): about 7 s
def test_fr1_desk_cluster_lifts_monitors_and_laptops_the_thesis_loses():
    # Kinect v1 gives no depth on many screen pixels: the thesis's cross hits NaN
    # holes larger than its 3 rings, the cluster estimator uses the whole box.
    frac = lifting_spread.lifted_fraction(fr1_desk_observations())
    print(frac)
    for label in ('tvmonitor', 'laptop'):
        # (min_fill drops the boxes whose centre cluster is a fragment: 12-20 % of these)
        assert frac[label]['cluster'] > 0.75
        assert frac[label]['thesis'] < 0.7
        assert frac[label]['cluster'] > frac[label]['thesis'] + 0.3
    assert frac['keyboard']['cluster'] >= frac['keyboard']['thesis']


@pytest.mark.parametrize('name', ['office1.pcd', 'milk_cartoon_all_small_clorox.pcd'])
def test_seen_through_clusters_change_no_box_of_an_object_its_centre_sees(name):
    # PCL's office (a monitor, two chairs) and bottles on a table: each detector box's
    # centre pixel sees its object, so taking a nearer cluster for one seen through must
    # change nothing here.
    xyz, rgb = load(name)
    detections = Detector(conf_threshold=0.25).detect(rgb)
    assert len(detections) >= 3
    boxes = [(int(d.xmin), int(d.ymin), int(d.xmax) + 1, int(d.ymax) + 1) for d in detections]
    labels = [d.label for d in detections]
    default = lifting.lift_boxes(xyz, boxes, np.eye(4), labels=labels)
    centre = lifting.lift_boxes(xyz, boxes, np.eye(4), params=lifting.LiftParams(see_through=False), labels=labels)
    assert sum(r.ok for r in default) >= 2
    for label, a, b in zip(labels, default, centre):
        assert a.ok == b.ok, label
        if a.ok:
            assert np.allclose(a.centre, b.centre) and np.allclose(a.size, b.size), label
