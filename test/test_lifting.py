"""Unit tests of yolo_store.mapping.lifting on hand-made organized clouds with known answers."""
import numpy as np
import pytest

from yolo_store.mapping import lifting
from yolo_store.conversions.transforms import apply
from yolo_store.conversions.cloud import depth_to_xyz
from yolo_store.mapping.lifting import LiftParams

F = 500.0
CX, CY = 320.0, 240.0
H, W = 480, 640

# Optical frame (x right, y down, z forward) -> map (x forward, y left, z up), camera 1 m up.
MAP_FROM_OPTICAL = np.array([[0, 0, 1, 0],
                             [-1, 0, 0, 0],
                             [0, -1, 0, 1.0],
                             [0, 0, 0, 1]], float)
# Camera 1.5 m above the floor looking straight down (optical z = map -z, optical x = map x).
MAP_FROM_DOWNWARD = np.array([[1, 0, 0, 0],
                              [0, -1, 0, 0],
                              [0, 0, -1, 1.5],
                              [0, 0, 0, 1]], float)


def face_scene(box, face_depth=2.0, background=4.0):
    """A wall at ``background`` m with a fronto-parallel rectangle at ``face_depth`` m
    covering the pixels of ``box`` (xmin, ymin, xmax, ymax)."""
    depth = np.full((H, W), background, np.float32)
    xmin, ymin, xmax, ymax = box
    depth[ymin:ymax, xmin:xmax] = face_depth
    return depth_to_xyz(depth, F, F, CX, CY)


# ------------------------------------------------------------- spiral

def test_spiral_ring_one_is_clockwise_from_north_west():
    off = lifting.spiral_offsets(1)
    assert off.tolist() == [[0, 0],
                            [-1, -1], [-1, 0], [-1, 1],
                            [0, 1], [1, 1], [1, 0], [1, -1], [0, -1]]


def test_spiral_rings_are_square_clockwise_and_complete():
    off = lifting.spiral_offsets(3)
    assert len(off) == 1 + 8 + 16 + 24
    assert len({tuple(o) for o in off}) == len(off)
    start = 1
    for k in (1, 2, 3):
        ring = off[start:start + 8 * k]
        start += 8 * k
        assert ring[0].tolist() == [-k, -k]                     # k up, k left
        assert (np.abs(ring).max(axis=1) == k).all()            # all on the square ring k
        steps = np.diff(np.vstack([ring, ring[:1]]), axis=0)    # closes back to the start
        assert (np.abs(steps).sum(axis=1) == 1).all()
        # clockwise on the image (v down): right first, then down, left, up
        assert ring[1].tolist() == [-k, -k + 1]
        assert ring[2 * k].tolist() == [-k, k]
        assert ring[4 * k].tolist() == [k, k]
        assert ring[6 * k].tolist() == [k, -k]
        # signed area of the polygon in (u, -v) coordinates is negative for clockwise
        u, v = ring[:, 1].astype(float), -ring[:, 0].astype(float)
        area = 0.5 * np.sum(u * np.roll(v, -1) - np.roll(u, -1) * v)
        assert area < 0


def test_nearest_valid_takes_the_first_pixel_in_spiral_order():
    valid = np.zeros((20, 20), bool)
    valid[9, 11] = True     # ring 1 at (-1, +1): 3rd of the ring
    valid[10, 9] = True     # ring 1 at (0, -1): last of the ring
    found, ok = lifting.nearest_valid(valid, [[10, 10]], max_layers=3)
    assert ok.tolist() == [True]
    assert found.tolist() == [[9, 11]]
    valid[10, 10] = True    # the centre itself wins when valid
    found, ok = lifting.nearest_valid(valid, [[10, 10]], max_layers=3)
    assert found.tolist() == [[10, 10]]


def test_nearest_valid_checks_every_ring_position_in_order():
    order = lifting.spiral_offsets(3)
    for i in range(1, len(order)):
        valid = np.zeros((20, 20), bool)
        # this position and every later one valid: the search must stop exactly at i
        for dv, du in order[i:]:
            valid[10 + dv, 10 + du] = True
        found, ok = lifting.nearest_valid(valid, [[10, 10]], 3)
        assert ok[0] and (found[0] - [10, 10]).tolist() == order[i].tolist()


def test_nearest_valid_gives_up_after_max_layers():
    valid = np.zeros((20, 20), bool)
    valid[10 - 4, 10] = True   # ring 4
    _, ok = lifting.nearest_valid(valid, [[10, 10]], max_layers=3)
    assert ok.tolist() == [False]
    found, ok = lifting.nearest_valid(valid, [[10, 10]], max_layers=4)
    assert ok.tolist() == [True] and found.tolist() == [[6, 10]]


def test_nearest_valid_skips_pixels_outside_the_image():
    valid = np.zeros((5, 5), bool)
    valid[4, 4] = True           # the far corner: ring 4 from (0, 0)
    valid[:, :] = False
    valid[1, 1] = True
    found, ok = lifting.nearest_valid(valid, [[0, 0]], max_layers=1)
    assert ok.tolist() == [True] and found.tolist() == [[1, 1]]
    # all in-image pixels of the ring invalid, clipped coordinates must not count
    valid[:, :] = False
    valid[0, 0] = False
    valid[2, 2] = True
    _, ok = lifting.nearest_valid(valid, [[0, 0]], max_layers=1)
    assert ok.tolist() == [False]


def test_nearest_valid_is_vectorized_over_start_pixels():
    valid = np.zeros((30, 30), bool)
    valid[5, 5] = valid[20, 22] = True
    found, ok = lifting.nearest_valid(valid, [[5, 5], [21, 21], [15, 15]], 3)
    assert ok.tolist() == [True, True, False]
    assert found[:2].tolist() == [[5, 5], [20, 22]]


# ------------------------------------------------------------- boxes and cross

def test_cross_is_a_tenth_of_the_box_and_a_quarter_for_tiny_boxes():
    assert lifting.cross_offsets((100, 50, 200, 250)) == (20, 10)
    assert lifting.cross_offsets((0, 0, 8, 6)) == (1, 2)
    assert lifting.cross_offsets((0, 0, 3, 3)) == (0, 0)
    px = lifting.cross_pixels((100, 50, 200, 250))
    assert px.tolist() == [[150, 150], [130, 150], [170, 150], [150, 140], [150, 160]]


def test_check_box_clips_drops_and_names_the_problem():
    box, problem, dropped = lifting.check_box(-20, 10, 100, 500, width=640, height=480)
    assert box == (0, 10, 100, 480) and not dropped and 'partly outside' in problem
    box, problem, dropped = lifting.check_box(50, 60, 50, 90, width=640, height=480)
    assert dropped and 'zero-size' in problem
    box, problem, dropped = lifting.check_box(700, 10, 800, 50, width=640, height=480)
    assert dropped and 'outside' in problem
    box, problem, dropped = lifting.check_box(10, 10, 50, 50, width=640, height=480)
    assert box == (10, 10, 50, 50) and problem is None and not dropped


# ------------------------------------------------------------- thesis estimator

def test_thesis_standing_face_height_width_and_centre():
    box = (270, 140, 370, 340)                      # 100 x 200 px centred on the principal point
    xyz = face_scene(box)
    r = lifting.lift_thesis(xyz, box, MAP_FROM_OPTICAL)
    assert r.ok and not r.lying
    width, height = 100 * 2.0 / F, 200 * 2.0 / F     # 0.4 m x 0.8 m at 2 m
    assert r.size == pytest.approx([width, width, height], abs=1e-3)
    # moved back along the viewing ray (straight ahead) by half the width
    assert r.centre == pytest.approx([2.0 + width / 2, 0.0, 1.0], abs=5e-3)


def test_thesis_width_is_the_xy_distance_not_one_axis():
    # The same face seen with the camera turned 90 degrees about the map z axis:
    # the face now spans map x, the ray runs along y; a single-axis width would be 0.
    yaw = np.array([[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float)
    box = (270, 140, 370, 340)
    r = lifting.lift_thesis(face_scene(box), box, yaw @ MAP_FROM_OPTICAL)
    assert r.size[0] == pytest.approx(0.4, abs=1e-3)
    assert r.centre == pytest.approx([0.0, 2.2, 1.0], abs=5e-3)


def test_thesis_lying_object_keeps_surface_point_and_fixed_height():
    box = (220, 190, 420, 290)                      # on a floor seen from straight above
    depth = np.full((H, W), 1.5, np.float32)
    xyz = depth_to_xyz(depth, F, F, CX, CY)
    r = lifting.lift_thesis(xyz, box, MAP_FROM_DOWNWARD)
    assert r.ok and r.lying
    centre_px = xyz[240, 320]
    expected = apply(MAP_FROM_DOWNWARD, centre_px[None])[0]
    assert r.centre == pytest.approx(expected, abs=1e-6)       # not moved
    assert r.size[2] == 0.05
    assert r.size[0] == pytest.approx(200 * 1.5 / F, abs=1e-3)


def test_thesis_lying_threshold_uses_lying_factor():
    # A face 0.4 m wide and 0.08 m tall (height = width / 5) is standing with the
    # thesis factor 7 and lying with factor 4.
    box = (270, 230, 370, 250)
    xyz = face_scene(box)
    standing = lifting.lift_thesis(xyz, box, MAP_FROM_OPTICAL, LiftParams(lying_factor=7))
    lying = lifting.lift_thesis(xyz, box, MAP_FROM_OPTICAL, LiftParams(lying_factor=4, lying_height=0.03))
    assert not standing.lying and standing.size[2] == pytest.approx(0.08, abs=1e-3)
    assert lying.lying and lying.size[2] == 0.03


def test_thesis_searches_around_nan_and_drops_after_max_layers():
    box = (270, 140, 370, 340)
    xyz = face_scene(box)
    xyz[239:242, 319:322] = np.nan                  # 3x3 hole at the centre: ring 2 finds a point
    r = lifting.lift_thesis(xyz, box, MAP_FROM_OPTICAL)
    assert r.ok
    xyz[230:251, 310:331] = np.nan                  # 21x21 hole: nothing within 3 rings
    r = lifting.lift_thesis(xyz, box, MAP_FROM_OPTICAL)
    assert not r.ok and 'centre' in r.reason and '3 rings' in r.reason


def test_thesis_drops_tiny_box():
    xyz = face_scene((300, 200, 340, 280))
    r = lifting.lift_boxes(xyz, [(320, 240, 323, 243)], MAP_FROM_OPTICAL, estimator='thesis')[0]
    assert not r.ok and 'too small' in r.reason


# ------------------------------------------------------------- cluster estimator

def test_depth_cluster_picks_the_seed_cluster():
    d = np.array([1.00, 1.01, 1.03, 2.0, 2.02, 3.5])
    assert lifting.depth_cluster(d, 1.01, 0.04) == (1.00, 1.03)
    assert lifting.depth_cluster(d, 2.02, 0.04) == (2.0, 2.02)
    assert lifting.depth_cluster(d, None, 0.04) == (1.00, 1.03)


def test_cluster_ignores_background_inside_the_box():
    obj = (270, 140, 370, 340)
    xyz = face_scene(obj)
    loose = (240, 110, 400, 370)                     # 30 px of background wall on every side
    thesis = lifting.lift_thesis(xyz, loose, MAP_FROM_OPTICAL)
    cluster = lifting.lift_cluster(xyz, loose, MAP_FROM_OPTICAL)
    width, height = 0.4, 0.8
    assert cluster.ok and not cluster.lying
    # percentile extents of the 0.4 x 0.8 face (P2..P98: 96 % of it)
    f = 1 - 2 * LiftParams().extent_percentile / 100
    assert cluster.size[1] == pytest.approx(f * width, abs=0.015)   # read on a 3-pixel grid
    assert cluster.size[2] == pytest.approx(f * height, abs=0.015)
    assert cluster.size[0] == pytest.approx(cluster.size[1], abs=1e-6)   # as deep as wide
    assert cluster.centre == pytest.approx([2.0 + cluster.size[0] / 2, 0.0, 1.0], abs=0.01)
    # the thesis scales the cross to the loose box: too large
    assert thesis.size[2] > 1.2 * height


def test_cluster_keeps_the_cluster_of_the_centre_not_the_biggest():
    obj = (300, 200, 340, 280)
    xyz = face_scene(obj, face_depth=1.0, background=1.5)
    r = lifting.lift_cluster(xyz, (200, 100, 440, 380), MAP_FROM_OPTICAL, lifting.LiftParams(min_fill=0))
    assert r.ok
    assert r.centre[0] < 1.2                         # the near face, not the wall at 1.5 m


def test_cluster_that_fills_little_of_its_box_is_a_fragment():
    # The same face in a box six times as wide: the cluster at the centre spans 15 % of the
    # box's width, so it is not what the detector boxed (a cable, a patch seen through).
    obj = (300, 200, 340, 280)
    xyz = face_scene(obj, face_depth=1.0, background=1.5)
    r = lifting.lift_cluster(xyz, (200, 100, 440, 380), MAP_FROM_OPTICAL)
    assert not r.ok and not r.bad_box
    assert 'spans only 15% of its width and 24% of its height (need 30%): a fragment' in r.reason
    # A box the face fills by 40 % in width: an object.
    r = lifting.lift_cluster(xyz, (270, 190, 370, 290), MAP_FROM_OPTICAL)
    assert r.ok and r.centre[0] < 1.2
    # Unusable boxes are bad input; one without depth only finds no object.
    holed = xyz.copy()
    holed[:50, :50] = np.nan
    bad, empty = lifting.lift_boxes(holed, [(700, 10, 800, 50), (0, 0, 40, 40)], MAP_FROM_OPTICAL)
    assert bad.bad_box and 'outside' in bad.reason
    assert not empty.ok and not empty.bad_box and 'valid points' in empty.reason


def test_cluster_lying_on_floor_is_the_surface_box():
    depth = np.full((H, W), 1.5, np.float32)
    xyz = depth_to_xyz(depth, F, F, CX, CY)
    r = lifting.lift_cluster(xyz, (220, 190, 420, 290), MAP_FROM_DOWNWARD)
    assert r.ok and r.lying
    assert r.size[2] == 0.05
    assert r.centre[:2] == pytest.approx(apply(MAP_FROM_DOWNWARD, xyz[240, 320][None])[0][:2],
                                         abs=0.01)
    f = 1 - 2 * LiftParams().extent_percentile / 100
    assert sorted(r.size[:2]) == pytest.approx(sorted([f * 0.3, f * 0.6]), abs=0.01)


def test_cluster_removes_the_support_surface_below_the_object():
    # A 0.2 m cube standing on the floor 4 m ahead, seen from 1 m height: floor
    # pixels at the cube's depth are in the depth cluster but not in the box.
    h, w = H, W
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    ray = np.stack([(u - CX) / F, (v - CY) / F, np.ones_like(u)], -1)       # optical frame
    ray_map = ray @ MAP_FROM_OPTICAL[:3, :3].T
    origin = MAP_FROM_OPTICAL[:3, 3]
    t_floor = np.where(ray_map[..., 2] < 0, -origin[2] / np.minimum(ray_map[..., 2], -1e-9), np.inf)
    t_face = np.where(ray_map[..., 0] > 0, 4.0 / np.maximum(ray_map[..., 0], 1e-9), np.inf)
    hit = origin + ray_map * t_face[..., None]
    on_face = (np.abs(hit[..., 1]) <= 0.1) & (hit[..., 2] >= 0) & (hit[..., 2] <= 0.2)
    t = np.where(on_face & (t_face < t_floor), t_face, t_floor)
    t = np.where(np.isfinite(t) & (t < 10), t, np.nan)
    xyz = (ray * t[..., None]).astype(np.float32)
    box = (int(CX - 0.1 * F / 4) - 5, int(CY + (1 - 0.2) * F / 4) - 5,
           int(CX + 0.1 * F / 4) + 5, int(CY + 1.0 * F / 4) + 5)           # 5 px margin of floor
    r = lifting.lift_cluster(xyz, box, MAP_FROM_OPTICAL)
    assert r.ok and not r.lying
    f = 1 - 2 * LiftParams().extent_percentile / 100
    assert f * 0.2 - 0.01 <= r.size[2] <= 0.2 + 0.01                         # floor to top
    assert r.size[1] == pytest.approx(f * 0.2, abs=0.01)                      # floor beside not included
    assert r.centre == pytest.approx([4.1, 0.0, 0.1], abs=0.015)


def test_cluster_drops_box_without_points():
    xyz = np.full((H, W, 3), np.nan, np.float32)
    r = lifting.lift_boxes(xyz, [(100, 100, 200, 200)], MAP_FROM_OPTICAL, estimator='cluster')[0]
    assert not r.ok and 'valid points' in r.reason


# ------------------------------------------------------------- lift_boxes

def test_lift_boxes_rejects_bad_transform_and_estimator():
    xyz = face_scene((270, 140, 370, 340))
    bad = MAP_FROM_OPTICAL.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match='NaN'):
        lifting.lift_boxes(xyz, [(270, 140, 370, 340)], bad)
    with pytest.raises(ValueError, match='unknown estimator'):
        lifting.lift_boxes(xyz, [(270, 140, 370, 340)], MAP_FROM_OPTICAL, estimator='magic')


def test_lift_boxes_keeps_order_and_reports_clipping():
    xyz = face_scene((0, 140, 100, 340))
    res = lifting.lift_boxes(xyz, [(-40, 140, 100, 340), (10, 10, 10, 50), (270, 140, 370, 340)],
                             MAP_FROM_OPTICAL, estimator='thesis')
    assert res[0].ok and 'partly outside' in res[0].note
    assert not res[1].ok and 'zero-size' in res[1].reason
    assert res[2].ok and res[2].centre[0] > 4.0                   # the wall behind
